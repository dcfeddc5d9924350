// Parallel zlib (ultrasound/deflate.h) on the pixels of a real PLUS sequence: one ordinary zlib
// stream that zlib's own inflater reads back, the same bytes for any thread count, and about the
// size one single-threaded stream has.
#include <zlib.h>

#include <cstring>

#include "mcscan/core/error.h"
#include "mcscan/ultrasound/deflate.h"
#include "mcscan/ultrasound/sequence.h"
#include "mcscan_test.h"

namespace mcscan::ultrasound {
namespace {

// The B-mode pixels of PLUS's SpinePhantomFreehand sample (real tracked ultrasound).
std::string real_pixels() {
  const Sequence seq = read_sequence(test::shared("data/plus/SpinePhantomFreehand.igs.mha").string());
  std::string px;
  for (const auto& f : seq.frames) {
    const cv::Mat m = f.image.isContinuous() ? f.image : f.image.clone();
    px.append(reinterpret_cast<const char*>(m.data), m.total() * m.elemSize());
  }
  return px;
}

std::string inflate_all(const std::string& z, std::size_t size) {
  std::string out(size, '\0');
  uLongf n = static_cast<uLongf>(size);
  EXPECT_EQ(uncompress(reinterpret_cast<Bytef*>(out.data()), &n, reinterpret_cast<const Bytef*>(z.data()),
                       static_cast<uLong>(z.size())),
            Z_OK);
  EXPECT_EQ(n, size);
  return out;
}

const unsigned char* bytes(const std::string& s) { return reinterpret_cast<const unsigned char*>(s.data()); }

TEST(Deflate, RealPixelsRoundTripThroughZlibWithTheSameBytesForAnyThreadCount) {
  const std::string px = real_pixels();
  ASSERT_GT(px.size(), 4u << 20);  // several blocks
  DeflateOptions o;
  o.threads = 1;
  const std::string one = deflate_parallel(bytes(px), px.size(), o);
  EXPECT_EQ(inflate_all(one, px.size()), px);
  for (int t : {2, 3, 8}) {
    o.threads = t;
    EXPECT_EQ(deflate_parallel(bytes(px), px.size(), o), one) << t << " threads";
  }
  // Within 1 % of one zlib stream of the same level (the blocks see the 32 KiB before them).
  uLongf single = compressBound(static_cast<uLong>(px.size()));
  std::string ref(single, '\0');
  ASSERT_EQ(compress2(reinterpret_cast<Bytef*>(ref.data()), &single, bytes(px), static_cast<uLong>(px.size()), 1), Z_OK);
  EXPECT_LT(static_cast<double>(one.size()), 1.01 * static_cast<double>(single));
  EXPECT_LT(one.size(), px.size());
}

TEST(Deflate, EdgeSizesAreOrdinaryStreams) {
  const std::string px = real_pixels();
  DeflateOptions o;
  o.block_bytes = 64u << 10;
  for (std::size_t n : {std::size_t{0}, std::size_t{1}, o.block_bytes - 1, o.block_bytes, 3 * o.block_bytes, 3 * o.block_bytes + 17}) {
    const std::string in = px.substr(0, n);
    o.threads = 2;
    const std::string z = deflate_parallel(bytes(in), in.size(), o);
    EXPECT_EQ(inflate_all(z, in.size()), in) << n << " bytes";
    o.threads = 1;
    EXPECT_EQ(deflate_parallel(bytes(in), in.size(), o), z) << n << " bytes";
  }
  o.level = 9;  // the header's FLEVEL follows the level; zlib checks FCHECK
  EXPECT_EQ(inflate_all(deflate_parallel(bytes(px), 200000, o), 200000), px.substr(0, 200000));
}

TEST(Deflate, OptionsNameTheField) {
  auto field = [](DeflateOptions o) {
    try {
      o.validate();
    } catch (const InvalidArgument& e) {
      return e.field();
    }
    return std::string("none");
  };
  DeflateOptions o;
  EXPECT_EQ(field(o), "none");
  o.level = 10;
  EXPECT_EQ(field(o), "level");
  o = {};
  o.threads = -1;
  EXPECT_EQ(field(o), "threads");
  o = {};
  o.block_bytes = 1000;
  EXPECT_EQ(field(o), "block_bytes");
}

}  // namespace
}  // namespace mcscan::ultrasound
