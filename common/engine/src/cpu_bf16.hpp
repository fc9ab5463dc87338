#pragma once
// Bf16Products: the CPU backend's products at precision "bf16", on oneDNN's
// matmul (brgemm kernels: AMX tiles where the CPU has them, AVX-512 BF16 dot
// products otherwise). Internal to pp::engine; oneDNN's headers stay in
// cpu_bf16.cpp.
//
// - Weights are packed once into the layout the kernel prefers (bf16), when
//   first used or at prepare(), and cached by pointer like the CUDA backend's
//   copies: only weights in backend memory (CpuBackend::allocate, tracked by
//   src/allocations.hpp) are cached, and a copy is dropped when its
//   allocation is freed, so a hot-swapped model never reads the last one's
//   weights. linear() returns false for any other weight and the caller
//   multiplies in float32.
// - The input is converted to bf16 (round to nearest even) into a scratch
//   buffer; accumulation, bias and the activation (a post-op) are float32,
//   the output float32.
// - One primitive per shape (M, N, K, output stride, bias, activation),
//   created at the first product of that shape (warm-up) with a
//   user-managed scratchpad.
#include <cstdint>
#include <memory>
#include <string>

#include "pp/engine/backend.hpp"

namespace pp::engine::detail {

class Bf16Products {
 public:
  Bf16Products();
  ~Bf16Products();
  Bf16Products(const Bf16Products&) = delete;
  Bf16Products& operator=(const Bf16Products&) = delete;

  /// Whether this CPU multiplies bf16 natively (AVX-512 BF16 or AMX); when
  /// not, `why` says what oneDNN found. Without them oneDNN emulates bf16
  /// and is slower than float32.
  static bool native(std::string* why);

  /// y[M,N] = act(x[M,K] W[N,K]^T + b) with bf16 operands. False (nothing
  /// done) when W is not in backend memory.
  bool linear(const float* x, int64_t M, int64_t K, int64_t ldx, const float* W, const float* b, int64_t N, float* y,
              int64_t ldy, Activation act);
  /// Packs W [N, K] now (at load). False when W is not in backend memory.
  bool prepare(const float* W, int64_t N, int64_t K);
  /// Reserves the input conversion for up to max_rows x max_k.
  void reserve(int64_t max_rows, int64_t max_k);
  /// oneDNN's name of the kernel of the last primitive created, e.g.
  /// "brg:avx512_core_amx_bf16" (empty before the first product).
  std::string kernel() const;
  /// Packed weights held now.
  size_t cached_weights() const noexcept;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

/// Query rows [first, first + rows) of an attention call that see keys
/// [0, keys): a frame of a block-causal mask, 64 rows of a token-causal one,
/// all rows otherwise (CpuBackend::do_attention).
struct QueryBlock {
  int64_t first, rows, keys;
};

/// The two products of attention in bf16 for the CPU backend's attention
/// loop, which keeps the scale, mask and softmax in float32: scores = q k^T
/// and out = softmax(scores) v, with q, k and v rounded to bf16 once per
/// call and the probabilities per block. prepare() runs before the loop's
/// parallel region (it converts and makes what the loop needs); scores()
/// and weighted_values() run inside it, one (batch, head) per thread slot,
/// on primitives created single-threaded, each slot with its own stream,
/// arguments and scratchpad.
class Bf16Attention {
 public:
  using Call = AttentionCall;  // (its mask is the loop's business)
  Bf16Attention();
  ~Bf16Attention();
  Bf16Attention(const Bf16Attention&) = delete;
  Bf16Attention& operator=(const Bf16Attention&) = delete;

  void prepare(const Call& call, const QueryBlock* blocks, size_t count, int threads);
  /// S [rows, keys] (dense) = scale x q k^T for block `block` of head h of
  /// sequence b, on thread slot `slot`.
  void scores(size_t block, int slot, int64_t b, int64_t h, float* S);
  /// out [rows, head_dim] (row stride ldo) = bf16(P) v for the same block.
  void weighted_values(size_t block, int slot, int64_t b, int64_t h, const float* P, float* out);

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace pp::engine::detail
