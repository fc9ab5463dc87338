// CPU implementation of the backend seam: OpenBLAS sgemm (its OpenMP build,
// sharing our thread pool) for linear layers, Eigen for the small per-head
// products of attention, OpenMP loops and Eigen array code for the rest.

#include <cblas.h>
#include <omp.h>

#include <Eigen/Core>
#include <unsupported/Eigen/SpecialFunctions>
#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

#include "pp/engine/backend.hpp"
#include "pp/util/error.hpp"

namespace pp::engine {

namespace {

using RowMat = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using MapC = Eigen::Map<const RowMat, Eigen::Unaligned, Eigen::OuterStride<>>;
using Map = Eigen::Map<RowMat, Eigen::Unaligned, Eigen::OuterStride<>>;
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
  explicit CpuBackend(int threads) : threads_(threads > 0 ? threads : omp_get_num_procs()) {
    omp_set_num_threads(threads_);
    openblas_set_num_threads(threads_);
    Eigen::setNbThreads(threads_);
  }
  const char* name() const noexcept override { return "cpu"; }
  int threads() const noexcept override { return threads_; }

  void reserve_attention(int64_t max_batch, int64_t max_heads, int64_t max_tokens) override {
    (void)max_batch;
    (void)max_heads;
    // One score row block per thread: [max_tokens, max_tokens].
    const size_t per = static_cast<size_t>(max_tokens * max_tokens);
    if (per > scratch_per_thread_) {
      scratch_per_thread_ = per;
      scratch_.assign(per * static_cast<size_t>(threads_), 0.0f);
    }
  }

  void linear(const float* x, int64_t M, int64_t K, int64_t ldx, const float* W, const float* b, int64_t N, float* y,
              int64_t ldy, Activation act) override {
    // y = x W^T: OpenBLAS sgemm reaches ~140 GFLOPS per core here against
    // Eigen's ~85 on these shapes, and draws its buffers from a pool reserved
    // at start-up rather than allocating per call.
    cblas_sgemm(CblasRowMajor, CblasNoTrans, CblasTrans, static_cast<blasint>(M), static_cast<blasint>(N),
                static_cast<blasint>(K), 1.0f, x, static_cast<blasint>(ldx), W, static_cast<blasint>(K), 0.0f, y,
                static_cast<blasint>(ldy));
    if (b == nullptr && act == Activation::kNone) return;
#pragma omp parallel for schedule(static)
    for (int64_t i = 0; i < M; ++i) {
      float* row = y + i * ldy;
      if (b != nullptr) ArrMap(row, N) += Eigen::Map<const Eigen::ArrayXf>(b, N);
      activate_span(row, N, act);
    }
  }

  void layernorm(const float* x, int64_t M, int64_t D, int64_t ldx, const float* gamma, const float* beta, float eps,
                 float* y, int64_t ldy) override {
#pragma omp parallel for schedule(static)
    for (int64_t i = 0; i < M; ++i) {
      const float* r = x + i * ldx;
      // Two passes in double: mean, then variance (biased), as torch.
      double mean = 0.0;
      for (int64_t j = 0; j < D; ++j) mean += r[j];
      mean /= static_cast<double>(D);
      double var = 0.0;
      for (int64_t j = 0; j < D; ++j) {
        const double d = r[j] - mean;
        var += d * d;
      }
      var /= static_cast<double>(D);
      const float inv = static_cast<float>(1.0 / std::sqrt(var + eps));
      const float m = static_cast<float>(mean);
      float* o = y + i * ldy;
      for (int64_t j = 0; j < D; ++j) o[j] = (r[j] - m) * inv * gamma[j] + beta[j];
    }
  }

  void activate(float* x, int64_t n, Activation act) override {
    const int64_t chunk = 4096;
#pragma omp parallel for schedule(static)
    for (int64_t i = 0; i < n; i += chunk) activate_span(x + i, std::min(chunk, n - i), act);
  }

  void swiglu(const float* x, int64_t M, int64_t H, int64_t ldx, float* y, int64_t ldy) override {
#pragma omp parallel for schedule(static)
    for (int64_t i = 0; i < M; ++i) {
      const float* a = x + i * ldx;
      const float* g = a + H;
      float* o = y + i * ldy;
      Eigen::Map<const Eigen::ArrayXf> av(a, H), gv(g, H);
      ArrMap(o, H) = av / (1.0f + (-av).exp()) * gv;
    }
  }

  void add_scaled(float* x, int64_t M, int64_t D, int64_t ldx, const float* y, int64_t ldy,
                  const float* scale) override {
#pragma omp parallel for schedule(static)
    for (int64_t i = 0; i < M; ++i) {
      float* xr = x + i * ldx;
      const float* yr = y + i * ldy;
      if (scale != nullptr) {
        for (int64_t j = 0; j < D; ++j) xr[j] += scale[j] * yr[j];
      } else {
        for (int64_t j = 0; j < D; ++j) xr[j] += yr[j];
      }
    }
  }

  void attention(const float* q, int64_t ldq, const float* k, int64_t ldk, const float* v, int64_t ldv, int64_t B,
                 int64_t Tq, int64_t Tk, int64_t heads, int64_t hd, float scale, const AttentionMask& mask, float* out,
                 int64_t ldo) override {
    if (static_cast<size_t>(Tq * Tk) > scratch_per_thread_) {
      throw Error("cpu attention: " + std::to_string(Tq) + "x" + std::to_string(Tk) +
                  " scores exceed the reserved scratch; call reserve_attention at load");
    }
    // Eigen inside would oversubscribe: parallelise over (batch, head) only.
    const int saved = Eigen::nbThreads();
    Eigen::setNbThreads(1);
#pragma omp parallel for schedule(dynamic)
    for (int64_t bh = 0; bh < B * heads; ++bh) {
      const int64_t b = bh / heads, h = bh % heads;
      float* S = scratch_.data() + static_cast<size_t>(omp_get_thread_num()) * scratch_per_thread_;
      MapC Q(q + b * Tq * ldq + h * hd, Tq, hd, Eigen::OuterStride<>(ldq));
      MapC Km(k + b * Tk * ldk + h * hd, Tk, hd, Eigen::OuterStride<>(ldk));
      MapC V(v + b * Tk * ldv + h * hd, Tk, hd, Eigen::OuterStride<>(ldv));
      Map Sm(S, Tq, Tk, Eigen::OuterStride<>(Tk));
      Sm.noalias() = (Q * Km.transpose()) * scale;
      for (int64_t i = 0; i < Tq; ++i) {
        float* row = S + i * Tk;
        if (mask.kind != AttentionMask::Kind::kNone) {
          for (int64_t j = 0; j < Tk; ++j) {
            if (!mask.visible(i, j, Tk)) row[j] = -std::numeric_limits<float>::infinity();
          }
        }
        ArrMap r(row, Tk);
        r = (r - r.maxCoeff()).exp();
        r *= 1.0f / r.sum();
      }
      Map O(out + b * Tq * ldo + h * hd, Tq, hd, Eigen::OuterStride<>(ldo));
      O.noalias() = Sm * V;
    }
    Eigen::setNbThreads(saved);
  }

  void patch_embed(const float* pixels, int64_t B, int64_t C, int64_t H, int64_t W, int64_t p, const float* weight,
                   const float* bias, int64_t D, float* scratch, float* out) override {
    const int64_t gh = H / p, gw = W / p, K = C * p * p;
    // im2col: one row of C*p*p per patch, in the weight's (c, ky, kx) order.
#pragma omp parallel for collapse(2) schedule(static)
    for (int64_t b = 0; b < B; ++b) {
      for (int64_t py = 0; py < gh; ++py) {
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
    }
    linear(scratch, B * gh * gw, K, K, weight, bias, D, out, D, Activation::kNone);
  }

 private:
  int threads_;
  size_t scratch_per_thread_ = 0;
  std::vector<float> scratch_;
};

}  // namespace

std::unique_ptr<Backend> make_cpu_backend(int threads) { return std::make_unique<CpuBackend>(threads); }

}  // namespace pp::engine
