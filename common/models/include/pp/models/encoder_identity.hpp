#pragma once
/// @file
/// What identifies an encoder on the wire (PatchFeatures.encoder_id and
/// encoder_fingerprint), computed the same way by the camera-encoder and by
/// the offline features tool, so training and serving agree.

#include <cstdint>
#include <filesystem>
#include <string>

#include "pp/util/checksum.hpp"

namespace pp::models {

/// The encoder id: the model folder's name (trailing separators ignored).
inline std::string encoder_id_of(const std::string& model_dir) {
  std::filesystem::path p(model_dir);
  while (p.has_parent_path() && p.filename().empty()) p = p.parent_path();
  return p.filename().string();
}

/// The published fingerprint: the model's (weights, position settings)
/// hashed with the preprocessing's (vision::Preprocessor::fingerprint()).
inline uint64_t served_fingerprint(uint64_t model_fingerprint, uint64_t preprocess_fingerprint) noexcept {
  const uint64_t parts[2] = {model_fingerprint, preprocess_fingerprint};
  return hash64(parts, sizeof(parts));
}

}  // namespace pp::models
