#pragma once
// Internals shared by the in-memory parser (sequence.cpp) and the streaming reader
// (sequence_reader.cpp): the header parse, and where and how a file stores its pixels.
#include <cstdint>
#include <string>
#include <string_view>

#include "mcscan/ultrasound/sequence.h"

namespace mcscan::ultrasound::detail {

/// Where the pixels of a sequence are, and how they are encoded; every size already checked
/// against the limits and against the bytes present.
struct DataLayout {
  int cv_type = 0;
  std::size_t elem_size = 1, frame_bytes = 0, n_frames = 0, total = 0;  // total = frame_bytes * n_frames
  bool compressed = false, msb = false;
  bool local = true;            // ElementDataFile = LOCAL: the pixels follow the header
  std::size_t data_offset = 0;  // LOCAL: offset of the pixels after the header
  std::string data_name;        // the file holding the pixels (the metafile itself when LOCAL)
  std::string data_prefix;      // "ElementDataFile <file>: " for messages about external data
  std::size_t data_len = 0;     // bytes of (compressed) pixel data to read
};

/// Offset just past the ElementDataFile line in `bytes`, or npos when the header goes on beyond them.
std::size_t header_end(std::string_view bytes);

/// Parses the header (up to ElementDataFile) of `bytes` and checks every size: frames get their
/// fields, no pixels. `total_size` is the size of the whole metafile (`bytes` may be its header
/// only); external data files are resolved against `data_dir` (empty: refused) and not read.
Sequence parse_metadata(std::string_view bytes, std::uint64_t total_size, const std::string& name,
                        const ReadOptions& opt, const std::string& data_dir, DataLayout& layout);

/// The name zlib messages give: "<metafile>" or "<metafile> (<data file>)".
std::string zlib_name(const std::string& name, const DataLayout& d);

void swap_bytes(unsigned char* p, std::size_t n, std::size_t elem_size);

}  // namespace mcscan::ultrasound::detail
