// read_mesh / write_mesh: binary STL read here (stl_binary.h); everything else forwarded to the
// mesh file module (mesh_io_api.h), loaded on first use.
#include "mcscan/io/module.h"
#include "mesh_io_api.h"
#include "stl_binary.h"

namespace mcscan::reconstruction {

namespace {
const detail::MeshIoApi& mesh_module() {
  return *static_cast<const detail::MeshIoApi*>(
      io::load_module_entry(detail::kMeshModule, detail::kMeshModuleEnv, detail::kMeshApiSymbol));
}
}  // namespace

Mesh read_mesh(const std::string& path) {
  if (auto mesh = detail::read_binary_stl(path)) return std::move(*mesh);
  return mesh_module().read_mesh(path);
}
void write_mesh(const std::string& path, const Mesh& mesh) { mesh_module().write_mesh(path, mesh); }

namespace detail {
Mesh read_mesh_assimp(const std::string& path) { return mesh_module().read_mesh(path); }
}  // namespace detail

}  // namespace mcscan::reconstruction
