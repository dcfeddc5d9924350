// mcscan segment: tumour contours on every frame of an ultrasound sequence.
#include <spdlog/spdlog.h>

#include <memory>

#include "../command.h"
#include "mcscan/core/error.h"
#include "mcscan/core/progress.h"
#include "mcscan/reconstruction/segmentation.h"
#include "mcscan/ultrasound/sequence.h"

namespace mcscan::cli {

void setup_segment(CLI::App& app, RunFn& run) {
  struct Opts {
    std::string sequence, out, overlay, polarity = "auto";
    std::vector<std::string> method{"auto"};
    std::vector<double> seed;
    int label = 0, close_px = -1, median_px = 0;
  };
  auto o = std::make_shared<Opts>();
  app.add_option("SEQUENCE", o->sequence, "Ultrasound sequence (.mha/.igs.mha/.mhd)")->required();
  app.add_option("--method", o->method, "'auto' (default) or 'masks DIR' (one PNG label mask per frame)")
      ->expected(1, 2);
  app.add_option("--seed", o->seed, "Seed pixel x,y (column,row) inside the inclusion on the first frame")
      ->delimiter(',')
      ->expected(2);
  app.add_option("--polarity", o->polarity, "auto, bright (hyperechoic) or dark (hypoechoic)")
      ->check(CLI::IsMember({"auto", "bright", "dark"}));
  app.add_option("--label", o->label, "Label value in the masks (0: any non-zero)");
  app.add_option("--median", o->median_px, "Speckle median filter aperture, px (odd; 0: automatic from the speckle size)");
  app.add_option("--close", o->close_px, "Closing radius, px (bridges dark gaps inside the inclusion)");
  app.add_option("--out", o->out, "Contours JSON to write (docs/reconstruction.md)")->required();
  app.add_option("--overlay", o->overlay, "Image (.png/.jpg) with the contours drawn on the frames");
  app.callback([o, &run] {
    run = [o]() {
      const auto seq = ultrasound::read_sequence(o->sequence);
      std::vector<cv::Mat> images;
      for (const auto& f : seq.frames) images.push_back(f.image);
      std::unique_ptr<reconstruction::Segmenter> seg;
      const std::string method = o->method.at(0);
      if (method == "auto") {
        if (o->method.size() != 1) throw InvalidArgument("--method", "'auto' takes no folder");
        reconstruction::AutoSegmentOptions opt;
        if (!o->seed.empty())
          opt.seed_px = Eigen::Vector2d(o->seed[0], o->seed[1]);
        else
          spdlog::warn("no --seed: starting at the image centre");
        opt.polarity = o->polarity == "bright" ? reconstruction::AutoSegmentOptions::Polarity::bright
                       : o->polarity == "dark" ? reconstruction::AutoSegmentOptions::Polarity::dark
                                               : reconstruction::AutoSegmentOptions::Polarity::automatic;
        opt.median_px = o->median_px;
        if (o->close_px >= 0) opt.close_px = o->close_px;
        seg = std::make_unique<reconstruction::AutoSegmenter>(opt);
      } else if (method == "masks") {
        if (o->method.size() != 2) throw InvalidArgument("--method", "'masks' needs the folder: --method masks DIR");
        seg = std::make_unique<reconstruction::MaskSegmenter>(o->method[1], o->label);
      } else {
        throw InvalidArgument("--method", "unknown method '" + method + "' (auto or masks DIR)");
      }
      ProgressBar bar("segment");
      auto contours = reconstruction::segment_frames(images, *seg, bar.fn());
      bar.finish();
      contours.sequence = o->sequence;
      for (const auto& f : contours.frames)
        if (!f.found) spdlog::warn("frame {}: not found: {}", f.frame, f.message);
      reconstruction::write_contours_json(o->out, contours);
      if (!o->overlay.empty()) reconstruction::write_overlay(o->overlay, images, contours);
      std::printf("%zu of %zu frames segmented (%s) -> %s\n", contours.found_count(), contours.frames.size(),
                  contours.method.c_str(), o->out.c_str());
      return contours.found_count() > 0 ? 0 : 1;
    };
  });
}

}  // namespace mcscan::cli
