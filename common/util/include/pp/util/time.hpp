#pragma once
/// @file
/// Clocks. Message stamps are wall-clock nanoseconds (CLOCK_REALTIME) so that
/// stamps from different, synchronised hosts compare; intervals measured inside
/// one process use the monotonic clock.

#include <cstdint>
#include <ctime>

namespace pp {

/// Nanoseconds since the Unix epoch (CLOCK_REALTIME). Thread-safe, no allocation.
inline int64_t wall_ns() noexcept {
  timespec ts{};
  clock_gettime(CLOCK_REALTIME, &ts);
  return int64_t{ts.tv_sec} * 1'000'000'000 + ts.tv_nsec;
}

/// Nanoseconds of CLOCK_MONOTONIC. Thread-safe, no allocation.
inline int64_t mono_ns() noexcept {
  timespec ts{};
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return int64_t{ts.tv_sec} * 1'000'000'000 + ts.tv_nsec;
}

constexpr int64_t kNsPerMs = 1'000'000;
constexpr int64_t kNsPerS = 1'000'000'000;

}  // namespace pp
