#pragma once
// Binary STL read by mcscan itself, so that the commonest mesh file (write_mesh's .stl) does not
// load the assimp module (libmcscan_mesh.so, ~27 ms of relocations; docs/performance.md).
#include <optional>
#include <string>

#include "mcscan/reconstruction/mesh.h"

namespace mcscan::reconstruction::detail {

/// The mesh of a binary STL file (.stl, 84 + 50 n bytes, n > 0 facets, finite vertices), the same
/// vertices in the same order and the same triangles as assimp's importer with
/// JoinIdenticalVertices gives (identical positions merged, first occurrence kept). nullopt for
/// anything else (ASCII STL, other formats, a size that does not match, non-finite or nearly
/// coincident vertices, which assimp may merge): read_mesh then asks assimp, and its errors.
std::optional<Mesh> read_binary_stl(const std::string& path);

}  // namespace mcscan::reconstruction::detail
