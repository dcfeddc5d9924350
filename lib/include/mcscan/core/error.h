#pragma once
// Error tiers (DEVELOPERS.md):
//  1. options structs validate themselves: `validate()` throws InvalidArgument naming the field;
//  2. violated invariants and unreadable input throw a typed exception below;
//  3. expected failures (no convergence, marker not found) are returned in result structs.
#include <stdexcept>
#include <string>

namespace mcscan {

/// Base of every exception mcscan throws on purpose.
class Error : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

/// A parameter or option value is out of its valid range. The message names the field.
class InvalidArgument : public Error {
 public:
  InvalidArgument(const std::string& field, const std::string& what)
      : Error(field + ": " + what), field_(field) {}
  const std::string& field() const { return field_; }

 private:
  std::string field_;
};

/// A file is missing, unreadable or malformed. The message names the file (and field, if any).
class FileError : public Error {
 public:
  FileError(const std::string& path, const std::string& what)
      : Error(path + ": " + what), path_(path) {}
  const std::string& path() const { return path_; }

 private:
  std::string path_;
};

/// An internal invariant was violated (a bug or corrupted state), never a user mistake.
class InvariantError : public Error {
 public:
  using Error::Error;
};

}  // namespace mcscan
