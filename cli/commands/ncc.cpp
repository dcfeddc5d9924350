// mcscan ncc: per-frame NCC of an ultrasound sequence against its reference (paper §3, Fig. 4).
#include <spdlog/spdlog.h>

#include <cmath>
#include <fstream>
#include <memory>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <sstream>
#include <string>

#include "../command.h"
#include "../output_guard.h"
#include "mcscan/core/error.h"
#include "mcscan/core/progress.h"
#include "mcscan/io/atomic_file.h"
#include "mcscan/ultrasound/ncc.h"
#include "mcscan/ultrasound/sequence.h"

namespace mcscan::cli {

namespace {

cv::Rect parse_roi(const std::string& s) {
  std::vector<int> v;
  std::stringstream in(s);
  std::string tok;
  while (std::getline(in, tok, ',')) {
    try {
      std::size_t used = 0;
      v.push_back(std::stoi(tok, &used));
      if (used != tok.size()) throw std::invalid_argument(tok);
    } catch (const std::exception&) {
      throw InvalidArgument("--roi", "expected x,y,w,h (integers), got '" + s + "'");
    }
  }
  if (v.size() != 4) throw InvalidArgument("--roi", "expected x,y,w,h, got '" + s + "'");
  return {v[0], v[1], v[2], v[3]};
}

std::string label_of(const std::string& path) {
  std::string n = std::filesystem::path(path).filename().string();
  for (const char* ext : {".igs.mha", ".igs.mhd", ".mha", ".mhd"}) {
    const std::string e = ext;
    if (n.size() > e.size() && n.compare(n.size() - e.size(), e.size(), e) == 0) return n.substr(0, n.size() - e.size());
  }
  return n;
}

nlohmann::json summary_json(const ultrasound::NccSummary& s) {
  return {{"frames", s.frames}, {"mean", s.mean}, {"std", s.std}, {"min", s.min}, {"p05", s.p05}};
}

nlohmann::json num_or_null(double v) { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(nullptr); }

struct Run {
  std::string path, label;
  ultrasound::NccResult result;
};

Run run_one(const std::string& phase, const std::string& path, const std::string& label, const std::string& reference,
            const std::optional<cv::Rect>& roi, const cv::Mat& mask,
            const std::optional<motion::BreathingModel>& model) {
  Run r{path, label.empty() ? label_of(path) : label, {}};
  ProgressBar bar(phase + " reading " + path);
  ultrasound::SequenceReader reader(path);  // streaming: one frame in memory at a time
  const ultrasound::Sequence& seq = reader.layout();
  bar.finish();
  ProgressBar nbar(phase + " NCC of " + std::to_string(seq.frames.size()) + " frames");
  ultrasound::NccOptions opt;
  opt.roi = roi;
  opt.mask = mask;
  opt.model = model;
  if (reference == "auto") {
    if (ultrasound::exhale_frame(seq, model)) {
      opt.reference.kind = ultrasound::ReferenceSpec::Kind::Exhale;
    } else {
      spdlog::info("{}: no breathing model or ground truth for the exhale frame; reference = first frame", path);
      opt.reference.kind = ultrasound::ReferenceSpec::Kind::First;
    }
  } else {
    opt.reference = ultrasound::parse_reference(reference);
  }
  r.result = ultrasound::compute_ncc(reader, opt);
  nbar.finish();
  if (r.result.constant_frames)
    spdlog::warn("{}: {} frame(s) are constant in the region (NCC 0 against a textured reference, undefined against a "
                 "constant one)", path, r.result.constant_frames);
  if (r.result.undefined_frames)
    spdlog::warn("{}: NCC undefined for {} frame(s) (constant, as the reference is): not scored, left out of the summary",
                 path, r.result.undefined_frames);
  if (r.result.clamped_frames) spdlog::info("{}: {} frame(s) had negative NCC, clamped to 0", path, r.result.clamped_frames);
  return r;
}

void print_summary(const Run& r) {
  const auto& s = r.result.summary;
  std::printf("%s: frames %zu  mean %.4f  std %.4f  min %.4f  p05 %.4f  (reference frame %zu, %s)\n", r.label.c_str(),
              s.frames, s.mean, s.std, s.min, s.p05, r.result.reference_frame, r.result.reference_source.c_str());
}

}  // namespace

void setup_ncc(CLI::App& app, RunFn& run) {
  struct State {
    std::string sequence, compare, reference = "auto", roi, mask, csv, plot, json, label, compare_label, title, model;
  };
  auto st = std::make_shared<State>();
  app.add_option("sequence", st->sequence, "Ultrasound sequence (.mha / .igs.mha / .mhd)")->required()->check(CLI::ExistingFile);
  app.add_option("--reference", st->reference,
                 "Reference frame: an index, 'first', or 'exhale' (breathing model / ground truth in the file); "
                 "auto = exhale when the file has it, else first")
      ->capture_default_str();
  app.add_option("--model", st->model,
                 "Breathing model for --reference exhale: \"z0_mm b_mm tau_frames phi_rad n fps\" (Eq. (1); default: "
                 "the file's BreathingModel header)");
  app.add_option("--roi", st->roi, "Region x,y,w,h (pixels) over which NCC is computed");
  app.add_option("--mask", st->mask, "Mask image (non-zero = used), the size of the frames")->check(CLI::ExistingFile);
  app.add_option("--compare", st->compare, "A second sequence (e.g. without compensation) scored the same way")
      ->check(CLI::ExistingFile);
  app.add_option("--label", st->label, "Legend label of SEQUENCE (default: file name)");
  app.add_option("--compare-label", st->compare_label, "Legend label of --compare (default: file name)");
  app.add_option("--title", st->title, "Plot title");
  app.add_option("--csv", st->csv, "Per-frame CSV: frame,timestamp_s,ncc,ncc_raw (with --compare: both curves)");
  app.add_option("--plot", st->plot, "Plot of the curve(s): .png or .svg");
  app.add_option("--json", st->json, "Summary and per-frame values as JSON");
  app.callback([st, &run] {
    run = [st]() -> int {
      guard_outputs({st->sequence, st->compare, st->mask}, {{"--csv", st->csv}, {"--plot", st->plot}, {"--json", st->json}});
      std::optional<cv::Rect> roi;
      if (!st->roi.empty()) roi = parse_roi(st->roi);
      cv::Mat mask;
      if (!st->mask.empty()) {
        mask = cv::imread(st->mask, cv::IMREAD_GRAYSCALE);
        if (mask.empty()) throw FileError(st->mask, "cannot read the mask image");
      }
      std::optional<motion::BreathingModel> model;
      if (!st->model.empty()) model = ultrasound::parse_breathing_model(st->model, "--model");
      std::vector<Run> runs;
      runs.push_back(run_one(st->compare.empty() ? "1/1" : "1/2", st->sequence, st->label, st->reference, roi, mask, model));
      if (!st->compare.empty()) runs.push_back(run_one("2/2", st->compare, st->compare_label, st->reference, roi, mask, model));
      for (const auto& r : runs) print_summary(r);
      if (runs.size() == 2)
        std::printf("gap: mean %.4f  p05 %.4f  (%s - %s)\n", runs[0].result.summary.mean - runs[1].result.summary.mean,
                    runs[0].result.summary.p05 - runs[1].result.summary.p05, runs[0].label.c_str(), runs[1].label.c_str());

      if (!st->csv.empty()) {
        io::AtomicOutput file(st->csv);
        std::ostream& out = file.out();
        out.precision(8);
        std::size_t n = 0;
        for (const auto& r : runs) n = std::max(n, r.result.ncc.size());
        if (runs.size() == 1) out << "frame,timestamp_s,ncc,ncc_raw\n";
        else out << "frame,timestamp_s," << "ncc_" << runs[0].label << ",ncc_" << runs[1].label << "\n";
        auto cell = [&](const std::vector<double>& v, std::size_t i) {
          std::ostringstream s;
          s.precision(8);
          if (i < v.size() && std::isfinite(v[i])) s << v[i];
          return s.str();
        };
        for (std::size_t i = 0; i < n; ++i) {
          out << i << "," << cell(runs[0].result.timestamp_s, i) << "," << cell(runs[0].result.ncc, i) << ",";
          out << (runs.size() == 1 ? cell(runs[0].result.ncc_raw, i) : cell(runs[1].result.ncc, i)) << "\n";
        }
        file.commit();
      }
      if (!st->plot.empty()) {
        std::vector<ultrasound::NccCurve> curves;
        for (const auto& r : runs) curves.push_back({r.label, r.result.ncc, r.result.timestamp_s, r.result.reference_frame});
        ultrasound::plot_ncc(st->plot, curves, st->title.empty() ? "NCC to the reference frame" : st->title);
      }
      if (!st->json.empty()) {
        auto one = [&](const Run& r) {
          nlohmann::json j;
          j["sequence"] = r.path;
          j["label"] = r.label;
          j["reference"] = {{"frame", r.result.reference_frame}, {"source", r.result.reference_source}};
          j["summary"] = summary_json(r.result.summary);
          j["clamped_frames"] = r.result.clamped_frames;
          j["constant_frames"] = r.result.constant_frames;
          j["undefined_frames"] = r.result.undefined_frames;
          nlohmann::json f = nlohmann::json::array();
          for (std::size_t i = 0; i < r.result.ncc.size(); ++i)
            f.push_back({{"frame", i}, {"timestamp_s", num_or_null(r.result.timestamp_s[i])},
                         {"ncc", num_or_null(r.result.ncc[i])}, {"ncc_raw", num_or_null(r.result.ncc_raw[i])}});
          j["frames"] = f;
          return j;
        };
        nlohmann::json j = one(runs[0]);
        if (roi) j["roi"] = {roi->x, roi->y, roi->width, roi->height};
        j["negative_ncc"] = "clamped to 0 (the paper's range is [0, 1])";
        if (runs.size() == 2) {
          j["compare"] = one(runs[1]);
          j["gap"] = {{"mean", runs[0].result.summary.mean - runs[1].result.summary.mean},
                      {"p05", runs[0].result.summary.p05 - runs[1].result.summary.p05}};
        }
        io::write_text_atomic(st->json, j.dump(2) + "\n");
      }
      return 0;
    };
  });
}

}  // namespace mcscan::cli
