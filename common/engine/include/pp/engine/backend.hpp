#pragma once
/// @file
/// The backend seam: every numerical operator the models use. Model code
/// (one definition per model) calls only these; the CPU backend implements
/// them with Eigen and OpenMP, a CUDA backend implements the same interface.
///
/// Conventions: float32, row-major, activations as [rows, features]
/// matrices; `ld*` arguments are row strides in elements (so views into a
/// fused QKV buffer need no copy). Pointers refer to backend memory (host
/// memory for the CPU backend). Operators never allocate: scratch space is
/// reserved by reserve() at load time, for the worst case.
/// Thread-safety: one caller at a time per backend object.

#include <cstddef>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <utility>

namespace pp::engine {

enum class Activation { kNone, kGeluExact, kGeluTanh, kRelu, kSilu, kMish };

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

/// Backend memory for size() floats (host memory for the CPU backend,
/// device memory for CUDA), freed when the last copy of it goes. Contents are
/// uninitialised.
class Buffer {
 public:
  Buffer() noexcept = default;
  Buffer(float* data, int64_t size, std::shared_ptr<void> owner) noexcept
      : data_(data), size_(size), owner_(std::move(owner)) {}
  float* data() const noexcept { return data_; }
  int64_t size() const noexcept { return size_; }

 private:
  float* data_ = nullptr;
  int64_t size_ = 0;
  std::shared_ptr<void> owner_;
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

class Backend {
 public:
  virtual ~Backend() = default;
  virtual const char* name() const noexcept = 0;
  virtual int threads() const noexcept = 0;

  /// True when backend memory is host memory (the CPU backend): model code
  /// may then use host arrays as operands directly and skip the copies.
  virtual bool host_memory() const noexcept = 0;
  /// Backend memory for n floats. Call at load, not per inference.
  virtual Buffer allocate(int64_t n) = 0;
  /// Host memory for n floats that upload() and download() move fastest
  /// (page-locked on CUDA, ordinary memory by default). Call at load.
  virtual Buffer allocate_host(int64_t n);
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

  /// y[M,N] = act(x[M,K] W[N,K]^T + b[N]). `b` may be null.
  virtual void linear(const float* x, int64_t M, int64_t K, int64_t ldx, const float* W, const float* b, int64_t N,
                      float* y, int64_t ldy, Activation act = Activation::kNone) = 0;

  /// y[M,D] = layernorm(x[M,D]) * gamma + beta over each row.
  virtual void layernorm(const float* x, int64_t M, int64_t D, int64_t ldx, const float* gamma, const float* beta,
                         float eps, float* y, int64_t ldy) = 0;

  /// x[M,D] += scale[D] * y[M,D] (scale may be null = 1), then
  /// out[M,D] = layernorm(x) * gamma + beta: the residual add of one block
  /// fused with the norm that opens the next, one pass over memory.
  virtual void add_scaled_layernorm(float* x, int64_t M, int64_t D, int64_t ldx, const float* y, int64_t ldy,
                                    const float* scale, const float* gamma, const float* beta, float eps, float* out,
                                    int64_t ldo) = 0;

  /// x[i, :] += y[(i / div) % mod, :] for i < M (row broadcast: position
  /// embeddings (div 1, mod M), one row per frame (div = tokens per frame),
  /// one row per token of a frame (mod = tokens per frame), one row (mod 1)).
  virtual void add_rows(float* x, int64_t M, int64_t D, int64_t ldx, const float* y, int64_t ldy, int64_t div,
                        int64_t mod) = 0;

  /// dst[0:n] = src[0:n] (backend memory).
  virtual void copy(float* dst, const float* src, int64_t n) = 0;

  /// x[i] = act(x[i]) for n values.
  virtual void activate(float* x, int64_t n, Activation act) = 0;

  /// y[M,H] = silu(x[M, 0:H]) * x[M, H:2H] (SwiGLU gate on a fused projection).
  virtual void swiglu(const float* x, int64_t M, int64_t H, int64_t ldx, float* y, int64_t ldy) = 0;

  /// x[M,D] += scale[D] * y[M,D] (LayerScale + residual; scale may be null = 1).
  virtual void add_scaled(float* x, int64_t M, int64_t D, int64_t ldx, const float* y, int64_t ldy,
                          const float* scale) = 0;

  /// Multi-head scaled dot-product attention for B sequences: q [B*Tq, H*hd],
  /// k and v [B*Tk, H*hd] (row strides ldq/ldk/ldv), out [B*Tq, H*hd] (ldo).
  /// softmax(q k^T * scale + mask) v, head by head. Keys a causal mask
  /// hides are skipped, not computed and discarded.
  virtual void attention(const float* q, int64_t ldq, const float* k, int64_t ldk, const float* v, int64_t ldv,
                         int64_t B, int64_t Tq, int64_t Tk, int64_t heads, int64_t head_dim, float scale,
                         const AttentionMask& mask, float* out, int64_t ldo) = 0;

  /// Rotary position embedding, in place, on every head of the tokens
  /// first..T-1 of each of B sequences: x [B*T, heads*head_dim] (row stride
  /// ldx; a view into a fused QKV buffer). Token t uses row t - first of the
  /// per-dimension tables cos, sin [T - first, rot_dims]; for a pair (a, b)
  /// of `pairing`, x'[a] = x[a] cos[a] - x[b] sin[a] and
  /// x'[b] = x[b] cos[b] + x[a] sin[b]. Dimensions >= rot_dims are unchanged.
  virtual void rope(float* x, int64_t ldx, int64_t B, int64_t T, int64_t first, int64_t heads, int64_t head_dim,
                    const float* cos, const float* sin, int64_t rot_dims, RopePairing pairing) = 0;

  /// One sampler update of n values in place: x0 = (x - sb * eps) / sa,
  /// clipped to [-1, 1] with `clip`; DDIM: x = sap * x0 + s1ap * eps; DDPM:
  /// x = c0 * x0 + c1 * x, plus sd * noise[i] when `noise` is not null.
  virtual void sampler_step(float* x, const float* eps, int64_t n, const SamplerStep& k, const float* noise) = 0;

  /// Non-overlapping patch convolution (Conv2d with kernel = stride = p):
  /// pixels [B, C, H, W] -> out [B * (H/p) * (W/p), D] (row-major patches),
  /// weight [D, C*p*p], bias [D]. Uses `scratch` of B*(H/p)*(W/p)*C*p*p floats.
  virtual void patch_embed(const float* pixels, int64_t B, int64_t C, int64_t H, int64_t W, int64_t p,
                           const float* weight, const float* bias, int64_t D, float* scratch, float* out) = 0;
};

/// The CPU backend (OpenBLAS sgemm, Eigen array code, OpenMP). `threads`
/// <= 0: one per core. It sets the process's OpenMP thread count (and keeps
/// OpenBLAS single-threaded inside it). After warm-up its operators allocate
/// nothing, on one thread or several (tests/test_engine.cpp, Allocation).
std::unique_ptr<Backend> make_cpu_backend(int threads = 0);

/// The backend a service config names: "cpu" (`threads`; precision must be
/// "fp32") or "cuda" (`device`; precision "fp32", "tf32", "fp16" or "bf16",
/// see cuda_backend.hpp). Throws pp::ConfigError naming `<prefix>backend` or
/// `<prefix>precision` with what was expected and given, and saying why when
/// CUDA is asked for but not usable here.
std::unique_ptr<Backend> make_backend(const std::string& kind, int device, int threads, const std::string& precision,
                                      const std::string& prefix);

}  // namespace pp::engine
