// MRML as Slicer writes it (Libs/MRML/Core: LinearTransform matrixTransformToParent row-major,
// ModelStorage coordinateSystem, Sequence + LinearTransformSequenceStorage, Volume +
// VolumeArchetypeStorage; references by node id).
#include "mcscan/io/slicer_scene.h"

#include <fmt/format.h>

#include <Eigen/Core>
#include <filesystem>
#include <map>
#include <set>

#include "mcscan/core/error.h"
#include "mcscan/io/atomic_file.h"

namespace fs = std::filesystem;

namespace mcscan::io {
namespace {

std::string xml(const std::string& s) {
  std::string o;
  for (char c : s) {
    switch (c) {
      case '&': o += "&amp;"; break;
      case '<': o += "&lt;"; break;
      case '>': o += "&gt;"; break;
      case '"': o += "&quot;"; break;
      default: o += c;
    }
  }
  return o;
}

// Slicer URL-encodes file names (vtkMRMLNode::URLEncodeString: %, space, ', ", <, >).
std::string url(const std::string& s) {
  std::string o;
  for (char c : s) {
    if (c == '%' || c == ' ' || c == '\'' || c == '"' || c == '<' || c == '>') o += fmt::format("%{:02X}", static_cast<unsigned char>(c));
    else o += c;
  }
  return o;
}

std::string matrix(const Eigen::Matrix4d& m) {
  std::string s;
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c) s += fmt::format("{}{:.17g}", s.empty() ? "" : " ", m(r, c));
  return s;
}

// A helper node (display, storage) hidden from Slicer's editors: <TAG id name hideFromEditors ATTRS>.
std::string hidden_node(const std::string& tag, const std::string& id, const std::string& name, const std::string& attributes) {
  return fmt::format(" <{0} id=\"{1}\" name=\"{2}\" hideFromEditors=\"true\" {3}></{0}>\n", tag, id, name, attributes);
}

// A node the user sees (transform, model, volume, sequence), under its parent transform `ref`.
std::string shown_node(const std::string& tag, const std::string& id, const std::string& name, const std::string& ref,
                       const std::string& attributes) {
  return fmt::format(" <{0} id=\"{1}\" name=\"{2}\" hideFromEditors=\"false\" selectable=\"true\" selected=\"false\"{3} {4}></{0}>\n",
                     tag, id, xml(name), ref, attributes);
}

// Slicer's display + storage + data node triple (models, volumes), numbered n.
std::string displayable_node(const std::string& kind, const std::string& data_class, int n, const std::string& name,
                             const std::string& ref, const std::string& display_attributes, const std::string& storage_tag,
                             const std::string& storage_attributes) {
  const std::string display = fmt::format("vtkMRML{}DisplayNode{}", data_class, n);
  const std::string storage = fmt::format("vtkMRML{}Node{}", storage_tag, n);
  return hidden_node(kind + "Display", display, kind + "Display", display_attributes) +
         hidden_node(storage_tag, storage, storage_tag, storage_attributes) +
         shown_node(kind, fmt::format("vtkMRML{}Node{}", data_class, n), name, ref,
                    "displayNodeRef=\"" + display + "\" storageNodeRef=\"" + storage + "\"");
}

}  // namespace

std::string to_mrml(const SlicerScene& sc) {
  std::map<std::string, std::string> tid;  // transform name -> node id
  std::set<std::string> names;
  auto unique = [&](const std::string& kind, const std::string& name) {
    if (name.empty()) throw InvalidArgument(kind, "a node without a name");
    if (!names.insert(name).second) throw InvalidArgument(kind, "name '" + name + "' is used twice");
  };
  for (std::size_t i = 0; i < sc.transforms.size(); ++i) {
    unique("transform", sc.transforms[i].name);
    tid[sc.transforms[i].name] = fmt::format("vtkMRMLLinearTransformNode{}", i + 1);
  }
  auto ref = [&](const std::string& node, const std::string& t) -> std::string {
    if (t.empty()) return "";
    const auto it = tid.find(t);
    if (it == tid.end()) throw InvalidArgument(node, "transform '" + t + "' is not in the scene");
    return " transformNodeRef=\"" + it->second + "\"";
  };
  std::string o = "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<MRML version=\"Slicer5.6.0\" userTags=\"\">\n";
  for (const auto& t : sc.transforms) {
    if (!t.to_parent.allFinite()) throw InvalidArgument(t.name, "non-finite matrix");
    o += shown_node("LinearTransform", tid[t.name], t.name, ref(t.name, t.parent), "matrixTransformToParent=\"" + matrix(t.to_parent) + "\"");
  }
  int n = 0;
  for (const auto& m : sc.models) {
    unique("model", m.name);
    o += displayable_node("Model", "Model", ++n, m.name, ref(m.name, m.transform),
                          fmt::format("color=\"{} {} {}\" opacity=\"{}\" visibility=\"{}\" visibility2D=\"true\" visibility3D=\"true\"",
                                      m.color[0], m.color[1], m.color[2], m.opacity, m.visible ? "true" : "false"),
                          "ModelStorage", "fileName=\"" + xml(url(m.file)) + "\" useCompression=\"1\" coordinateSystem=\"RAS\"");
  }
  n = 0;
  for (const auto& v : sc.volumes) {
    unique("volume", v.name);
    o += displayable_node("Volume", "ScalarVolume", ++n, v.name, ref(v.name, v.transform),
                          "autoWindowLevel=\"1\" colorNodeID=\"vtkMRMLColorTableNodeGrey\"", "VolumeArchetypeStorage",
                          "fileName=\"" + xml(url(v.file)) + "\" useCompression=\"1\"");
  }
  n = 0;
  for (const auto& s : sc.sweeps) {
    unique("sweep", s.name);
    const std::string storage = fmt::format("vtkMRMLLinearTransformSequenceStorageNode{}", ++n);
    o += hidden_node("LinearTransformSequenceStorage", storage, "SequenceStorage", "fileName=\"" + xml(url(s.file)) + "\"");
    o += shown_node("Sequence", fmt::format("vtkMRMLSequenceNode{}", n), s.name, ref(s.name, s.transform),
                    "storageNodeRef=\"" + storage + "\" indexName=\"time\" indexUnit=\"s\" indexType=\"numeric\" "
                    "numericIndexValueTolerance=\"0.001\"");
  }
  o += "</MRML>\n";
  return o;
}

void write_slicer_scene(const std::string& path, const SlicerScene& sc) {
  const fs::path dir = fs::path(path).parent_path();
  auto check = [&](const std::string& node, const std::string& file) {
    if (file.empty() || !fs::exists(dir / file)) throw FileError((dir / file).string(), "named by the scene's '" + node + "' but not found");
  };
  for (const auto& m : sc.models) check(m.name, m.file);
  for (const auto& v : sc.volumes) check(v.name, v.file);
  for (const auto& s : sc.sweeps) check(s.name, s.file);
  write_text_atomic(path, to_mrml(sc));
}

SlicerScene session_scene(const std::string& session_dir) {
  const fs::path d = session_dir;
  if (!fs::is_directory(d)) throw FileError(session_dir, "not a session folder");
  SlicerScene sc;
  // The camera frame C (mm) is the scene's frame; "Camera" is identity to Slicer's world, so a
  // registration of the camera to a patient/CT frame is set in one place.
  sc.transforms.push_back({"Camera", Eigen::Matrix4d::Identity(), ""});
  struct Known {
    const char* file;
    const char* name;
    std::array<double, 3> color;
    double opacity;
    bool visible;
  };
  const Known meshes[] = {{"tumour.stl", "tumour", {0.9, 0.3, 0.2}, 1.0, true},
                          {"ct_tumour.stl", "ct_tumour", {0.2, 0.8, 0.3}, 0.4, true},
                          {"tumour_loft.stl", "tumour_loft", {0.9, 0.6, 0.2}, 1.0, false},
                          {"tumour_wrap.stl", "tumour_wrap", {0.6, 0.4, 0.9}, 1.0, false}};
  for (const auto& k : meshes)
    if (fs::exists(d / k.file)) sc.models.push_back({k.name, k.file, k.color, k.opacity, k.visible, "Camera"});
  for (const char* s : {"scan", "stabilise"})
    for (const char* ext : {".igs.mhd", ".igs.mha"})
      if (fs::exists(d / (std::string(s) + ext))) sc.sweeps.push_back({std::string(s), std::string(s) + ext, 0, "Camera"});
  for (const auto& e : fs::directory_iterator(d)) {
    const std::string f = e.path().filename().string();
    const bool vol = f.rfind("vol", 0) == 0;
    const bool ext = f.size() > 4 && (f.substr(f.size() - 4) == ".mha" || f.substr(f.size() - 5) == ".nrrd");
    if (!vol || !ext) continue;
    // NRRD is written as RAS (the frame as is); a MetaImage is read by Slicer as LPS (x and y
    // negated), undone by "CameraLPS" so that the volume sits on the meshes.
    const bool mha = f.substr(f.size() - 4) == ".mha";
    if (mha && sc.transforms.size() == 1)
      sc.transforms.push_back({"CameraLPS", Eigen::Vector4d(-1, -1, 1, 1).asDiagonal().toDenseMatrix(), "Camera"});
    sc.volumes.push_back({e.path().stem().string(), f, mha ? "CameraLPS" : "Camera"});
  }
  if (sc.models.empty() && sc.sweeps.empty() && sc.volumes.empty())
    throw FileError(session_dir, "holds no mesh (tumour.stl...), sweep (scan.igs.mhd...) or volume (volume*.mha) for a scene");
  return sc;
}

}  // namespace mcscan::io
