#pragma once
/// @file
/// SplitMix64: deterministic random numbers from a seed, the same on every
/// platform and standard library (std::uniform_real_distribution and
/// std::normal_distribution are not). Seeded episodes and noise of the
/// simulated cell use it.

#include <algorithm>
#include <cmath>
#include <cstdint>

namespace pp {

class SplitMix64 {
 public:
  explicit SplitMix64(uint64_t seed = 0) noexcept : s_(seed) {}
  uint64_t next() noexcept {
    uint64_t z = (s_ += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
  }
  /// Uniform in [lo, hi), 53 bits.
  double uniform(double lo = 0, double hi = 1) noexcept {
    return lo + (hi - lo) * (static_cast<double>(next() >> 11) * (1.0 / 9007199254740992.0));
  }
  /// Standard normal (Box-Muller, one value per call).
  double normal() noexcept {
    const double u1 = std::max(uniform(), 1e-300), u2 = uniform();
    return std::sqrt(-2 * std::log(u1)) * std::cos(2 * M_PI * u2);
  }

 private:
  uint64_t s_;
};

}  // namespace pp
