#pragma once
// Crash-consistent output: a file is written to a temporary name beside it, flushed, checked and
// renamed over the final name, so a reader never sees a half-written file and a failed write never
// replaces an existing one.
#include <string>

namespace mcscan::io {

/// Writes `text` to `path` atomically. Throws FileError naming the path on any write error
/// (including a full disk).
void write_text_atomic(const std::string& path, const std::string& text);

/// A temporary name beside `path` (same folder, so the rename is atomic), unique per process and call.
std::string temporary_path_for(const std::string& path);

/// Renames `tmp` over `path`. Throws FileError naming `path` on failure (and removes `tmp`).
void commit_temporary(const std::string& tmp, const std::string& path);

}  // namespace mcscan::io
