// CPU implementation of the backend seam: OpenBLAS sgemm (its OpenMP build,
// single-threaded inside our OpenMP parallel regions) for every float32
// product, oneDNN matmul for the bf16 ones (cpu_bf16.hpp), Eigen array code
// (vectorised erf/exp/tanh) and OpenMP loops for the rest.

#include <cblas.h>
#include <omp.h>

#include <Eigen/Core>
#include <unsupported/Eigen/SpecialFunctions>
#include <algorithm>
#include <cstdlib>
#include <cstring>
#include <cmath>
#include <limits>
#include <vector>

#include "allocations.hpp"
#include "cpu_bf16.hpp"
#include "pp/engine/backend.hpp"
#include "pp/util/error.hpp"

namespace pp::engine {

Buffer Backend::allocate_host(int64_t n) {
  auto owner = std::make_shared<std::vector<float>>(static_cast<size_t>(n > 0 ? n : 1), 0.0f);
  float* p = owner->data();
  return Buffer(p, n, std::move(owner));
}

namespace {

using ArrMap = Eigen::Map<Eigen::ArrayXf>;

// In-place activation of n contiguous values with Eigen's vectorised erf,
// tanh and exp (GELU's erf was 8 % of a ViT-S forward pass as scalar calls).
void activate_span(float* p, int64_t n, Activation act) {
  ArrMap a(p, n);
  switch (act) {
    case Activation::kNone: return;
    case Activation::kGeluExact: a = 0.5f * a * (1.0f + (a * 0.70710678118654752f).erf()); return;
    case Activation::kGeluTanh:
      a = 0.5f * a * (1.0f + (0.79788456080286536f * (a + 0.044715f * a.cube())).tanh());
      return;
    case Activation::kRelu: a = a.max(0.0f); return;
    case Activation::kSilu: a = a / (1.0f + (-a).exp()); return;
    case Activation::kMish: a = a * (a.exp().log1p()).tanh(); return;
  }
}

class CpuBackend final : public Backend {
 public:
  CpuBackend(int threads, GemmPrecision precision)
      : threads_(threads > 0 ? threads : omp_get_num_procs()), precision_(precision) {
    if (precision_ != GemmPrecision::kFp32 && precision_ != GemmPrecision::kBf16) {
      throw Error(std::string("make_cpu_backend: precision \"") + to_string(precision_) +
                  "\" is not a cpu precision (fp32 or bf16)");
    }
    if (precision_ == GemmPrecision::kBf16) {
      std::string why;
      if (!detail::Bf16Products::native(&why)) throw Error("make_cpu_backend: bf16: " + why);
      bf16_ = std::make_unique<detail::Bf16Products>();
      bf16_attention_ = std::make_unique<detail::Bf16Attention>();
    }
    // OpenBLAS always runs single-threaded: we parallelise around it (its
    // threaded GEMM mallocs per call). openblas_set_num_threads also sets the
    // OpenMP thread count, so ours is set after it.
    openblas_set_num_threads(1);
    omp_set_num_threads(threads_);
    Eigen::setNbThreads(threads_);
  }
  const char* name() const noexcept override { return "cpu"; }
  GemmPrecision precision() const noexcept override { return precision_; }
  bool converts_weights() const noexcept override { return bf16_ != nullptr; }
  std::string kernel_info() const override { return bf16_ ? bf16_->kernel() : std::string(); }

  // Below this much work (values touched, or multiply-adds) an operator
  // runs on the calling thread: starting and joining the team costs a few
  // microseconds, more than such an operator (the denoiser's 16-token
  // steps are made of them).
  static constexpr int64_t kMinParallelWork = 32768;

  // Runs fn(i) for i in [0, n) on our threads; `work` is what one i costs
  // (see kMinParallelWork). With one thread no OpenMP region is entered at
  // all: libgomp allocates a team for every region of one thread, which
  // would break the no-allocation guarantee.
  template <class F>
  void parallel_for(int64_t n, F&& fn, int64_t work = kMinParallelWork) const {
    if (threads_ == 1 || n == 1 || n * work < kMinParallelWork) {
      for (int64_t i = 0; i < n; ++i) fn(i);
      return;
    }
    // The team is sized explicitly: the OpenMP default is per calling
    // thread, and the attention scratch has threads_ slots.
#pragma omp parallel for schedule(static) num_threads(threads_)
    for (int64_t i = 0; i < n; ++i) fn(i);
  }
  int threads() const noexcept override { return threads_; }

  bool host_memory() const noexcept override { return true; }
  Buffer allocate(int64_t n) override {
    const size_t bytes = (static_cast<size_t>(n > 0 ? n : 1) * sizeof(float) + 63) / 64 * 64;
    void* p = std::aligned_alloc(64, bytes);
    if (p == nullptr) throw Error("cpu backend: cannot allocate " + std::to_string(bytes) + " bytes");
    // Registered (at load, not per inference) so that the bf16 weight cache
    // can follow the lifetime of the weights it packs.
    detail::Allocations::get().add(p, bytes);
    return Buffer(static_cast<float*>(p), n, std::shared_ptr<void>(p, [](void* q) {
                    detail::Allocations::get().remove(q);
                    std::free(q);
                  }));
  }
  void prepare_weight(const float* W, int64_t N, int64_t K) override {
    if (bf16_) bf16_->prepare(W, N, K);
  }
  void reserve_linear(int64_t max_rows, int64_t max_k) override {
    if (bf16_) bf16_->reserve(max_rows, max_k);
  }
  void upload(float* dst, const float* src_host, int64_t n) override {
    if (n > 0 && dst != src_host) std::memcpy(dst, src_host, static_cast<size_t>(n) * sizeof(float));
  }
  void download(float* dst_host, const float* src, int64_t n) override {
    if (n > 0 && dst_host != src) std::memcpy(dst_host, src, static_cast<size_t>(n) * sizeof(float));
  }
  void upload_bytes(void* dst, const void* src_host, size_t bytes) override {
    if (bytes > 0 && dst != src_host) std::memcpy(dst, src_host, bytes);
  }
  void synchronize() override {}

  void reserve_attention(int64_t max_batch, int64_t max_heads, int64_t max_tokens) override {
    (void)max_batch;
    (void)max_heads;
    // One score row block per thread: [max_tokens, max_tokens].
    if (blocks_.capacity() < static_cast<size_t>(max_tokens)) blocks_.reserve(static_cast<size_t>(max_tokens));
    const size_t per = static_cast<size_t>(max_tokens * max_tokens);
    if (per > scratch_per_thread_) {
      scratch_per_thread_ = per;
      scratch_.assign(per * static_cast<size_t>(threads_), 0.0f);
    }
  }

  void do_linear(ConstMatrixView xv, ConstMatrixView wv, const float* b, MatrixView yv, Activation act) override {
    gemm_bias_act(xv.data, xv.rows, xv.cols, xv.ld, wv.data, b, wv.rows, yv.data, yv.ld, act);
  }
  void gemm_bias_act(const float* x, int64_t M, int64_t K, int64_t ldx, const float* W, const float* b, int64_t N,
                     float* y, int64_t ldy, Activation act) {
    // bf16: weights in backend memory (every model weight, place_weight);
    // any other weight is multiplied in float32 below.
    if (bf16_ && bf16_->linear(x, M, K, ldx, W, b, N, y, ldy, act)) return;
    // y = x W^T with OpenBLAS sgemm (~140 GFLOPS per core here against
    // Eigen's ~85 on these shapes). We split the output columns (= weight
    // rows) across our OpenMP threads and each runs sgemm single-threaded
    // (OpenBLAS does inside a parallel region): OpenBLAS's own threading
    // mallocs a job table on every call, its single-threaded path only uses
    // the buffer pool it reserves at start-up. Same speed (measured 250-280
    // GFLOPS on 2 threads for the ViT-S shapes either way).
    // Inside our parallel region OpenBLAS runs single-threaded; outside it
    // would use omp_get_max_threads() threads, so every call is made from
    // within a region: split the columns when wide enough, else the rows.
    // The bias is written into y first and accumulated onto (beta = 1): that
    // replaces both OpenBLAS's pass zeroing y (beta = 0) and a bias pass.
    auto gemm = [&](int64_t m0, int64_t m1, int64_t n0, int64_t n1) {
      if (m1 <= m0 || n1 <= n0) return;
      if (b != nullptr) {
        for (int64_t i = m0; i < m1; ++i) std::memcpy(y + i * ldy + n0, b + n0, static_cast<size_t>(n1 - n0) * 4);
      }
      cblas_sgemm(CblasRowMajor, CblasNoTrans, CblasTrans, static_cast<blasint>(m1 - m0), static_cast<blasint>(n1 - n0),
                  static_cast<blasint>(K), 1.0f, x + m0 * ldx, static_cast<blasint>(ldx), W + n0 * K,
                  static_cast<blasint>(K), b != nullptr ? 1.0f : 0.0f, y + m0 * ldy + n0, static_cast<blasint>(ldy));
      if (act != Activation::kNone) {
        for (int64_t i = m0; i < m1; ++i) activate_span(y + i * ldy + n0, n1 - n0, act);
      }
    };
    const int64_t T = threads_;
    // Up to 2^18 multiply-adds OpenBLAS runs single-threaded also outside
    // a parallel region (its GEMM_MULTITHREAD_THRESHOLD), and one thread
    // beats a fork and join.
    if (T == 1 || M * N * K <= (int64_t{1} << 18)) {
      gemm(0, M, 0, N);
    } else if (N >= 64 * T) {
      const int64_t step = ((N + T - 1) / T + 15) / 16 * 16;
      parallel_for(T, [&](int64_t t) { gemm(0, M, t * step, std::min(N, (t + 1) * step)); });
    } else {
      const int64_t step = (M + T - 1) / T;
      parallel_for(T, [&](int64_t t) { gemm(t * step, std::min(M, (t + 1) * step), 0, N); });
    }
  }

  // One row: two passes (mean, then mean squared deviation, biased as
  // torch), vectorised in float.
  static void layernorm_row(const float* r, int64_t D, const float* gamma, const float* beta, float eps, float* o) {
    Eigen::Map<const Eigen::ArrayXf> xr(r, D);
    const float mean = xr.mean();
    const float var = (xr - mean).square().mean();
    const float inv = 1.0f / std::sqrt(var + eps);
    ArrMap(o, D) = (xr - mean) * inv * Eigen::Map<const Eigen::ArrayXf>(gamma, D) + Eigen::Map<const Eigen::ArrayXf>(beta, D);
  }

  void do_layernorm(ConstMatrixView x, const Norm& n, MatrixView y) override {
    parallel_for(x.rows, [&](int64_t i) { layernorm_row(x.row(i), x.cols, n.gamma, n.beta, n.eps, y.row(i)); },
                 x.cols);
  }

  void do_add_scaled_layernorm(MatrixView x, ConstMatrixView y, const float* scale, const Norm& n,
                               MatrixView out) override {
    const int64_t D = x.cols;
    parallel_for(x.rows, [&](int64_t i) {
      ArrMap xr(x.row(i), D);
      Eigen::Map<const Eigen::ArrayXf> yr(y.row(i), D);
      if (scale != nullptr) {
        xr += Eigen::Map<const Eigen::ArrayXf>(scale, D) * yr;
      } else {
        xr += yr;
      }
      layernorm_row(x.row(i), D, n.gamma, n.beta, n.eps, out.row(i));
    }, 2 * D);
  }

  void do_add_rows(MatrixView x, ConstMatrixView y, RowBroadcast r) override {
    parallel_for(x.rows, [&](int64_t i) {
      ArrMap(x.row(i), x.cols) += Eigen::Map<const Eigen::ArrayXf>(y.row((i / r.div) % r.mod), x.cols);
    }, x.cols);
  }

  void do_copy(float* dst, const float* src, int64_t n) override {
    std::memcpy(dst, src, static_cast<size_t>(n) * sizeof(float));
  }

  void do_activate(float* x, int64_t n, Activation act) override {
    const int64_t chunk = 4096;
    parallel_for((n + chunk - 1) / chunk, [&](int64_t c) {
      activate_span(x + c * chunk, std::min(chunk, n - c * chunk), act);
    }, 4 * chunk);
  }

  void do_swiglu(ConstMatrixView x, MatrixView y) override {
    const int64_t H = y.cols;
    parallel_for(x.rows, [&](int64_t i) {
      const float* a = x.row(i);
      const float* g = a + H;
      float* o = y.row(i);
      Eigen::Map<const Eigen::ArrayXf> av(a, H), gv(g, H);
      ArrMap(o, H) = av / (1.0f + (-av).exp()) * gv;
    }, 4 * H);
  }

  void do_sampler_step(float* x, const float* eps, int64_t n, const SamplerStep& k, const float* noise) override {
    // Small (horizon x action dim): one thread, in the order of the scalar reference.
    for (int64_t i = 0; i < n; ++i) {
      const float e = eps[i];
      float x0 = (x[i] - k.sb * e) / k.sa;
      if (k.clip) x0 = std::min(1.0f, std::max(-1.0f, x0));
      if (k.ddim) {
        x[i] = k.sap * x0 + k.s1ap * e;
      } else {
        float v = k.c0 * x0 + k.c1 * x[i];
        if (noise != nullptr) v += k.sd * noise[i];
        x[i] = v;
      }
    }
  }

  void do_rope(MatrixView xv, const RopeParams& p) override {
    // (a named struct, not a structured binding: the lambda below captures it)
    const RopeCall op = unpack(xv, p);
    const int64_t n = op.tokens - op.first;
    if (n <= 0 || op.rot_dims <= 0) return;
    parallel_for(op.batch * n, [&](int64_t r) {
      const int64_t b = r / n, t = r % n;
      const float* c = op.cos + t * op.rot_dims;
      const float* s = op.sin + t * op.rot_dims;
      for (int64_t h = 0; h < op.heads; ++h) {
        float* v = op.x + (b * op.tokens + op.first + t) * op.ldx + h * op.head_dim;
        if (op.pairing == RopePairing::kHalf) {
          const int64_t half = op.rot_dims / 2;
          for (int64_t i = 0; i < half; ++i) {
            const float a = v[i], bb = v[i + half];
            v[i] = a * c[i] - bb * s[i];
            v[i + half] = bb * c[i + half] + a * s[i + half];
          }
        } else {
          for (int64_t i = 0; i + 1 < op.rot_dims; i += 2) {
            const float a = v[i], bb = v[i + 1];
            v[i] = a * c[i] - bb * s[i];
            v[i + 1] = bb * c[i + 1] + a * s[i + 1];
          }
        }
      }
    }, op.heads * op.rot_dims);
  }

  void do_add_scaled(MatrixView x, ConstMatrixView y, const float* scale) override {
    const int64_t D = x.cols;
    parallel_for(x.rows, [&](int64_t i) {
      float* xr = x.row(i);
      const float* yr = y.row(i);
      if (scale != nullptr) {
        for (int64_t j = 0; j < D; ++j) xr[j] += scale[j] * yr[j];
      } else {
        for (int64_t j = 0; j < D; ++j) xr[j] += yr[j];
      }
    }, D);
  }

  void do_attention(ConstMatrixView qv, ConstMatrixView kv, ConstMatrixView vv, const AttentionParams& p,
                    MatrixView ov) override {
    // (a named struct, not a structured binding: lambdas below capture it)
    const AttentionCall op = unpack(qv, kv, vv, p, ov);
    if (omp_in_parallel()) throw Error("cpu attention: called inside an OpenMP parallel region (one caller at a time)");
    if (static_cast<size_t>(op.tq * op.tk) > scratch_per_thread_) {
      throw Error("cpu attention: " + std::to_string(op.tq) + "x" + std::to_string(op.tk) +
                  " scores exceed the reserved scratch; call reserve_attention at load");
    }
    // Query rows in blocks that share a key range: one per frame for
    // block-causal masks, 64 rows for token-causal ones, all rows otherwise.
    // Keys past a block's range are never computed. (blocks_ keeps its
    // capacity: no allocation after the first call of a shape.)
    blocks_.clear();
    for (int64_t i0 = 0; i0 < op.tq;) {
      int64_t i1 = op.tq;
      if (op.mask.kind == AttentionMask::Kind::kBlockCausal) {
        const int64_t f = (i0 + op.mask.query_offset) / op.mask.frame_tokens;
        i1 = std::min(op.tq, (f + 1) * op.mask.frame_tokens - op.mask.query_offset);
      } else if (op.mask.kind == AttentionMask::Kind::kTokenCausal) {
        i1 = std::min(op.tq, i0 + 64);
      }
      blocks_.push_back({i0, i1 - i0, op.mask.key_end(i1 - 1, op.tk)});
      i0 = i1;
    }
    // bf16: Q, K and V rounded once, the products on oneDNN (the scores'
    // scale, mask and softmax stay float32, below). Only for 64 queries or
    // more per sequence: for fewer (the denoiser's 16-step horizon against
    // its conditioning) rounding the keys and values every call costs more
    // than the products save.
    const bool bf16 = bf16_ != nullptr && op.tq >= 64;
    if (bf16) bf16_attention_->prepare(op, blocks_.data(), blocks_.size(), threads_);
    // Parallel over (batch, head) pairs; everything inside is single-threaded.
    parallel_for(op.batch * op.heads, [&](int64_t bh) {
      const int64_t b = bh / op.heads, h = bh % op.heads;
      // Slot of this thread: 0 outside a region, else < threads_ (team size).
      const int tid = std::min(omp_get_level() <= 1 ? omp_get_thread_num() : 0, threads_ - 1);
      float* S = scratch_.data() + static_cast<size_t>(tid) * scratch_per_thread_;
      // fp32: per-head products with single-threaded sgemm (we are inside
      // our parallel region): no allocation, unlike Eigen's blocked product.
      const float* Q = op.q + b * op.tq * op.ldq + h * op.head_dim;
      const float* Km = op.k + b * op.tk * op.ldk + h * op.head_dim;
      const float* V = op.v + b * op.tk * op.ldv + h * op.head_dim;
      for (size_t bi = 0; bi < blocks_.size(); ++bi) {
        const detail::QueryBlock& blk = blocks_[bi];
        const int64_t i0 = blk.first, rows = blk.rows, kend = blk.keys;
        float* out = op.out + (b * op.tq + i0) * op.ldo + h * op.head_dim;
        if (bf16) {
          bf16_attention_->scores(bi, tid, b, h, S);
        } else {
          cblas_sgemm(CblasRowMajor, CblasNoTrans, CblasTrans, static_cast<blasint>(rows), static_cast<blasint>(kend),
                      static_cast<blasint>(op.head_dim), op.scale, Q + i0 * op.ldq, static_cast<blasint>(op.ldq), Km,
                      static_cast<blasint>(op.ldk), 0.0f, S, static_cast<blasint>(kend));
        }
        for (int64_t r = 0; r < rows; ++r) {
          float* row = S + r * kend;
          if (op.mask.kind == AttentionMask::Kind::kTokenCausal || op.mask.kind == AttentionMask::Kind::kExplicit) {
            for (int64_t j = 0; j < kend; ++j) {
              if (!op.mask.visible(i0 + r, j, op.tk)) row[j] = -std::numeric_limits<float>::infinity();
            }
          }
          ArrMap rr(row, kend);
          rr = (rr - rr.maxCoeff()).exp();
          rr *= 1.0f / rr.sum();
        }
        if (bf16) {
          bf16_attention_->weighted_values(bi, tid, b, h, S, out);
        } else {
          cblas_sgemm(CblasRowMajor, CblasNoTrans, CblasNoTrans, static_cast<blasint>(rows),
                      static_cast<blasint>(op.head_dim), static_cast<blasint>(kend), 1.0f, S,
                      static_cast<blasint>(kend), V, static_cast<blasint>(op.ldv), 0.0f, out,
                      static_cast<blasint>(op.ldo));
        }
      }
    }, 2 * op.tq * op.tk * op.head_dim);
  }

  void do_patch_embed(const ImageBatch& im, int64_t p, ConstMatrixView weight, const float* bias, float* scratch,
                      MatrixView out) override {
    const float* pixels = im.pixels;
    const int64_t B = im.batch, C = im.channels, H = im.height, W = im.width;
    const int64_t gh = H / p, gw = W / p, K = C * p * p;
    // im2col: one row of C*p*p per patch, in the weight's (c, ky, kx) order.
    parallel_for(B * gh, [&](int64_t bpy) {
      const int64_t b = bpy / gh, py = bpy % gh;
      {
        for (int64_t px = 0; px < gw; ++px) {
          float* row = scratch + ((b * gh + py) * gw + px) * K;
          for (int64_t c = 0; c < C; ++c) {
            for (int64_t ky = 0; ky < p; ++ky) {
              const float* src = pixels + ((b * C + c) * H + py * p + ky) * W + px * p;
              std::copy(src, src + p, row + (c * p + ky) * p);
            }
          }
        }
      }
    }, gw * K);
    gemm_bias_act(scratch, B * gh * gw, K, K, weight.data, bias, weight.rows, out.data, out.ld, Activation::kNone);
  }

 private:
  int threads_;
  GemmPrecision precision_;
  std::unique_ptr<detail::Bf16Products> bf16_;  // precision bf16
  std::unique_ptr<detail::Bf16Attention> bf16_attention_;
  std::vector<detail::QueryBlock> blocks_;  // of the attention call running
  size_t scratch_per_thread_ = 0;
  std::vector<float> scratch_;
};

}  // namespace

std::unique_ptr<Backend> make_cpu_backend(int threads, GemmPrecision precision) {
  return std::make_unique<CpuBackend>(threads, precision);
}

bool cpu_bf16_supported(std::string* why) { return detail::Bf16Products::native(why); }

}  // namespace pp::engine
