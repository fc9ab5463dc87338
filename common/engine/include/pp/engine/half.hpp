#pragma once
/// @file
/// The two 16-bit floating-point storage types of the backend seam, as
/// distinct element types so that a buffer of one cannot be passed where the
/// other is meant: `Fp16` (IEEE 754 binary16: 1 sign, 5 exponent, 10
/// mantissa bits) and `Bf16` (bfloat16: the top 16 bits of a float). They
/// are storage only; arithmetic is done in float. The host conversions
/// round to nearest, ties to even, as the devices' conversion instructions
/// do (CUDA __float2half_rn / __float2bfloat16_rn, AVX-512 VCVTNEPS2BF16),
/// so a value converted here equals the one a kernel writes.

#include <cstdint>
#include <cstring>

namespace pp::engine {

struct Fp16 {
  uint16_t bits = 0;
};
struct Bf16 {
  uint16_t bits = 0;
};
static_assert(sizeof(Fp16) == 2 && sizeof(Bf16) == 2, "16-bit storage types must be 2 bytes");

inline uint32_t float_bits(float f) noexcept {
  uint32_t u;
  std::memcpy(&u, &f, sizeof u);
  return u;
}
inline float bits_float(uint32_t u) noexcept {
  float f;
  std::memcpy(&f, &u, sizeof f);
  return f;
}

/// float -> bfloat16, round to nearest even; NaN stays a (quiet) NaN.
inline Bf16 to_bf16(float f) noexcept {
  const uint32_t u = float_bits(f);
  if ((u & 0x7fffffffu) > 0x7f800000u) return Bf16{static_cast<uint16_t>((u >> 16) | 0x0040u)};
  const uint32_t rounded = u + 0x7fffu + ((u >> 16) & 1u);
  return Bf16{static_cast<uint16_t>(rounded >> 16)};
}
/// bfloat16 -> float (exact).
inline float to_float(Bf16 h) noexcept { return bits_float(static_cast<uint32_t>(h.bits) << 16); }

/// float -> IEEE half, round to nearest even: magnitudes past 65504 (after
/// rounding) become infinity, those below 2^-24 round to zero or the
/// smallest subnormal; NaN stays a (quiet) NaN.
inline Fp16 to_fp16(float f) noexcept {
  const uint32_t u = float_bits(f);
  const uint16_t sign = static_cast<uint16_t>((u >> 16) & 0x8000u);
  const uint32_t a = u & 0x7fffffffu;
  if (a > 0x7f800000u) return Fp16{static_cast<uint16_t>(sign | 0x7e00u | ((a >> 13) & 0x3ffu))};
  if (a >= 0x477ff000u) return Fp16{static_cast<uint16_t>(sign | 0x7c00u)};  // rounds past 65504 (or inf)
  if (a < 0x38800000u) {  // below 2^-14: a subnormal half (or zero)
    if (a < 0x33000000u) return Fp16{sign};  // below half the smallest subnormal 2^-25 (ties to even: zero)
    const uint32_t exp = a >> 23;
    const uint32_t mant = (a & 0x7fffffu) | 0x800000u;
    const uint32_t shift = 126u - exp;  // value = mant * 2^(exp - 150); the unit is 2^-24
    const uint32_t q = mant >> shift;
    const uint32_t rem = mant & ((1u << shift) - 1u);
    const uint32_t halfway = 1u << (shift - 1u);
    const uint32_t r = q + ((rem > halfway || (rem == halfway && (q & 1u))) ? 1u : 0u);
    return Fp16{static_cast<uint16_t>(sign | r)};
  }
  // Normal: rebias the exponent (127 -> 15) and round the 13 dropped bits.
  const uint32_t rebased = a - (112u << 23);
  const uint32_t r = rebased + 0xfffu + ((rebased >> 13) & 1u);
  return Fp16{static_cast<uint16_t>(sign | (r >> 13))};
}
/// IEEE half -> float (exact).
inline float to_float(Fp16 h) noexcept {
  const uint32_t sign = static_cast<uint32_t>(h.bits & 0x8000u) << 16;
  const uint32_t exp = (h.bits >> 10) & 0x1fu;
  const uint32_t mant = h.bits & 0x3ffu;
  if (exp == 0x1fu) return bits_float(sign | 0x7f800000u | (mant << 13));
  if (exp == 0) {  // zero or subnormal: mant * 2^-24
    const float v = static_cast<float>(mant) * (1.0f / 16777216.0f);
    return sign != 0 ? -v : v;
  }
  return bits_float(sign | ((exp + 112u) << 23) | (mant << 13));
}

}  // namespace pp::engine
