// libFuzzer target: mesh files through the mesh readers (assimp's, and for .stl mcscan's binary STL
// reader, which read_mesh tries first): the first byte picks the extension (.stl, .obj, .ply), the
// rest is the file.
#include "fuzz_support.h"
#include "mcscan/core/error.h"
#include "mcscan/reconstruction/mesh.h"
#include "../lib/src/reconstruction/stl_binary.h"

namespace fz = mcscan::fuzz;

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  fz::quiet();
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (size < 1) return 0;
  static const char* kExt[] = {"m.stl", "m.obj", "m.ply"};
  const auto text = fz::as_view(data + 1, size - 1);
  if (data[0] % 3 == 1 && text.find("mtllib") != std::string_view::npos) return 0;  // no side files
  auto check = [](const mcscan::reconstruction::Mesh& m) {
    for (const auto& t : m.triangles)
      for (int k : t)
        if (k < 0 || static_cast<std::size_t>(k) >= m.vertices.size()) __builtin_trap();
  };
  const std::string path = fz::write_file(kExt[data[0] % 3], text);
  if (const auto m = mcscan::reconstruction::detail::read_binary_stl(path)) check(*m);  // nullopt: not ours
  try {
    check(mcscan::reconstruction::read_mesh(path));
  } catch (const mcscan::Error&) {
  }
  return 0;
}
