// The hardware-neutral session: inputs only from files a user has, the session without its
// ground-truth observer, the offline chain reproducing the session, and the supervisor's stops.
#include <map>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <mutex>
#include <thread>

#include <fstream>
#include <nlohmann/json.hpp>

#include "mcscan/core/error.h"
#include "mcscan/geometry/transforms.h"
#include "mcscan/io/hand_eye.h"
#include "mcscan/live/phases.h"
#include "mcscan/live/camera_watch.h"
#include "mcscan/live/session_clock.h"
#include "mcscan/live/servo_interpolator.h"
#include "mcscan/live/session.h"
#include "mcscan/live/sim_backends.h"
#include "mcscan/live/supervisor.h"
#include "mcscan/reconstruction/compare.h"
#include "mcscan_test.h"
#include "short_session.h"

using namespace mcscan;
using namespace mcscan::live;
namespace fs = std::filesystem;

namespace {

SessionConfig short_config(const fs::path& out) { return test::short_session_config(out, 14.0); }

nlohmann::json metrics_of(const fs::path& dir) { return nlohmann::json::parse(std::ifstream(dir / "metrics.json")); }

/// Runs mcscan; its output is printed when it fails (the test's failure then says why).
int run(const std::string& args) {
  const fs::path log = fs::temp_directory_path() / ("mcscan-test-run-" + std::to_string(::getpid()) + ".log");
  const std::string cmd = test::mcscan_bin() + " --log-level warn " + args + " > " + log.string() + " 2>&1";
  const int code = std::system(cmd.c_str()) >> 8;
  if (code != 0) {
    std::ifstream in(log);
    std::printf("mcscan %s -> exit %d:\n%s\n", args.c_str(), code, std::string(std::istreambuf_iterator<char>(in), {}).c_str());
  }
  fs::remove(log);
  return code;
}

/// Delivers the newest measurement as if it had arrived `age_s` ago (a stalled robot link).
class StaleRobot : public Robot {
 public:
  StaleRobot(Robot& inner, int stale_after) : inner_(inner), stale_after_(stale_after) {}
  std::string name() const override { return inner_.name(); }
  RobotState measured_cp() override {
    RobotState s = inner_.measured_cp();
    if (++calls_ > stale_after_) s.received_wall_s -= 0.2;
    return s;
  }
  void servo_cp(const Eigen::Isometry3d& g) override { inner_.servo_cp(g); }
  void hold() override {
    ++holds;
    inner_.hold();
  }
  int holds = 0;

 private:
  Robot& inner_;
  int stale_after_, calls_ = 0;
};

/// Blanks every left image from grab `from` on (the marker never comes back).
class BlindCamera : public StereoSource {
 public:
  BlindCamera(StereoSource& inner, std::size_t from) : inner_(inner), from_(from) {}
  const io::StereoCalibration& calibration() const override { return inner_.calibration(); }
  double fps() const override { return inner_.fps(); }
  bool real_time() const override { return inner_.real_time(); }
  bool grab(StereoFrame& f, bool need_right) override {
    const bool ok = inner_.grab(f, need_right);
    if (n_++ >= from_) f.left.setTo(cv::Scalar::all(90));
    return ok;
  }

 private:
  StereoSource& inner_;
  std::size_t from_, n_ = 0;
};

}  // namespace

TEST(SessionInputs, TheSimulatorWritesWhatAUserHasAndTheSessionReadsIt) {
  test::TempDir dir;
  SessionConfig c = short_config(dir.path());
  SimSetup sim = make_sim_setup(c);
  const fs::path in = dir / "inputs";
  for (const char* f : {"calibration.yaml", "hand_eye.yaml", "probe.yaml", "marker.yaml", "ct_tumour.stl", "cam_from_ct.txt", "session_inputs.yaml"})
    EXPECT_TRUE(fs::exists(in / f)) << f;
  // The calibration error written is the one set, the mounting exact.
  const Eigen::Isometry3d e = sim.world->base_from_cam().inverse() * sim.inputs.base_from_cam;
  EXPECT_NEAR(e.translation().norm(), c.hand_eye_error_mm, 1e-6);
  EXPECT_THAT(sim.inputs.ee_from_marker, test::IsNearPose(sim.world->ee_from_marker(), 1e-9, 1e-9));
  ASSERT_TRUE(sim.inputs.ct_in_cam.has_value());
  ASSERT_TRUE(sim.inputs.target.roi.has_value());
  // Read back through a session YAML from another folder: paths relative to the YAML.
  const SessionConfig back = read_session_config((in / "session_inputs.yaml").string());
  const SessionInputs again = read_session_inputs(back.inputs);
  EXPECT_THAT(again.base_from_cam, test::IsNearPose(sim.inputs.base_from_cam, 1e-9, 1e-6));
  EXPECT_EQ(again.target.roi, sim.inputs.target.roi);
  EXPECT_NEAR((reconstruction::analyse(*again.ct_in_cam).centroid - *again.tumour_seed_cam).norm(), 0.0, 0.05);
}

// The simulated scanner acquires at every camera frame and forms the image when asked (on the
// recorder's thread): the image nearest a frame's time is the one formed at that frame, however
// far the world has moved on since, and older acquisitions are dropped.
TEST(SimUltrasound, TheImageNearAFrameIsTheOneAcquiredThenAfterTheWorldMovedOn) {
  test::TempDir dir;
  SessionConfig c = short_config(dir.path());
  SimSetup sim = make_sim_setup(c);
  SimWorld& w = *sim.world;
  std::vector<cv::Mat> at_frame;
  std::vector<double> t;
  StereoFrame f;
  for (int k = 0; k < 6; ++k) {
    sim.robot->servo_cp(w.psm().measured_cp() * geometry::make_isometry(Eigen::Vector3d::Zero(), Eigen::Vector3d(0, 0, 2.0)));
    ASSERT_TRUE(sim.camera->grab(f, false));
    at_frame.push_back(w.ultrasound_image());
    t.push_back(f.t_s);
  }
  ASSERT_GT(cv::norm(at_frame[1], at_frame[5], cv::NORM_INF), 0.0);  // another frame, another image
  for (const int k : {1, 2, 5}) {
    UltrasoundFrame uf;
    ASSERT_TRUE(sim.ultrasound->grab_near(t[k] + 0.2 / w.fps(), uf));
    EXPECT_EQ(uf.t_s, t[k]);
    EXPECT_EQ(cv::norm(uf.image, at_frame[k], cv::NORM_INF), 0.0) << "frame " << k;
  }
  UltrasoundFrame uf;  // frames 1-4 are gone: the nearest left to frame 1's time is frame 5
  ASSERT_TRUE(sim.ultrasound->grab_near(t[1], uf));
  EXPECT_EQ(uf.t_s, t[5]);
}

TEST(SessionInputs, ErrorsNameTheFileAndField) {
  test::TempDir dir;
  auto yaml = [&](const std::string& text) {
    std::ofstream(dir / "s.yaml") << text;
    return (dir / "s.yaml").string();
  };
  try {
    read_session_config(yaml("safety: {watchdog: 1}\n"));
    FAIL();
  } catch (const FileError& e) {
    EXPECT_THAT(e.what(), ::testing::HasSubstr("safety.watchdog"));
    EXPECT_THAT(e.what(), ::testing::HasSubstr("watchdog_s"));  // the valid keys are listed
  }
  try {
    read_session_config(yaml("safety: {watchdog_s: 1e9}\n"));
    FAIL();
  } catch (const FileError& e) {
    EXPECT_THAT(e.what(), ::testing::HasSubstr("safety.watchdog_s: must be in [0.001"));
  }
  EXPECT_THROW(read_session_config(yaml("safety: {max_lost_frames: 2147483647}\n")), FileError);
  // The scene's real breathing and video nuisances (issue 13): ranges and the valid keys named.
  try {
    read_session_config(yaml("scene: {motion_blurr: 0.5}\n"));
    FAIL();
  } catch (const FileError& e) {
    EXPECT_THAT(e.what(), ::testing::HasSubstr("scene.motion_blurr"));
    EXPECT_THAT(e.what(), ::testing::HasSubstr("motion_trace_amplitude_mm"));
  }
  try {
    read_session_config(yaml("scene: {motion_blur: 1.5}\n"));
    FAIL();
  } catch (const FileError& e) {
    EXPECT_THAT(e.what(), ::testing::HasSubstr("motion_blur"));
    EXPECT_THAT(e.what(), ::testing::HasSubstr("[0, 1]"));
  }
  EXPECT_THROW(read_session_config(yaml("scene: {jpeg_quality: 101}\n")), FileError);
  EXPECT_THROW(read_session_config(yaml("learn_cycles: 11\n")), FileError);
  EXPECT_THROW(read_session_config(yaml("online_update_mode: fancy\n")), FileError);
  EXPECT_THROW(read_session_config(yaml("tissue_feedback: marker\n")), FileError);
  EXPECT_THROW(read_session_config(yaml("tissue_feedback: measured\ntissue_feedback_frames: 0\n")), FileError);
  EXPECT_THROW(read_session_config(yaml("tissue_feedback: truth\nrobot: crtk\n")), FileError);  // the simulator's only
  EXPECT_EQ(read_session_config(yaml("tissue_feedback: measured\ntissue_feedback_frames: 5\n")).tissue_feedback_frames, 5);
  {
    const SessionConfig c = read_session_config(
        yaml("learn_cycles: 3\nlearn_max_s: 40\nonline_update_mode: adaptive\nscene: {motion_trace: breathing/201205101522-LAC-1-N-138-6.csv, "
             "motion_trace_amplitude_mm: 4, motion_blur: 0.5, motion_blur_samples: 3, jpeg_quality: 75, specular: 0.5, "
             "illumination_drift: 0.1, illumination_period_s: 20, motion_trace_start_s: 5}\n"));
    EXPECT_EQ(c.learn_cycles, 3.0);
    EXPECT_EQ(c.learn_max_s, 40.0);
    EXPECT_EQ(c.online_update_mode, "adaptive");
    EXPECT_EQ(c.scene.motion_trace, "breathing/201205101522-LAC-1-N-138-6.csv");
    EXPECT_EQ(c.scene.motion_trace_amplitude_mm, 4.0);
    EXPECT_EQ(c.scene.motion_blur, 0.5);
    EXPECT_EQ(c.scene.motion_blur_samples, 3);
    EXPECT_EQ(c.scene.jpeg_quality, 75);
    EXPECT_EQ(c.scene.specular, 0.5);
    EXPECT_EQ(c.scene.illumination_drift, 0.1);
    EXPECT_EQ(c.scene.illumination_period_s, 20.0);
    EXPECT_EQ(c.scene.motion_trace_start_s, 5.0);
  }
  EXPECT_THROW(read_session_config(yaml("target: {roi: [1, 2, 3, 4], point_px: [5, 6]}\n")), FileError);
  EXPECT_THROW(read_session_config(yaml("target: {point_cam: [0, 0, -5]}\n")), FileError);
  // A real-style session: every file named, relative to the YAML; a missing file is named.
  SessionInputFiles f = read_session_config(yaml("calibration: calib.yaml\nhand_eye: he.yaml\ntarget: {point_px: [300, 200]}\n")).inputs;
  EXPECT_EQ(f.calibration, (dir / "calib.yaml").string());
  try {
    read_session_inputs(f);
    FAIL();
  } catch (const FileError& e) {
    EXPECT_THAT(e.what(), ::testing::HasSubstr("calib.yaml"));
  }
  // A hand-eye file without the marker mounting is refused with the key.
  io::HandEyeCalibration he;
  io::write_hand_eye((dir / "he.yaml").string(), he);
  SessionConfig c = short_config(dir / "sim");
  SimSetup sim = make_sim_setup(c);
  f.calibration = sim.written.files.calibration;
  try {
    read_session_inputs(f);
    FAIL();
  } catch (const FileError& e) {
    EXPECT_THAT(e.what(), ::testing::HasSubstr("ee_from_marker"));
  }
}

TEST(SessionInputs, ATargetPointGrowsARegionAroundIt) {
  test::TempDir dir;
  SessionConfig c = short_config(dir.path());
  SimSetup sim = make_sim_setup(c);
  StereoFrame f;
  sim.camera->grab(f, true);
  SessionInputs in = sim.inputs;
  const cv::Rect roi = *in.target.roi;
  in.target = {};
  in.target.point_px = Eigen::Vector2d(roi.x + roi.width / 2.0, roi.y + roi.height / 2.0);
  in.target.size_mm = 16;
  std::string why;
  const auto grown = target_region(in, f.left, f.right, &why);
  ASSERT_TRUE(grown) << why;
  EXPECT_TRUE(grown->contains(cv::Point(roi.x + roi.width / 2, roi.y + roi.height / 2)));
  // 16 mm at ~60 mm depth with f ~780 px is ~210 px across.
  EXPECT_GT(grown->width, 150);
  EXPECT_LT(grown->width, 280);
  in.target = {};
  in.target.point_cam = *sim.inputs.tumour_seed_cam;
  EXPECT_TRUE(target_region(in, f.left, f.right, &why).has_value()) << why;
}

TEST(SessionConfig, KeepListSetsWhatASessionKeeps) {
  SessionConfig c;
  EXPECT_FALSE(c.save_stereo_video || c.keep_stabilise || c.keep_pictures);
  apply_keep(c, "learn-video,pictures");
  EXPECT_TRUE(c.save_stereo_video && c.keep_pictures);
  EXPECT_FALSE(c.keep_stabilise);
  apply_keep(c, "all");
  EXPECT_TRUE(c.save_stereo_video && c.keep_stabilise && c.keep_pictures);
  apply_keep(c, "none");
  EXPECT_FALSE(c.save_stereo_video || c.keep_stabilise || c.keep_pictures);
  try {
    apply_keep(c, "stabilise,videos", "--keep");
    FAIL() << "accepted 'videos'";
  } catch (const InvalidArgument& e) {
    EXPECT_EQ(e.field(), "--keep");
    EXPECT_THAT(e.what(), ::testing::AllOf(::testing::HasSubstr("'videos'"), ::testing::HasSubstr("learn-video, stabilise, pictures")));
  }
  test::TempDir dir;
  std::ofstream(dir / "s.yaml") << "keep: [stabilise]\n";
  const SessionConfig r = read_session_config((dir / "s.yaml").string());
  EXPECT_TRUE(r.keep_stabilise);
  EXPECT_FALSE(r.save_stereo_video);
  std::ofstream(dir / "bad.yaml") << "keep: [everything]\n";
  EXPECT_THROW(read_session_config((dir / "bad.yaml").string()), FileError);
}

// The session with the ground-truth observer withheld: what a real set-up runs. It completes with
// automatic segmentation, and its mesh compares with the CT file within the Table 2 targets.
TEST(Session, RunsWithoutGroundTruthAndMeetsTheTable2Targets) {
  test::TempDir dir;
  SessionConfig c = short_config(dir.path());
  c.segmentation = "auto";
  c.max_scan_length_mm = 40;  // the whole tumour (the defaults of a session)
  c.scan_speed_mm_s = 4;
  SimSetup sim = make_sim_setup(c);
  g_stop_signal = 0;
  const SessionMetrics m = run_session(c, sim.inputs, sim.backends(/*with_truth=*/false));
  ASSERT_TRUE(m.completed) << m.stopped_reason;
  EXPECT_FALSE(m.ground_truth);
  EXPECT_LT(m.tracking_error_mm_rms, 0);  // not computed without truth
  EXPECT_GT(m.servo_error_mm_rms, 0);
  EXPECT_GT(m.ncc_mean, 0.9);
  EXPECT_LE(m.location_error_mm, 1.0);
  EXPECT_LE(m.diameter_error_mm, 0.5);
  EXPECT_TRUE(fs::exists(dir / "tumour.stl"));
  // Kept only as asked (default: none): no learning video, stabilisation sweep or debug picture;
  // the stabilisation's NCC is in the metrics.
  for (const char* f : {"learn", "stabilise.igs.mhd", "stabilise.raw", "first_view.png"}) EXPECT_FALSE(fs::exists(dir / f)) << f;
  const auto j = metrics_of(dir.path());
  EXPECT_TRUE(j["tau_gt_frames"].is_null());
  EXPECT_TRUE(j["tracking_error_mm_rms"].is_null());
  // The sweep carries the chain a Slicer user needs: ImageToReference = MarkerToCamera x TransducerToMarker x ImageToTransducer.
  const ultrasound::Sequence seq = ultrasound::read_sequence((dir / "scan.igs.mhd").string());
  ASSERT_FALSE(seq.frames.empty());
  for (std::size_t i = 0; i < seq.frames.size(); ++i) {
    const auto m2c = seq.transform(i, "MarkerToCamera");
    if (!m2c) continue;
    const Eigen::Matrix4d chain = *m2c * *seq.transform(i, "TransducerToMarker") * *seq.transform(i, "ImageToTransducer");
    EXPECT_LT((chain - *seq.transform(i, "ImageToReference")).norm(), 1e-6);
    EXPECT_FALSE(seq.transform(i, "TrueTransducerToCamera").has_value());
    break;
  }

}

// Real breathing (the LAC ExtMarker trace, ~6.6 s breaths) driving the tissue along y and z used
// to stop at settle: the plan started where the marker was not in view at the hover pose. The
// planner keeps the path stretch with the marker in view from the hover pose on, so the session
// passes settle and compensates on both axes (mcscan live --motion-trace, docs/results.md).
TEST(Session, ARealBreathingTraceAlongYAndZPassesSettleAndCompensates) {
  for (const sim::Axis axis : {sim::Axis::Y, sim::Axis::Z}) {
    test::TempDir dir;
    SessionConfig c = test::lac_trace_session_config(dir.path(), axis);  // across the tumour (the default length)
    SimSetup sim = make_sim_setup(c);
    g_stop_signal = 0;
    const SessionMetrics m = run_session(c, sim.inputs, sim.backends(/*with_truth=*/true));
    ASSERT_TRUE(m.completed) << sim::to_string(axis) << ": " << m.stopped_reason;
    EXPECT_EQ(m.marker_lost_frames, 0u) << sim::to_string(axis);
    // A person's breaths vary: it learns twice learn_cycles (2), not the motor's 2.
    EXPECT_GE(m.learn_cycles_seen, 4.0) << sim::to_string(axis);
    // The learned period is the trace's breath (median 165 frames), within 10 %.
    EXPECT_NEAR(m.tau_frames, 165.0, 16.5) << sim::to_string(axis);
    // Compensating: the probe follows the tissue to ~1 mm RMS of a 3 mm breath (1.0 measured).
    EXPECT_GT(m.compensation_residual_mm_rms, 0.0);
    EXPECT_LT(m.compensation_residual_mm_rms, 1.5) << sim::to_string(axis);
    EXPECT_GT(m.ncc_mean, 0.75) << sim::to_string(axis);
  }
}

// Issue 13: on a person's breathing the Eq. (1) model (phi-only update) misses the breath's phase
// and amplitude by up to 1.5 mm; the online-update region's measured displacement, with the model
// only bridging the lookahead, carries the goal with the true tissue (as close as the bound).
// The true trajectory carrying it is the bound (robot latency and servo only).
TEST(Session, MeasuredTissueFeedbackFollowsARealBreathingTraceCloserThanTheModel) {
  std::map<std::string, SessionMetrics> m;
  for (const std::string mode : {"model", "measured", "truth"}) {
    test::TempDir dir;
    SessionConfig c = test::lac_trace_session_config(dir.path());
    c.tissue_feedback = mode;
    SimSetup sim = make_sim_setup(c);
    g_stop_signal = 0;
    m[mode] = run_session(c, sim.inputs, sim.backends(/*with_truth=*/true));
    ASSERT_TRUE(m[mode].completed) << mode << ": " << m[mode].stopped_reason;
    std::printf("%s: residual %.3f mm, tracking %.3f mm, NCC %.3f, region error %.3f mm scale %.3f\n", mode.c_str(),
                m[mode].compensation_residual_mm_rms, m[mode].tracking_error_mm_rms, m[mode].ncc_mean, m[mode].region_error_mm_rms,
                m[mode].region_scale);
  }
  // Measured 0.152 mm / NCC 0.956 against the model's 0.525 mm / 0.819 and the bound's 0.150 / 0.958.
  EXPECT_LT(m["measured"].compensation_residual_mm_rms, 0.5 * m["model"].compensation_residual_mm_rms);
  EXPECT_LT(m["measured"].tracking_error_mm_rms, 0.5 * m["model"].tracking_error_mm_rms);
  EXPECT_LT(m["measured"].compensation_residual_mm_rms, m["truth"].compensation_residual_mm_rms + 0.05);
  EXPECT_GT(m["truth"].ncc_mean, 0.9);  // the bound reaches the NCC target on this trace
  EXPECT_GT(m["measured"].ncc_mean, 0.9);  // and so does the measured tissue
  // The region measures the tissue (along the direction: 1.17 times it with the 6-DOF PnP).
  EXPECT_GT(m["measured"].region_error_mm_rms, 0.0);
  EXPECT_LT(m["measured"].region_error_mm_rms, 0.03);
  EXPECT_NEAR(m["measured"].region_scale, 1.0, 0.03);
  EXPECT_EQ(m["measured"].region_frames_lost, 0u);
}

// Offline chain = live chain: mesh --model and compare on the session folder reproduce it. The
// scan turns the probe ~10 degrees with the surface normal; the loft must not fold there.
TEST(Session, OfflineMeshAndCompareReproduceTheSessionLoft) {
  test::TempDir dir;
  SessionConfig c = short_config(dir.path());
  c.segmentation = "auto";
  c.max_scan_length_mm = 40;
  c.scan_speed_mm_s = 4;
  SimSetup sim = make_sim_setup(c);
  g_stop_signal = 0;
  const SessionMetrics m = run_session(c, sim.inputs, sim.backends(/*with_truth=*/false));
  ASSERT_TRUE(m.completed);
  EXPECT_EQ(m.mesh_method, "loft");  // the paper's method gave a valid volume
  const std::string d = dir.path().string();
  ASSERT_EQ(run("mesh " + d + "/scan.igs.mhd --contours " + d + "/contours.json --probe " + d + "/inputs/probe.yaml --model " + d +
                "/model.json --line auto --out " + d + "/offline.stl"),
            0);
  ASSERT_EQ(run("compare " + d + "/offline.stl --ct " + d + "/ct_tumour.stl --json " + d + "/offline.json"), 0);
  const auto off = nlohmann::json::parse(std::ifstream(dir / "offline.json"));
  const auto live = nlohmann::json::parse(std::ifstream(dir / "compare_loft.json"));
  // (STL stores float vertices: equal to ~1e-5 mm.)
  EXPECT_NEAR(off["location_error_mm"].get<double>(), live["location_error_mm"].get<double>(), 1e-3);
  EXPECT_NEAR(off["diameter_mm"].get<double>(), live["diameter_mm"].get<double>(), 1e-3);
}


TEST(Supervisor, AStaleRobotMeasurementHoldsAndStops) {
  test::TempDir dir;
  SessionConfig c = short_config(dir.path());
  SimSetup sim = make_sim_setup(c);
  StaleRobot robot(*sim.robot, 30);  // stale after the approach has begun
  g_stop_signal = 0;
  const SessionMetrics m = run_session(c, sim.inputs, {sim.camera.get(), &robot, sim.ultrasound.get(), sim.truth.get()});
  EXPECT_FALSE(m.completed);
  EXPECT_THAT(m.stopped_reason, ::testing::HasSubstr("robot watchdog"));
  EXPECT_GE(robot.holds, 1);
  EXPECT_TRUE(fs::exists(dir / "metrics.json"));
}

TEST(Supervisor, AMarkerLostLongerThanTheLimitStopsTheSession) {
  test::TempDir dir;
  SessionConfig c = short_config(dir.path());
  c.supervisor.marker_lost_stop_s = 0.6;
  SimSetup sim = make_sim_setup(c);
  BlindCamera blind(*sim.camera, 240);  // from the stabilisation on
  g_stop_signal = 0;
  const SessionMetrics m = run_session(c, sim.inputs, {&blind, sim.robot.get(), sim.ultrasound.get(), sim.truth.get()});
  EXPECT_FALSE(m.completed);
  EXPECT_THAT(m.stopped_reason, ::testing::HasSubstr("marker lost for"));
  // Stopped after ~0.6 s of loss (15 frames at 25 Hz), not at the end of the scan.
  EXPECT_LE(m.marker_lost_frames, 20u);
}

TEST(Supervisor, SigtermDuringLearningHoldsAndWritesTheReason) {
  test::TempDir dir;
  const fs::path out = dir / "s";
  const pid_t pid = fork();
  ASSERT_GE(pid, 0);
  if (pid == 0) {
    const std::string bin = test::mcscan_bin(), o = out.string();
    execl(bin.c_str(), bin.c_str(), "--log-level", "warn", "live", "--profile", "1", "--seed", "3", "--out", o.c_str(), static_cast<char*>(nullptr));
    _exit(127);
  }
  for (int i = 0; i < 400 && !fs::exists(out / "inputs" / "session_inputs.yaml"); ++i) std::this_thread::sleep_for(std::chrono::milliseconds(50));
  std::this_thread::sleep_for(std::chrono::milliseconds(500));
  kill(pid, SIGTERM);
  int status = 0;
  waitpid(pid, &status, 0);
  ASSERT_TRUE(WIFEXITED(status));
  EXPECT_EQ(WEXITSTATUS(status), 1);
  const auto j = metrics_of(out);
  EXPECT_FALSE(j["completed"].get<bool>());
  EXPECT_THAT(j["stopped_reason"].get<std::string>(), ::testing::HasSubstr("SIGTERM"));
}

TEST(Session, AFinishedSessionIsNeverOverwritten) {
  test::TempDir dir;
  std::ofstream(dir / "metrics.json") << "{}";
  SessionConfig c = short_config(dir.path());
  EXPECT_THROW(run_session(c), InvalidArgument);
  EXPECT_NE(run("live --profile 1 --out " + dir.path().string()), 0);
  EXPECT_TRUE(fs::exists(dir / "metrics.json"));  // untouched
  EXPECT_FALSE(fs::exists(dir / "inputs"));
}

namespace {
/// Records every goal it is sent (a stand-in for the arm's controller, not for the middleware).
class RecordingRobot : public Robot {
 public:
  std::string name() const override { return "recorder"; }
  RobotState measured_cp() override { return {Eigen::Isometry3d::Identity(), wall_now_s(), true, wall_now_s()}; }
  void servo_cp(const Eigen::Isometry3d& g) override {
    std::lock_guard<std::mutex> l(m);
    goals.push_back(g.translation());
  }
  void hold() override { ++holds; }
  std::mutex m;
  std::vector<Eigen::Vector3d> goals;
  std::atomic<int> holds{0};
};
}  // namespace

TEST(ServoInterpolator, StreamsTheWayToEachGoalAndStopsOnHold) {
  RecordingRobot arm;
  {
    ServoInterpolator servo(arm, 200.0, 0.04);
    Eigen::Isometry3d g = Eigen::Isometry3d::Identity();
    servo.servo_cp(g);  // sent at once
    g.translation() = Eigen::Vector3d(4, 0, 0);
    servo.servo_cp(g);
    std::this_thread::sleep_for(std::chrono::milliseconds(80));
    servo.hold();
    const std::size_t after_hold = servo.commands_sent();
    std::this_thread::sleep_for(std::chrono::milliseconds(30));
    EXPECT_EQ(servo.commands_sent(), after_hold);  // nothing after a hold
  }
  std::lock_guard<std::mutex> l(arm.m);
  ASSERT_GE(arm.goals.size(), 6u);  // ~8 intermediate goals in one 40 ms frame at 200 Hz
  for (std::size_t i = 1; i < arm.goals.size(); ++i) EXPECT_GE(arm.goals[i].x(), arm.goals[i - 1].x() - 1e-12);  // monotonic
  EXPECT_NEAR(arm.goals.back().x(), 4.0, 1e-9);  // reaches the goal
  EXPECT_GT(arm.goals[1].x(), 0.0);
  EXPECT_LT(arm.goals[1].x(), 4.0);  // through intermediate goals
  EXPECT_EQ(arm.holds, 1);
}

namespace {
/// A camera whose frames arrive on their own thread: only its arrival time matters here.
class ArrivingCamera : public StereoSource {
 public:
  const io::StereoCalibration& calibration() const override { return calib; }
  double fps() const override { return 25.0; }
  bool grab(StereoFrame&, bool) override { return false; }
  double last_arrival_s() const override { return arrival_s.load(); }
  io::StereoCalibration calib;
  std::atomic<double> arrival_s{-1.0};
};
}  // namespace

// A limit of 0.3 s: far above a loaded machine's scheduling delays, so only the watch's own rule
// decides (with 50 ms, a test thread woken 50 ms late would see a hold it did not cause).
TEST(CameraWatch, HoldsOnceWhenTheCameraIsLateAndReArmsOnTheNextFrame) {
  RecordingRobot arm;
  ArrivingCamera cam;
  CameraWatch watch(arm, cam, 0.3);
  std::this_thread::sleep_for(std::chrono::milliseconds(500));
  EXPECT_EQ(arm.holds, 0);  // not commanding the arm yet: nothing to hold
  watch.set_active(true);
  watch.frame(session_now_s());
  std::this_thread::sleep_for(std::chrono::milliseconds(10));
  EXPECT_EQ(arm.holds, 0);  // within the limit
  std::this_thread::sleep_for(std::chrono::milliseconds(800));
  EXPECT_EQ(arm.holds, 1);  // one hold, not one per tick
  watch.frame(-1);          // frames return: re-armed
  std::this_thread::sleep_for(std::chrono::milliseconds(800));
  EXPECT_EQ(arm.holds, 2);
  EXPECT_EQ(watch.holds(), 2u);
}

TEST(CameraWatch, AFrameQueuedInTheSourceCountsAsArrived) {
  RecordingRobot arm;
  ArrivingCamera cam;
  CameraWatch watch(arm, cam, 0.3);
  watch.set_active(true);
  for (int i = 0; i < 60; ++i) {  // the loop is busy elsewhere, the camera keeps delivering
    cam.arrival_s = session_now_s();
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  EXPECT_EQ(arm.holds, 0);
  watch.set_active(false);
  std::this_thread::sleep_for(std::chrono::milliseconds(500));
  EXPECT_EQ(arm.holds, 0);  // inactive: the loop itself holds when it stops
}

namespace {
// Passes frames through; `forward` false keeps the control loop's left-image hints from the
// simulator (whole left images, the reference run). Counts the frames the simulator left partly
// unshaded and the completions.
class LeftHintGate : public StereoSource {
 public:
  LeftHintGate(StereoSource& s, bool forward) : s_(s), forward_(forward) {}
  const io::StereoCalibration& calibration() const override { return s_.calibration(); }
  double fps() const override { return s_.fps(); }
  bool real_time() const override { return s_.real_time(); }
  void set_right_region(const cv::Rect& raw) override { s_.set_right_region(raw); }
  bool grab(StereoFrame& frame, bool need_right) override {
    if (!s_.grab(frame, need_right)) return false;
    if (!s_.left_has(cv::Rect(cv::Point(0, 0), frame.left.size()))) ++partial_frames;
    return true;
  }
  void set_left_read_hint(const std::optional<std::vector<cv::Rect>>& rects) override {
    if (rects) ++hints;
    if (forward_) s_.set_left_read_hint(rects);
  }
  bool left_has(const cv::Rect& rect) const override { return s_.left_has(rect); }
  void complete_left(StereoFrame& frame) override {
    ++completions;
    s_.complete_left(frame);
  }
  int hints = 0, partial_frames = 0, completions = 0;

 private:
  StereoSource& s_;
  bool forward_;
};
}  // namespace

// The control loop asks the simulator to shade only the left pixels it reads (the tracker's
// windows, the online region's LK reach, none while approaching): the session is the one with
// whole left images, to every figure but timing and to the byte of the B-mode sweep.
TEST(Session, ShadingOnlyTheLeftPixelsTheLoopReadsGivesTheSameSession) {
  std::map<bool, nlohmann::json> metrics;
  std::map<bool, std::string> sweep;
  std::map<bool, int> partial;
  for (const bool forward : {false, true}) {
    test::TempDir dir;
    SessionConfig c = test::short_session_config(dir.path());
    SimSetup sim = make_sim_setup(c);
    LeftHintGate gate(*sim.camera, forward);
    Backends b = sim.backends(/*with_truth=*/true);
    b.camera = &gate;
    g_stop_signal = 0;
    const SessionMetrics m = run_session(c, sim.inputs, b);
    ASSERT_TRUE(m.completed) << m.stopped_reason;
    EXPECT_GT(gate.hints, 100);
    partial[forward] = gate.partial_frames;
    nlohmann::json j = metrics_of(dir.path());
    for (const char* k : {"latency_p50_ms", "latency_p99_ms", "latency_max_ms", "realtime_factor", "wall_s", "session_dir"}) j.erase(k);
    metrics[forward] = j;
    std::ifstream raw(dir / "scan.raw", std::ios::binary);
    sweep[forward] = std::string(std::istreambuf_iterator<char>(raw), {});
  }
  EXPECT_EQ(partial[false], 0);
  EXPECT_GT(partial[true], 100);  // most servoed frames shaded in part
  EXPECT_EQ(metrics[true].dump(1), metrics[false].dump(1));
  EXPECT_FALSE(sweep[false].empty());
  EXPECT_TRUE(sweep[true] == sweep[false]) << "scan.raw differs";
}
