#pragma once
/// @file
/// The backend seam: every numerical operator the models use. Model code
/// (one definition per model) calls only these; the CPU backend implements
/// them with Eigen and OpenMP, a CUDA backend implements the same interface.
///
/// Conventions: float32, row-major, activations as [rows, features]
/// matrices passed as views (pp/engine/views.hpp: data, rows, cols and row
/// stride, so views into a fused QKV buffer need no copy); per-feature
/// vectors (bias, LayerNorm gamma and beta, LayerScale) as pointers whose
/// length the matrices fix. Pointers refer to backend memory (host memory for
/// the CPU backend). Operators never allocate: scratch space is reserved by
/// reserve_*() at load time, for the worst case.
///
/// Preconditions are checked once, here, for every backend: each public
/// operator validates its operands (shapes that agree, strides >= widths,
/// no null operand, positive divisors, head counts that divide the width,
/// masks that name their data) and throws pp::Error naming the operator, the
/// operand, what was expected and what was given; then it calls the
/// backend's protected do_*() implementation, which may assume them. An
/// operator with an empty output returns without calling it. Limits of one
/// backend (a CUDA grid dimension, shared memory per head) stay in that
/// backend.
/// Thread-safety: one caller at a time per backend object.

#include <cstddef>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <string_view>
#include <utility>

#include "pp/engine/views.hpp"

namespace pp::engine {

enum class Activation { kNone, kGeluExact, kGeluTanh, kRelu, kSilu, kMish };

/// An activation's name as Hugging Face's ACT2FN spells it: "gelu",
/// "gelu_pytorch_tanh", "relu", "silu", "mish" ("none" for kNone).
const char* to_string(Activation a) noexcept;
/// The activation an ACT2FN name or alias stands for ("gelu_new" and
/// "gelu_fast" are the tanh GELU, "swish" is SiLU); false when unknown.
bool parse_activation(std::string_view name, Activation& out) noexcept;

/// Which dimension of a head a rotary embedding rotates dimension d with.
enum class RopePairing {
  kHalf,         ///< rotate_half: d < R/2 pairs with d + R/2 (LLaMA, DINOv3)
  kInterleaved,  ///< 2i pairs with 2i + 1 (V-JEPA 2)
};

/// Which keys a query may attend to. Tokens are grouped in frames of
/// `frame_tokens` consecutive tokens (block-causal). Query row i stands for
/// sequence position i + query_offset (a suffix of the queries, e.g. only
/// the last token in a network's last layer), keys for positions 0..Tk-1.
struct AttentionMask {
  enum class Kind {
    kNone,          ///< full attention
    kBlockCausal,   ///< key j visible to query i iff frame(j) <= frame(i)
    kTokenCausal,   ///< key j visible iff j <= i
    kExplicit,      ///< allowed[i * keys + j] != 0
  };
  Kind kind = Kind::kNone;
  int64_t frame_tokens = 1;
  const uint8_t* allowed = nullptr;  ///< kExplicit: [Tq, Tk] row-major, indexed by query row
  int64_t query_offset = 0;

  bool visible(int64_t i, int64_t j, int64_t keys) const noexcept {
    switch (kind) {
      case Kind::kNone: return true;
      case Kind::kBlockCausal: return j / frame_tokens <= (i + query_offset) / frame_tokens;
      case Kind::kTokenCausal: return j <= i + query_offset;
      case Kind::kExplicit: return allowed[i * keys + j] != 0;
    }
    return true;
  }
  /// One past the last key query row i may see (keys beyond need no work).
  int64_t key_end(int64_t i, int64_t keys) const noexcept {
    switch (kind) {
      case Kind::kBlockCausal: {
        const int64_t e = ((i + query_offset) / frame_tokens + 1) * frame_tokens;
        return e < keys ? e : keys;
      }
      case Kind::kTokenCausal: {
        const int64_t e = i + query_offset + 1;
        return e < keys ? e : keys;
      }
      default: return keys;
    }
  }
};

/// A recorded sequence of operators that a backend can replay (a CUDA
/// graph on the CUDA backend). Opaque; made by Backend::record(), replayed
/// by the same backend's replay(), destroyed like any object.
class Graph {
 public:
  virtual ~Graph() = default;
};

/// The per-step coefficients of a diffusion sampler update (diffusers'
/// schedulers with epsilon prediction), computed on the host in float32.
struct SamplerStep {
  float sb = 0, sa = 1;   ///< sqrt(1 - alphabar_t), sqrt(alphabar_t)
  float sap = 1;          ///< sqrt(alphabar_prev)
  float s1ap = 0;         ///< sqrt(1 - alphabar_prev) (DDIM)
  float c0 = 0, c1 = 0;   ///< DDPM posterior mean: c0 * x0 + c1 * x
  float sd = 0;           ///< DDPM posterior standard deviation
  bool ddim = true;       ///< DDIM with eta 0; else DDPM
  bool clip = false;      ///< clip x0 to [-1, 1]
};

/// LayerNorm over each row: (x - mean) / sqrt(var + eps) * gamma + beta,
/// gamma and beta [D] in backend memory.
struct Norm {
  const float* gamma = nullptr;
  const float* beta = nullptr;
  float eps = 1e-5f;
};

/// Which row of a broadcast operand row i of the output uses:
/// (i / div) % mod. Position embeddings: {1, M}; one row per frame: {tokens
/// per frame, frames}; one row per token of a frame: {1, tokens per frame};
/// one row for all: {1, 1}.
struct RowBroadcast {
  int64_t div = 1;
  int64_t mod = 1;
};

/// Multi-head attention over `batch` sequences: q [batch * Tq, heads *
/// head_dim], k and v [batch * Tk, heads * head_dim]; Tq, Tk and head_dim
/// follow from the views.
struct AttentionParams {
  int64_t batch = 1;
  int64_t heads = 1;
  float scale = 1.0f;  ///< applied to q k^T, usually 1 / sqrt(head_dim)
  AttentionMask mask;
};

/// Rotary position embedding of tokens first..T-1 of each of `batch`
/// sequences of a [batch * T, heads * head_dim] view; token t uses row
/// t - first of the tables cos, sin [T - first, rot_dims] (backend memory).
struct RopeParams {
  int64_t batch = 1;
  int64_t first = 0;  ///< tokens before it (CLS, registers) are not rotated
  int64_t heads = 1;
  const float* cos = nullptr;
  const float* sin = nullptr;
  int64_t rot_dims = 0;  ///< dimensions >= rot_dims of each head are unchanged
  RopePairing pairing = RopePairing::kHalf;
};

/// A batch of images, planar: pixels [batch, channels, height, width].
struct ImageBatch {
  const float* pixels = nullptr;
  int64_t batch = 0;
  int64_t channels = 0;
  int64_t height = 0;
  int64_t width = 0;
};

/// Precision of the products inside linear() and patch_embed(); every other
/// operator (attention included) computes in float32.
enum class GemmPrecision {
  kFp32,  ///< IEEE float32 products (CPU: OpenBLAS sgemm; cuBLAS CUBLAS_COMPUTE_32F, no tensor-core rounding)
  kTf32,  ///< CUDA: float32 operands rounded to TF32 on the tensor cores, float32 accumulation
  kFp16,  ///< CUDA: operands converted to half, float32 accumulation and output
  kBf16,  ///< operands converted to bfloat16, float32 accumulation and output (CPU: oneDNN, CUDA: cuBLAS)
};
const char* to_string(GemmPrecision p) noexcept;

/// Attention operands unpacked as backend kernels take them (for backend
/// implementations; Backend::unpack): sequence lengths from the views' rows,
/// head_dim from their width.
struct AttentionCall {
  const float* q;
  const float* k;
  const float* v;
  float* out;
  int64_t ldq, ldk, ldv, ldo, batch, tq, tk, heads, head_dim;
  float scale;
  AttentionMask mask;
};
/// Rotary operands unpacked likewise.
struct RopeCall {
  float* x;
  int64_t ldx, batch, tokens, first, heads, head_dim;
  const float* cos;
  const float* sin;
  int64_t rot_dims;
  RopePairing pairing;
};

class Backend {
 public:
  virtual ~Backend() = default;
  virtual const char* name() const noexcept = 0;
  virtual int threads() const noexcept = 0;
  /// The precision of this backend's products (fp32 unless made otherwise).
  virtual GemmPrecision precision() const noexcept { return GemmPrecision::kFp32; }
  /// True when the backend keeps its own converted copies of weights (the
  /// reduced precisions), which it can only do for weights in its own
  /// memory (allocate(): it follows their lifetime, so a freed weight's copy
  /// is dropped). Model code then places weights there also on host-memory
  /// backends (blocks.hpp, place_weight).
  virtual bool converts_weights() const noexcept { return false; }
  /// The library kernel of the products where a library picks it at run
  /// time for this CPU (the CPU's bf16 products: oneDNN's name, e.g.
  /// "brg:avx512_core_amx_bf16", after the first product); empty otherwise.
  virtual std::string kernel_info() const { return {}; }

  /// True when backend memory is host memory (the CPU backend): model code
  /// may then use host arrays as operands directly and skip the copies.
  virtual bool host_memory() const noexcept = 0;
  /// Backend memory for n floats. Call at load, not per inference.
  virtual Buffer allocate(int64_t n) = 0;
  /// Host memory for n floats that upload() and download() move fastest
  /// (page-locked on CUDA, ordinary memory by default). Call at load.
  virtual Buffer allocate_host(int64_t n);
  /// Backend memory for n bytes (explicit attention masks). Call at load.
  /// The default takes it from allocate(), rounded up to whole floats.
  virtual ByteBuffer allocate_bytes(int64_t n);
  /// Backend memory for n 16-bit values (reduced-precision copies of
  /// weights and activations). Call at load. The defaults take it from
  /// allocate(), rounded up to whole floats.
  virtual HalfBuffer allocate_fp16(int64_t n);
  virtual Bf16Buffer allocate_bf16(int64_t n);
  /// Host -> backend memory copy of n floats, after the work enqueued
  /// before it. Returns without waiting for the device: ordinary (pageable)
  /// `src_host` memory may be reused at once; page-locked memory (a CUDA
  /// PinnedBuffer, copied straight by DMA) must stay unchanged until the
  /// next download() or synchronize().
  virtual void upload(float* dst, const float* src_host, int64_t n) = 0;
  /// Backend memory -> host copy of n floats, after the work enqueued
  /// before it; returns when the values are in `dst_host`.
  virtual void download(float* dst_host, const float* src, int64_t n) = 0;
  /// The same for raw bytes (explicit attention masks are uint8).
  virtual void upload_bytes(void* dst, const void* src_host, size_t bytes) = 0;
  /// Reduced-precision backends: convert weight W [N, K] (or a slice of
  /// one) now, at load, instead of at the first linear() that uses it; and
  /// reserve the input-conversion scratch for linear() calls of up to
  /// max_rows x max_k. Nothing to do on the CPU.
  virtual void prepare_weight(const float* W, int64_t N, int64_t K) {
    (void)W;
    (void)N;
    (void)K;
  }
  virtual void reserve_linear(int64_t max_rows, int64_t max_k) {
    (void)max_rows;
    (void)max_k;
  }
  /// Waits for every operator enqueued so far (a no-op on the CPU, whose
  /// operators return when done); throws pp::Error on a failed kernel.
  virtual void synchronize() = 0;

  /// Records the operators `enqueue` issues on this backend, without
  /// running them, into a graph that replay() runs again and again (one
  /// launch for the whole sequence). Returns nullptr when this backend has
  /// no graphs: then nothing was recorded and nothing ran (the default; the
  /// CPU backend). Contract of `enqueue`:
  /// - it may call operators only (linear ... patch_embed): no allocate,
  ///   upload, upload_bytes, download, synchronize, reserve_*, prepare_weight
  ///   (a backend refuses them while recording, with pp::Error);
  /// - every pointer and every scalar it passes is baked into the graph: a
  ///   graph is valid only while the buffers it names live, and it computes
  ///   with the host values (sizes, offsets, eps, masks, ...) it was recorded
  ///   with, reading whatever those buffers hold at replay time;
  /// - what an operator does lazily on first use (the CUDA backend's
  ///   reduced-precision weight copies, scratch growth) must have happened
  ///   already: run the same sequence once eagerly first (GraphCache does).
  /// Throws pp::Error when `enqueue` throws or recording fails (naming the
  /// call and the reason); nothing ran then either.
  virtual std::unique_ptr<Graph> record(const std::function<void()>& enqueue) {
    (void)enqueue;
    return nullptr;
  }
  /// Enqueues graph `g` (recorded by this backend's record()) after the work
  /// enqueued before it, like one operator. The default throws pp::Error
  /// (a backend without graphs never made one).
  virtual void replay(Graph& g);

  /// Reserves scratch for attention over up to `max_tokens` keys with
  /// `max_heads` x `max_batch` (batch, head) pairs. Call at load.
  virtual void reserve_attention(int64_t max_batch, int64_t max_heads, int64_t max_tokens) = 0;

  /// y[M,N] = act(x[M,K] w[N,K]^T + bias[N]). `bias` may be null. The
  /// weight's rows are dense (w.ld == K; a block of a weight's rows is one).
  void linear(ConstMatrixView x, ConstMatrixView w, const float* bias, MatrixView y,
              Activation act = Activation::kNone);

  /// y = layernorm(x) over each row; x and y [M, D].
  void layernorm(ConstMatrixView x, const Norm& norm, MatrixView y);

  /// x += scale[D] * y (scale may be null = 1), then out = layernorm(x):
  /// the residual add of one block fused with the norm that opens the next,
  /// one pass over memory. x, y and out [M, D].
  void add_scaled_layernorm(MatrixView x, ConstMatrixView y, const float* scale, const Norm& norm, MatrixView out);

  /// x[i, :] += y[(i / div) % mod, :] for every row i of x (RowBroadcast).
  void add_rows(MatrixView x, ConstMatrixView y, RowBroadcast rows);

  /// dst[0:n] = src[0:n] (backend memory).
  void copy(float* dst, const float* src, int64_t n);

  /// x[i] = act(x[i]) for n values.
  void activate(float* x, int64_t n, Activation act);

  /// y[M,H] = silu(x[M, 0:H]) * x[M, H:2H] (SwiGLU gate on a fused projection).
  void swiglu(ConstMatrixView x, MatrixView y);

  /// x += scale[D] * y (LayerScale + residual; scale may be null = 1); x, y [M, D].
  void add_scaled(MatrixView x, ConstMatrixView y, const float* scale);

  /// out = softmax(q k^T * scale + mask) v, head by head, for each of
  /// p.batch sequences (AttentionParams). Keys a causal mask hides are
  /// skipped, not computed and discarded.
  void attention(ConstMatrixView q, ConstMatrixView k, ConstMatrixView v, const AttentionParams& p, MatrixView out);

  /// Rotary position embedding, in place (RopeParams): for a pair (a, b) of
  /// `pairing`, x'[a] = x[a] cos[a] - x[b] sin[a] and
  /// x'[b] = x[b] cos[b] + x[a] sin[b].
  void rope(MatrixView x, const RopeParams& p);

  /// One sampler update of n values in place: x0 = (x - sb * eps) / sa,
  /// clipped to [-1, 1] with `clip`; DDIM: x = sap * x0 + s1ap * eps; DDPM:
  /// x = c0 * x0 + c1 * x, plus sd * noise[i] when `noise` is not null.
  void sampler_step(float* x, const float* eps, int64_t n, const SamplerStep& k, const float* noise);

  /// Non-overlapping patch convolution (Conv2d with kernel = stride =
  /// patch): out [batch * (H/patch) * (W/patch), D] (row-major patches) from
  /// weight [D, C * patch * patch] and bias [D]. Uses `scratch` of
  /// out.rows * C * patch * patch floats.
  void patch_embed(const ImageBatch& images, int64_t patch, ConstMatrixView weight, const float* bias, float* scratch,
                   MatrixView out);

 protected:
  /// Attention and rotary operands unpacked as kernels take them
  /// (AttentionCall, RopeCall above).
  static AttentionCall unpack(ConstMatrixView q, ConstMatrixView k, ConstMatrixView v, const AttentionParams& p,
                              MatrixView out) noexcept {
    return {q.data, k.data, v.data, out.data, q.ld, k.ld, v.ld, out.ld, p.batch, q.rows / p.batch, k.rows / p.batch,
            p.heads, q.cols / p.heads, p.scale, p.mask};
  }
  static RopeCall unpack(MatrixView x, const RopeParams& p) noexcept {
    return {x.data, x.ld, p.batch, x.rows / p.batch, p.first, p.heads, x.cols / p.heads, p.cos, p.sin, p.rot_dims,
            p.pairing};
  }

  /// The implementations, called with checked operands (see the file
  /// comment) and a non-empty output.
  virtual void do_linear(ConstMatrixView x, ConstMatrixView w, const float* bias, MatrixView y, Activation act) = 0;
  virtual void do_layernorm(ConstMatrixView x, const Norm& norm, MatrixView y) = 0;
  virtual void do_add_scaled_layernorm(MatrixView x, ConstMatrixView y, const float* scale, const Norm& norm,
                                       MatrixView out) = 0;
  virtual void do_add_rows(MatrixView x, ConstMatrixView y, RowBroadcast rows) = 0;
  virtual void do_copy(float* dst, const float* src, int64_t n) = 0;
  virtual void do_activate(float* x, int64_t n, Activation act) = 0;
  virtual void do_swiglu(ConstMatrixView x, MatrixView y) = 0;
  virtual void do_add_scaled(MatrixView x, ConstMatrixView y, const float* scale) = 0;
  virtual void do_attention(ConstMatrixView q, ConstMatrixView k, ConstMatrixView v, const AttentionParams& p,
                            MatrixView out) = 0;
  virtual void do_rope(MatrixView x, const RopeParams& p) = 0;
  virtual void do_sampler_step(float* x, const float* eps, int64_t n, const SamplerStep& k, const float* noise) = 0;
  virtual void do_patch_embed(const ImageBatch& images, int64_t patch, ConstMatrixView weight, const float* bias,
                              float* scratch, MatrixView out) = 0;
};

/// The CPU backend (OpenBLAS sgemm, Eigen array code, OpenMP). `threads`
/// <= 0: one per core. It sets the process's OpenMP thread count (and keeps
/// OpenBLAS single-threaded inside it). After warm-up its fp32 operators
/// allocate nothing, on one thread or several (tests/test_engine.cpp,
/// Allocation).
///
/// `precision` kFp32 or kBf16. bf16: the products of weights in backend
/// memory run on oneDNN's matmul with bf16 operands (weights packed once
/// into the kernel's layout, the input rounded to bf16 per product) and
/// float32 accumulation, bias and activation; so do attention's two
/// products (q, k, v and the probabilities rounded to bf16; scale, mask and
/// softmax in float32); everything else stays float32.
/// It needs a CPU that multiplies bf16 natively (AVX-512 BF16 or AMX):
/// without, it throws pp::Error saying so (bf16_supported()). Other
/// precisions throw pp::Error.
std::unique_ptr<Backend> make_cpu_backend(int threads = 0, GemmPrecision precision = GemmPrecision::kFp32);
/// Whether make_cpu_backend can make a bf16 backend here; `why` says why not.
bool cpu_bf16_supported(std::string* why = nullptr);

/// The backend a service config names: "cpu" (`threads`; precision "fp32"
/// or "bf16") or "cuda" (`device`; precision "fp32", "tf32", "fp16" or "bf16",
/// see cuda_backend.hpp). Throws pp::ConfigError naming `<prefix>backend` or
/// `<prefix>precision` with what was expected and given, and saying why when
/// CUDA is asked for but not usable here.
std::unique_ptr<Backend> make_backend(const std::string& kind, int device, int threads, const std::string& precision,
                                      const std::string& prefix);

}  // namespace pp::engine
