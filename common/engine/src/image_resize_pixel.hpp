#pragma once
// The per-pixel code of the image preprocessing passes (pp/engine/cuda_image.hpp),
// shared by the CUDA kernels (cuda_image.cu) and the host reference
// (image_resize.cpp) so both index and round identically. Products and sums
// are float32 without contraction into fused multiply-adds (__fmul_rn /
// __fadd_rn on the device, which nvcc never fuses), as BicubicResampler and
// Preprocessor::run compute on a CPU without FMA.

#include <cstdint>

#include "pp/engine/cuda_image.hpp"

#if defined(__CUDACC__)
#define PP_IMG_FN __host__ __device__ __forceinline__
#else
#include <algorithm>
#include <cmath>
#define PP_IMG_FN inline
#endif

namespace pp::engine::image_detail {

PP_IMG_FN float mul(float a, float b) {
#if defined(__CUDA_ARCH__)
  return __fmul_rn(a, b);
#else
  return a * b;
#endif
}

PP_IMG_FN float add(float a, float b) {
#if defined(__CUDA_ARCH__)
  return __fadd_rn(a, b);
#else
  return a + b;
#endif
}

PP_IMG_FN float sub(float a, float b) {
#if defined(__CUDA_ARCH__)
  return __fsub_rn(a, b);
#else
  return a - b;
#endif
}

// Preprocessor::run: min(255, max(0, nearbyint(v))), round half to even.
PP_IMG_FN float round_clamp_u8(float v) {
#if defined(__CUDA_ARCH__)
  return fminf(255.0f, fmaxf(0.0f, rintf(v)));
#else
  return std::min(255.0f, std::max(0.0f, std::nearbyint(v)));
#endif
}

// Pass 1: output column x of one source row (`row`: in_w * 3 bytes, HWC),
// source channel `sc` (0..2, already swapped for BGR).
PP_IMG_FN float horizontal(const ResizePlan& p, const uint8_t* row, int sc, int64_t x) {
  const int64_t s = p.col_start[x], n = p.col_count[x];
  const float* w = p.col_weights + x * p.col_taps;
  float acc = 0.0f;
  for (int64_t j = 0; j < n; ++j) acc = add(acc, mul(static_cast<float>(row[(s + j) * 3 + sc]), w[j]));
  return acc;
}

// Pass 2: output pixel (y, x) of channel c from its pass-1 plane
// ([rows, out_w] floats), rounded and scaled.
PP_IMG_FN float vertical(const ResizePlan& p, const float* plane, int c, int64_t y, int64_t x) {
  const int64_t s = p.row_start[y], n = p.row_count[y];
  const float* w = p.row_weights + y * p.row_taps;
  float acc = 0.0f;
  for (int64_t j = 0; j < n; ++j) acc = add(acc, mul(plane[(s + j) * p.out_w + x], w[j]));
  if (p.round_to_uint8) acc = round_clamp_u8(acc);
  return sub(mul(acc, p.scale[c]), p.shift[c]);
}

}  // namespace pp::engine::image_detail
