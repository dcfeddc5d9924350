// mcscan segment: tumour contours on every frame of an ultrasound sequence.
#include <spdlog/spdlog.h>

#include <cctype>
#include <chrono>
#include <map>
#include <memory>
#include <opencv2/imgproc.hpp>

#include "../bag_options.h"
#include "../command.h"
#include "../error_path.h"
#include "../output_guard.h"
#include "mcscan/core/error.h"
#include "mcscan/core/progress.h"
#include "mcscan/reconstruction/segmentation.h"
#include "mcscan/ultrasound/sequence.h"

namespace mcscan::cli {
namespace {

/// Evaluation protocol of the session's seed: the middle frame among the reference's found
/// frames and the centroid of its contour there.
std::pair<std::size_t, Eigen::Vector2d> seed_from_reference(const reconstruction::Contours& ref, const std::string& path) {
  std::vector<const reconstruction::FrameContour*> found;
  for (const auto& f : ref.frames)
    if (f.found && f.points_px.size() >= 3) found.push_back(&f);
  if (found.empty()) throw FileError(path, "no frame with found=true to take the seed from");
  const auto* mid = found[found.size() / 2];
  std::vector<cv::Point2f> poly;
  for (const auto& p : mid->points_px) poly.emplace_back(float(p.x()), float(p.y()));
  const cv::Moments m = cv::moments(poly);
  if (std::abs(m.m00) < 1e-9) throw FileError(path, "frame " + std::to_string(mid->frame) + " has a contour without area");
  return {mid->frame, Eigen::Vector2d(m.m10 / m.m00, m.m01 / m.m00)};
}

/// The most frequent not-found reason among `frames` (numbers dropped so that "region of 812 px
/// leaks" and "region of 915 px leaks" count as one), with one full example.
std::string main_reason(const std::vector<reconstruction::FrameContour>& frames) {
  std::map<std::string, std::pair<std::size_t, std::string>> kinds;
  for (const auto& f : frames) {
    if (f.found) continue;
    std::string k;
    for (char c : f.message)
      if (!std::isdigit(static_cast<unsigned char>(c)) && c != '.') k += c;
    auto& e = kinds[k];
    if (e.first++ == 0) e.second = "frame " + std::to_string(f.frame) + ": " + f.message;
  }
  std::pair<std::size_t, std::string> best{0, "no reason given"};
  for (const auto& [k, e] : kinds)
    if (e.first > best.first) best = e;
  return best.second + (best.first > 1 ? " (and " + std::to_string(best.first - 1) + " frames alike)" : "");
}

}  // namespace

void setup_segment(CLI::App& app, RunFn& run) {
  struct Opts {
    std::string sequence, out, overlay, polarity = "auto", truth;
    std::vector<std::string> method{"sweep"};
    std::vector<double> seed;
    int label = 0, close_px = -1, median_px = 0;
    std::size_t seed_frame = 0, stop_after = 50;
    bool seed_from_truth = false;
    BagUltrasoundOptions bag;
  };
  auto o = std::make_shared<Opts>();
  app.add_option("SEQUENCE", o->sequence, "Ultrasound sequence (.mha/.igs.mha/.mhd) or ROS bag (--image-topic)")->required()->check(CLI::ExistingFile);
  app.add_option("--method", o->method,
                 "'sweep' (default: from --seed-frame toward both ends, active ellipse or region contour, "
                 "reconstruction::segment_sweep; docs/reconstruction.md compares it with auto), 'auto' (frame by frame "
                 "from frame 0, threshold and region) or 'masks DIR' (one PNG label mask per frame)")
      ->expected(1, 2);
  app.add_option("--seed", o->seed, "Seed pixel x,y (column,row) inside the inclusion (its centre) on the seed frame")
      ->delimiter(',')
      ->expected(2)
      ->check(CLI::NonNegativeNumber);
  app.add_option("--seed-frame", o->seed_frame, "sweep: frame of the seed (segmented from there toward both ends)");
  app.add_option("--polarity", o->polarity, "auto, bright (hyperechoic) or dark (hypoechoic)")
      ->check(CLI::IsMember({"auto", "bright", "dark"}));
  app.add_option("--label", o->label, "Label value in the masks (0: any non-zero)")->check(CLI::Range(0, 65535));
  app.add_option("--median", o->median_px, "Speckle median filter aperture, px (odd; 0: automatic)")->check(CLI::NonNegativeNumber);
  app.add_option("--close", o->close_px, "auto: closing radius, px (bridges dark gaps inside the inclusion)")->check(CLI::NonNegativeNumber);
  app.add_option("--stop-after", o->stop_after,
                 "auto/masks: stop when none of the first N frames is segmented (the seed misses the inclusion or "
                 "its region leaks); 0: never")
      ->capture_default_str();
  app.add_option("--truth", o->truth,
                 "Reference contours JSON (e.g. expert): print recall, Dice, false positives and centroid error")
      ->check(CLI::ExistingFile);
  app.add_flag("--seed-from-truth", o->seed_from_truth,
               "Evaluation: seed as the session does, from --truth (its middle found frame, contour centroid)");
  app.add_option("--out", o->out, "Contours JSON to write (docs/reconstruction.md)")->required();
  app.add_option("--overlay", o->overlay, "Image (.png/.jpg) with the contours drawn on the frames");
  add_bag_ultrasound_options(app, o->bag);
  app.footer("Exit code 0: frames segmented; 3: none (the reason is printed, nothing is written); 2: bad command line; "
             "1: the job failed.");
  sets_fields(app, {{"--median", "median_px"}, {"--close", "close_px"}});
  app.callback([o, &run] {
    run = [o]() {
      ProgressBar rbar("1/2 reading " + o->sequence);
      guard_outputs({o->sequence, o->truth, o->method.size() > 1 ? o->method[1] : ""},
                    {{"--out", o->out}, {"--overlay", o->overlay}});
      const auto seq = rosbag::read_ultrasound_input(o->sequence, o->bag.resolved());
      rbar.finish();
      std::vector<cv::Mat> images;
      for (const auto& f : seq.frames) images.push_back(f.image);
      std::optional<reconstruction::Contours> truth;
      if (!o->truth.empty()) truth = reconstruction::read_contours_json(o->truth);
      const std::string method = o->method.at(0);
      reconstruction::AutoSegmentOptions opt;
      opt.polarity = o->polarity == "bright" ? reconstruction::AutoSegmentOptions::Polarity::bright
                     : o->polarity == "dark" ? reconstruction::AutoSegmentOptions::Polarity::dark
                                             : reconstruction::AutoSegmentOptions::Polarity::automatic;
      opt.median_px = o->median_px;
      if (o->close_px >= 0) opt.close_px = o->close_px;
      Eigen::Vector2d seed = images.empty() ? Eigen::Vector2d::Zero()
                                            : Eigen::Vector2d(images[0].cols / 2.0, images[0].rows / 2.0);
      std::size_t seed_frame = o->seed_frame;
      if (o->seed_from_truth) {
        if (!truth) throw InvalidArgument("--seed-from-truth", "needs --truth");
        if (!o->seed.empty()) throw InvalidArgument("--seed-from-truth", "and --seed are exclusive");
        std::tie(seed_frame, seed) = seed_from_reference(*truth, o->truth);
        spdlog::info("seed from {}: frame {}, ({:.1f}, {:.1f})", o->truth, seed_frame, seed.x(), seed.y());
      } else if (!o->seed.empty()) {
        seed = Eigen::Vector2d(o->seed[0], o->seed[1]);
      } else if (method != "masks") {
        spdlog::warn("no --seed: starting at the image centre");
      }
      reconstruction::Contours contours;
      const auto t0 = std::chrono::steady_clock::now();
      if (method == "sweep") {
        if (o->method.size() != 1) throw InvalidArgument("--method", "'sweep' takes no folder");
        if (!images.empty() && seed_frame >= images.size())
          throw InvalidArgument("--seed-frame", std::to_string(seed_frame) + " is beyond the last frame (" +
                                                    std::to_string(images.size() - 1) + ")");
        ProgressBar bar("2/2 segment (sweep)");
        contours.method = "sweep";
        if (!images.empty()) contours.width = images[0].cols, contours.height = images[0].rows;
        contours.frames = reconstruction::segment_sweep(images, seed_frame, seed, opt, bar.fn());
        bar.finish();
      } else {
        std::unique_ptr<reconstruction::Segmenter> seg;
        if (method == "auto") {
          if (o->method.size() != 1) throw InvalidArgument("--method", "'auto' takes no folder");
          if (o->seed_from_truth && seed_frame != 0) {
            spdlog::info("auto runs from frame 0: seeded there at frame {}'s centroid", seed_frame);
            seed_frame = 0;
          }
          if (seed_frame != 0) throw InvalidArgument("--seed-frame", "'auto' starts at frame 0 (use --method sweep)");
          opt.seed_px = seed;
          seg = std::make_unique<reconstruction::AutoSegmenter>(opt);
        } else if (method == "masks") {
          if (seed_frame != 0) throw InvalidArgument("--seed-frame", "is for --method sweep");
          if (o->method.size() != 2) throw InvalidArgument("--method", "'masks' needs the folder: --method masks DIR");
          seg = std::make_unique<reconstruction::MaskSegmenter>(o->method[1], o->label);
        } else {
          throw InvalidArgument("--method", "unknown method '" + method + "' (sweep, auto or masks DIR)");
        }
        // reconstruction::segment_frames, stopping early when the start goes nowhere.
        ProgressBar bar("2/2 segment (" + method + ")");
        contours.method = seg->name();
        if (!images.empty()) contours.width = images[0].cols, contours.height = images[0].rows;
        for (std::size_t i = 0; i < images.size(); ++i) {
          contours.frames.push_back(seg->segment(images[i], i));
          bar.update(i + 1, images.size());
          if (o->stop_after > 0 && i + 1 == o->stop_after && i + 1 < images.size() && contours.found_count() == 0) {
            bar.finish();
            std::fprintf(stderr, "segment: stopped after %zu frames, none segmented: %s\n", i + 1,
                         main_reason(contours.frames).c_str());
            if (method == "auto")
              std::fprintf(stderr,
                           "The seed (%.0f, %.0f) is probably not inside the inclusion: look at a frame with "
                           "'mcscan view %s --frame 0 --out frame.png' and give its centre as --seed x,y (pixels).\n",
                           seed.x(), seed.y(), o->sequence.c_str());
            return kExitPoorResult;
          }
        }
        bar.finish();
      }
      const double ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
      contours.sequence = o->sequence;
      for (const auto& f : contours.frames)
        if (!f.found) spdlog::debug("frame {}: not found: {}", f.frame, f.message);
      if (contours.found_count() == 0) {
        std::fprintf(stderr, "segment: no frame segmented (nothing written): %s\n", main_reason(contours.frames).c_str());
        return kExitPoorResult;
      }
      reconstruction::write_contours_json(o->out, contours);
      if (!o->overlay.empty()) reconstruction::write_overlay(o->overlay, images, contours, seq.spacing_mm.x());
      std::printf("%zu of %zu frames segmented (%s, %.1f ms a frame) -> %s\n", contours.found_count(),
                  contours.frames.size(), contours.method.c_str(), images.empty() ? 0.0 : ms / double(images.size()),
                  o->out.c_str());
      if (truth) {
        const auto s = reconstruction::score_segmentation(truth->frames, contours.frames, contours.width, contours.height);
        std::printf(
            "vs %s: recall %.3f (%zu of %zu frames >= 300 px), mean Dice %.3f (min %.3f) over %zu frames found by "
            "both, false positives %zu (%.1f %% of %zu frames), centroid error %.1f px mean, %.1f px max\n",
            o->truth.c_str(), s.recall, s.recalled, s.reference_frames, s.mean_dice, s.min_dice, s.hits,
            s.false_positives, 100 * s.false_positive_fraction, s.frames, s.mean_centroid_error_px,
            s.max_centroid_error_px);
      }
      return kExitOk;
    };
  });
}

}  // namespace mcscan::cli
