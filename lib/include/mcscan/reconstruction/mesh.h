#pragma once
// Triangle meshes of tumours (paper §2.3): a plain vertex/triangle type with geometry measured by
// CGAL Polygon Mesh Processing and files read/written by assimp. Neither library appears here.
// Units: millimetres. See docs/reconstruction.md.
#include <Eigen/Core>
#include <Eigen/Geometry>
#include <array>
#include <cstddef>
#include <string>
#include <vector>

namespace mcscan::reconstruction {

struct Mesh {
  std::vector<Eigen::Vector3d> vertices;       // mm
  std::vector<std::array<int, 3>> triangles;   // indices into vertices, counter-clockwise = outward
  bool empty() const { return triangles.empty(); }
};

/// What CGAL PMP says about a mesh (after merging duplicate vertices, as STL stores a soup).
struct MeshProperties {
  std::size_t vertices = 0, triangles = 0;
  std::size_t border_edges = 0;         // edges with one incident triangle
  bool closed = false;                  // watertight 2-manifold without border (CGAL::is_closed)
  bool outward = false;                 // closed and normals point outward
  bool self_intersecting = false;       // PMP::does_self_intersect
  double area_mm2 = 0.0;
  double volume_mm3 = 0.0;              // only meaningful when closed (else 0)
  Eigen::Vector3d centroid = Eigen::Vector3d::Zero();  // volume centroid if closed, else area centroid
  Eigen::Matrix3d principal_axes = Eigen::Matrix3d::Identity();  // columns, largest extent first
  Eigen::Vector3d extents_mm = Eigen::Vector3d::Zero();  // vertex extents along the principal axes
  double equivalent_diameter_mm = 0.0;  // diameter of the sphere of the same volume (closed only)
  std::string message;                  // why not closed etc.
};

/// Throws InvalidArgument on an empty mesh, out-of-range indices or non-finite vertices.
void validate(const Mesh& mesh, const std::string& what = "mesh");

/// Merges duplicate vertices, drops degenerate triangles, makes the orientation consistent
/// (PMP::orient_polygon_soup) and, if closed, outward (PMP::orient_to_bound_a_volume).
Mesh repair(const Mesh& mesh);

/// Repairs a copy and measures it. Principal axes are those of the enclosed volume's inertia when
/// closed (of the surface otherwise).
MeshProperties analyse(const Mesh& mesh);

/// p' = scale * (t * p).
Mesh transformed(const Mesh& mesh, const Eigen::Isometry3d& t, double scale = 1.0);

/// Reads any format assimp reads (STL, OBJ, PLY, glTF/GLB, ...); all meshes of the scene, node
/// transforms applied. Binary STL is read without assimp, to the same mesh. glTF is metres by its spec and is converted to mm; other files are taken as
/// mm. Throws FileError if unreadable or without triangles.
Mesh read_mesh(const std::string& path);

namespace detail {
/// read_mesh through assimp only (read_mesh reads binary STL itself): the reference its own
/// reader is checked against.
Mesh read_mesh_assimp(const std::string& path);
}  // namespace detail

/// Writes by extension: .stl (binary), .obj, .ply (binary) in mm; .gltf, .glb in metres (glTF 2.0
/// spec). Throws FileError on an
/// unknown extension or a write failure.
void write_mesh(const std::string& path, const Mesh& mesh);

}  // namespace mcscan::reconstruction
