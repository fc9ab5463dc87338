// CUDA implementation of the backend seam (pp/engine/backend.hpp; public
// entry points in pp/engine/cuda_backend.hpp). Semantics follow
// cpu_backend.cpp operator by operator, in float32 except the products of
// linear()/patch_embed() at the reduced GemmPrecision a backend is made with.
//
// - Products: cuBLAS (cublasGemmEx) with the row-major y = x W^T computed as
//   the column-major y^T = W x^T, then one fused bias + activation epilogue
//   kernel. fp16/bf16: the input is converted into a scratch buffer, the
//   weight once per weight pointer (cached), float32 accumulation and output.
// - Row operators (layernorm, the fused residual + LayerScale + layernorm):
//   one warp per row, two passes (mean, then centred variance, as torch).
// - Attention: a fused flash-style kernel (online softmax; key/value tiles in
//   shared memory; each query owned by a group of threads that split the head
//   dimension, 16 dims per thread) for head dims up to 256, padded to the
//   next of 16/32/64/128/256; a block-per-query kernel for larger ones. Key
//   tiles a causal mask hides from a whole block of queries are skipped.
//
// Every CUDA and cuBLAS call is checked; failures throw pp::Error naming the
// call. Operators enqueue on the backend's stream and never wait for it.
//
// Graphs (Backend::record / replay): stream capture of the operators into a
// CUDA graph, instantiated once, launched per replay. Every operator is
// capture-safe: kernel launches, cublasGemmEx with the workspace set at
// construction (cuBLAS then allocates nothing), cudaMemcpyAsync /
// cudaMemset2DAsync device to device; nothing synchronises. What is not
// (the first conversion of a weight to fp16/bf16, growing the converted-input
// scratch, copies to and from the host, synchronize, allocate) is refused
// while recording with a pp::Error that says so. A grown scratch keeps the
// old one alive until the backend goes, since recorded graphs still name it.

#include <cublas_v2.h>
#include <cudaTypedefs.h>  // PFN_cuCtxGetCurrent (the driver API is found at run time, not linked)
#include <cuda_bf16.h>
#include <cuda_fp16.h>
#include <cuda_runtime.h>

#include <algorithm>
#include <atomic>
#include <climits>
#include <cmath>
#include <cstdint>
#include <map>
#include <mutex>
#include <string>
#include <type_traits>
#include <unordered_map>
#include <utility>
#include <vector>

#include "allocations.hpp"
#include "cuda_device_scope.cuh"
#include "pp/engine/cuda_backend.hpp"
#include "pp/util/error.hpp"

#ifndef PP_CUDA_ARCHS
#define PP_CUDA_ARCHS "?"
#endif

namespace pp::engine {

namespace {

using detail::Allocations;

// ------------------------------------------------------------------ errors

[[noreturn]] void throw_cuda(cudaError_t e, const char* call) {
  throw Error(std::string("cuda: ") + call + " failed: " + cudaGetErrorName(e) + " (" + cudaGetErrorString(e) + ")");
}
void check(cudaError_t e, const char* call) {
  if (e != cudaSuccess) throw_cuda(e, call);
}
void check(cublasStatus_t s, const char* call) {
  if (s != CUBLAS_STATUS_SUCCESS) {
    throw Error(std::string("cuda: ") + call + " failed: " + cublasGetStatusName(s) + " (" + cublasGetStatusString(s) +
                ")");
  }
}
#define PP_CHECK(call) check((call), #call)
// After a kernel launch: launch-configuration errors (and sticky errors of
// earlier kernels) surface here, without waiting for the device.
#define PP_CHECK_LAUNCH(name) check(cudaGetLastError(), name)

int to_int(int64_t v, const char* what) {
  if (v < 0 || v > INT_MAX) throw Error(std::string("cuda: ") + what + " = " + std::to_string(v) + " does not fit cuBLAS's int");
  return static_cast<int>(v);
}

// DeviceScope: src/cuda_device_scope.cuh (shared with the image kernels).

// Allocations (src/allocations.hpp): every live DeviceBuffer with a
// generation number, for the weight cache of the fp16/bf16 paths.

// ------------------------------------------------------------------ graphs

// An instantiated CUDA graph of one backend (its id: a backend made later at
// the same address is another backend).
class CudaGraph final : public Graph {
 public:
  CudaGraph(cudaGraphExec_t exec, int device, uint64_t owner, uint64_t epoch) noexcept
      : exec_(exec), device_(device), owner_(owner), epoch_(epoch) {}
  ~CudaGraph() override {
    DeviceScope ds(device_, true);  // the exec belongs to that device's context
    cudaGraphExecDestroy(exec_);
  }
  CudaGraph(const CudaGraph&) = delete;
  CudaGraph& operator=(const CudaGraph&) = delete;
  cudaGraphExec_t exec() const noexcept { return exec_; }
  uint64_t owner() const noexcept { return owner_; }
  uint64_t epoch() const noexcept { return epoch_; }

 private:
  cudaGraphExec_t exec_;
  int device_;
  uint64_t owner_, epoch_;
};

std::atomic<uint64_t> next_backend_id{1};

// ------------------------------------------------------------------ element math

template <Activation A>
__device__ __forceinline__ float apply(float x) {
  if constexpr (A == Activation::kGeluExact) {
    return 0.5f * x * (1.0f + erff(x * 0.70710678118654752f));
  } else if constexpr (A == Activation::kGeluTanh) {
    return 0.5f * x * (1.0f + tanhf(0.79788456080286536f * (x + 0.044715f * x * x * x)));
  } else if constexpr (A == Activation::kRelu) {
    return fmaxf(x, 0.0f);
  } else if constexpr (A == Activation::kSilu) {
    return x / (1.0f + expf(-x));
  } else if constexpr (A == Activation::kMish) {
    return x * tanhf(log1pf(expf(x)));
  } else {
    return x;
  }
}

// Calls fn(std::integral_constant<Activation, act>) so kernels get the
// activation as a template argument.
template <class F>
void with_activation(Activation act, F&& fn) {
  switch (act) {
    case Activation::kNone: fn(std::integral_constant<Activation, Activation::kNone>{}); return;
    case Activation::kGeluExact: fn(std::integral_constant<Activation, Activation::kGeluExact>{}); return;
    case Activation::kGeluTanh: fn(std::integral_constant<Activation, Activation::kGeluTanh>{}); return;
    case Activation::kRelu: fn(std::integral_constant<Activation, Activation::kRelu>{}); return;
    case Activation::kSilu: fn(std::integral_constant<Activation, Activation::kSilu>{}); return;
    case Activation::kMish: fn(std::integral_constant<Activation, Activation::kMish>{}); return;
  }
  throw Error("cuda: unknown activation " + std::to_string(static_cast<int>(act)));
}

__device__ __forceinline__ float warp_sum(float v) {
#pragma unroll
  for (int o = 16; o > 0; o >>= 1) v += __shfl_xor_sync(0xffffffffu, v, o);
  return v;
}
__device__ __forceinline__ float warp_max(float v) {
#pragma unroll
  for (int o = 16; o > 0; o >>= 1) v = fmaxf(v, __shfl_xor_sync(0xffffffffu, v, o));
  return v;
}

// ------------------------------------------------------------------ row kernels
// Grid for [M rows, N columns] work: x over column blocks, y over rows (a
// row loop covers M beyond the grid's y limit).
constexpr int kRowThreads = 256;
constexpr int64_t kMaxGridY = 65535;

dim3 row_grid(int64_t M, int64_t N) {
  return dim3(static_cast<unsigned>((N + kRowThreads - 1) / kRowThreads),
              static_cast<unsigned>(std::min<int64_t>(M, kMaxGridY)));
}

template <Activation A, bool kBias>
__global__ void bias_act_kernel(float* __restrict__ y, int64_t ldy, int64_t M, int64_t N, const float* __restrict__ b) {
  const int64_t j = static_cast<int64_t>(blockIdx.x) * blockDim.x + threadIdx.x;
  if (j >= N) return;
  const float bj = kBias ? b[j] : 0.0f;
  for (int64_t i = blockIdx.y; i < M; i += gridDim.y) {
    float* p = y + i * ldy + j;
    *p = apply<A>(kBias ? *p + bj : *p);
  }
}

template <Activation A>
__global__ void activate_kernel(float* __restrict__ x, int64_t n) {
  for (int64_t i = static_cast<int64_t>(blockIdx.x) * blockDim.x + threadIdx.x; i < n;
       i += static_cast<int64_t>(gridDim.x) * blockDim.x) {
    x[i] = apply<A>(x[i]);
  }
}

__global__ void sampler_step_kernel(float* __restrict__ x, const float* __restrict__ eps, int64_t n, SamplerStep k,
                                    const float* __restrict__ noise) {
  for (int64_t i = static_cast<int64_t>(blockIdx.x) * blockDim.x + threadIdx.x; i < n;
       i += static_cast<int64_t>(gridDim.x) * blockDim.x) {
    const float e = eps[i];
    float x0 = __fdiv_rn(__fsub_rn(x[i], __fmul_rn(k.sb, e)), k.sa);
    if (k.clip) x0 = fminf(1.0f, fmaxf(-1.0f, x0));
    if (k.ddim) {
      x[i] = __fadd_rn(__fmul_rn(k.sap, x0), __fmul_rn(k.s1ap, e));
    } else {
      float v = __fadd_rn(__fmul_rn(k.c0, x0), __fmul_rn(k.c1, x[i]));
      if (noise != nullptr) v = __fadd_rn(v, __fmul_rn(k.sd, noise[i]));
      x[i] = v;
    }
  }
}

__global__ void add_rows_kernel(float* __restrict__ x, int64_t M, int64_t D, int64_t ldx, const float* __restrict__ y,
                                int64_t ldy, int64_t div, int64_t mod) {
  const int64_t j = static_cast<int64_t>(blockIdx.x) * blockDim.x + threadIdx.x;
  if (j >= D) return;
  for (int64_t i = blockIdx.y; i < M; i += gridDim.y) x[i * ldx + j] += y[((i / div) % mod) * ldy + j];
}

template <bool kScale>
__global__ void add_scaled_kernel(float* __restrict__ x, int64_t M, int64_t D, int64_t ldx,
                                  const float* __restrict__ y, int64_t ldy, const float* __restrict__ scale) {
  const int64_t j = static_cast<int64_t>(blockIdx.x) * blockDim.x + threadIdx.x;
  if (j >= D) return;
  const float s = kScale ? scale[j] : 1.0f;
  for (int64_t i = blockIdx.y; i < M; i += gridDim.y) {
    if (kScale) {
      x[i * ldx + j] += s * y[i * ldy + j];
    } else {
      x[i * ldx + j] += y[i * ldy + j];
    }
  }
}

// y may alias x (each element is read and written by one thread).
__global__ void swiglu_kernel(const float* x, int64_t M, int64_t H, int64_t ldx, float* y, int64_t ldy) {
  const int64_t j = static_cast<int64_t>(blockIdx.x) * blockDim.x + threadIdx.x;
  if (j >= H) return;
  for (int64_t i = blockIdx.y; i < M; i += gridDim.y) {
    const float a = x[i * ldx + j];
    const float g = x[i * ldx + H + j];
    y[i * ldy + j] = a / (1.0f + expf(-a)) * g;
  }
}

// One thread per (row, head, pair); rows are the B * (T - first) rotated
// tokens. Pair p: (p, p + R/2) for rotate_half, (2p, 2p + 1) interleaved.
template <bool kInterleaved>
__global__ void rope_kernel(float* __restrict__ x, int64_t ldx, int64_t rows, int64_t n, int64_t T, int64_t first,
                            int64_t heads, int64_t hd, const float* __restrict__ cosv, const float* __restrict__ sinv,
                            int64_t R) {
  const int64_t half = R / 2;
  const int64_t e = static_cast<int64_t>(blockIdx.x) * blockDim.x + threadIdx.x;  // head * half + pair
  if (e >= heads * half) return;
  const int64_t h = e / half, pi = e % half;
  const int64_t a = kInterleaved ? 2 * pi : pi;
  const int64_t bidx = kInterleaved ? 2 * pi + 1 : pi + half;
  for (int64_t r = blockIdx.y; r < rows; r += gridDim.y) {
    const int64_t bi = r / n, t = r % n;
    float* v = x + (bi * T + first + t) * ldx + h * hd;
    const float* c = cosv + t * R;
    const float* s = sinv + t * R;
    const float va = v[a], vb = v[bidx];
    v[a] = va * c[a] - vb * s[a];
    v[bidx] = vb * c[bidx] + va * s[bidx];
  }
}

// One warp per row: x (+= scale * y when kResidual) then out = layernorm(x).
// out may alias x, and y may alias out: each element is touched by one lane,
// and all of a row's reads of y precede its writes of out.
template <bool kResidual, bool kScale>
__global__ void layernorm_kernel(float* x, int64_t M, int64_t D, int64_t ldx, const float* y, int64_t ldy,
                                 const float* __restrict__ scale, const float* __restrict__ gamma,
                                 const float* __restrict__ beta, float eps, float* out, int64_t ldo) {
  const int64_t row = static_cast<int64_t>(blockIdx.x) * (blockDim.x / 32) + threadIdx.x / 32;
  const int lane = threadIdx.x % 32;
  if (row >= M) return;  // whole warps leave together
  float* xr = x + row * ldx;
  float sum = 0.0f;
  for (int64_t j = lane; j < D; j += 32) {
    float v = xr[j];
    if constexpr (kResidual) {
      const float yv = y[row * ldy + j];
      v = kScale ? v + scale[j] * yv : v + yv;
      xr[j] = v;
    }
    sum += v;
  }
  const float mean = warp_sum(sum) / static_cast<float>(D);
  float sq = 0.0f;
  for (int64_t j = lane; j < D; j += 32) {
    const float d = xr[j] - mean;
    sq += d * d;
  }
  const float var = warp_sum(sq) / static_cast<float>(D);
  const float inv = 1.0f / sqrtf(var + eps);
  float* o = out + row * ldo;
  for (int64_t j = lane; j < D; j += 32) o[j] = (xr[j] - mean) * inv * gamma[j] + beta[j];
}

// im2col for a non-overlapping p x p patch convolution: one row of C*p*p per
// patch, in the weight's (c, ky, kx) order (as cpu_backend.cpp).
__global__ void im2col_kernel(const float* __restrict__ pixels, int64_t B, int64_t C, int64_t H, int64_t W, int64_t p,
                              float* __restrict__ cols) {
  const int64_t gh = H / p, gw = W / p, K = C * p * p;
  const int64_t total = B * gh * gw * K;
  for (int64_t idx = static_cast<int64_t>(blockIdx.x) * blockDim.x + threadIdx.x; idx < total;
       idx += static_cast<int64_t>(gridDim.x) * blockDim.x) {
    const int64_t patch = idx / K, e = idx % K;
    const int64_t c = e / (p * p), ky = (e / p) % p, kx = e % p;
    const int64_t b = patch / (gh * gw), py = (patch / gw) % gh, px = patch % gw;
    cols[idx] = pixels[((b * C + c) * H + py * p + ky) * W + px * p + kx];
  }
}

template <class T>
__device__ __forceinline__ T to_reduced(float v);
template <>
__device__ __forceinline__ __half to_reduced<__half>(float v) {
  return __float2half_rn(v);
}
template <>
__device__ __forceinline__ __nv_bfloat16 to_reduced<__nv_bfloat16>(float v) {
  return __float2bfloat16_rn(v);
}

// dst[M, K] (packed) = reduced(src[M, K] with row stride lds).
template <class T>
__global__ void convert_kernel(const float* __restrict__ src, int64_t M, int64_t K, int64_t lds, T* __restrict__ dst) {
  const int64_t j = static_cast<int64_t>(blockIdx.x) * blockDim.x + threadIdx.x;
  if (j >= K) return;
  for (int64_t i = blockIdx.y; i < M; i += gridDim.y) dst[i * K + j] = to_reduced<T>(src[i * lds + j]);
}

// ------------------------------------------------------------------ attention

struct MaskArgs {
  int kind;  // AttentionMask::Kind
  int64_t frame_tokens;
  int64_t query_offset;
  const uint8_t* allowed;  // device, [Tq, Tk]
};
constexpr int kMaskBlock = static_cast<int>(AttentionMask::Kind::kBlockCausal);
constexpr int kMaskToken = static_cast<int>(AttentionMask::Kind::kTokenCausal);
constexpr int kMaskExplicit = static_cast<int>(AttentionMask::Kind::kExplicit);

// AttentionMask::key_end on the device: one past the last key query row i may
// see. For the causal kinds, key j is visible iff j < key_end(i); for the
// others every key below Tk is a candidate (kExplicit then checks `allowed`).
__device__ __forceinline__ int64_t key_end(const MaskArgs& m, int64_t i, int64_t keys) {
  int64_t e = keys;
  if (m.kind == kMaskBlock) {
    e = ((i + m.query_offset) / m.frame_tokens + 1) * m.frame_tokens;
  } else if (m.kind == kMaskToken) {
    e = i + m.query_offset + 1;
  }
  return e < keys ? (e > 0 ? e : 0) : keys;
}

constexpr int kAttnThreads = 128;  // per block
constexpr int kDimsPerThread = 16;
constexpr int kKeyChunk = 8;  // scores computed together before one online-softmax update

// Flash-style attention for head_dim <= HDP. Block (x: query block, y: head,
// z: batch); each query is owned by G = HDP/16 consecutive threads, each
// holding 16 dims of q and of the output accumulator in registers. Keys and
// values of a tile of BK keys are staged in shared memory (zero-padded to
// HDP); every thread of a warp reads the same key row, so shared loads are
// broadcasts. Scores of kKeyChunk keys are reduced across the group with
// shuffles, then folded into the running max / sum (online softmax).
template <int HDP>
__global__ void __launch_bounds__(kAttnThreads)
    flash_attention_kernel(const float* __restrict__ q, int64_t ldq, const float* __restrict__ k, int64_t ldk,
                           const float* __restrict__ v, int64_t ldv, int64_t Tq, int64_t Tk, int hd, float scale,
                           MaskArgs mask, float* __restrict__ out, int64_t ldo) {
  constexpr int G = HDP / kDimsPerThread;
  constexpr int QB = kAttnThreads / G;
  constexpr int BK = (4096 / HDP) < 64 ? (4096 / HDP) : 64;  // 32 KB of K + V tiles at most
  static_assert(G >= 1 && G <= 32 && (G & (G - 1)) == 0, "group must be a power of two within a warp");
  static_assert(BK % kKeyChunk == 0, "tile must hold whole chunks");
  __shared__ __align__(16) float Ks[BK * HDP];
  __shared__ __align__(16) float Vs[BK * HDP];

  const int64_t b = blockIdx.z, h = blockIdx.y;
  const int64_t q0 = static_cast<int64_t>(blockIdx.x) * QB;
  const int tid = threadIdx.x;
  const int d0 = (tid % G) * kDimsPerThread;
  const int64_t qi = q0 + tid / G;
  const bool valid = qi < Tq;

  float qv[kDimsPerThread], acc[kDimsPerThread];
  const float* qrow = q + (b * Tq + (valid ? qi : 0)) * ldq + h * hd;
#pragma unroll
  for (int d = 0; d < kDimsPerThread; ++d) {
    qv[d] = (valid && d0 + d < hd) ? qrow[d0 + d] : 0.0f;
    acc[d] = 0.0f;
  }

  // Keys this block needs: key_end is non-decreasing in the query row.
  const int64_t qlast = (q0 + QB < Tq ? q0 + QB : Tq) - 1;
  const int64_t kend_block = key_end(mask, qlast, Tk);
  const int64_t my_end = valid ? key_end(mask, qi, Tk) : 0;
  const uint8_t* allow = (mask.kind == kMaskExplicit && valid) ? mask.allowed + qi * Tk : nullptr;

  const float* kb = k + b * Tk * ldk + h * hd;
  const float* vb = v + b * Tk * ldv + h * hd;
  float m = -INFINITY, l = 0.0f;

  for (int64_t j0 = 0; j0 < kend_block; j0 += BK) {
    const int nk = static_cast<int>(kend_block - j0 < BK ? kend_block - j0 : BK);
    __syncthreads();  // the previous tile is consumed
    for (int e = tid; e < BK * HDP; e += kAttnThreads) {
      const int r = e / HDP, c = e % HDP;
      float kv = 0.0f, vv = 0.0f;
      if (r < nk && c < hd) {
        kv = kb[(j0 + r) * ldk + c];
        vv = vb[(j0 + r) * ldv + c];
      }
      Ks[e] = kv;
      Vs[e] = vv;
    }
    __syncthreads();

    for (int c0 = 0; c0 < nk; c0 += kKeyChunk) {
      float s[kKeyChunk];
#pragma unroll
      for (int c = 0; c < kKeyChunk; ++c) {
        const float4* kr = reinterpret_cast<const float4*>(Ks + (c0 + c) * HDP + d0);
        float dot = 0.0f;
#pragma unroll
        for (int d4 = 0; d4 < kDimsPerThread / 4; ++d4) {
          const float4 kk = kr[d4];
          dot = fmaf(qv[4 * d4 + 0], kk.x, dot);
          dot = fmaf(qv[4 * d4 + 1], kk.y, dot);
          dot = fmaf(qv[4 * d4 + 2], kk.z, dot);
          dot = fmaf(qv[4 * d4 + 3], kk.w, dot);
        }
        s[c] = dot;
      }
      // Sum the partial dot products of the group (lanes differing in the
      // low log2(G) bits): every lane ends with the full score.
#pragma unroll
      for (int o = G / 2; o > 0; o >>= 1) {
#pragma unroll
        for (int c = 0; c < kKeyChunk; ++c) s[c] += __shfl_xor_sync(0xffffffffu, s[c], o);
      }
      float cmax = -INFINITY;
#pragma unroll
      for (int c = 0; c < kKeyChunk; ++c) {
        const int64_t j = j0 + c0 + c;
        const bool vis = c0 + c < nk && j < my_end && (allow == nullptr || allow[j] != 0);
        s[c] = vis ? s[c] * scale : -INFINITY;
        cmax = fmaxf(cmax, s[c]);
      }
      // Online softmax; while nothing is visible yet (m_new = -inf) the
      // state stays zero instead of becoming exp(-inf + inf) = NaN.
      const float m_new = fmaxf(m, cmax);
      const float m_use = m_new == -INFINITY ? 0.0f : m_new;
      const float alpha = expf(m - m_use);
      l *= alpha;
#pragma unroll
      for (int d = 0; d < kDimsPerThread; ++d) acc[d] *= alpha;
#pragma unroll
      for (int c = 0; c < kKeyChunk; ++c) {
        const float pr = expf(s[c] - m_use);
        l += pr;
        const float4* vr = reinterpret_cast<const float4*>(Vs + (c0 + c) * HDP + d0);
#pragma unroll
        for (int d4 = 0; d4 < kDimsPerThread / 4; ++d4) {
          const float4 vv = vr[d4];
          acc[4 * d4 + 0] = fmaf(pr, vv.x, acc[4 * d4 + 0]);
          acc[4 * d4 + 1] = fmaf(pr, vv.y, acc[4 * d4 + 1]);
          acc[4 * d4 + 2] = fmaf(pr, vv.z, acc[4 * d4 + 2]);
          acc[4 * d4 + 3] = fmaf(pr, vv.w, acc[4 * d4 + 3]);
        }
      }
      m = m_new;
    }
  }

  if (!valid) return;
  // A row with no visible key has l = 0 and gives NaN, as the CPU backend's
  // softmax over an all -inf row does.
  const float inv = 1.0f / l;
  float* orow = out + (b * Tq + qi) * ldo + h * hd;
#pragma unroll
  for (int d = 0; d < kDimsPerThread; ++d) {
    if (d0 + d < hd) orow[d0 + d] = acc[d] * inv;
  }
}

// Block reductions over kAttnThreads threads; `red` holds one value per warp.
__device__ float block_max(float v, float* red) {
  v = warp_max(v);
  if (threadIdx.x % 32 == 0) red[threadIdx.x / 32] = v;
  __syncthreads();
  float r = red[0];
  for (int w = 1; w < kAttnThreads / 32; ++w) r = fmaxf(r, red[w]);
  __syncthreads();
  return r;
}
__device__ float block_sum(float v, float* red) {
  v = warp_sum(v);
  if (threadIdx.x % 32 == 0) red[threadIdx.x / 32] = v;
  __syncthreads();
  float r = 0.0f;
  for (int w = 0; w < kAttnThreads / 32; ++w) r += red[w];
  __syncthreads();
  return r;
}

// Any head dim: one block per (query, head, batch), q and the output
// accumulator in shared memory ([hd] each), keys in chunks of
// kAttnThreads (one score per thread), the same online softmax.
__global__ void __launch_bounds__(kAttnThreads)
    attention_rowwise_kernel(const float* __restrict__ q, int64_t ldq, const float* __restrict__ k, int64_t ldk,
                             const float* __restrict__ v, int64_t ldv, int64_t Tq, int64_t Tk, int hd, float scale,
                             MaskArgs mask, float* __restrict__ out, int64_t ldo) {
  extern __shared__ float sh[];
  float* qs = sh;
  float* acc = qs + hd;
  float* ps = acc + hd;
  float* red = ps + kAttnThreads;
  const int64_t i = blockIdx.x, h = blockIdx.y, b = blockIdx.z;
  const int tid = threadIdx.x;
  const float* qrow = q + (b * Tq + i) * ldq + h * hd;
  for (int d = tid; d < hd; d += kAttnThreads) {
    qs[d] = qrow[d];
    acc[d] = 0.0f;
  }
  __syncthreads();
  const int64_t kend = key_end(mask, i, Tk);
  const uint8_t* allow = mask.kind == kMaskExplicit ? mask.allowed + i * Tk : nullptr;
  const float* kb = k + b * Tk * ldk + h * hd;
  const float* vb = v + b * Tk * ldv + h * hd;
  float m = -INFINITY, l = 0.0f;
  for (int64_t j0 = 0; j0 < kend; j0 += kAttnThreads) {
    const int64_t j = j0 + tid;
    float s = -INFINITY;
    if (j < kend && (allow == nullptr || allow[j] != 0)) {
      const float* kr = kb + j * ldk;
      float dot = 0.0f;
      for (int d = 0; d < hd; ++d) dot = fmaf(qs[d], kr[d], dot);
      s = dot * scale;
    }
    const float m_new = fmaxf(m, block_max(s, red));
    const float m_use = m_new == -INFINITY ? 0.0f : m_new;
    const float pr = expf(s - m_use);
    ps[tid] = pr;
    const float psum = block_sum(pr, red);  // its barrier also publishes ps
    const float alpha = expf(m - m_use);
    l = l * alpha + psum;
    m = m_new;
    const int nk = static_cast<int>(kend - j0 < kAttnThreads ? kend - j0 : kAttnThreads);
    for (int d = tid; d < hd; d += kAttnThreads) {
      float a = acc[d] * alpha;
      for (int c = 0; c < nk; ++c) a = fmaf(ps[c], vb[(j0 + c) * ldv + d], a);
      acc[d] = a;
    }
    __syncthreads();  // ps is rewritten by the next chunk
  }
  const float inv = 1.0f / l;  // no visible key: NaN, as the CPU backend
  float* orow = out + (b * Tq + i) * ldo + h * hd;
  for (int d = tid; d < hd; d += kAttnThreads) orow[d] = acc[d] * inv;
}

__global__ void probe_kernel() {}

// ------------------------------------------------------------------ the backend

class CudaBackendImpl final : public CudaBackend {
 public:
  CudaBackendImpl(int device, GemmPrecision precision) : device_(device), precision_(precision) {
    try {
      init();
    } catch (...) {
      release();
      throw;
    }
  }
  ~CudaBackendImpl() override { release(); }
  CudaBackendImpl(const CudaBackendImpl&) = delete;
  CudaBackendImpl& operator=(const CudaBackendImpl&) = delete;

  const char* name() const noexcept override { return "cuda"; }
  // One host thread enqueues all work.
  int threads() const noexcept override { return 1; }
  int device() const noexcept override { return device_; }
  GemmPrecision precision() const noexcept override { return precision_; }
  bool converts_weights() const noexcept override { return reduced(); }
  void* stream() const noexcept override { return stream_; }

  void synchronize() override {
    not_recording("synchronize");
    DeviceScope ds(device_);
    PP_CHECK(cudaStreamSynchronize(stream_));
  }

  bool host_memory() const noexcept override { return false; }
  Buffer allocate(int64_t n) override {
    not_recording("allocate");
    DeviceScope ds(device_);
    auto owner = std::make_shared<DeviceBuffer>(n > 0 ? n : 1);
    float* p = owner->data();
    return Buffer(p, n, std::move(owner));
  }

  HalfBuffer allocate_fp16(int64_t n) override { return device_16<Fp16>("allocate_fp16", n); }
  Bf16Buffer allocate_bf16(int64_t n) override { return device_16<Bf16>("allocate_bf16", n); }

  Buffer allocate_host(int64_t n) override {
    not_recording("allocate_host");
    DeviceScope ds(device_);
    auto owner = std::make_shared<PinnedBuffer>(n > 0 ? n : 1);
    float* p = owner->data();
    std::fill(p, p + (n > 0 ? n : 1), 0.0f);
    return Buffer(p, n, std::move(owner));
  }

  void upload(float* dst, const float* src, int64_t n) override {
    if (n < 0) throw Error("cuda upload: negative count");
    upload_bytes(dst, src, static_cast<size_t>(n) * sizeof(float));
  }
  void download(float* dst, const float* src, int64_t n) override {
    if (n < 0) throw Error("cuda download: negative count");
    download_bytes(dst, src, static_cast<size_t>(n) * sizeof(float));
  }
  void upload_bytes(void* dst, const void* src, size_t bytes) override {
    not_recording("upload");
    if (bytes == 0) return;
    DeviceScope ds(device_);
    // No wait: from pageable memory the runtime has staged the source when
    // this returns; page-locked sources are read by DMA later, which the
    // seam's contract covers (unchanged until the next download/synchronize).
    // The device-side order is the stream's.
    PP_CHECK(cudaMemcpyAsync(dst, src, bytes, cudaMemcpyHostToDevice, stream_));
  }
  void download_bytes(void* dst, const void* src, size_t bytes) override {
    not_recording("download");
    if (bytes == 0) return;
    DeviceScope ds(device_);
    PP_CHECK(cudaMemcpyAsync(dst, src, bytes, cudaMemcpyDeviceToHost, stream_));
    PP_CHECK(cudaStreamSynchronize(stream_));
  }

  // The flash kernels keep scores on chip: attention needs no scratch, and
  // its size limits are the grid's (checked per call).
  void reserve_attention(int64_t max_batch, int64_t max_heads, int64_t max_tokens) override {
    not_recording("reserve_attention");
    if (max_batch > kMaxGridY || max_heads > kMaxGridY) {
      throw Error("cuda reserve_attention: batch " + std::to_string(max_batch) + " / heads " +
                  std::to_string(max_heads) + " exceed the grid limit 65535");
    }
    (void)max_tokens;
  }

  void reserve_linear(int64_t max_rows, int64_t max_k) override {
    not_recording("reserve_linear");
    if (!reduced()) return;
    DeviceScope ds(device_);
    ensure_xconv(max_rows * max_k);
  }

  void prepare_weight(const float* W, int64_t N, int64_t K) override {
    not_recording("prepare_weight");
    if (!reduced()) return;
    DeviceScope ds(device_);
    reduced_weight(W, N, K);
  }

  void clear_weight_cache() override {
    not_recording("clear_weight_cache");
    if (weights_.empty()) return;
    DeviceScope ds(device_);
    PP_CHECK(cudaStreamSynchronize(stream_));
    weights_.clear();  // frees the copies (nothing queued reads them now)
    ++cache_epoch_;  // graphs recorded before read the freed copies
  }

  size_t cached_weights() const noexcept override { return weights_.size(); }

  std::unique_ptr<Graph> record(const std::function<void()>& enqueue) override {
    not_recording("record (recordings do not nest)");
    DeviceScope ds(device_);
    PP_CHECK(cudaStreamBeginCapture(stream_, cudaStreamCaptureModeThreadLocal));
    capturing_ = true;
    std::string failed;
    try {
      enqueue();
    } catch (const std::exception& e) {
      failed = e.what();
    } catch (...) {
      failed = "an exception that is not a std::exception";
    }
    capturing_ = false;
    // The capture always ends, also after a failure (the stream leaves capture mode).
    cudaGraph_t graph = nullptr;
    const cudaError_t end = cudaStreamEndCapture(stream_, &graph);
    if (!failed.empty() || end != cudaSuccess) {
      if (graph != nullptr) cudaGraphDestroy(graph);
      cudaGetLastError();  // capture errors are not sticky: leave none for the next checked call
      std::string msg = "cuda record: nothing was recorded or run: ";
      if (!failed.empty()) msg += "an operator failed while recording: " + failed;
      if (end != cudaSuccess) {
        msg += std::string(failed.empty() ? "" : "; ") + "cudaStreamEndCapture failed: " + cudaGetErrorName(end) +
               " (" + cudaGetErrorString(end) + ")";
      }
      throw Error(msg);
    }
    cudaGraphExec_t exec = nullptr;
    const cudaError_t inst = cudaGraphInstantiate(&exec, graph, 0);
    cudaGraphDestroy(graph);
    if (inst != cudaSuccess) {
      cudaGetLastError();
      throw_cuda(inst, "cudaGraphInstantiate (cuda record)");
    }
    recorded_any_ = true;
    return std::make_unique<CudaGraph>(exec, device_, id_, cache_epoch_);
  }

  void replay(Graph& g) override {
    not_recording("replay");
    auto* cg = dynamic_cast<CudaGraph*>(&g);
    if (cg == nullptr || cg->owner() != id_) throw Error("cuda replay: the graph was not recorded by this backend");
    if (cg->epoch() != cache_epoch_) {
      throw Error("cuda replay: the graph was recorded before clear_weight_cache() freed the reduced-precision "
                  "weights it reads; record it again");
    }
    DeviceScope ds(device_);
    PP_CHECK(cudaGraphLaunch(cg->exec(), stream_));
  }

  void do_linear(ConstMatrixView xv, ConstMatrixView wv, const float* b, MatrixView yv, Activation act) override {
    gemm_bias_act(xv.data, xv.rows, xv.cols, xv.ld, wv.data, b, wv.rows, yv.data, yv.ld, act);
  }
  void gemm_bias_act(const float* x, int64_t M, int64_t K, int64_t ldx, const float* W, const float* b, int64_t N,
                     float* y, int64_t ldy, Activation act) {
    if (M <= 0 || N <= 0) return;
    DeviceScope ds(device_);
    if (K <= 0) {
      // An empty product: y = act(b) (or act(0)).
      PP_CHECK(cudaMemset2DAsync(y, static_cast<size_t>(ldy) * sizeof(float), 0, static_cast<size_t>(N) * sizeof(float),
                                 static_cast<size_t>(M), stream_));
    } else {
      gemm(x, M, K, ldx, W, N, y, ldy);
    }
    if (b == nullptr && act == Activation::kNone) return;
    with_activation(act, [&](auto a) {
      constexpr Activation A = decltype(a)::value;
      if (b != nullptr) {
        bias_act_kernel<A, true><<<row_grid(M, N), kRowThreads, 0, stream_>>>(y, ldy, M, N, b);
      } else {
        bias_act_kernel<A, false><<<row_grid(M, N), kRowThreads, 0, stream_>>>(y, ldy, M, N, nullptr);
      }
    });
    PP_CHECK_LAUNCH("bias_act_kernel");
  }

  void do_layernorm(ConstMatrixView x, const Norm& n, MatrixView y) override {
    DeviceScope ds(device_);
    layernorm_kernel<false, false><<<norm_blocks(x.rows), kNormThreads, 0, stream_>>>(
        const_cast<float*>(x.data), x.rows, x.cols, x.ld, nullptr, 0, nullptr, n.gamma, n.beta, n.eps, y.data, y.ld);
    PP_CHECK_LAUNCH("layernorm_kernel");
  }

  void do_add_scaled_layernorm(MatrixView xv, ConstMatrixView yv, const float* scale, const Norm& n,
                               MatrixView ov) override {
    float* x = xv.data;
    const float* y = yv.data;
    float* out = ov.data;
    const int64_t M = xv.rows, D = xv.cols, ldx = xv.ld, ldy = yv.ld, ldo = ov.ld;
    const float* gamma = n.gamma;
    const float* beta = n.beta;
    const float eps = n.eps;
    DeviceScope ds(device_);
    if (scale != nullptr) {
      layernorm_kernel<true, true><<<norm_blocks(M), kNormThreads, 0, stream_>>>(x, M, D, ldx, y, ldy, scale, gamma,
                                                                                 beta, eps, out, ldo);
    } else {
      layernorm_kernel<true, false><<<norm_blocks(M), kNormThreads, 0, stream_>>>(x, M, D, ldx, y, ldy, nullptr,
                                                                                  gamma, beta, eps, out, ldo);
    }
    PP_CHECK_LAUNCH("layernorm_kernel (add_scaled_layernorm)");
  }

  void do_add_rows(MatrixView x, ConstMatrixView y, RowBroadcast r) override {
    DeviceScope ds(device_);
    add_rows_kernel<<<row_grid(x.rows, x.cols), kRowThreads, 0, stream_>>>(x.data, x.rows, x.cols, x.ld, y.data, y.ld,
                                                                           r.div, r.mod);
    PP_CHECK_LAUNCH("add_rows_kernel");
  }

  void do_copy(float* dst, const float* src, int64_t n) override {
    DeviceScope ds(device_);
    PP_CHECK(cudaMemcpyAsync(dst, src, static_cast<size_t>(n) * sizeof(float), cudaMemcpyDeviceToDevice, stream_));
  }

  void do_activate(float* x, int64_t n, Activation act) override {
    DeviceScope ds(device_);
    const int64_t blocks = std::min<int64_t>((n + kRowThreads - 1) / kRowThreads, 65535);
    with_activation(act, [&](auto a) {
      constexpr Activation A = decltype(a)::value;
      activate_kernel<A><<<static_cast<unsigned>(blocks), kRowThreads, 0, stream_>>>(x, n);
    });
    PP_CHECK_LAUNCH("activate_kernel");
  }

  void do_sampler_step(float* x, const float* eps, int64_t n, const SamplerStep& k, const float* noise) override {
    DeviceScope ds(device_);
    const int64_t blocks = std::min<int64_t>((n + kRowThreads - 1) / kRowThreads, 65535);
    sampler_step_kernel<<<static_cast<unsigned>(blocks), kRowThreads, 0, stream_>>>(x, eps, n, k, noise);
    PP_CHECK_LAUNCH("sampler_step_kernel");
  }

  void do_swiglu(ConstMatrixView x, MatrixView y) override {
    DeviceScope ds(device_);
    swiglu_kernel<<<row_grid(y.rows, y.cols), kRowThreads, 0, stream_>>>(x.data, y.rows, y.cols, x.ld, y.data, y.ld);
    PP_CHECK_LAUNCH("swiglu_kernel");
  }

  void do_add_scaled(MatrixView xv, ConstMatrixView yv, const float* scale) override {
    float* x = xv.data;
    const float* y = yv.data;
    const int64_t M = xv.rows, D = xv.cols, ldx = xv.ld, ldy = yv.ld;
    DeviceScope ds(device_);
    if (scale != nullptr) {
      add_scaled_kernel<true><<<row_grid(M, D), kRowThreads, 0, stream_>>>(x, M, D, ldx, y, ldy, scale);
    } else {
      add_scaled_kernel<false><<<row_grid(M, D), kRowThreads, 0, stream_>>>(x, M, D, ldx, y, ldy, nullptr);
    }
    PP_CHECK_LAUNCH("add_scaled_kernel");
  }

  void do_rope(MatrixView xv, const RopeParams& p) override {
    const auto [x, ldx, B, T, first, heads, hd, cos, sin, R, pairing] = unpack(xv, p);
    const int64_t n = T - first;
    if (n <= 0 || R <= 0 || B <= 0 || heads <= 0) return;
    const int64_t pairs = heads * (R / 2);
    if (pairs == 0) return;
    DeviceScope ds(device_);
    const dim3 grid(static_cast<unsigned>((pairs + kRowThreads - 1) / kRowThreads),
                    static_cast<unsigned>(std::min<int64_t>(B * n, kMaxGridY)));
    if (pairing == RopePairing::kInterleaved) {
      rope_kernel<true><<<grid, kRowThreads, 0, stream_>>>(x, ldx, B * n, n, T, first, heads, hd, cos, sin, R);
    } else {
      rope_kernel<false><<<grid, kRowThreads, 0, stream_>>>(x, ldx, B * n, n, T, first, heads, hd, cos, sin, R);
    }
    PP_CHECK_LAUNCH("rope_kernel");
  }

  void do_attention(ConstMatrixView qv, ConstMatrixView kv, ConstMatrixView vv, const AttentionParams& p,
                    MatrixView ov) override {
    const auto [q, k, v, out, ldq, ldk, ldv, ldo, B, Tq, Tk, heads, hd, scale, mask] = unpack(qv, kv, vv, p, ov);
    // Shapes, masks and empty outputs were checked by Backend::attention;
    // what is left are this backend's own limits.
    if (B > kMaxGridY || heads > kMaxGridY) throw Error("cuda attention: batch or heads exceed the grid limit 65535");
    DeviceScope ds(device_);
    const MaskArgs ma{static_cast<int>(mask.kind), mask.frame_tokens, mask.query_offset, mask.allowed};
    const int ihd = static_cast<int>(hd);
    if (hd <= 16) {
      launch_flash<16>(q, ldq, k, ldk, v, ldv, B, Tq, Tk, heads, ihd, scale, ma, out, ldo);
    } else if (hd <= 32) {
      launch_flash<32>(q, ldq, k, ldk, v, ldv, B, Tq, Tk, heads, ihd, scale, ma, out, ldo);
    } else if (hd <= 64) {
      launch_flash<64>(q, ldq, k, ldk, v, ldv, B, Tq, Tk, heads, ihd, scale, ma, out, ldo);
    } else if (hd <= 128) {
      launch_flash<128>(q, ldq, k, ldk, v, ldv, B, Tq, Tk, heads, ihd, scale, ma, out, ldo);
    } else if (hd <= 256) {
      launch_flash<256>(q, ldq, k, ldk, v, ldv, B, Tq, Tk, heads, ihd, scale, ma, out, ldo);
    } else {
      const size_t smem = (2 * static_cast<size_t>(hd) + kAttnThreads + kAttnThreads / 32) * sizeof(float);
      if (smem > 48 * 1024) throw Error("cuda attention: head_dim " + std::to_string(hd) + " is too large");
      if (Tq > INT_MAX) throw Error("cuda attention: too many queries");
      const dim3 grid(static_cast<unsigned>(Tq), static_cast<unsigned>(heads), static_cast<unsigned>(B));
      attention_rowwise_kernel<<<grid, kAttnThreads, smem, stream_>>>(q, ldq, k, ldk, v, ldv, Tq, Tk, ihd, scale, ma,
                                                                       out, ldo);
      PP_CHECK_LAUNCH("attention_rowwise_kernel");
    }
  }

  void do_patch_embed(const ImageBatch& im, int64_t p, ConstMatrixView weight, const float* bias, float* scratch,
                      MatrixView out) override {
    const float* pixels = im.pixels;
    const int64_t B = im.batch, C = im.channels, H = im.height, W = im.width;
    const int64_t gh = H / p, gw = W / p, K = C * p * p;
    const int64_t total = B * gh * gw * K;
    if (total <= 0) return;
    DeviceScope ds(device_);
    const int64_t blocks = std::min<int64_t>((total + kRowThreads - 1) / kRowThreads, 65535);
    im2col_kernel<<<static_cast<unsigned>(blocks), kRowThreads, 0, stream_>>>(pixels, B, C, H, W, p, scratch);
    PP_CHECK_LAUNCH("im2col_kernel");
    gemm_bias_act(scratch, B * gh * gw, K, K, weight.data, bias, weight.rows, out.data, out.ld, Activation::kNone);
  }

 private:
  static constexpr int kNormThreads = 128;  // 4 rows (warps) per block
  static unsigned norm_blocks(int64_t M) {
    return static_cast<unsigned>((M + kNormThreads / 32 - 1) / (kNormThreads / 32));
  }
  static constexpr size_t kCublasWorkspace = 32u << 20;  // the size cuBLAS recommends for Hopper

  // A weight or an input in the reduced type of precision_: the buffer of
  // that type is set, the other is empty. Freed with the last copy.
  struct Reduced {
    HalfBuffer fp16;
    Bf16Buffer bf16;
    void* data() const noexcept {
      return fp16.data() != nullptr ? static_cast<void*>(fp16.data()) : static_cast<void*>(bf16.data());
    }
    int64_t size() const noexcept { return fp16.data() != nullptr ? fp16.size() : bf16.size(); }
  };
  struct Cached {
    Reduced copy;
    int64_t count = 0;
    uint64_t generation = 0;  // of the DeviceBuffer holding the weight (0: not one)
  };

  bool reduced() const noexcept { return precision_ == GemmPrecision::kFp16 || precision_ == GemmPrecision::kBf16; }

  // Device memory for n values of a 16-bit type, freed with the last copy
  // of the buffer (the deleter runs even when the control block cannot be
  // allocated).
  template <class T>
  TypedBuffer<T> device_16(const char* what, int64_t n) {
    static_assert(sizeof(T) == 2, "16-bit element types only");
    not_recording(what);
    if (n < 0) throw Error(std::string("cuda ") + what + ": negative size " + std::to_string(n));
    DeviceScope ds(device_);
    void* p = nullptr;
    const size_t bytes = static_cast<size_t>(std::max<int64_t>(n, 1)) * sizeof(T);
    const cudaError_t e = cudaMalloc(&p, bytes);
    if (e != cudaSuccess) {
      cudaGetLastError();
      throw_cuda(e, (std::string(what) + ": cudaMalloc(" + std::to_string(bytes) + " bytes)").c_str());
    }
    return TypedBuffer<T>(static_cast<T*>(p), n, std::shared_ptr<void>(p, [](void* q) { cudaFree(q); }));
  }
  Reduced allocate_reduced(int64_t n) {
    Reduced r;
    if (precision_ == GemmPrecision::kFp16) {
      r.fp16 = device_16<Fp16>("fp16 copy", n);
    } else {
      r.bf16 = device_16<Bf16>("bf16 copy", n);
    }
    return r;
  }

  void init() {
    int count = 0;
    PP_CHECK(cudaGetDeviceCount(&count));
    if (device_ < 0 || device_ >= count) {
      throw Error("make_cuda_backend: device " + std::to_string(device_) + " does not exist (" +
                  std::to_string(count) + " CUDA devices)");
    }
    PP_CHECK(cudaSetDevice(device_));
    PP_CHECK(cudaStreamCreateWithFlags(&stream_, cudaStreamNonBlocking));
    PP_CHECK(cublasCreate(&handle_));
    PP_CHECK(cublasSetStream(handle_, stream_));
    PP_CHECK(cudaMalloc(&workspace_, kCublasWorkspace));
    PP_CHECK(cublasSetWorkspace(handle_, workspace_, kCublasWorkspace));
    PP_CHECK(cublasSetMathMode(handle_, precision_ == GemmPrecision::kTf32 ? CUBLAS_TF32_TENSOR_OP_MATH
                                                                           : CUBLAS_DEFAULT_MATH));
    // Kernels of this binary must exist for the device.
    cudaFuncAttributes attr{};
    PP_CHECK(cudaFuncGetAttributes(&attr, probe_kernel));
    if (reduced()) {
      Allocations::get().subscribe(&freed_);
      subscribed_ = true;
    }
  }

  void release() noexcept {
    if (subscribed_) Allocations::get().unsubscribe(&freed_);
    subscribed_ = false;
    DeviceScope ds(device_, true);
    if (stream_ != nullptr) cudaStreamSynchronize(stream_);
    weights_.clear();  // the buffers' owners free the device memory
    xconv_ = Reduced{};
    retired_.clear();
    if (handle_ != nullptr) cublasDestroy(handle_);
    handle_ = nullptr;
    if (workspace_ != nullptr) cudaFree(workspace_);
    workspace_ = nullptr;
    if (stream_ != nullptr) cudaStreamDestroy(stream_);
    stream_ = nullptr;
  }

  // Operators only while recording (Backend::record's contract).
  void not_recording(const char* what) const {
    if (capturing_) {
      throw Error(std::string("cuda ") + what +
                  ": not allowed while recording a graph (inside Backend::record only operators may be called)");
    }
  }

  // Grows the converted-input scratch to `count` reduced values. Once a
  // graph was recorded the old one is kept until the backend goes (graphs
  // name it); before, it is freed after the work queued on it.
  void ensure_xconv(int64_t count) {
    if (count <= xconv_.size()) return;
    if (capturing_) {
      throw Error("cuda linear: the converted-input scratch must grow to " + std::to_string(count) + " " +
                  to_string(precision_) + " values, which allocates and cannot be recorded; run the sequence once "
                  "eagerly first, or reserve_linear() at load");
    }
    if (xconv_.data() != nullptr && !recorded_any_) {
      PP_CHECK(cudaStreamSynchronize(stream_));  // queued products may still read it
      xconv_ = Reduced{};                        // frees it
    }
    Reduced grown = allocate_reduced(count);
    if (xconv_.data() != nullptr) retired_.push_back(std::move(xconv_));
    xconv_ = std::move(grown);
  }

  // Drops the converted copies of weights whose DeviceBuffer was freed since
  // the last call (not while recording: freeing waits for the device).
  void evict_freed() {
    if (capturing_) return;
    Allocations::get().take_freed(&freed_, freed_now_);
    if (freed_now_.empty()) return;
    bool synced = false;
    for (auto it = weights_.begin(); it != weights_.end();) {
      const uint64_t g = it->second.generation;
      if (g != 0 && std::find(freed_now_.begin(), freed_now_.end(), g) != freed_now_.end()) {
        if (!synced) PP_CHECK(cudaStreamSynchronize(stream_));  // queued products may still read it
        synced = true;
        it = weights_.erase(it);  // frees the copy
      } else {
        ++it;
      }
    }
  }

  // Fp16 / Bf16 hold the bits of CUDA's __half / __nv_bfloat16.
  template <class T>
  void convert(const float* src, int64_t M, int64_t K, int64_t lds, T* dst) {
    convert_kernel<T><<<row_grid(M, K), kRowThreads, 0, stream_>>>(src, M, K, lds, dst);
    PP_CHECK_LAUNCH("convert_kernel");
  }
  void convert_reduced(const float* src, int64_t M, int64_t K, int64_t lds, const Reduced& dst) {
    if (dst.fp16.data() != nullptr) {
      convert(src, M, K, lds, reinterpret_cast<__half*>(dst.fp16.data()));
    } else {
      convert(src, M, K, lds, reinterpret_cast<__nv_bfloat16*>(dst.bf16.data()));
    }
  }

  // The weight in the reduced type, converted on first use and cached by
  // pointer. Converted again when the pointer now lies in another
  // DeviceBuffer than when cached (freed and reallocated at the same
  // address) or the size differs.
  const void* reduced_weight(const float* W, int64_t N, int64_t K) {
    evict_freed();
    const int64_t count = N * K;
    const uint64_t generation = Allocations::get().generation(W);
    auto it = weights_.find(W);
    if (it != weights_.end() && it->second.count == count && it->second.generation == generation) {
      return it->second.copy.data();
    }
    if (capturing_) {
      throw Error(std::string("cuda linear: weight [") + std::to_string(N) + ", " + std::to_string(K) + "] has no " +
                  to_string(precision_) + " copy yet; converting it allocates, which cannot be recorded: run the "
                  "sequence once eagerly first, or prepare_weight() it at load");
    }
    if (it != weights_.end()) {
      PP_CHECK(cudaStreamSynchronize(stream_));
      weights_.erase(it);  // frees the stale copy
    }
    Cached c;
    c.count = count;
    c.generation = generation;
    c.copy = allocate_reduced(count);
    convert_reduced(W, N, K, K, c.copy);  // on failure c frees the copy
    void* data = c.copy.data();
    weights_.emplace(W, std::move(c));
    return data;
  }

  // Row-major y[M,N] = x[M,K] W[N,K]^T as column-major y^T[N,M] = W x^T:
  // W read transposed (lda K), x as is (ldb ldx), y with ldc ldy.
  void gemm(const float* x, int64_t M, int64_t K, int64_t ldx, const float* W, int64_t N, float* y, int64_t ldy) {
    const int m = to_int(N, "linear N"), n = to_int(M, "linear M"), kk = to_int(K, "linear K");
    const int lda = kk, ldb = to_int(ldx, "linear ldx"), ldc = to_int(ldy, "linear ldy");
    const float alpha = 1.0f, beta = 0.0f;
    if (!reduced()) {
      const cublasComputeType_t compute =
          precision_ == GemmPrecision::kTf32 ? CUBLAS_COMPUTE_32F_FAST_TF32 : CUBLAS_COMPUTE_32F;
      PP_CHECK(cublasGemmEx(handle_, CUBLAS_OP_T, CUBLAS_OP_N, m, n, kk, &alpha, W, CUDA_R_32F, lda, x, CUDA_R_32F,
                            ldb, &beta, y, CUDA_R_32F, ldc, compute, CUBLAS_GEMM_DEFAULT));
      return;
    }
    const cudaDataType_t type = precision_ == GemmPrecision::kFp16 ? CUDA_R_16F : CUDA_R_16BF;
    const void* Wr = reduced_weight(W, N, K);
    ensure_xconv(M * K);
    convert_reduced(x, M, K, ldx, xconv_);
    PP_CHECK(cublasGemmEx(handle_, CUBLAS_OP_T, CUBLAS_OP_N, m, n, kk, &alpha, Wr, type, lda, xconv_.data(), type, kk,
                          &beta,
                          y, CUDA_R_32F, ldc, CUBLAS_COMPUTE_32F, CUBLAS_GEMM_DEFAULT));
  }

  template <int HDP>
  void launch_flash(const float* q, int64_t ldq, const float* k, int64_t ldk, const float* v, int64_t ldv, int64_t B,
                    int64_t Tq, int64_t Tk, int64_t heads, int hd, float scale, const MaskArgs& ma, float* out,
                    int64_t ldo) {
    constexpr int QB = kAttnThreads / (HDP / kDimsPerThread);
    const int64_t qblocks = (Tq + QB - 1) / QB;
    if (qblocks > INT_MAX) throw Error("cuda attention: too many queries");
    const dim3 grid(static_cast<unsigned>(qblocks), static_cast<unsigned>(heads), static_cast<unsigned>(B));
    flash_attention_kernel<HDP><<<grid, kAttnThreads, 0, stream_>>>(q, ldq, k, ldk, v, ldv, Tq, Tk, hd, scale, ma, out,
                                                                     ldo);
    PP_CHECK_LAUNCH("flash_attention_kernel");
  }

  int device_;
  GemmPrecision precision_;
  cudaStream_t stream_ = nullptr;
  cublasHandle_t handle_ = nullptr;
  void* workspace_ = nullptr;
  Reduced xconv_;                 // the converted-input scratch
  std::vector<Reduced> retired_;  // outgrown xconv_ buffers that graphs may name
  std::unordered_map<const float*, Cached> weights_;
  Allocations::Listener freed_;     // DeviceBuffers freed (reduced precisions: subscribed)
  std::vector<uint64_t> freed_now_;
  bool subscribed_ = false;
  bool capturing_ = false;  // inside record()
  bool recorded_any_ = false;  // a graph exists (or existed) that may name xconv_
  uint64_t cache_epoch_ = 0;  // bumped when clear_weight_cache() frees converted weights
  const uint64_t id_ = next_backend_id.fetch_add(1);
};

}  // namespace

// ------------------------------------------------------------------ entry points

bool cuda_available(std::string* why, int device) {
  auto no = [&](const std::string& reason) {
    if (why != nullptr) *why = reason;
    cudaGetLastError();  // leave no error behind for later calls
    return false;
  };
  int count = 0;
  cudaError_t e = cudaGetDeviceCount(&count);
  if (e != cudaSuccess) return no(std::string("no CUDA device (cudaGetDeviceCount: ") + cudaGetErrorString(e) + ")");
  if (count == 0) return no("no CUDA device (cudaGetDeviceCount: 0 devices)");
  if (device < 0 || device >= count) {
    return no("device " + std::to_string(device) + " does not exist (" + std::to_string(count) + " CUDA device" +
              (count == 1 ? "" : "s") + ": 0.." + std::to_string(count - 1) + ")");
  }
  const std::string dev = "CUDA device " + std::to_string(device);
  int prev = -1;
  cudaGetDevice(&prev);
  struct Restore {
    int dev;
    ~Restore() {
      if (dev >= 0) cudaSetDevice(dev);
    }
  } restore{prev};
  e = cudaSetDevice(device);
  if (e == cudaSuccess) e = cudaFree(nullptr);  // creates the context
  if (e != cudaSuccess) return no(dev + " unusable (" + cudaGetErrorString(e) + ")");
  cudaFuncAttributes attr{};
  e = cudaFuncGetAttributes(&attr, probe_kernel);
  if (e != cudaSuccess) {
    cudaDeviceProp prop{};
    cudaGetDeviceProperties(&prop, device);
    return no("no kernel image for " + dev + " (" + prop.name + ", sm_" + std::to_string(prop.major) +
              std::to_string(prop.minor) + "; built for " PP_CUDA_ARCHS "): " + cudaGetErrorString(e));
  }
  if (why != nullptr) why->clear();
  return true;
}

std::unique_ptr<CudaBackend> make_cuda_backend(int device, GemmPrecision precision) {
  return std::make_unique<CudaBackendImpl>(device, precision);
}

DeviceBuffer::DeviceBuffer(int64_t count) {
  if (count <= 0) return;
  void* p = nullptr;
  const cudaError_t e = cudaMalloc(&p, static_cast<size_t>(count) * sizeof(float));
  if (e != cudaSuccess) {
    cudaGetLastError();
    throw_cuda(e, ("cudaMalloc(" + std::to_string(count * static_cast<int64_t>(sizeof(float))) + " bytes)").c_str());
  }
  data_ = static_cast<float*>(p);
  count_ = count;
  Allocations::get().add(p, static_cast<size_t>(count) * sizeof(float));
}
DeviceBuffer::~DeviceBuffer() {
  if (data_ != nullptr) {
    Allocations::get().remove(data_);
    cudaFree(data_);
  }
}
DeviceBuffer::DeviceBuffer(DeviceBuffer&& o) noexcept
    : data_(std::exchange(o.data_, nullptr)), count_(std::exchange(o.count_, 0)) {}
DeviceBuffer& DeviceBuffer::operator=(DeviceBuffer&& o) noexcept {
  std::swap(data_, o.data_);
  std::swap(count_, o.count_);
  return *this;
}

PinnedBuffer::PinnedBuffer(int64_t count) {
  if (count <= 0) return;
  void* p = nullptr;
  const cudaError_t e = cudaMallocHost(&p, static_cast<size_t>(count) * sizeof(float));
  if (e != cudaSuccess) {
    cudaGetLastError();
    throw_cuda(e, ("cudaMallocHost(" + std::to_string(count * static_cast<int64_t>(sizeof(float))) + " bytes)").c_str());
  }
  data_ = static_cast<float*>(p);
  count_ = count;
}
PinnedBuffer::~PinnedBuffer() {
  if (data_ != nullptr) cudaFreeHost(data_);
}
PinnedBuffer::PinnedBuffer(PinnedBuffer&& o) noexcept
    : data_(std::exchange(o.data_, nullptr)), count_(std::exchange(o.count_, 0)) {}
PinnedBuffer& PinnedBuffer::operator=(PinnedBuffer&& o) noexcept {
  std::swap(data_, o.data_);
  std::swap(count_, o.count_);
  return *this;
}

}  // namespace pp::engine
