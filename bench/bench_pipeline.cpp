// End-to-end figures of what users run (docs/performance.md), per wall second, with the machine
// load printed (the figures are ratios against a baseline measured in the same run, interleaved,
// medians of --repeats runs). Pin to one core with `taskset -c 1` for the one-core figures.
//
//   bench_pipeline [--recording DIR] [--frames N] [--repeats R] [--work DIR]
//
// 1. Codecs: the recording's left frames re-encoded with each lossless candidate and decoded
//    through the same path as fit-motion (io::VideoReader / io::read_image, like the recording reader): ms per frame.
// 2. fit-motion: the command's library path (io::open_recording, motion::estimate_motion,
//    motion::fit_motion) on the recording file, decode included, as stored (colour HuffYUV) and
//    re-encoded grey (the default grey codec); with and without decode overlapped on a second
//    thread, and pinned to one core (sched_setaffinity: run without taskset, the two-core ratio
//    comes from one run); against the naive baseline: the same decode, one thread, full-frame rectification,
//    full-frame SGBM (64 disparities, block 5) and Farneback both ways every frame.
// Tracking is measured by bench_tracking (the session's tracker at 720x576, real and rendered).
// Without --recording a 4 s recording of the phantom scene is simulated into --work (default: a
// temporary folder). Nothing depends on the working directory.
#include <sched.h>
#include <sys/resource.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <functional>
#include <opencv2/calib3d.hpp>
#include <opencv2/core/utility.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/video/tracking.hpp>
#include <opencv2/videoio.hpp>
#include <string>
#include <vector>

#include "mcscan/core/memory.h"
#include "mcscan/io/media.h"
#include "wall_bench.h"
#include "mcscan/io/recording.h"
#include "mcscan/io/recording_writer.h"
#include "mcscan/motion/fit.h"
#include "mcscan/motion/motion_estimator.h"
#include "mcscan/sim/recording.h"
#include "mcscan/stereo/rectifier.h"

namespace fs = std::filesystem;
using namespace mcscan;

namespace {

using bench::cpu_s;
using bench::cpus;
using bench::load;
using bench::median;
using bench::now_s;

struct Timing {
  double wall = 0, cpu = 0;
};
Timing timed(const std::function<void()>& f) {
  const double w0 = now_s(), c0 = cpu_s();
  f();
  return {now_s() - w0, cpu_s() - c0};
}

// ---- 1. codecs ----
void bench_codecs(io::Recording& rec, std::size_t n, const fs::path& work) {
  std::vector<cv::Mat> bgr, grey;
  cv::Mat l, r;
  for (std::size_t i = 0; i < n; ++i) {
    rec.read(i, l, r);
    if (l.channels() == 1) cv::cvtColor(l, l, cv::COLOR_GRAY2BGR);
    bgr.push_back(l.clone());
    cv::Mat g;
    cv::cvtColor(l, g, cv::COLOR_BGR2GRAY);
    grey.push_back(g);
  }
  struct Codec {
    const char* name;
    int fourcc;  // -1: PNG folder
    bool colour;
  };
  const Codec codecs[] = {{"HuffYUV colour (default colour)", io::VideoWriter::fourcc('H', 'F', 'Y', 'U'), true},
                          {"FFV1 colour", io::VideoWriter::fourcc('F', 'F', 'V', '1'), true},
                          {"FFV1 grey (old default grey)", io::VideoWriter::fourcc('F', 'F', 'V', '1'), false},
                          {"raw grey Y800 (default grey)", io::VideoWriter::fourcc('Y', '8', '0', '0'), false},
                          {"PNG grey", -1, false},
                          {"PNG colour", -1, true}};
  std::printf("\n1. Lossless codecs, %zu frames %dx%d (encode and decode ms per frame, decode to what fit-motion uses)\n",
              n, bgr[0].cols, bgr[0].rows);
  std::printf("   %-34s %9s %9s %10s %s\n", "codec", "encode", "decode", "KB/frame", "bit-exact");
  for (const auto& c : codecs) {
    const auto& frames = c.colour ? bgr : grey;
    const fs::path p = work / (std::string("codec_") + std::to_string(&c - codecs) + (c.fourcc < 0 ? "" : ".avi"));
    fs::remove_all(p);
    std::uintmax_t bytes = 0;
    const Timing enc = timed([&] {
      if (c.fourcc < 0) {
        fs::create_directories(p);
        for (std::size_t i = 0; i < frames.size(); ++i) {
          char name[32];
          std::snprintf(name, sizeof name, "%06zu.png", i);
          io::save_image((p / name).string(), frames[i]);
        }
      } else {
        io::VideoWriter w;
        w.open(p.string(), cv::CAP_FFMPEG, c.fourcc, 25.0, frames[0].size(), c.colour);
        for (const auto& f : frames) w.write(f);
      }
    });
    if (c.fourcc < 0) {
      for (const auto& e : fs::directory_iterator(p)) bytes += fs::file_size(e.path());
    } else {
      bytes = fs::file_size(p);
    }
    bool exact = true;
    std::size_t got = 0;
    cv::Mat f, g;
    const Timing dec = timed([&] {
      if (c.fourcc < 0) {
        for (std::size_t i = 0; i < frames.size(); ++i) {
          char name[32];
          std::snprintf(name, sizeof name, "%06zu.png", i);
          f = io::load_image((p / name).string());
          exact = exact && cv::norm(f, frames[i], cv::NORM_INF) == 0;
          ++got;
        }
      } else {
        io::VideoReader v;
        v.open(p.string(), cv::CAP_FFMPEG);
        while (v.read(f)) {
          if (!c.colour && f.channels() == 3) cv::cvtColor(f, g, cv::COLOR_BGR2GRAY);
          else g = f;
          exact = exact && got < frames.size() && cv::norm(g, frames[got], cv::NORM_INF) == 0;
          ++got;
        }
      }
    });
    exact = exact && got == frames.size();
    std::printf("   %-34s %9.2f %9.2f %10.0f %s\n", c.name, 1e3 * enc.wall / double(n), 1e3 * dec.wall / double(n),
                double(bytes) / 1024.0 / double(n), exact ? "yes" : "NO");
    fs::remove_all(p);
  }
}

// ---- 2. fit-motion ----
// The naive baseline, defined once: full-frame rectification of both images, full-frame SGBM
// (64 disparities, block 5) and full-frame Farneback (OpenCV defaults) from the reference to
// frame t and back, every frame, one thread; same grid, forward-backward check and median.
struct Naive {
  stereo::StereoRectifier rect;
  cv::Ptr<cv::StereoSGBM> sgbm = cv::StereoSGBM::create(0, 64, 5, 8 * 25, 32 * 25, 1, 0, 10, 50, 2);
  cv::Mat ref, ref_disp, flow_f, flow_b;
  std::vector<cv::Point2f> grid;
  std::vector<Eigen::Vector3d> p0;
  Naive(const io::StereoCalibration& c, const cv::Mat& l, const cv::Mat& r, const cv::Rect& roi_rect) : rect(c) {
    disparity(l, r, ref, ref_disp);
    for (int y = roi_rect.y + 3; y < roi_rect.br().y; y += 6)
      for (int x = roi_rect.x + 3; x < roi_rect.br().x; x += 6) {
        const float d = ref_disp.at<short>(y, x) / 16.0f;
        if (d <= 0) continue;
        grid.emplace_back(float(x), float(y));
        p0.push_back(rect.point_cam(x, y, d));
      }
  }
  void disparity(const cv::Mat& l, const cv::Mat& r, cv::Mat& lg, cv::Mat& disp) {
    const cv::Rect all(cv::Point(0, 0), rect.size());
    cv::Mat lr, rr, rg;
    rect.rectify_left(l, all, lr);
    rect.rectify_right(r, all, rr);
    if (lr.channels() == 3) cv::cvtColor(lr, lg, cv::COLOR_BGR2GRAY); else lg = lr;
    if (rr.channels() == 3) cv::cvtColor(rr, rg, cv::COLOR_BGR2GRAY); else rg = rr;
    sgbm->compute(lg, rg, disp);
  }
  Eigen::Vector3d estimate(const cv::Mat& l, const cv::Mat& r) {
    cv::Mat cur, disp;
    disparity(l, r, cur, disp);
    cv::calcOpticalFlowFarneback(ref, cur, flow_f, 0.5, 3, 15, 3, 5, 1.2, 0);
    cv::calcOpticalFlowFarneback(cur, ref, flow_b, 0.5, 3, 15, 3, 5, 1.2, 0);
    std::vector<double> dx, dy, dz;
    for (std::size_t i = 0; i < grid.size(); ++i) {
      const cv::Point2f q = grid[i] + flow_f.at<cv::Point2f>(cvRound(grid[i].y), cvRound(grid[i].x));
      if (q.x < 0 || q.y < 0 || q.x >= cur.cols - 1 || q.y >= cur.rows - 1) continue;
      const cv::Point2f back = q + flow_b.at<cv::Point2f>(cvRound(q.y), cvRound(q.x)) - grid[i];
      if (back.dot(back) > 0.25f) continue;
      const float d = disp.at<short>(cvRound(q.y), cvRound(q.x)) / 16.0f;
      if (d <= 0) continue;
      const Eigen::Vector3d e = rect.point_cam(q.x, q.y, d) - p0[i];
      dx.push_back(e.x()), dy.push_back(e.y()), dz.push_back(e.z());
    }
    return {median(dx), median(dy), median(dz)};
  }
};

struct FitRun {
  double fps_wall = 0, fps_cpu = 0, tau = 0, b = 0;
  double loop_wall = 0, main_cpu = 0;  // the estimator's frame loop
  motion::ThreadTimes threads;
};
// one_core: the process pinned to the first CPU it may use for the run (sched_setaffinity), so a
// run without taskset measures one core and two cores side by side.
FitRun run_ours(const std::string& dir, bool overlap, bool one_core = false) {
  FitRun out;
  std::size_t frames = 0;
  cpu_set_t saved;
  CPU_ZERO(&saved);
  sched_getaffinity(0, sizeof saved, &saved);
  if (one_core) {
    cpu_set_t one;
    CPU_ZERO(&one);
    for (int c = 0; c < CPU_SETSIZE; ++c)
      if (CPU_ISSET(c, &saved)) {
        CPU_SET(c, &one);
        break;
      }
    sched_setaffinity(0, sizeof one, &one);
  }
  struct Restore {
    cpu_set_t* mask;
    bool on;
    ~Restore() {
      if (on) sched_setaffinity(0, sizeof *mask, mask);
    }
  } restore{&saved, one_core};
  const Timing t = timed([&] {
    auto rec = io::open_recording(dir);
    const auto rm = motion::estimate_motion(*rec, {}, {}, 0, overlap);
    const auto mf = motion::fit_motion(rm.trace.t_frames(), rm.trace.d_mm, rm.trace.fps, {});
    frames = rec->frame_count();
    out.loop_wall = rm.estimate_wall_s;
    out.main_cpu = rm.estimate_main_cpu_s;
    out.threads = rm.threads;
    out.tau = mf.fit.model.tau_frames;
    out.b = mf.fit.model.b_mm;
  });
  out.fps_wall = double(frames) / t.wall;
  out.fps_cpu = double(frames) / t.cpu;
  return out;
}
FitRun run_naive(const std::string& dir, std::size_t n) {
  FitRun out;
  const int threads = cv::getNumThreads();
  cv::setNumThreads(1);
  std::size_t frames = 0;
  const Timing t = timed([&] {
    auto rec = io::open_recording(dir);
    cv::Mat l, r;
    rec->read(0, l, r);
    motion::MotionEstimator roi_of(rec->calibration());  // the same ROI as ours
    roi_of.set_reference(l, r);
    Naive naive(rec->calibration(), l, r, roi_of.roi_rectified());
    frames = std::min(n, rec->frame_count());
    for (std::size_t i = 0; i < frames; ++i) {
      rec->read(i, l, r);
      const Eigen::Vector3d d = naive.estimate(l, r);
      out.b += d.norm() * 0;  // keeps the work observable
    }
  });
  cv::setNumThreads(threads);
  out.fps_wall = double(frames) / t.wall;
  out.fps_cpu = double(frames) / t.cpu;
  return out;
}

void bench_fit_motion(const std::string& colour_dir, const std::string& grey_dir, int repeats, std::size_t naive_frames) {
  std::printf("\n2. fit-motion end to end (open, decode, estimate, fit) on %s: frames per wall second (per CPU second)\n",
              colour_dir.c_str());
  struct Row {
    std::string name;
    std::function<FitRun()> run;
    std::vector<double> wall, cpu;
    FitRun last;
  };
  std::vector<Row> rows = {
      {"ours, colour HuffYUV, decode overlapped", [&] { return run_ours(colour_dir, true); }, {}, {}, {}},
      {"ours, colour HuffYUV, decode in line", [&] { return run_ours(colour_dir, false); }, {}, {}, {}},
      {"ours, grey Y800, decode overlapped", [&] { return run_ours(grey_dir, true); }, {}, {}, {}},
      {"ours, grey Y800, decode in line", [&] { return run_ours(grey_dir, false); }, {}, {}, {}},
      {"ours, grey Y800, pinned to one core", [&] { return run_ours(grey_dir, true, true); }, {}, {}, {}},
      {"naive baseline, colour HuffYUV (1 thread)", [&] { return run_naive(colour_dir, naive_frames); }, {}, {}, {}},
  };
  for (int k = 0; k < repeats; ++k)  // interleaved
    for (auto& r : rows) {
      r.last = r.run();
      r.wall.push_back(r.last.fps_wall);
      r.cpu.push_back(r.last.fps_cpu);
    }
  const double base = median(rows.back().wall), base_cpu = median(rows.back().cpu);
  for (const auto& r : rows)
    std::printf("   %-44s %8.1f (%6.1f) frames/s  %6.1fx baseline (%5.1fx per CPU s)%s\n", r.name.c_str(), median(r.wall),
                median(r.cpu), median(r.wall) / base, median(r.cpu) / base_cpu,
                r.name.rfind("ours", 0) == 0 ? (" (tau " + std::to_string(r.last.tau).substr(0, 6) + " frames, b " +
                                                std::to_string(r.last.b).substr(0, 5) + " mm)").c_str()
                                             : "");
  // The two threads of the estimator in the last grey overlapped run (two cores when available):
  // the critical-path bound on its two-core ratio is (main + helper CPU) / main CPU.
  const FitRun& g = rows[2].last;
  if (g.threads.helper_cpu_s > 0) {
    const auto& t = g.threads;
    std::printf("   estimator threads, grey overlapped (last run): loop %.3f s wall; main %.3f s CPU, blocked %.3f s; helper %.3f s CPU,"
                " idle %.3f s, blocked in jobs %.3f s; bound %.2fx\n",
                g.loop_wall, g.main_cpu, t.main_wait_s, t.helper_cpu_s, t.helper_idle_s, t.helper_wait_s,
                (g.main_cpu + t.helper_cpu_s) / std::max(g.main_cpu, t.helper_cpu_s));
  }
  std::printf("   two cores / one core (grey overlapped vs pinned, wall): %.2fx\n", median(rows[2].wall) / median(rows[4].wall));
}

}  // namespace

int main(int argc, char** argv) {
  mcscan::keep_freed_memory();  // as the mcscan executable does
  std::string recording, work;
  std::size_t frames = 100, naive_frames = 25;
  int repeats = 3;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto value = [&]() -> std::string {
      if (i + 1 >= argc) {
        std::fprintf(stderr, "bench_pipeline: %s needs a value\n", a.c_str());
        std::exit(1);
      }
      return argv[++i];
    };
    if (a == "--recording") recording = value();
    else if (a == "--frames") frames = std::stoul(value());
    else if (a == "--repeats") repeats = std::stoi(value());
    else if (a == "--work") work = value();
    else {
      std::fprintf(stderr, "usage: bench_pipeline [--recording DIR] [--frames N] [--repeats R] [--work DIR]\n");
      return 1;
    }
  }
  std::setvbuf(stdout, nullptr, _IOLBF, 0);  // figures appear as they are measured
  const fs::path wd = work.empty() ? fs::temp_directory_path() / ("mcscan_bench_pipeline_" + std::to_string(getpid())) : fs::path(work);
  fs::create_directories(wd);
  std::printf("bench_pipeline: %ld CPU(s) available to this process; load average at start %s\n", cpus(), load().c_str());
  {  // What a process pays once for its first image or video file through the codec module
     // (dlopen of OpenCV imgcodecs/videoio, FFmpeg, GStreamer); raw grey AVIs do not load it.
    const Timing t = timed([] { io::load_image("/nonexistent/mcscan_bench_pipeline.png"); });
    std::printf("codec module load (first codec call of a process): %.0f ms wall, %.0f ms CPU\n", 1e3 * t.wall, 1e3 * t.cpu);
  }
  try {
    if (recording.empty()) {
      sim::SimulatedRecordingOptions so;
      so.seconds = double(frames) / 25.0;
      so.out_dir = (wd / "colour").string();
      so.source = "bench_pipeline";
      if (!fs::exists(fs::path(so.out_dir) / "recording.yaml")) sim::simulate_recording(so);
      recording = so.out_dir;
    }
    // The same frames re-encoded grey with the recording writer's default grey codec.
    const std::string grey_dir = (wd / "grey").string();
    {
      auto rec = io::open_recording(recording);
      io::RecordingWriterOptions wo;
      wo.dir = grey_dir;
      wo.fps = rec->fps();
      wo.grey = true;
      wo.source = "bench_pipeline (grey copy of " + recording + ")";
      fs::remove_all(grey_dir);
      io::RecordingWriter w(wo, rec->calibration());
      rec->set_grey(true);
      cv::Mat l, r;
      for (std::size_t i = 0; i < rec->frame_count(); ++i) {
        rec->read(i, l, r);
        w.write(l, r);
      }
      w.finish();
      rec->set_grey(false);
      bench_codecs(*rec, std::min<std::size_t>(rec->frame_count(), 50), wd);
    }
    bench_fit_motion(recording, grey_dir, repeats, naive_frames);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "bench_pipeline: %s\n", e.what());
    return 1;
  }
  std::printf("\nload average at end %s\n", load().c_str());
  if (work.empty()) fs::remove_all(wd);
  return 0;
}
