#include <cmath>

#include "mcscan/core/error.h"
#include "mcscan/reconstruction/mesh.h"

namespace mcscan::reconstruction {

void validate(const Mesh& mesh, const std::string& what) {
  if (mesh.triangles.empty()) throw InvalidArgument(what, "has no triangles");
  for (std::size_t i = 0; i < mesh.vertices.size(); ++i)
    if (!mesh.vertices[i].allFinite())
      throw InvalidArgument(what, "vertex " + std::to_string(i) + " is not finite");
  const int n = int(mesh.vertices.size());
  for (std::size_t i = 0; i < mesh.triangles.size(); ++i)
    for (int k : mesh.triangles[i])
      if (k < 0 || k >= n)
        throw InvalidArgument(what, "triangle " + std::to_string(i) + " has vertex index " + std::to_string(k) +
                                        " outside [0, " + std::to_string(n) + ")");
}

Mesh transformed(const Mesh& mesh, const Eigen::Isometry3d& t, double scale) {
  Mesh out = mesh;
  for (auto& v : out.vertices) v = scale * (t * v);
  return out;
}

}  // namespace mcscan::reconstruction
