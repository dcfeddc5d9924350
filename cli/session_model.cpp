#include "session_model.h"

#include <fstream>
#include <nlohmann/json.hpp>

#include "mcscan/core/error.h"

namespace mcscan::cli {

control::CompensationModel read_session_model(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw FileError(path, "cannot read the model");
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(in);
    control::CompensationModel m;
    m.model.tau_frames = j.at("tau_frames").get<double>();
    m.model.b_mm = j.at("b_mm").get<double>();
    m.model.z0_mm = j.at("z0_mm").get<double>();
    m.model.phi_rad = j.at("phi_rad").get<double>();
    m.model.n = j.at("n").get<int>();
    if (j.contains("fps")) m.model.fps = j.at("fps").get<double>();
    const auto d = j.at("direction_cam").get<std::vector<double>>();
    if (d.size() != 3) throw InvalidArgument("direction_cam", "expected 3 numbers");
    m.direction_cam = Eigen::Vector3d(d[0], d[1], d[2]);
    m.validate();
    return m;
  } catch (const Error& e) {
    throw FileError(path, e.what());
  } catch (const std::exception& e) {
    throw FileError(path, std::string("expected a session model.json (tau_frames, b_mm, z0_mm, phi_rad, n, direction_cam): ") + e.what());
  }
}

}  // namespace mcscan::cli
