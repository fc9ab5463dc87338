#pragma once
// The policy parity fixtures (tests/data/policy/<name>/, written by
// tools/make_policy_goldens.py): a checkpoint folder plus io.safetensors with
// the inputs, the injected codes or noise, and the reference's outputs.

#include <cstdint>
#include <string>
#include <vector>

#include "pp/engine/safetensors.hpp"
#include "pp/engine/tensor.hpp"
#include "support_core.hpp"

namespace pp::test {

inline std::string policy_data(const std::string& name) { return source_dir() + "/tests/data/policy/" + name; }

struct PolicyIo {
  engine::Tensor features, goal, proprio, noise, expected_actions, expected_logits;
  std::vector<int64_t> codes, expected_codes;
  int64_t frames = 0;
};

/// Reads `<dir>/io.safetensors` (optional tensors stay empty).
inline PolicyIo read_policy_io(const std::string& dir) {
  engine::SafeTensorsFile f(dir + "/io.safetensors");
  PolicyIo io;
  io.features = f.read("features");
  io.frames = io.features.dim(0);
  if (f.has("goal")) io.goal = f.read("goal");
  if (f.has("proprio")) io.proprio = f.read("proprio");
  if (f.has("noise")) io.noise = f.read("noise");
  if (f.has("codes")) io.codes = f.read_int("codes");
  io.expected_actions = f.read("expected_actions");
  if (f.has("expected_code_logits")) {
    io.expected_logits = f.read("expected_code_logits");
    io.expected_codes = f.read_int("expected_codes");
  }
  return io;
}

}  // namespace pp::test
