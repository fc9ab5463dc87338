#pragma once
// What Preprocessor (preprocess.cpp) and DevicePreprocessor
// (device_preprocess.cpp) must do alike: the input checks, the resampling
// spec and the per-channel affine map of a config.

#include <cstdint>
#include <string>

#include "pp/engine/interpolate.hpp"
#include "pp/util/error.hpp"
#include "pp/vision/preprocess.hpp"

namespace pp::vision::detail {

/// Throws pp::Error on a zero-sized image or one smaller than the crop after
/// resizing (the messages of Preprocessor::run).
inline void check_input(const PreprocessConfig& c, int64_t h, int64_t w) {
  if (h <= 0 || w <= 0) throw Error("preprocess: empty image " + std::to_string(h) + "x" + std::to_string(w));
  const auto [rh, rw] = c.resized_size(h, w);
  const auto [oh, ow] = c.output_size(h, w);
  if (rh < oh || rw < ow) {
    throw Error("preprocess: image " + std::to_string(h) + "x" + std::to_string(w) + " resizes to " +
                std::to_string(rh) + "x" + std::to_string(rw) + ", smaller than the crop " + std::to_string(oh) + "x" +
                std::to_string(ow));
  }
}

/// The resampling of an input to (rh, rw): PIL-style antialiased bicubic or
/// bilinear, or PyTorch's plain bicubic.
inline engine::ResampleSpec resample_spec(const PreprocessConfig& c, int64_t rh, int64_t rw) {
  auto spec = engine::resample_to_size(rh, rw, c.antialias || c.bilinear);
  spec.bilinear = c.bilinear;
  return spec;
}

/// out = v * scale - shift for channel k (rescale, then normalise).
inline void channel_affine(const PreprocessConfig& c, int k, float* scale, float* shift) {
  *scale = static_cast<float>(c.rescale / (c.normalize ? c.std[k] : 1.0));
  *shift = static_cast<float>(c.normalize ? c.mean[k] / c.std[k] : 0.0);
}

}  // namespace pp::vision::detail
