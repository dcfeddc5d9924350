// Mesh files through assimp: any format it imports; export by extension. The module
// libmcscan_mesh.so (its table at the end; mesh_io_module.cpp forwards read_mesh / write_mesh
// to it on first use, so that assimp costs nothing at start-up).
#include <assimp/Exporter.hpp>
#include <assimp/Importer.hpp>
#include <assimp/config.h>
#include <assimp/postprocess.h>
#include <assimp/scene.h>

#include <algorithm>
#include <cctype>
#include <cstdint>
#include <cstdlib>
#include <filesystem>
#include <cstring>
#include <fstream>
#include <iterator>
#include <map>
#include <nlohmann/json.hpp>
#include <set>
#include <sstream>

#include "mcscan/core/error.h"
#include "mcscan/io/atomic_file.h"
#include "mcscan/reconstruction/mesh.h"
#include "mesh_io_api.h"

namespace mcscan::reconstruction {
namespace {

std::string lower_extension(const std::string& path) {
  std::string ext = std::filesystem::path(path).extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return char(std::tolower(c)); });
  return ext;
}

// glTF 2.0 fixes its unit to the metre (spec 3.1 "Coordinate system and units"); mcscan is in mm.
bool is_gltf(const std::string& ext) { return ext == ".gltf" || ext == ".glb"; }

// Names of the extensions an "extensions" object anywhere in the document actually uses.
void used_extensions(const nlohmann::json& j, std::set<std::string>& out) {
  if (j.is_object()) {
    for (const auto& [k, v] : j.items()) {
      if (k == "extensions" && v.is_object())
        for (const auto& [name, unused] : v.items()) out.insert(name);
      used_extensions(v, out);
    }
  } else if (j.is_array()) {
    for (const auto& v : j) used_extensions(v, out);
  }
}

// assimp 5.2 always declares FB_ngon_encoding (and KHR_materials_volume) in extensionsUsed, which
// VTK's glTF reader warns about; keep only the extensions the file uses (none for our meshes).
void strip_unused_extensions(nlohmann::json& doc) {
  std::set<std::string> used;
  used_extensions(doc, used);
  for (const char* key : {"extensionsUsed", "extensionsRequired"}) {
    if (!doc.contains(key)) continue;
    nlohmann::json kept = nlohmann::json::array();
    for (const auto& name : doc[key])
      if (name.is_string() && used.count(name.get<std::string>())) kept.push_back(name);
    if (kept.empty()) doc.erase(key);
    else doc[key] = kept;
  }
}

std::string slurp(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw FileError(path, "cannot read back the exported file");
  return std::string((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
}

void clean_gltf(const std::string& path, bool binary) {
  std::string bytes = slurp(path);
  auto u32 = [&](std::size_t at) {
    std::uint32_t v = 0;
    std::memcpy(&v, bytes.data() + at, 4);
    return v;
  };
  std::string json_text = bytes, rest;
  if (binary) {  // header (magic, version, length), chunk 0 = JSON, then the BIN chunk
    if (bytes.size() < 20 || bytes.compare(0, 4, "glTF") != 0 || u32(16) != 0x4E4F534A)
      throw FileError(path, "assimp wrote an unexpected GLB layout");
    const std::uint32_t json_len = u32(12);
    json_text = bytes.substr(20, json_len);
    rest = bytes.substr(20 + json_len);
  }
  nlohmann::json doc = nlohmann::json::parse(json_text);
  strip_unused_extensions(doc);
  std::string out = doc.dump(binary ? -1 : 4);
  if (!binary) return io::write_text_atomic(path, out + "\n");
  while (out.size() % 4) out += ' ';  // chunks are 4-byte aligned, JSON padded with spaces
  std::string glb = bytes.substr(0, 12);
  const std::uint32_t json_len = std::uint32_t(out.size()), json_type = 0x4E4F534A;
  const std::uint32_t total = std::uint32_t(12 + 8 + out.size() + rest.size());
  std::memcpy(glb.data() + 8, &total, 4);
  glb.append(reinterpret_cast<const char*>(&json_len), 4).append(reinterpret_cast<const char*>(&json_type), 4);
  glb += out;
  glb += rest;
  io::write_text_atomic(path, glb);
}

// A PLY file's header and size, checked before assimp sees it: assimp 5.2's PLY reader loops
// forever on a header without end_header and makes faces without indices from a file cut short
// (fuzz_mesh findings). Binary: the data must hold at least the declared elements' fixed bytes;
// ASCII: at least one line per declared element.
void check_ply(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::string line;
  auto next = [&] {
    if (!std::getline(in, line)) return false;
    if (!line.empty() && line.back() == '\r') line.pop_back();
    return true;
  };
  // assimp's PLY reader takes a file named .ply, or one that starts with "ply", as PLY.
  std::string magic(3, '\0');
  in.read(magic.data(), 3);
  in.clear();
  in.seekg(0);
  if (magic != "ply" && lower_extension(path) != ".ply") return;
  if (!next() || line != "ply") throw FileError(path, "not a PLY file: the first line must be 'ply'");
  auto type_size = [&](const std::string& t, int n) -> std::uint64_t {
    static const std::map<std::string, int> kSizes{{"char", 1},   {"int8", 1},    {"uchar", 1},  {"uint8", 1},   {"short", 2},
                                                   {"int16", 2},  {"ushort", 2},  {"uint16", 2}, {"int", 4},     {"int32", 4},
                                                   {"uint", 4},   {"uint32", 4},  {"float", 4},  {"float32", 4}, {"double", 8},
                                                   {"float64", 8}};
    const auto it = kSizes.find(t);
    if (it == kSizes.end()) throw FileError(path, "PLY header line " + std::to_string(n) + ": unknown property type '" + t + "'");
    return std::uint64_t(it->second);
  };
  bool binary = false, ended = false;
  std::uint64_t elements = 0, min_bytes = 0, element_count = 0, element_bytes = 0;
  for (int n = 2; n <= 10000 && next(); ++n) {
    std::istringstream words(line);
    std::string key;
    words >> key;
    if (key == "end_header") {
      ended = true;
      break;
    }
    if (key == "comment" || key == "obj_info" || key.empty()) continue;
    if (key == "format") {
      std::string f;
      words >> f;
      if (f != "ascii" && f != "binary_little_endian" && f != "binary_big_endian")
        throw FileError(path, "PLY header line " + std::to_string(n) + ": unknown format '" + f + "'");
      binary = f != "ascii";
    } else if (key == "element") {
      std::string name, count_text;
      words >> name >> count_text;
      char* end = nullptr;
      const unsigned long long count = std::strtoull(count_text.c_str(), &end, 10);
      if (count_text.empty() || *end || count_text[0] == '-' || count > (1ull << 40))
        throw FileError(path, "PLY header line " + std::to_string(n) + ": element '" + name + "' has no valid count ('" + count_text + "')");
      min_bytes += element_count * element_bytes;
      element_count = count, element_bytes = 0;
      elements += count;
    } else if (key == "property") {
      std::string t;
      words >> t;
      if (t == "list") {
        std::string count_type;
        words >> count_type;
        element_bytes += type_size(count_type, n);
      } else {
        element_bytes += type_size(t, n);
      }
    } else {
      throw FileError(path, "PLY header line " + std::to_string(n) + ": unknown keyword '" + key.substr(0, 40) + "'");
    }
  }
  if (!ended) throw FileError(path, "the PLY header has no end_header line (truncated or not a PLY file)");
  min_bytes += element_count * element_bytes;
  if (binary) {
    const std::uint64_t data = std::filesystem::file_size(path) - std::uint64_t(in.tellg());
    if (data < min_bytes)
      throw FileError(path, "truncated: the PLY header declares " + std::to_string(elements) + " elements, at least " +
                                std::to_string(min_bytes) + " bytes of data; the file has " + std::to_string(data));
  } else {
    std::uint64_t lines = 0;
    while (lines < elements && next())
      if (line.find_first_not_of(" \t") != std::string::npos) ++lines;
    if (lines < elements)
      throw FileError(path, "truncated: the PLY header declares " + std::to_string(elements) + " elements (one a line); the file has " +
                                std::to_string(lines));
  }
}

// Every face of every mesh has indices, each naming a vertex of its mesh.
void check_faces(const std::string& path, const aiScene& scene) {
  for (unsigned mi = 0; mi < scene.mNumMeshes; ++mi) {
    const aiMesh* m = scene.mMeshes[mi];
    if (!m) throw FileError(path, "mesh " + std::to_string(mi) + " is missing");
    if (m->mNumFaces > 0 && !m->mFaces) throw FileError(path, "mesh " + std::to_string(mi) + " has no face data");
    for (unsigned f = 0; f < m->mNumFaces; ++f) {
      const aiFace& face = m->mFaces[f];
      if (face.mNumIndices == 0 || !face.mIndices)
        throw FileError(path, "face " + std::to_string(f) + " of mesh " + std::to_string(mi) +
                                  " has no vertex indices (the file is truncated or inconsistent)");
      for (unsigned k = 0; k < face.mNumIndices; ++k)
        if (face.mIndices[k] >= m->mNumVertices)
          throw FileError(path, "face " + std::to_string(f) + " names vertex " + std::to_string(face.mIndices[k]) +
                                    " of " + std::to_string(m->mNumVertices));
    }
  }
}

}  // namespace

Mesh read_mesh(const std::string& path) {
  if (!std::filesystem::is_regular_file(path)) throw FileError(path, "no such file");
  check_ply(path);
  Assimp::Importer importer;
  importer.SetPropertyInteger(AI_CONFIG_PP_RVC_FLAGS, aiComponent_NORMALS | aiComponent_TEXCOORDS |
                                                          aiComponent_COLORS | aiComponent_MATERIALS);
  // Imported with validation only; the post-processing runs after our own check of the faces.
  // assimp's loaders can produce faces without indices (a PLY cut short declares 3851 faces and
  // gets 3851 empty ones) that its ValidateDataStructure accepts and whose Triangulate then
  // aborts the process with an ai_assert (fuzz_mesh finding): such a file is a FileError here.
  const aiScene* scene = importer.ReadFile(path, aiProcess_ValidateDataStructure);
  if (scene) check_faces(path, *scene);
  if (scene)
    scene = importer.ApplyPostProcessing(aiProcess_RemoveComponent | aiProcess_Triangulate | aiProcess_JoinIdenticalVertices |
                                         aiProcess_PreTransformVertices | aiProcess_SortByPType);
  if (!scene) throw FileError(path, std::string("assimp cannot read it: ") + importer.GetErrorString());
  Mesh mesh;
  for (unsigned mi = 0; mi < scene->mNumMeshes; ++mi) {
    const aiMesh* m = scene->mMeshes[mi];
    const int base = int(mesh.vertices.size());
    for (unsigned i = 0; i < m->mNumVertices; ++i)
      mesh.vertices.emplace_back(m->mVertices[i].x, m->mVertices[i].y, m->mVertices[i].z);
    for (unsigned f = 0; f < m->mNumFaces; ++f) {
      const aiFace& face = m->mFaces[f];
      if (face.mNumIndices != 3) continue;  // points and lines
      mesh.triangles.push_back({base + int(face.mIndices[0]), base + int(face.mIndices[1]), base + int(face.mIndices[2])});
    }
  }
  if (mesh.triangles.empty()) throw FileError(path, "the file has no triangles");
  if (is_gltf(lower_extension(path)))
    for (auto& v : mesh.vertices) v *= 1000.0;  // metres -> mm
  for (const auto& v : mesh.vertices)
    if (!v.allFinite()) throw FileError(path, "non-finite vertex coordinates");
  return mesh;
}

namespace {

/// assimp's binary PLY reader skips whitespace after end_header, so a first vertex whose x begins
/// (little-endian float) with a whitespace byte is misread ("mIndices ... out of range"): start the
/// vertex list with a vertex that does not.
void order_for_binary_ply(Mesh& mesh) {
  auto starts_with_space = [](double x) {
    const float f = float(x);
    unsigned char b[sizeof f];
    std::memcpy(b, &f, sizeof f);
    return b[0] == ' ' || (b[0] >= '\t' && b[0] <= '\r');
  };
  if (mesh.vertices.empty() || !starts_with_space(mesh.vertices[0].x())) return;
  for (std::size_t i = 1; i < mesh.vertices.size(); ++i)
    if (!starts_with_space(mesh.vertices[i].x())) {
      std::swap(mesh.vertices[0], mesh.vertices[i]);
      for (auto& t : mesh.triangles)
        for (int& k : t) k = k == 0 ? int(i) : k == int(i) ? 0 : k;
      return;
    }
}

}  // namespace

void write_mesh(const std::string& path, const Mesh& mesh_in) {
  static const std::map<std::string, std::string> kFormats{
      {".stl", "stlb"}, {".obj", "obj"}, {".ply", "plyb"}, {".gltf", "gltf2"}, {".glb", "glb2"}};
  const std::string ext = lower_extension(path);
  const auto it = kFormats.find(ext);
  if (it == kFormats.end())
    throw FileError(path, "unknown mesh extension '" + ext + "' (use .stl, .obj, .ply, .gltf or .glb)");
  validate(mesh_in, path);
  Mesh mesh = mesh_in;
  if (ext == ".ply") order_for_binary_ply(mesh);

  // Per-vertex normals (area weighted) so that STL face normals and glTF shading are right.
  std::vector<Eigen::Vector3d> normals(mesh.vertices.size(), Eigen::Vector3d::Zero());
  for (const auto& t : mesh.triangles) {
    const Eigen::Vector3d n = (mesh.vertices[t[1]] - mesh.vertices[t[0]]).cross(mesh.vertices[t[2]] - mesh.vertices[t[0]]);
    for (int k : t) normals[k] += n;
  }

  aiScene scene;  // owns and frees everything below
  scene.mRootNode = new aiNode();
  scene.mRootNode->mName = "tumour";
  scene.mMaterials = new aiMaterial*[1]{new aiMaterial()};
  scene.mNumMaterials = 1;
  auto* m = new aiMesh();
  scene.mMeshes = new aiMesh*[1]{m};
  scene.mNumMeshes = 1;
  scene.mRootNode->mMeshes = new unsigned[1]{0};
  scene.mRootNode->mNumMeshes = 1;
  m->mName = "tumour";
  m->mMaterialIndex = 0;
  m->mPrimitiveTypes = aiPrimitiveType_TRIANGLE;
  m->mNumVertices = unsigned(mesh.vertices.size());
  m->mVertices = new aiVector3D[m->mNumVertices];
  m->mNormals = new aiVector3D[m->mNumVertices];
  const double scale = is_gltf(ext) ? 1e-3 : 1.0;  // glTF in metres, STL/OBJ/PLY in mm
  for (unsigned i = 0; i < m->mNumVertices; ++i) {
    const Eigen::Vector3d v = mesh.vertices[i] * scale;
    m->mVertices[i] = aiVector3D(ai_real(v.x()), ai_real(v.y()), ai_real(v.z()));
    const Eigen::Vector3d n = normals[i].norm() > 0 ? normals[i].normalized() : Eigen::Vector3d::UnitZ();
    m->mNormals[i] = aiVector3D(ai_real(n.x()), ai_real(n.y()), ai_real(n.z()));
  }
  m->mNumFaces = unsigned(mesh.triangles.size());
  m->mFaces = new aiFace[m->mNumFaces];
  for (unsigned f = 0; f < m->mNumFaces; ++f) {
    m->mFaces[f].mNumIndices = 3;
    m->mFaces[f].mIndices = new unsigned[3];
    for (int k = 0; k < 3; ++k) m->mFaces[f].mIndices[k] = unsigned(mesh.triangles[f][k]);
  }

  // Exported into a temporary folder beside `path` under the final file names (a .gltf's buffer
  // and an .obj's .mtl keep their references), then renamed into place, the main file last: a
  // failed or killed export never leaves a half mesh under `path` nor replaces an existing one.
  namespace fs = std::filesystem;
  const fs::path final_path(path);
  const fs::path tmp_dir = io::temporary_path_for(path);
  std::error_code ec;
  fs::create_directories(tmp_dir, ec);
  if (ec) throw FileError(path, "cannot create a temporary folder beside it: " + ec.message());
  struct Cleanup {
    fs::path dir;
    ~Cleanup() {
      std::error_code e;
      fs::remove_all(dir, e);
    }
  } cleanup{tmp_dir};
  const fs::path tmp_main = tmp_dir / final_path.filename();
  Assimp::Exporter exporter;
  if (exporter.Export(&scene, it->second, tmp_main.string()) != aiReturn_SUCCESS)
    throw FileError(path, std::string("assimp cannot write it: ") + exporter.GetErrorString());
  if (is_gltf(ext)) clean_gltf(tmp_main.string(), ext == ".glb");
  for (const auto& e : fs::directory_iterator(tmp_dir))
    if (e.path().filename() != final_path.filename())
      io::commit_temporary(e.path().string(), (final_path.parent_path() / e.path().filename()).string());
  io::commit_temporary(tmp_main.string(), path);
}

}  // namespace mcscan::reconstruction

// The module's entry (hidden visibility for everything else).
extern "C" __attribute__((visibility("default"))) const void* mcscan_mesh_api() {
  static const mcscan::reconstruction::detail::MeshIoApi api{&mcscan::reconstruction::read_mesh,
                                                             &mcscan::reconstruction::write_mesh};
  return &api;
}
