#pragma once
// ITK transform files (.tfm, .txt starting "#Insight Transform File V1.0"), as 3D Slicer reads and
// writes linear transforms (docs/formats.md, "Registrations"). Two conventions to mind:
//  - ITK is LPS, Slicer (and mcscan: PLUS/SlicerIGT use tracker coordinates as RAS as-is) RAS:
//    ras = C * lps, C = diag(-1, -1, 1).
//  - An ITK transform is a resampling transform: it maps points of the fixed (parent) space into
//    the moving (child) space, "from parent". Slicer stores a node's ToParent matrix inverted.
// So a file holding ITK matrix M gives parent_from_child (RAS, mcscan) = C * M^-1 * C.
#include <Eigen/Core>
#include <Eigen/Geometry>
#include <string>

namespace mcscan::io {

/// True when the file's first line is ITK's "#Insight Transform File" header.
bool is_itk_transform_file(const std::string& path);

/// The ITK transform of the file as a 4x4 in ITK's own sense (LPS, x_moving = M * x_fixed).
/// Reads AffineTransform / MatrixOffsetTransformBase / Rigid3DTransform (12 parameters + centre),
/// Euler3DTransform, VersorRigid3DTransform, TranslationTransform, IdentityTransform (double or
/// float, 3D) and a CompositeTransform of these. Throws FileError naming the file, the line and
/// the transform type for anything else (e.g. a B-spline or a 2D transform).
Eigen::Matrix4d read_itk_transform(const std::string& path);

/// Slicer's ToParent matrix (RAS) of a linear transform node saved to `path`: C * M^-1 * C.
Eigen::Matrix4d read_slicer_to_parent(const std::string& path);

/// A rigid registration `parent_from_child` (mcscan b_from_a, mm) from a .tfm: the node's ToParent.
/// Throws FileError naming the file if the transform is not rigid (`what` names it in messages).
Eigen::Isometry3d read_registration_tfm(const std::string& path, const std::string& what = "transform");

/// Writes `parent_from_child` (RAS/mcscan, mm) so that Slicer loads it as a linear transform node
/// with that ToParent matrix: AffineTransform_double_3_3 holding C * parent_from_child^-1 * C.
/// Written to a temporary name and renamed. Throws FileError on write errors, InvalidArgument on a
/// singular or non-finite matrix.
void write_registration_tfm(const std::string& path, const Eigen::Matrix4d& parent_from_child);

}  // namespace mcscan::io
