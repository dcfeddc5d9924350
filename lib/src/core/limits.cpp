#include "mcscan/core/limits.h"

#include <charconv>
#include <cstdlib>
#include <cstring>

#include "mcscan/core/error.h"

namespace mcscan {

std::uint64_t limit_value(const Limit& limit) {
  const char* env = std::getenv(limit.env);
  if (!env || !*env) return limit.default_value;
  std::uint64_t v = 0;
  const char* end = env + std::strlen(env);
  const auto r = std::from_chars(env, end, v);
  if (r.ec != std::errc() || r.ptr != end || v == 0)
    throw InvalidArgument(limit.env, std::string("must be a positive integer (got '") + env + "')");
  return v;
}

void check_limit(const Limit& limit, long double value, const std::string& where) {
  const std::uint64_t cap = limit_value(limit);
  if (!(value <= static_cast<long double>(cap))) {
    const std::string n = value >= 0 && value < 1.8e19L ? std::to_string(static_cast<unsigned long long>(value))
                                                       : std::string("an unbounded number of");
    throw InvalidArgument(where, n + " " + limit.what + " is more than the limit of " + std::to_string(cap) +
                                     " (set " + limit.env + " to raise it)");
  }
}

}  // namespace mcscan
