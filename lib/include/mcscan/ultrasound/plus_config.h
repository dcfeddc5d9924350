#pragma once
// PLUS device-set configuration files (PlusDeviceSet_*.xml): the fixed transforms of
// <CoordinateDefinitions> (the probe calibration ImageToProbe and its kin) and the
// <VolumeReconstruction> settings. tests/data/plus holds a real one. See docs/formats.md.
#include <Eigen/Core>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "mcscan/geometry/us_image.h"

namespace mcscan::ultrasound {

struct PlusTransform {
  std::string from, to;                               // maps points in From to To
  Eigen::Matrix4d matrix = Eigen::Matrix4d::Identity();  // mm (Image: pixels), affine
  std::optional<double> error;                        // the calibration's Error attribute
};

struct PlusConfig {
  std::string path;
  std::vector<PlusTransform> transforms;
  /// The <VolumeReconstruction> attributes, verbatim (empty when absent).
  std::map<std::string, std::string> volume_reconstruction;
  /// From `from` to `to` along the defined transforms (inverted where needed), nullopt when the
  /// two frames are not connected.
  std::optional<Eigen::Matrix4d> find(const std::string& from, const std::string& to) const;
};

/// Throws FileError naming the file, the element and the attribute on malformed input.
PlusConfig read_plus_config(const std::string& path);

/// The probe calibration (Image pixels -> Probe mm) of a PLUS device set: Image to Probe, or to
/// one of its kin (Transducer, TransducerOrigin) through the defined chain. Throws FileError
/// naming the frames that are defined when there is none.
Eigen::Matrix4d image_to_probe(const PlusConfig& config);

/// The nearest scaled rigid T_U^D of an affine calibration (real calibrations carry a little
/// shear: 2.7 deg in the SpinePhantom one): spacings are the column norms, the two image axes are
/// made orthogonal symmetrically. `shear_deg` receives the angle removed.
geometry::TransducerFromUsImage scaled_rigid(const Eigen::Matrix4d& image_to_probe, double* shear_deg = nullptr);

}  // namespace mcscan::ultrasound
