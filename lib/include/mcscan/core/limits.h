#pragma once
// Resource caps (docs/robustness.md): hostile or mistaken input fails with a clear error before
// memory or time explode. Each cap has a default and an environment variable that overrides it,
// named in the error, e.g. MCSCAN_MAX_TRACE_SAMPLES=20000000 mcscan fit-motion --trace big.csv.
#include <cstdint>
#include <string>

namespace mcscan {

struct Limit {
  const char* env;            // environment variable overriding the default
  std::uint64_t default_value;
  const char* what;           // what is counted, for messages ("trace samples")
};

namespace limits {
inline constexpr Limit trace_samples{"MCSCAN_MAX_TRACE_SAMPLES", 10'000'000, "trace samples"};
inline constexpr Limit trace_line_bytes{"MCSCAN_MAX_LINE_BYTES", 1 << 16, "bytes in one line"};
inline constexpr Limit image_pixels{"MCSCAN_MAX_IMAGE_PIXELS", std::uint64_t{1} << 26, "pixels in one decoded image"};
inline constexpr Limit sequence_bytes{"MCSCAN_MAX_SEQUENCE_BYTES", std::uint64_t{4} << 30, "bytes of sequence pixel data"};
inline constexpr Limit sample_points{"MCSCAN_MAX_SAMPLE_POINTS", 20'000'000, "surface sample points"};
inline constexpr Limit wrap_resolution{"MCSCAN_MAX_WRAP_RESOLUTION", 10'000'000,
                                       "alpha-wrap resolution ((bounding-box diagonal / alpha)^2)"};
inline constexpr Limit experiments{"MCSCAN_MAX_EXPERIMENTS", 10'000, "experiments in a manifest"};
inline constexpr Limit contour_points{"MCSCAN_MAX_CONTOUR_POINTS", 10'000, "points in one contour"};
}  // namespace limits

/// The cap in force: the environment variable when set (a positive integer), else the default.
/// Throws InvalidArgument naming the variable when it is set to anything else.
std::uint64_t limit_value(const Limit& limit);

/// Throws InvalidArgument naming `where` when `value` exceeds the cap; the
/// message gives the value, the cap and the variable that raises it.
void check_limit(const Limit& limit, long double value, const std::string& where);

}  // namespace mcscan
