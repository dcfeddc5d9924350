// OpenCV FileStorage files through yaml-cpp (YAML, and JSON as YAML's flow subset) and tinyxml2 (XML).
#include "opencv_storage.h"

#include <tinyxml2.h>
#include <yaml-cpp/yaml.h>

#include <algorithm>
#include <cctype>
#include <charconv>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <limits>
#include <sstream>

#include "mcscan/core/error.h"
#include "mcscan/core/file.h"

namespace mcscan::io::detail {
namespace {

constexpr int kMaxDepth = 16;                          // a calibration nests 2 levels (key, matrix)
constexpr std::uintmax_t kMaxBytes = 16u << 20;        // calibrations are a few KB
constexpr int kMaxMatrixSide = 64;                     // 3x3, 3x4, 4x4 matrices, distortion at most 1x14

[[noreturn]] void too_deep(const std::string& path) {
  throw FileError(path, "nests deeper than " + std::to_string(kMaxDepth) + " levels (a calibration is a map of matrices)");
}


// ---------------------------------------------------------------- YAML / JSON

StorageNode from_yaml(const YAML::Node& y, const std::string& path, int depth) {
  if (depth > kMaxDepth) too_deep(path);
  StorageNode n;
  if (y.IsMap()) {
    n.kind = StorageNode::Kind::Map;
    for (const auto& kv : y) {
      if (!kv.first.IsScalar()) throw FileError(path, "line " + std::to_string(kv.first.Mark().line + 1) + ": a key must be a name");
      n.fields.push_back({kv.first.Scalar(), from_yaml(kv.second, path, depth + 1)});
    }
  } else if (y.IsSequence()) {
    n.kind = StorageNode::Kind::Seq;
    for (const auto& item : y) n.items.push_back(from_yaml(item, path, depth + 1));
  } else if (y.IsScalar()) {
    n.scalar = y.Scalar();
  }  // null: an empty scalar
  return n;
}

// OpenCV writes the directive as "%YAML:1.0", which is not YAML: it must be the first line and
// alone; it is blanked (line numbers stay right) before yaml-cpp reads the text.
void drop_opencv_directive(std::string& text, const std::string& path) {
  std::size_t start = 0;
  while (start < text.size() && (text[start] == ' ' || text[start] == '\t' || text[start] == '\n' || text[start] == '\r')) ++start;
  if (text.compare(start, 5, "%YAML") != 0) return;
  std::size_t end = text.find('\n', start);
  if (end == std::string::npos) end = text.size();
  std::string line = text.substr(start, end - start);
  if (!line.empty() && line.back() == '\r') line.pop_back();
  const std::string v = line.substr(5);
  if (!(v.size() == 4 && (v[0] == ':' || v[0] == ' ') && v[1] == '1' && v[2] == '.' && std::isdigit(static_cast<unsigned char>(v[3]))))
    throw FileError(path, "expected the directive %YAML:1.0 alone on its line (got '" + line.substr(0, 40) + "')");
  std::fill(text.begin() + static_cast<std::ptrdiff_t>(start), text.begin() + static_cast<std::ptrdiff_t>(end), ' ');
}

StorageNode read_yaml(std::string text, const std::string& path) {
  drop_opencv_directive(text, path);
  YAML::Node root;
  try {
    root = YAML::Load(text);
  } catch (const YAML::Exception& e) {
    throw FileError(path, "not a valid YAML/JSON calibration: line " + std::to_string(e.mark.line + 1) + ", column " +
                              std::to_string(e.mark.column + 1) + ": " + e.msg);
  }
  if (!root.IsMap()) throw FileError(path, "expected a map of calibration entries at the root (M1: ..., D1: ..., ...)");
  return from_yaml(root, path, 0);
}

// ---------------------------------------------------------------- XML

// OpenCV's XML sequences are whitespace-separated text; strings are quoted.
std::vector<std::string> xml_tokens(const char* text) {
  std::vector<std::string> out;
  for (const char* p = text ? text : ""; *p;) {
    if (std::isspace(static_cast<unsigned char>(*p))) {
      ++p;
    } else if (*p == '"') {
      const char* q = p + 1;
      while (*q && *q != '"') ++q;
      out.emplace_back(p + 1, q);
      p = *q ? q + 1 : q;
    } else {
      const char* q = p;
      while (*q && !std::isspace(static_cast<unsigned char>(*q))) ++q;
      out.emplace_back(p, q);
      p = q;
    }
  }
  return out;
}

StorageNode from_xml(const tinyxml2::XMLElement* e, const std::string& path, int depth) {
  if (depth > kMaxDepth) too_deep(path);
  StorageNode n;
  if (const tinyxml2::XMLElement* child = e->FirstChildElement()) {
    const bool seq = std::string_view(child->Name()) == "_";
    n.kind = seq ? StorageNode::Kind::Seq : StorageNode::Kind::Map;
    for (; child; child = child->NextSiblingElement()) {
      if (seq) n.items.push_back(from_xml(child, path, depth + 1));
      else n.fields.push_back({child->Name(), from_xml(child, path, depth + 1)});
    }
    return n;
  }
  std::vector<std::string> tokens = xml_tokens(e->GetText());
  if (tokens.size() == 1) {
    n.scalar = std::move(tokens[0]);
  } else if (tokens.size() > 1) {
    n.kind = StorageNode::Kind::Seq;
    for (auto& t : tokens) n.items.push_back(StorageNode{StorageNode::Kind::Scalar, std::move(t), {}, {}});
  }
  return n;
}

StorageNode read_xml(const std::string& text, const std::string& path) {
  tinyxml2::XMLDocument doc;
  if (doc.Parse(text.data(), text.size()) != tinyxml2::XML_SUCCESS)
    throw FileError(path, "not a valid XML calibration: line " + std::to_string(doc.ErrorLineNum()) + ": " + doc.ErrorStr());
  const tinyxml2::XMLElement* root = doc.RootElement();
  if (!root || std::string_view(root->Name()) != "opencv_storage")
    throw FileError(path, std::string("expected OpenCV's root element <opencv_storage> (got <") + (root ? root->Name() : "") + ">)");
  StorageNode n = from_xml(root, path, 0);
  n.kind = StorageNode::Kind::Map;  // an empty <opencv_storage/> is an empty map
  n.items.clear();
  return n;
}

}  // namespace

const StorageNode* StorageNode::find(std::string_view key) const {
  if (kind != Kind::Map) return nullptr;
  for (const Field& f : fields)
    if (f.key == key) return &f.value;
  return nullptr;
}

StorageNode read_opencv_storage(const std::string& path) {
  const std::string text = read_file(path, "a calibration file", kMaxBytes);
  const auto first = std::find_if(text.begin(), text.end(), [](char c) { return !std::isspace(static_cast<unsigned char>(c)); });
  if (first != text.end() && *first == '<') return read_xml(text, path);
  return read_yaml(text, path);
}

bool storage_number(const StorageNode& n, double& value) {
  if (n.kind != StorageNode::Kind::Scalar || n.scalar.empty()) return false;
  std::string s = n.scalar;
  std::transform(s.begin(), s.end(), s.begin(), [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  if (s == ".nan" || s == ".inf" || s == "+.inf" || s == "-.inf") {  // YAML's spellings, as OpenCV writes them
    value = s == ".nan" ? std::numeric_limits<double>::quiet_NaN()
                        : (s[0] == '-' ? -1.0 : 1.0) * std::numeric_limits<double>::infinity();
    return true;
  }
  const char* b = s.data() + (s[0] == '+' ? 1 : 0);
  const char* e = s.data() + s.size();
  const auto r = std::from_chars(b, e, value);
  return r.ec == std::errc() && r.ptr == e;
}

bool storage_int(const StorageNode& n, int& value) {
  if (n.kind != StorageNode::Kind::Scalar || n.scalar.empty()) return false;
  const char* b = n.scalar.data() + (n.scalar[0] == '+' ? 1 : 0);
  const char* e = n.scalar.data() + n.scalar.size();
  const auto r = std::from_chars(b, e, value);
  return r.ec == std::errc() && r.ptr == e;
}

cv::Mat storage_matrix(const StorageNode& n, const std::string& path, const std::string& key) {
  auto fail = [&](const std::string& what) -> cv::Mat { throw FileError(path, "key '" + key + "': " + what); };
  const StorageNode* data = &n;
  int rows = 1, cols = 0;
  if (n.kind == StorageNode::Kind::Map) {  // !!opencv-matrix
    const StorageNode* r = n.find("rows");
    const StorageNode* c = n.find("cols");
    const std::string range = "must be an integer in 1.." + std::to_string(kMaxMatrixSide);
    if (!r || !storage_int(*r, rows) || rows < 1 || rows > kMaxMatrixSide) return fail("rows " + range);
    if (!c || !storage_int(*c, cols) || cols < 1 || cols > kMaxMatrixSide) return fail("cols " + range);
    if (const StorageNode* dt = n.find("dt")) {
      if (dt->kind != StorageNode::Kind::Scalar || dt->scalar.size() != 1 || std::string_view("ucwsifdh").find(dt->scalar[0]) == std::string_view::npos)
        return fail("dt must be one single-channel element type of OpenCV (u c w s i f d h; got '" + dt->scalar.substr(0, 8) + "')");
    }
    data = n.find("data");
    if (!data) return fail("missing 'data'");
  } else if (n.kind != StorageNode::Kind::Seq) {
    return fail("is not a matrix (expected an opencv-matrix {rows, cols, dt, data} or a list of numbers)");
  }
  const std::size_t count = data->kind == StorageNode::Kind::Seq ? data->items.size() : (data->scalar.empty() ? 0 : 1);
  if (n.kind == StorageNode::Kind::Seq) {
    if (count < 1 || count > std::size_t(kMaxMatrixSide)) return fail("a list of 1.." + std::to_string(kMaxMatrixSide) + " numbers");
    cols = static_cast<int>(count);
  }
  if (count != std::size_t(rows) * std::size_t(cols))
    return fail("data must hold rows x cols = " + std::to_string(rows * cols) + " numbers (got " + std::to_string(count) + ")");
  cv::Mat m(rows, cols, CV_64F);
  for (std::size_t i = 0; i < count; ++i) {
    const StorageNode& item = data->kind == StorageNode::Kind::Seq ? data->items[i] : *data;
    double v = 0;
    if (!storage_number(item, v)) return fail("data item " + std::to_string(i + 1) + " is not a number (got '" + item.scalar.substr(0, 20) + "')");
    m.at<double>(static_cast<int>(i / std::size_t(cols)), static_cast<int>(i % std::size_t(cols))) = v;
  }
  return m;
}

}  // namespace mcscan::io::detail
