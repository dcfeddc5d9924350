#pragma once
// A da Vinci SD-like stereo endoscope looking at a Scene: calibration (OpenCV model with lens
// distortion) and a ray-casting renderer of the tissue height field with correct occlusion,
// a light at the endoscope tip (Lambert; Blinn-Phong highlights for ex vivo tissue) and
// optional sensor noise. Images are rendered through the distorted camera model: each pixel is
// undistorted to its ray once, so images carry the calibration's distortion exactly.
#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <opencv2/core.hpp>
#include <vector>

#include "mcscan/io/calibration.h"
#include "mcscan/sim/indentation.h"
#include "mcscan/sim/scene.h"

namespace mcscan::sim {

struct EndoscopeOptions {
  int width = 720;            // per eye (da Vinci SD: PAL 720x576)
  int height = 576;
  double focal_px = 780.0;    // ~50 deg horizontal field of view
  double baseline_mm = 5.0;   // distance between the two optical centres
  double k1 = -0.10, k2 = 0.05;  // radial distortion (per-eye values vary slightly around these)
  std::uint64_t seed = 1;     // small per-eye differences (principal point, focal, rotation)
  /// Throws InvalidArgument naming the field.
  void validate() const;
};

/// The stereo calibration of the simulated endoscope (M1 D1 M2 D2 R T; R1 R2 P1 P2 Q from
/// cv::stereoRectify with CALIB_ZERO_DISPARITY, alpha 0). Deterministic for the options.
io::StereoCalibration make_endoscope_calibration(const EndoscopeOptions& options);

enum class ColorMode { Bgr, Grey };

struct RenderOptions {
  ColorMode color = ColorMode::Bgr;  // 8-bit BGR (CV_8UC3) or grey (CV_8UC1)
  double noise_sigma = -1.0;         // grey levels; < 0: the scene's image_noise_sigma
  double texel_mm = 0.1;             // resolution of the baked surface textures
  double exposure = 1.0;             // overall brightness gain
  int threads = 1;                   // render threads (row bands of both eyes; same images for any count)
  void validate() const;
};

struct RenderStats {
  std::size_t frames = 0;
  std::size_t pixels = 0;          // pixel rays cast (both eyes)
  std::size_t full_marches = 0;    // rays cast by full (conservative) ray marching
  std::size_t newton_rays = 0;     // rays refined from the previous frame's depth
  std::size_t risky_pixels = 0;    // rays near a silhouette or grazing: marched every frame
  std::size_t simd_pixels = 0;     // pixels shaded by the 8-pixel kernel (the rest: scalar path)
  std::size_t newton_samples = 0;  // surface samples of the Newton refinement (~1 per Newton ray
                                   // with the motion-predicted start, 2 without)
};

/// Hook for drawing things in front of the tissue (a probe, a marker) with correct occlusion:
/// called after each eye is rendered with the eye (0 left, 1 right), the time, the image and the
/// eye's depth buffer (z in that eye's camera, mm, CV_32F). Compose by writing only pixels where
/// the overlay's depth is smaller.
using OverlayFn = std::function<void(int eye, double t_frames, cv::Mat& image, const cv::Mat& depth_mm)>;
/// An overlay that can draw a part of the image: with `rects` (nullptr: every pixel) only the
/// pixels inside one of them (`inside`) or outside all of them (!inside); each pixel's bytes are
/// those of drawing the whole image.
using ClippedOverlayFn = std::function<void(int eye, double t_frames, cv::Mat& image, const cv::Mat& depth_mm,
                                            const std::vector<cv::Rect>* rects, bool inside)>;
/// The probe pressed into the tissue at a time (in S at that time; inactive: the free surface).
using IndenterFn = std::function<Indenter(double t_frames)>;

class StereoRenderer {
 public:
  /// The scene must outlive the renderer. Throws InvalidArgument on bad calibration/options.
  StereoRenderer(const Scene& scene, const io::StereoCalibration& calibration,
                 const RenderOptions& options = {});
  ~StereoRenderer();
  StereoRenderer(const StereoRenderer&) = delete;
  StereoRenderer& operator=(const StereoRenderer&) = delete;

  /// Renders both eyes at time t (frames), with the scene's nuisances (SceneOptions: motion blur,
  /// illumination drift, JPEG; the overlay is drawn before the last two). Noise is a
  /// deterministic function of the scene seed and t. Successive calls reuse each pixel's previous depth, moved by the breathing offset's change
  /// (first order), as the start of a few Newton steps;
  /// pixels near silhouettes (where the motion could change what is visible) are always marched.
  void render(double t_frames, cv::Mat& left, cv::Mat& right);
  /// The left eye only (for phases that use one eye, e.g. marker tracking while scanning); the
  /// left image is identical to the one render() gives at the same time.
  void render_left(double t_frames, cv::Mat& left);
  /// Depth (z in the eye's camera, mm; NaN where no surface) of the last render, eye 0 or 1.
  const cv::Mat& depth(int eye) const;
  void set_overlay(OverlayFn overlay);
  /// The overlay as a ClippedOverlayFn (replaces set_overlay's): needed for set_shade_rects.
  void set_clipped_overlay(ClippedOverlayFn overlay);
  /// Shades only the pixels of `rects` of an eye from now on (grown to 16-pixel rows and
  /// columns); the others are black in the image but their surface is still traced every frame,
  /// so each pixel's history, hence its bytes, are those of a whole-image render. nullopt (the
  /// default): every pixel; an empty list: none. Whole images anyway when the 8-pixel kernel is
  /// off, a frame marches, or a nuisance (motion blur, JPEG, illumination drift) or a plain
  /// overlay works on the whole image.
  void set_shade_rects(int eye, const std::optional<std::vector<cv::Rect>>& rects);
  /// Whether the last render of an eye shaded every pixel / every pixel of `rect`.
  bool shaded_all(int eye) const;
  bool shaded(int eye, const cv::Rect& rect) const;
  /// Shades (and overlays) the pixels the last render of the eye left black: `image` (that
  /// render's image) is then byte for byte a whole-image render. Only before the next render;
  /// throws InvalidArgument if `image` cannot be that render's.
  void complete(int eye, cv::Mat& image);
  /// Tissue that yields: each frame asks where the probe face is and renders the surface pressed
  /// down to it (indentation.h); rows the indentation can reach use the scalar path.
  void set_indenter(IndenterFn indenter);
  /// Renders only `region` of an eye (0 left, 1 right) from now on, grown to 16-pixel rows and
  /// columns (whole kernel blocks and JPEG macroblocks) and clipped to the image; empty: the whole
  /// image (the default). Pixels outside are black with NaN depth. Each pixel's output depends
  /// only on its own history, so while the region stays within the last render's pixels its
  /// pixels are the bytes of a full render; a region reaching past them marches that frame.
  void set_region(int eye, const cv::Rect& region);
  /// The pixels an eye renders (its region as grown, or the whole image).
  cv::Rect region(int eye) const;
  /// Reference mode for tests: full ray march of every pixel every frame (slow).
  void set_always_march(bool on);
  /// Reference mode for tests: false renders every pixel with the scalar per-pixel code instead
  /// of the 8-pixel AVX2 kernel (used when the CPU has AVX2; same IEEE operations in the same
  /// order, so the same bytes).
  void set_simd(bool on);
  const RenderStats& stats() const;
  const io::StereoCalibration& calibration() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace mcscan::sim
