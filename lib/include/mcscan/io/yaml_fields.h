// Typed fields of a YAML map, read with one error path: FileError(file, "key 'FIELD' must be
// <what> (got '<value>')") and "unknown key 'FIELD' (valid: ...)". Serves the session YAML, the
// probe YAML, the hand-eye calibration, the recording manifest and its ground truth.
#pragma once

#include <yaml-cpp/yaml.h>

#include <cstdint>
#include <string>
#include <type_traits>
#include <vector>

namespace mcscan::io {

/// The fields of the YAML file `path`; `where` prefixes a nested key in messages ("safety.").
class YamlFields {
 public:
  explicit YamlFields(std::string path) : path_(std::move(path)) {}
  const std::string& path() const { return path_; }

  /// Throws FileError(path, "unknown key 'WHERE+k' (valid: a, b, ...)") for a key of `map` not in `keys`.
  void check_keys(const YAML::Node& map, const std::vector<std::string>& keys, const std::string& where = "") const;

  /// value = map[key] when the key is there (returns whether it was); a value of another type
  /// throws FileError(path, "key 'WHERE+key' must be a number (got 'abc')").
  template <class T>
  bool get(const YAML::Node& map, const std::string& key, T& value, const std::string& where = "") const {
    const YAML::Node n = map[key];
    if (!n) return false;
    try {
      value = n.as<T>();
    } catch (const YAML::Exception&) {
      wrong_type(n, where + key, expected<T>());
    }
    return true;
  }

  /// map[key], which must be there: FileError(path, "missing key 'WHERE+key'") otherwise.
  template <class T>
  T required(const YAML::Node& map, const std::string& key, const std::string& where = "") const {
    T value{};
    if (!get(map, key, value, where)) missing(where + key);
    return value;
  }

  /// FileError(path, "key 'FIELD' must be EXPECTED (got ...)").
  [[noreturn]] void wrong_type(const YAML::Node& value, const std::string& field, const std::string& expected) const;
  /// FileError(path, "missing key 'FIELD'").
  [[noreturn]] void missing(const std::string& field) const;

 private:
  template <class T>
  static const char* expected() {
    if constexpr (std::is_same_v<T, bool>) return "true or false";
    else if constexpr (std::is_same_v<T, std::uint64_t>) return "a whole number >= 0";
    else if constexpr (std::is_integral_v<T>) return "an integer";
    else if constexpr (std::is_floating_point_v<T>) return "a number";
    else if constexpr (std::is_same_v<T, std::string>) return "a string";
    else if constexpr (std::is_same_v<T, std::vector<double>>) return "a list of numbers";
    else if constexpr (std::is_same_v<T, std::vector<std::vector<double>>>) return "a list of rows of numbers";
    else return "a value of another type";
  }
  std::string path_;
};

}  // namespace mcscan::io
