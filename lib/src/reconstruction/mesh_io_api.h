#pragma once
// The table of the mesh file module (libmcscan_mesh.so: mesh_io.cpp with assimp, 44k relocations
// and three libraries), loaded by mesh_io_module.cpp on the first mesh file read or written
// (mcscan/io/module.h), so that assimp costs nothing at start-up. Module and executable are built
// from the same sources with the same compiler: C++ types cross.
#include "mcscan/reconstruction/mesh.h"

namespace mcscan::reconstruction::detail {

struct MeshIoApi {
  Mesh (*read_mesh)(const std::string& path);
  void (*write_mesh)(const std::string& path, const Mesh& mesh);
};

inline constexpr const char* kMeshModule = "libmcscan_mesh.so";
inline constexpr const char* kMeshModuleEnv = "MCSCAN_MESH_MODULE";
inline constexpr const char* kMeshApiSymbol = "mcscan_mesh_api";

}  // namespace mcscan::reconstruction::detail
