// Mesh files through assimp: any format it imports; export by extension.
#include <assimp/Exporter.hpp>
#include <assimp/Importer.hpp>
#include <assimp/config.h>
#include <assimp/postprocess.h>
#include <assimp/scene.h>

#include <algorithm>
#include <cctype>
#include <filesystem>
#include <map>

#include "mcscan/core/error.h"
#include "mcscan/io/atomic_file.h"
#include "mcscan/reconstruction/mesh.h"

namespace mcscan::reconstruction {
namespace {

std::string lower_extension(const std::string& path) {
  std::string ext = std::filesystem::path(path).extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return char(std::tolower(c)); });
  return ext;
}

}  // namespace

Mesh read_mesh(const std::string& path) {
  if (!std::filesystem::is_regular_file(path)) throw FileError(path, "no such file");
  Assimp::Importer importer;
  importer.SetPropertyInteger(AI_CONFIG_PP_RVC_FLAGS, aiComponent_NORMALS | aiComponent_TEXCOORDS |
                                                          aiComponent_COLORS | aiComponent_MATERIALS);
  const aiScene* scene = importer.ReadFile(
      path, aiProcess_RemoveComponent | aiProcess_Triangulate | aiProcess_JoinIdenticalVertices |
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
  for (const auto& v : mesh.vertices)
    if (!v.allFinite()) throw FileError(path, "non-finite vertex coordinates");
  return mesh;
}

void write_mesh(const std::string& path, const Mesh& mesh) {
  static const std::map<std::string, std::string> kFormats{
      {".stl", "stlb"}, {".obj", "obj"}, {".ply", "plyb"}, {".gltf", "gltf2"}, {".glb", "glb2"}};
  const std::string ext = lower_extension(path);
  const auto it = kFormats.find(ext);
  if (it == kFormats.end())
    throw FileError(path, "unknown mesh extension '" + ext + "' (use .stl, .obj, .ply, .gltf or .glb)");
  validate(mesh, path);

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
  for (unsigned i = 0; i < m->mNumVertices; ++i) {
    const auto& v = mesh.vertices[i];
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
  for (const auto& e : fs::directory_iterator(tmp_dir))
    if (e.path().filename() != final_path.filename())
      io::commit_temporary(e.path().string(), (final_path.parent_path() / e.path().filename()).string());
  io::commit_temporary(tmp_main.string(), path);
}

}  // namespace mcscan::reconstruction
