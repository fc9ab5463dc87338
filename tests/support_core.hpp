#pragma once
// The test helpers that need no DDS (paths, errors, temporary folders,
// commands): used by the model and engine tests, which also build into the
// engine-only GPU test binary (PP_ENGINE_ONLY, tools/gpu-check.sh).

#include <cstdint>
#include <functional>
#include <random>
#include <string>
#include <vector>

#include "pp/util/error.hpp"

namespace pp::test {

inline std::string source_dir() { return PP_TEST_SOURCE_DIR; }

/// The message of the pp::Error (ConfigError included) that `fn` throws, or
/// "(no error)".
inline std::string error_of(const std::function<void()>& fn) {
  try {
    fn();
  } catch (const pp::Error& e) {
    return e.what();
  }
  return "(no error)";
}

/// n values uniform in [lo, hi) from a std::mt19937 seeded with `seed`
/// (the operator tests' random operands).
inline std::vector<float> uniform(int64_t n, uint32_t seed, float lo = -1.0f, float hi = 1.0f) {
  std::mt19937 gen(seed);
  std::uniform_real_distribution<float> d(lo, hi);
  std::vector<float> v(static_cast<size_t>(n));
  for (auto& x : v) x = d(gen);
  return v;
}

/// A fresh temporary folder (removed by the caller if it wants).
std::string temp_dir();

/// Runs a command (sh -c), returns exit code; stdout+stderr into *output.
int run_command(const std::string& cmd, std::string* output);

}  // namespace pp::test
