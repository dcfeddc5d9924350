#pragma once
// A plot of the projected (PCA) trace and the fitted Eq. (1) model: PNG (drawn with OpenCV) or
// SVG (written as text), chosen by the file extension.
#include <string>
#include <vector>

#include "mcscan/motion/breathing_model.h"

namespace mcscan::motion {

struct PlotData {
  std::vector<double> t_frames;     // sample times (frames)
  std::vector<double> z_mm;         // projected trace
  BreathingModel model;             // fitted model (drawn when draw_model)
  bool draw_model = true;
  std::string title;
};

/// Writes `path` (.png or .svg). Throws InvalidArgument("plot") for another extension or empty
/// data, FileError when the file cannot be written.
void write_motion_plot(const std::string& path, const PlotData& data);

}  // namespace mcscan::motion
