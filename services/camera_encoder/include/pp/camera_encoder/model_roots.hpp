#pragma once
/// @file
/// Where an EncoderCommand may point the camera-encoder (docs/SAFETY.md,
/// "Encoder swaps"): only model folders inside the configured roots
/// (camera_encoder.pbtxt `swap_model_roots`; by default the folder that holds
/// the configured encoder.model_dir). Paths are compared after resolving
/// symbolic links and "..", so neither leads out of a root.

#include <string>
#include <vector>

namespace pp::camera_encoder {

class ModelRoots {
 public:
  /// `roots`: folders (canonicalised here; ones that do not exist are kept
  /// as given and match nothing that exists outside them).
  explicit ModelRoots(const std::vector<std::string>& roots);

  /// True when `model_dir` exists and lies inside a root; `*resolved` is its
  /// canonical path. False with `*why` naming the folder and the roots.
  bool allows(const std::string& model_dir, std::string* resolved, std::string* why) const;

  const std::vector<std::string>& roots() const noexcept { return roots_; }

 private:
  std::vector<std::string> roots_;
};

}  // namespace pp::camera_encoder
