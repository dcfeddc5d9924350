#include "mcscan/io/yaml_fields.h"

#include <algorithm>

#include "mcscan/core/error.h"

namespace mcscan::io {

void YamlFields::check_keys(const YAML::Node& map, const std::vector<std::string>& keys, const std::string& where) const {
  for (const auto& kv : map) {
    const std::string k = kv.first.Scalar();
    if (std::find(keys.begin(), keys.end(), k) != keys.end()) continue;
    std::string valid;
    for (const auto& n : keys) valid += (valid.empty() ? "" : ", ") + n;
    throw FileError(path_, "unknown key '" + where + k + "' (valid: " + valid + ")");
  }
}

void YamlFields::wrong_type(const YAML::Node& value, const std::string& field, const std::string& expected) const {
  std::string got;
  switch (value.Type()) {
    case YAML::NodeType::Scalar: {
      got = value.Scalar();
      if (got.size() > 40) got = got.substr(0, 40) + "...";
      got = "'" + got + "'";
      break;
    }
    case YAML::NodeType::Sequence: got = "a list"; break;
    case YAML::NodeType::Map: got = "a map"; break;
    default: got = "nothing"; break;
  }
  throw FileError(path_, "key '" + field + "' must be " + expected + " (got " + got + ")");
}

void YamlFields::missing(const std::string& field) const { throw FileError(path_, "missing key '" + field + "'"); }

}  // namespace mcscan::io
