#pragma once
// A 3D displacement series (camera frame, mm) over time, as produced by the stereo motion
// estimation or read from a file. Displacements are d_t = P_t - P_0 (current minus reference);
// the paper's Delta P_t = P_0 - P_t is -d_t.
#include <Eigen/Core>
#include <string>
#include <vector>

namespace mcscan::motion {

struct DisplacementTrace {
  std::vector<double> t_s;                 // sample times (s), increasing, t_s[0] may be > 0
  std::vector<Eigen::Vector3d> d_mm;       // P_t - P_0 (mm)
  std::vector<int> consistent_points;      // per sample (video); empty for file traces
  std::vector<double> consistent_ratio;    // per sample (video); empty for file traces
  double fps = 25.0;                       // samples per second (1 / median spacing for files)
  std::string source;                      // file or recording, for messages
  std::vector<std::string> warnings;       // rows dropped while reading, etc. (for the user)
  std::size_t segment = 0, segments = 1;   // this segment of the file (clock resets split a file)
  int first_line = 0, last_line = 0;       // file lines of the first and last sample (file traces)

  /// Sample times in (fractional) frames from the first sample: (t_s - t_s[0]) * fps.
  std::vector<double> t_frames() const;
};

/// Reads a displacement or position trace. Two formats, detected from the first line:
///  * CSV `t,x,y,z` (seconds, mm), optional header line;
///  * the breathing-marker format `"Frame";"Timestamp";"x";"y";"z"` (semicolons, decimal commas,
///    timestamps in ms, CRLF; all-zero rows, such as the trailing one, are dropped).
/// A time that does not increase is either one corrupted stamp (the next row continues after the
/// previous one; the real files have one): the row is dropped with a warning, more than 1% of
/// such rows is an error; or a reset of the clock (the following rows continue from the new
/// time): the file is split into segments there, with a warning.
/// read_trace returns the longest segment (with a warning when there are several),
/// read_trace_segments all of them. Positions are converted to displacements from the first
/// sample of the segment. Throws FileError naming the file and line on unreadable, malformed or
/// too short (< 8 samples) input.
DisplacementTrace read_trace(const std::string& path);
std::vector<DisplacementTrace> read_trace_segments(const std::string& path);

}  // namespace mcscan::motion
