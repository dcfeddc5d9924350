// The Slicer scene: well-formed MRML whose references resolve, whose files exist beside it and
// whose transforms are the ones given (checked by parsing it back with tinyxml2).
#include <gtest/gtest.h>
#include <tinyxml2.h>

#include <fstream>
#include <map>
#include <set>
#include <sstream>

#include "mcscan/core/error.h"
#include "mcscan/io/slicer_scene.h"
#include "mcscan_test.h"

namespace mcscan::test {
namespace {

void touch(const std::filesystem::path& p, const std::string& text = "solid t\nendsolid t\n") {
  std::ofstream(p) << text;
}

Eigen::Matrix4d parse_matrix(const char* s) {
  std::istringstream in(s);
  Eigen::Matrix4d m;
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c) in >> m(r, c);
  EXPECT_FALSE(in.fail());
  return m;
}

std::string url_decode(const std::string& s) {
  std::string o;
  for (std::size_t i = 0; i < s.size(); ++i) {
    if (s[i] == '%' && i + 2 < s.size()) o += static_cast<char>(std::stoi(s.substr(i + 1, 2), nullptr, 16)), i += 2;
    else o += s[i];
  }
  return o;
}

TEST(SlicerScene, SessionSceneIsWellFormedNamesItsFilesAndPlacesThemConsistently) {
  TempDir d;
  touch(d / "tumour.stl");
  touch(d / "ct_tumour.stl");
  touch(d / "tumour_wrap.stl");
  touch(d / "scan.igs.mhd", "ObjectType = Image\n");
  touch(d / "stabilise.igs.mhd", "ObjectType = Image\n");
  touch(d / "volume.mha", "ObjectType = Image\n");
  touch(d / "vol 2.nrrd", "NRRD0004\n");
  touch(d / "notes.txt", "not in the scene");
  const io::SlicerScene sc = io::session_scene(d.path().string());
  const std::string path = (d / "scene.mrml").string();
  io::write_slicer_scene(path, sc);

  tinyxml2::XMLDocument doc;
  ASSERT_EQ(doc.LoadFile(path.c_str()), tinyxml2::XML_SUCCESS) << doc.ErrorStr();
  const tinyxml2::XMLElement* root = doc.FirstChildElement("MRML");
  ASSERT_NE(root, nullptr);
  std::map<std::string, const tinyxml2::XMLElement*> by_id;
  std::map<std::string, std::string> tag_of_name;
  for (auto* e = root->FirstChildElement(); e; e = e->NextSiblingElement()) {
    ASSERT_NE(e->Attribute("id"), nullptr) << e->Name();
    EXPECT_TRUE(by_id.emplace(e->Attribute("id"), e).second) << "duplicate id " << e->Attribute("id");
  }
  std::set<std::string> files;
  for (const auto& [id, e] : by_id) {
    for (const char* ref : {"transformNodeRef", "displayNodeRef", "storageNodeRef"})
      if (const char* r = e->Attribute(ref)) EXPECT_TRUE(by_id.count(r)) << id << " " << ref << "=" << r << " resolves to no node";
    if (const char* f = e->Attribute("fileName")) {
      const std::string file = url_decode(f);
      EXPECT_TRUE(std::filesystem::exists(d / file)) << id << " names " << file;
      files.insert(file);
    }
    if (!std::string(e->Name()).ends_with("Storage") && !std::string(e->Name()).ends_with("Display"))
      tag_of_name[e->Attribute("name")] = e->Name();
  }
  EXPECT_EQ(files, (std::set<std::string>{"tumour.stl", "ct_tumour.stl", "tumour_wrap.stl", "scan.igs.mhd", "stabilise.igs.mhd",
                                          "volume.mha", "vol 2.nrrd"}));
  EXPECT_EQ(tag_of_name["tumour"], "Model");
  EXPECT_EQ(tag_of_name["scan"], "Sequence");
  EXPECT_EQ(tag_of_name["volume"], "Volume");
  EXPECT_EQ(tag_of_name["Camera"], "LinearTransform");

  // Transforms: Camera identity at the root; CameraLPS = diag(-1,-1,1) under Camera; every model
  // and sweep under Camera, the MetaImage volume under CameraLPS, the NRRD (RAS) under Camera.
  std::map<std::string, std::string> id_of;
  for (const auto& [id, e] : by_id) id_of[e->Attribute("name")] = id;
  const auto* cam = by_id.at(id_of.at("Camera"));
  EXPECT_EQ(cam->Attribute("transformNodeRef"), nullptr);
  EXPECT_TRUE(parse_matrix(cam->Attribute("matrixTransformToParent")).isIdentity(0));
  const auto* lps = by_id.at(id_of.at("CameraLPS"));
  EXPECT_STREQ(lps->Attribute("transformNodeRef"), id_of.at("Camera").c_str());
  EXPECT_TRUE(parse_matrix(lps->Attribute("matrixTransformToParent")).isApprox(Eigen::Vector4d(-1, -1, 1, 1).asDiagonal().toDenseMatrix()));
  for (const char* n : {"tumour", "ct_tumour", "tumour_wrap", "scan", "stabilise", "vol 2"})
    EXPECT_STREQ(by_id.at(id_of.at(n))->Attribute("transformNodeRef"), id_of.at("Camera").c_str()) << n;
  EXPECT_STREQ(by_id.at(id_of.at("volume"))->Attribute("transformNodeRef"), id_of.at("CameraLPS").c_str());
  // Meshes are read as written (mm, no LPS flip); the alternative mesh starts hidden.
  for (const auto& [id, e] : by_id)
    if (std::string(e->Name()) == "ModelStorage") EXPECT_STREQ(e->Attribute("coordinateSystem"), "RAS");
  const auto* wrap = by_id.at(id_of.at("tumour_wrap"));
  EXPECT_STREQ(by_id.at(wrap->Attribute("displayNodeRef"))->Attribute("visibility"), "false");
}

TEST(SlicerScene, RefusesMissingFilesUnknownTransformsAndDuplicateNames) {
  TempDir d;
  io::SlicerScene sc;
  sc.transforms.push_back({"Camera", Eigen::Matrix4d::Identity(), ""});
  sc.models.push_back({"tumour", "tumour.stl", {1, 0, 0}, 1.0, true, "Camera"});
  EXPECT_THROW(io::write_slicer_scene((d / "s.mrml").string(), sc), FileError);
  EXPECT_FALSE(std::filesystem::exists(d / "s.mrml"));
  sc.models[0].transform = "Patient";
  EXPECT_THROW(io::to_mrml(sc), InvalidArgument);
  sc.models[0].transform = "Camera";
  sc.models.push_back(sc.models[0]);
  EXPECT_THROW(io::to_mrml(sc), InvalidArgument);
  EXPECT_THROW(io::session_scene(d.path().string()), FileError);  // nothing to show
}

}  // namespace
}  // namespace mcscan::test
