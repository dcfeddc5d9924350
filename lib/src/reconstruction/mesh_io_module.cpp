// read_mesh / write_mesh: forwarded to the mesh file module (mesh_io_api.h), loaded on first use.
#include "mcscan/io/module.h"
#include "mesh_io_api.h"

namespace mcscan::reconstruction {

namespace {
const detail::MeshIoApi& mesh_module() {
  return *static_cast<const detail::MeshIoApi*>(
      io::load_module_entry(detail::kMeshModule, detail::kMeshModuleEnv, detail::kMeshApiSymbol));
}
}  // namespace

Mesh read_mesh(const std::string& path) { return mesh_module().read_mesh(path); }
void write_mesh(const std::string& path, const Mesh& mesh) { mesh_module().write_mesh(path, mesh); }

}  // namespace mcscan::reconstruction
