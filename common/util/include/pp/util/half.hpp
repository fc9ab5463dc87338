#pragma once
/// @file
/// IEEE 754 binary16 <-> float32 (round to nearest even; overflow gives
/// inf; NaN stays NaN). Used by the safetensors reader (F16 weights) and the
/// PatchFeatures codec (F16 payloads).

#include <cstdint>

namespace pp {

uint16_t float_to_half(float f) noexcept;
float half_to_float(uint16_t h) noexcept;

}  // namespace pp
