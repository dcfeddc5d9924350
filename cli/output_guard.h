#pragma once
// Never overwrite by accident (docs/robustness.md): one call per command, before any work.
//   guard_outputs({o->sequence, o->truth}, {{"--out", o->out}, {"--overlay", o->overlay}});
// Files themselves are written atomically by the library (io/atomic_file.h), so a command that
// fails later leaves an existing output as it was.
#include <initializer_list>
#include <string>
#include <utility>
#include <vector>

namespace mcscan::cli {

using NamedOutput = std::pair<const char*, std::string>;  // option name, path ("" = not given)

/// Throws InvalidArgument naming the option when an output is the same file as an input (also
/// through a link or another spelling), two outputs are the same file, or a file output is an
/// existing folder. Empty paths are skipped.
void guard_outputs(const std::vector<std::string>& inputs, std::initializer_list<NamedOutput> outputs);

/// A folder output (a recording, a session): absent or empty -> created. Non-empty -> refused
/// unless `overwrite`, which clears it first, and only when it holds one of `markers` (the files
/// an mcscan output of this kind has, e.g. recording.yaml): an arbitrary folder is never cleared.
void prepare_output_folder(const char* option, const std::string& dir, bool overwrite,
                           std::initializer_list<const char*> markers);

/// A file written in place as it grows (an incremental .mhd + .raw): refused when it (or one of
/// `companions`) exists unless `overwrite`, which removes them first.
void refuse_existing_file(const char* option, const std::string& path, bool overwrite,
                          const std::vector<std::string>& companions = {});

}  // namespace mcscan::cli
