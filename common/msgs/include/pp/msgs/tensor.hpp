#pragma once
/// @file
/// Tensor payloads of PatchFeatures: float32 <-> the wire dtype (F32 or
/// IEEE binary16, little-endian). No allocation; `n` elements.

#include <cstddef>
#include <cstdint>

#include "patch_policy.h"

namespace pp::msgs {

/// dst (bytes) = src as `dtype`.
void encode_tensor(const float* src, size_t n, pp_msg_TensorDtype dtype, uint8_t* dst) noexcept;
/// dst = src (bytes of `dtype`) as float32.
void decode_tensor(const uint8_t* src, size_t n, pp_msg_TensorDtype dtype, float* dst) noexcept;

}  // namespace pp::msgs
