// The simulated scene's realism flags (scene_flags.h).
#include "scene_flags.h"
#include "error_path.h"

namespace mcscan::cli {

// Real breathing and the endoscope's nuisances (SceneOptions; docs/datasets/README.md).
void add_realism_options(CLI::App& app, sim::SceneOptions& r) {
  app.add_option("--motion-trace", r.motion_trace,
                 "Drive the tissue by a recorded breathing trace (t,x,y,z CSV or ExtMarker file) instead of Eq. (1)");
  app.add_option("--trace-start", r.motion_trace_start_s, "Skip this many seconds of the trace")->capture_default_str();
  app.add_option("--trace-amplitude", r.motion_trace_amplitude_mm,
                 "The trace's median breathing cycle is scaled to this (mm; 0: the profile's b)")
      ->capture_default_str();
  app.add_option("--specular", r.specular,
                 "Specular highlight weight (Blinn-Phong; highlights move with the light; < 0: the scene's own)")
      ->capture_default_str();
  app.add_option("--blur", r.motion_blur, "Motion blur: exposure as a fraction of the frame period (0-1)")
      ->capture_default_str();
  app.add_option("--blur-samples", r.motion_blur_samples, "Renders averaged over the exposure (2-16)")
      ->capture_default_str();
  app.add_option("--jpeg-quality", r.jpeg_quality, "Compress every image by JPEG at this quality (1-100; 0: none)")
      ->capture_default_str();
  app.add_option("--illumination-drift", r.illumination_drift,
                 "Slow brightness change: gain 1 + A sin(2 pi t / period) (A in 0-0.5)")
      ->capture_default_str();
  app.add_option("--illumination-period", r.illumination_period_s, "Period of the brightness change (s)")
      ->capture_default_str();
  // validate() names the SceneOptions field; the hint is the option that sets it.
  sets_fields(app, {{"--trace-start", "motion_trace_start_s"}, {"--trace-amplitude", "motion_trace_amplitude_mm"},
                    {"--blur", "motion_blur"}, {"--blur-samples", "motion_blur_samples"},
                    {"--illumination-period", "illumination_period_s"}, {"--motion-trace", "motion_trace"}});
}

void copy_realism(const sim::SceneOptions& r, sim::SceneOptions& s) {
  s.motion_trace = r.motion_trace;
  s.motion_trace_start_s = r.motion_trace_start_s;
  s.motion_trace_amplitude_mm = r.motion_trace_amplitude_mm;
  s.specular = r.specular;
  s.motion_blur = r.motion_blur;
  s.motion_blur_samples = r.motion_blur_samples;
  s.jpeg_quality = r.jpeg_quality;
  s.illumination_drift = r.illumination_drift;
  s.illumination_period_s = r.illumination_period_s;
}

void copy_given_realism(const CLI::App& app, const sim::SceneOptions& r, sim::SceneOptions& s) {
  auto given = [&](const char* name) { return app.count(name) > 0; };
  if (given("--motion-trace")) s.motion_trace = r.motion_trace;
  if (given("--trace-start")) s.motion_trace_start_s = r.motion_trace_start_s;
  if (given("--trace-amplitude")) s.motion_trace_amplitude_mm = r.motion_trace_amplitude_mm;
  if (given("--specular")) s.specular = r.specular;
  if (given("--blur")) s.motion_blur = r.motion_blur;
  if (given("--blur-samples")) s.motion_blur_samples = r.motion_blur_samples;
  if (given("--jpeg-quality")) s.jpeg_quality = r.jpeg_quality;
  if (given("--illumination-drift")) s.illumination_drift = r.illumination_drift;
  if (given("--illumination-period")) s.illumination_period_s = r.illumination_period_s;
}

}  // namespace mcscan::cli
