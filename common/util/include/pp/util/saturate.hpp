#pragma once
/// @file
/// int64 arithmetic on stamps that may come from the network: results clamp
/// at the ends of int64 instead of overflowing (undefined behaviour).

#include <cstdint>

namespace pp {

/// a + b, clamped to [INT64_MIN, INT64_MAX].
inline int64_t sat_add(int64_t a, int64_t b) noexcept {
  int64_t r = 0;
  if (!__builtin_add_overflow(a, b, &r)) return r;
  return b > 0 ? INT64_MAX : INT64_MIN;
}

/// a - b, clamped to [INT64_MIN, INT64_MAX].
inline int64_t sat_sub(int64_t a, int64_t b) noexcept {
  int64_t r = 0;
  if (!__builtin_sub_overflow(a, b, &r)) return r;
  return b < 0 ? INT64_MAX : INT64_MIN;
}

}  // namespace pp
