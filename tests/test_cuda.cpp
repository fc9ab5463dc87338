// Op-level parity of the CUDA backend (pp/engine/cuda_backend.hpp) against
// the CPU backend: every operator of the seam on random inputs (fixed seeds),
// ViT-S shapes (M up to 600, D 384, 6 heads of 64) and small odd ones, with
// row strides (views into wider buffers, whose untouched columns must stay
// as they were). The CPU backend runs on host data, the CUDA one on uploaded
// copies. Tolerances: float32 paths max |cuda - cpu| <= 1e-4 * max(1, max
// |cpu|); reduced-precision products relative to max |cpu|: tf32 and fp16
// 5e-3, bf16 2e-2 (8 and 11 significant bits per operand, float32
// accumulation).
//
// Every test skips, saying why, when no usable CUDA device is present (or
// the build has no CUDA): they run on a GPU host through tools/gpu-check.sh.
// It uses support_core.hpp only (no DDS: tests/support.hpp) so that the
// engine-only build of that script (PP_ENGINE_ONLY, target pp_cuda_tests)
// compiles it too.

#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <random>
#include <string>
#include <vector>

#include "pp/engine/backend.hpp"
#include "pp/engine/cuda_backend.hpp"
#include "pp/util/error.hpp"
#include "support_core.hpp"

namespace {

using pp::engine::Activation;
using pp::engine::AttentionMask;
using pp::engine::Backend;
using pp::engine::CudaBackend;
using pp::engine::DeviceBuffer;
using pp::engine::GemmPrecision;
using pp::engine::PinnedBuffer;
using pp::engine::RopePairing;
using Kind = AttentionMask::Kind;
using pp::engine::ConstMatrixView;
using pp::engine::MatrixView;

// Views and parameters for the cases below, which give sizes and strides as
// numbers.
ConstMatrixView cv(const float* p, int64_t rows, int64_t cols, int64_t ld) { return ConstMatrixView(p, rows, cols, ld); }
MatrixView mv(float* p, int64_t rows, int64_t cols, int64_t ld) { return MatrixView(p, rows, cols, ld); }
pp::engine::AttentionParams attn_params(int64_t batch, int64_t heads, float scale, const AttentionMask& mask) {
  pp::engine::AttentionParams a;
  a.batch = batch;
  a.heads = heads;
  a.scale = scale;
  a.mask = mask;
  return a;
}

constexpr Activation kActivations[] = {Activation::kNone, Activation::kGeluExact, Activation::kGeluTanh,
                                       Activation::kRelu, Activation::kSilu, Activation::kMish};


const char* kind_name(Kind k) {
  switch (k) {
    case Kind::kNone: return "none";
    case Kind::kBlockCausal: return "block_causal";
    case Kind::kTokenCausal: return "token_causal";
    case Kind::kExplicit: return "explicit";
  }
  return "?";
}

using pp::test::uniform;

// The CPU reference and the CUDA backend under test, with upload/download.
struct Pair {
  explicit Pair(GemmPrecision p = GemmPrecision::kFp32)
      : cpu(pp::engine::make_cpu_backend(2)), gpu(pp::engine::make_cuda_backend(0, p)) {}
  DeviceBuffer put(const std::vector<float>& h) const {
    DeviceBuffer d(static_cast<int64_t>(h.size()));
    gpu->upload(d.data(), h.data(), static_cast<int64_t>(h.size()));
    return d;
  }
  std::vector<float> get(const DeviceBuffer& d) const {
    std::vector<float> h(static_cast<size_t>(d.size()));
    gpu->download(h.data(), d.data(), d.size());
    return h;
  }
  std::unique_ptr<Backend> cpu;
  std::unique_ptr<CudaBackend> gpu;
};

// max |got - ref| <= tol * max(floor, max |ref|); NaN must match NaN.
::testing::AssertionResult close(const std::vector<float>& ref, const std::vector<float>& got, double tol,
                                 double floor = 1.0) {
  if (ref.size() != got.size()) return ::testing::AssertionFailure() << "size " << got.size() << " vs " << ref.size();
  double max_ref = 0.0, max_err = 0.0;
  size_t at = 0;
  for (size_t i = 0; i < ref.size(); ++i) {
    if (std::isnan(ref[i]) || std::isnan(got[i])) {
      if (std::isnan(ref[i]) != std::isnan(got[i])) {
        return ::testing::AssertionFailure() << "NaN mismatch at " << i << ": cpu " << ref[i] << ", cuda " << got[i];
      }
      continue;
    }
    max_ref = std::max(max_ref, static_cast<double>(std::fabs(ref[i])));
    const double e = std::fabs(static_cast<double>(got[i]) - ref[i]);
    if (e > max_err) {
      max_err = e;
      at = i;
    }
  }
  const double bound = tol * std::max(floor, max_ref);
  if (max_err <= bound) return ::testing::AssertionSuccess();
  return ::testing::AssertionFailure() << "max |cuda - cpu| = " << max_err << " at " << at << " (cpu " << ref[at]
                                       << ", cuda " << got[at] << ") > " << bound << " (max |cpu| " << max_ref << ")";
}

constexpr double kFp32Tol = 1e-4;

// ------------------------------------------------------------------ basics

TEST(CudaBackend, DeviceMemoryStreamAndErrors) {
  std::string why;
  if (!pp::engine::cuda_available(&why)) GTEST_SKIP() << "no GPU: " << why;
  Pair p;
  EXPECT_STREQ(p.gpu->name(), "cuda");
  EXPECT_EQ(p.gpu->device(), 0);
  EXPECT_EQ(p.gpu->precision(), GemmPrecision::kFp32);
  EXPECT_NE(p.gpu->stream(), nullptr);
  EXPECT_STREQ(pp::engine::to_string(GemmPrecision::kBf16), "bf16");

  const auto h = uniform(10007, 1);
  DeviceBuffer a = p.put(h);
  EXPECT_EQ(a.size(), 10007);
  EXPECT_EQ(p.get(a), h);

  // Moves keep the allocation; copy() is device to device on the stream.
  DeviceBuffer b(std::move(a));
  EXPECT_EQ(a.data(), nullptr);
  DeviceBuffer c(b.size());
  p.gpu->copy(c.data(), b.data(), b.size());
  EXPECT_EQ(p.get(c), h);

  // Pinned host memory round trip, and raw bytes (masks).
  PinnedBuffer pin(b.size());
  std::copy(h.begin(), h.end(), pin.data());
  DeviceBuffer d(pin.size());
  p.gpu->upload(d.data(), pin.data(), pin.size());
  p.gpu->synchronize();  // a page-locked source is read by DMA after upload() returns
  std::fill(pin.data(), pin.data() + pin.size(), 0.0f);
  p.gpu->download(pin.data(), d.data(), d.size());
  EXPECT_TRUE(std::equal(h.begin(), h.end(), pin.data()));
  std::vector<uint8_t> bytes(37), back(37);
  for (size_t i = 0; i < bytes.size(); ++i) bytes[i] = static_cast<uint8_t>(i * 7);
  DeviceBuffer raw(10);
  p.gpu->upload_bytes(raw.data(), bytes.data(), bytes.size());
  p.gpu->download_bytes(back.data(), raw.data(), back.size());
  EXPECT_EQ(back, bytes);
  p.gpu->synchronize();

  try {
    pp::engine::make_cuda_backend(1000, GemmPrecision::kFp32);
    FAIL() << "device 1000 should not exist";
  } catch (const pp::Error& e) {
    EXPECT_NE(std::string(e.what()).find("device 1000"), std::string::npos) << e.what();
  }
}

// ------------------------------------------------------------------ linear

struct LinearCase {
  int64_t M, K, N, ldx_pad, ldy_pad;
  bool bias;
};

// Runs linear on both backends; y starts as random "neighbour" data so
// padding columns must survive. Returns {cpu, cuda} y buffers.
std::pair<std::vector<float>, std::vector<float>> run_linear(const Pair& p, const LinearCase& c, Activation act,
                                                             uint32_t seed) {
  const int64_t ldx = c.K + c.ldx_pad, ldy = c.N + c.ldy_pad;
  const auto x = uniform(static_cast<size_t>(c.M * ldx), seed);
  auto W = uniform(static_cast<size_t>(c.N * c.K), seed + 1);
  const float ws = 1.0f / std::sqrt(static_cast<float>(c.K));
  for (auto& w : W) w *= 2.0f * ws;
  const auto b = uniform(static_cast<size_t>(c.N), seed + 2);
  std::vector<float> y = uniform(static_cast<size_t>(c.M * ldy), seed + 3);
  DeviceBuffer dx = p.put(x), dW = p.put(W), db = p.put(b), dy = p.put(y);
  p.cpu->linear(cv(x.data(), c.M, c.K, ldx), cv(W.data(), c.N, c.K, c.K), c.bias ? b.data() : nullptr,
                mv(y.data(), c.M, c.N, ldy), act);
  p.gpu->linear(cv(dx.data(), c.M, c.K, ldx), cv(dW.data(), c.N, c.K, c.K), c.bias ? db.data() : nullptr,
                mv(dy.data(), c.M, c.N, ldy), act);
  return {y, p.get(dy)};
}

TEST(CudaLinear, Fp32MatchesCpuForEveryActivationAndStride) {
  std::string why;
  if (!pp::engine::cuda_available(&why)) GTEST_SKIP() << "no GPU: " << why;
  Pair p;
  const LinearCase cases[] = {
      {600, 384, 1152, 0, 0, true},   // fused QKV
      {257, 384, 1536, 0, 0, true},   // MLP fc1
      {600, 1536, 384, 0, 0, true},   // MLP fc2
      {33, 384, 384, 768, 11, false}, // a view into a QKV buffer, strided output
      {7, 13, 5, 3, 2, true},         // small odd
      {1, 384, 1152, 0, 0, true},     // one row
  };
  uint32_t seed = 100;
  for (const auto& c : cases) {
    for (Activation a : kActivations) {
      auto [ref, got] = run_linear(p, c, a, seed += 10);
      EXPECT_TRUE(close(ref, got, kFp32Tol)) << "M " << c.M << " K " << c.K << " N " << c.N << " " << pp::engine::to_string(a);
    }
  }
}

TEST(CudaLinear, Tf32Fp16Bf16WithinRelativeToleranceAndWeightsCachedOnce) {
  std::string why;
  if (!pp::engine::cuda_available(&why)) GTEST_SKIP() << "no GPU: " << why;
  struct P {
    GemmPrecision p;
    double tol;
  };
  const P precisions[] = {{GemmPrecision::kTf32, 5e-3}, {GemmPrecision::kFp16, 5e-3}, {GemmPrecision::kBf16, 2e-2}};
  const LinearCase cases[] = {{600, 384, 1152, 0, 0, true}, {257, 1536, 384, 0, 5, true}, {7, 13, 5, 3, 2, false}};
  for (const auto& pr : precisions) {
    Pair p(pr.p);
    EXPECT_EQ(p.gpu->precision(), pr.p);
    uint32_t seed = 500;
    for (const auto& c : cases) {
      for (Activation a : {Activation::kNone, Activation::kGeluExact}) {
        auto [ref, got] = run_linear(p, c, a, seed += 10);
        EXPECT_TRUE(close(ref, got, pr.tol, 0.0))
            << pp::engine::to_string(pr.p) << " M " << c.M << " K " << c.K << " N " << c.N << " " << pp::engine::to_string(a);
      }
    }
    // The same weight pointer reuses its converted copy: identical results;
    // prepare_weight / reserve_linear at load, and a cleared cache, too.
    const int64_t M = 64, K = 96, N = 80;
    const auto x = uniform(M * K, 7), W = uniform(N * K, 8);
    DeviceBuffer dx = p.put(x), dW = p.put(W), y1(M * N), y2(M * N), y3(M * N);
    p.gpu->linear(cv(dx.data(), M, K, K), cv(dW.data(), N, K, K), nullptr, mv(y1.data(), M, N, N));
    p.gpu->linear(cv(dx.data(), M, K, K), cv(dW.data(), N, K, K), nullptr, mv(y2.data(), M, N, N));
    p.gpu->clear_weight_cache();
    p.gpu->reserve_linear(M, K);
    p.gpu->prepare_weight(dW.data(), N, K);
    p.gpu->linear(cv(dx.data(), M, K, K), cv(dW.data(), N, K, K), nullptr, mv(y3.data(), M, N, N));
    EXPECT_EQ(p.get(y1), p.get(y2));
    EXPECT_EQ(p.get(y1), p.get(y3));
  }
}

// ------------------------------------------------------------------ norms

TEST(CudaNorm, LayerNormMatchesCpu) {
  std::string why;
  if (!pp::engine::cuda_available(&why)) GTEST_SKIP() << "no GPU: " << why;
  Pair p;
  struct C {
    int64_t M, D, ldx_pad, ldy_pad;
  };
  uint32_t seed = 1000;
  for (const C c : {C{600, 384, 0, 0}, C{257, 384, 768, 5}, C{5, 37, 3, 1}, C{3, 1000, 0, 0}, C{1, 1, 0, 0}}) {
    const int64_t ldx = c.D + c.ldx_pad, ldy = c.D + c.ldy_pad;
    const auto x = uniform(c.M * ldx, seed++, 2.0f, 5.0f);  // a large mean: two passes matter
    const auto g = uniform(c.D, seed++), b = uniform(c.D, seed++);
    auto y = uniform(c.M * ldy, seed++);
    DeviceBuffer dx = p.put(x), dg = p.put(g), db = p.put(b), dy = p.put(y);
    p.cpu->layernorm(cv(x.data(), c.M, c.D, ldx), {g.data(), b.data(), 1e-6f}, mv(y.data(), c.M, c.D, ldy));
    p.gpu->layernorm(cv(dx.data(), c.M, c.D, ldx), {dg.data(), db.data(), 1e-6f}, mv(dy.data(), c.M, c.D, ldy));
    EXPECT_TRUE(close(y, p.get(dy), kFp32Tol)) << "M " << c.M << " D " << c.D;
  }
}

TEST(CudaNorm, FusedResidualLayerScaleLayerNormMatchesCpu) {
  std::string why;
  if (!pp::engine::cuda_available(&why)) GTEST_SKIP() << "no GPU: " << why;
  Pair p;
  struct C {
    int64_t M, D, ldx_pad, ldy_pad, ldo_pad;
    bool scale;
  };
  uint32_t seed = 2000;
  for (const C c : {C{600, 384, 0, 0, 0, true}, C{600, 384, 0, 0, 0, false}, C{257, 384, 3, 768, 1, true},
                    C{5, 37, 2, 3, 4, false}}) {
    const int64_t ldx = c.D + c.ldx_pad, ldy = c.D + c.ldy_pad, ldo = c.D + c.ldo_pad;
    auto x = uniform(c.M * ldx, seed++, -3.0f, 3.0f);
    const auto y = uniform(c.M * ldy, seed++), s = uniform(c.D, seed++, 0.0f, 0.2f);
    const auto g = uniform(c.D, seed++), b = uniform(c.D, seed++);
    auto out = uniform(c.M * ldo, seed++);
    DeviceBuffer dx = p.put(x), dy = p.put(y), ds = p.put(s), dg = p.put(g), db = p.put(b), dout = p.put(out);
    p.cpu->add_scaled_layernorm(mv(x.data(), c.M, c.D, ldx), cv(y.data(), c.M, c.D, ldy), c.scale ? s.data() : nullptr,
                                {g.data(), b.data(), 1e-6f}, mv(out.data(), c.M, c.D, ldo));
    p.gpu->add_scaled_layernorm(mv(dx.data(), c.M, c.D, ldx), cv(dy.data(), c.M, c.D, ldy),
                                c.scale ? ds.data() : nullptr, {dg.data(), db.data(), 1e-6f},
                                mv(dout.data(), c.M, c.D, ldo));
    EXPECT_TRUE(close(x, p.get(dx), kFp32Tol)) << "residual, M " << c.M << " D " << c.D;
    EXPECT_TRUE(close(out, p.get(dout), kFp32Tol)) << "norm, M " << c.M << " D " << c.D;
  }
}

// ------------------------------------------------------------------ element-wise

TEST(CudaElementwise, AddRowsCopyActivateSwigluAddScaled) {
  std::string why;
  if (!pp::engine::cuda_available(&why)) GTEST_SKIP() << "no GPU: " << why;
  Pair p;
  uint32_t seed = 3000;
  // add_rows: position embeddings, one row per frame, one per token of a
  // frame, a single row; strided x and y.
  struct R {
    int64_t M, D, ldx, ldy, div, mod;
  };
  for (const R r : {R{600, 384, 384, 384, 1, 600}, R{600, 384, 400, 390, 100, 6}, R{600, 384, 384, 384, 1, 100},
                    R{37, 19, 23, 19, 1, 1}}) {
    auto x = uniform(r.M * r.ldx, seed++);
    const auto y = uniform(r.mod * r.ldy, seed++);  // rows 0..mod-1 are indexed
    DeviceBuffer dx = p.put(x), dy = p.put(y);
    p.cpu->add_rows(mv(x.data(), r.M, r.D, r.ldx), cv(y.data(), r.mod, r.D, r.ldy), {r.div, r.mod});
    p.gpu->add_rows(mv(dx.data(), r.M, r.D, r.ldx), cv(dy.data(), r.mod, r.D, r.ldy), {r.div, r.mod});
    EXPECT_TRUE(close(x, p.get(dx), kFp32Tol)) << "add_rows div " << r.div << " mod " << r.mod;
  }
  // activate, over the range where the activations' tails differ.
  for (Activation a : kActivations) {
    auto x = uniform(10007, seed++, -12.0f, 12.0f);
    DeviceBuffer dx = p.put(x);
    p.cpu->activate(x.data(), static_cast<int64_t>(x.size()), a);
    p.gpu->activate(dx.data(), dx.size(), a);
    EXPECT_TRUE(close(x, p.get(dx), kFp32Tol)) << "activate " << pp::engine::to_string(a);
  }
  // swiglu on a fused [gate | up] projection.
  struct S {
    int64_t M, H, ldx, ldy;
  };
  for (const S s : {S{300, 1536, 3072, 1536}, S{5, 19, 41, 20}}) {
    const auto x = uniform(s.M * s.ldx, seed++, -4.0f, 4.0f);
    auto y = uniform(s.M * s.ldy, seed++);
    DeviceBuffer dx = p.put(x), dy = p.put(y);
    p.cpu->swiglu(cv(x.data(), s.M, 2 * s.H, s.ldx), mv(y.data(), s.M, s.H, s.ldy));
    p.gpu->swiglu(cv(dx.data(), s.M, 2 * s.H, s.ldx), mv(dy.data(), s.M, s.H, s.ldy));
    EXPECT_TRUE(close(y, p.get(dy), kFp32Tol)) << "swiglu H " << s.H;
  }
  // add_scaled, with and without LayerScale.
  for (bool with_scale : {true, false}) {
    const int64_t M = 600, D = 384, ldx = 390, ldy = 1152;
    auto x = uniform(M * ldx, seed++);
    const auto y = uniform(M * ldy, seed++), sc = uniform(D, seed++);
    DeviceBuffer dx = p.put(x), dy = p.put(y), dsc = p.put(sc);
    p.cpu->add_scaled(mv(x.data(), M, D, ldx), cv(y.data(), M, D, ldy), with_scale ? sc.data() : nullptr);
    p.gpu->add_scaled(mv(dx.data(), M, D, ldx), cv(dy.data(), M, D, ldy), with_scale ? dsc.data() : nullptr);
    EXPECT_TRUE(close(x, p.get(dx), kFp32Tol)) << "add_scaled scale " << with_scale;
  }
  // copy.
  const auto h = uniform(12345, seed++);
  DeviceBuffer src = p.put(h), dst(12345);
  p.gpu->copy(dst.data(), src.data(), 12345);
  EXPECT_EQ(p.get(dst), h);
}

TEST(CudaRope, BothPairingsOnAFusedQkvViewMatchCpu) {
  std::string why;
  if (!pp::engine::cuda_available(&why)) GTEST_SKIP() << "no GPU: " << why;
  Pair p;
  uint32_t seed = 4000;
  const int64_t B = 2, T = 20, heads = 6, hd = 64, ldx = 3 * heads * hd;
  for (RopePairing pairing : {RopePairing::kHalf, RopePairing::kInterleaved}) {
    for (int64_t first : {int64_t{0}, int64_t{3}}) {
      for (int64_t R : {int64_t{64}, int64_t{32}, int64_t{30}}) {
        auto x = uniform(B * T * ldx, seed++);
        const auto c = uniform((T - first) * R, seed++), s = uniform((T - first) * R, seed++);
        DeviceBuffer dx = p.put(x), dc = p.put(c), ds = p.put(s);
        // The k part of the fused buffer (columns D..2D), as a model would.
        const int64_t off = heads * hd;
        pp::engine::RopeParams rp;
        rp.batch = B;
        rp.first = first;
        rp.heads = heads;
        rp.rot_dims = R;
        rp.pairing = pairing;
        rp.cos = c.data();
        rp.sin = s.data();
        p.cpu->rope(mv(x.data() + off, B * T, heads * hd, ldx), rp);
        rp.cos = dc.data();
        rp.sin = ds.data();
        p.gpu->rope(mv(dx.data() + off, B * T, heads * hd, ldx), rp);
        EXPECT_TRUE(close(x, p.get(dx), kFp32Tol))
            << (pairing == RopePairing::kHalf ? "half" : "interleaved") << " first " << first << " R " << R;
      }
    }
  }
}

TEST(CudaPatchEmbed, MatchesCpu) {
  std::string why;
  if (!pp::engine::cuda_available(&why)) GTEST_SKIP() << "no GPU: " << why;
  Pair p;
  struct C {
    int64_t B, C, H, W, p, D;
  };
  uint32_t seed = 5000;
  for (const C c : {C{2, 3, 56, 56, 14, 384}, C{1, 3, 45, 70, 14, 32}, C{3, 2, 9, 12, 3, 7}}) {
    const int64_t gh = c.H / c.p, gw = c.W / c.p, K = c.C * c.p * c.p, rows = c.B * gh * gw;
    const auto px = uniform(c.B * c.C * c.H * c.W, seed++);
    const auto w = uniform(c.D * K, seed++, -0.1f, 0.1f), b = uniform(c.D, seed++);
    std::vector<float> scratch(rows * K), out(rows * c.D);
    DeviceBuffer dpx = p.put(px), dw = p.put(w), db = p.put(b), dscratch(rows * K), dout(rows * c.D);
    p.cpu->patch_embed({px.data(), c.B, c.C, c.H, c.W}, c.p, cv(w.data(), c.D, K, K), b.data(), scratch.data(),
                       mv(out.data(), rows, c.D, c.D));
    p.gpu->patch_embed({dpx.data(), c.B, c.C, c.H, c.W}, c.p, cv(dw.data(), c.D, K, K), db.data(), dscratch.data(),
                       mv(dout.data(), rows, c.D, c.D));
    EXPECT_TRUE(close(scratch, p.get(dscratch), 0.0)) << "im2col " << c.H << "x" << c.W;
    EXPECT_TRUE(close(out, p.get(dout), kFp32Tol)) << "patch_embed " << c.H << "x" << c.W;
  }
}

// ------------------------------------------------------------------ attention

struct AttnCase {
  int64_t B, Tq, Tk, heads, hd;
  Kind kind;
  int64_t frame_tokens = 1;
  int64_t query_offset = 0;
  bool fused = false;  // q, k, v as views of one [B*T, 3*H*hd] buffer (needs Tq == Tk)
  bool empty_row = false;  // kExplicit: one query row sees no key (NaN on both backends)
};

::testing::AssertionResult run_attention(const Pair& p, const AttnCase& c, uint32_t seed) {
  const int64_t D = c.heads * c.hd;
  int64_t ldq, ldk, ldv;
  std::vector<float> q, k, v;
  int64_t qoff = 0, koff = 0, voff = 0;
  std::vector<float> qkv;
  if (c.fused) {
    ldq = ldk = ldv = 3 * D;
    qkv = uniform(c.B * c.Tq * 3 * D, seed, -2.0f, 2.0f);
    koff = D;
    voff = 2 * D;
  } else {
    ldq = D + 3;
    ldk = D + 5;
    ldv = D;
    q = uniform(c.B * c.Tq * ldq, seed, -2.0f, 2.0f);
    k = uniform(c.B * c.Tk * ldk, seed + 1, -2.0f, 2.0f);
    v = uniform(c.B * c.Tk * ldv, seed + 2);
  }
  const int64_t ldo = D + 7;
  auto out = uniform(c.B * c.Tq * ldo, seed + 3);
  std::vector<uint8_t> allowed;
  AttentionMask mask;
  mask.kind = c.kind;
  mask.frame_tokens = c.frame_tokens;
  mask.query_offset = c.query_offset;
  if (c.kind == Kind::kExplicit) {
    std::mt19937 gen(seed + 4);
    std::bernoulli_distribution keep(0.6);
    allowed.resize(c.Tq * c.Tk);
    for (int64_t i = 0; i < c.Tq; ++i) {
      for (int64_t j = 0; j < c.Tk; ++j) allowed[i * c.Tk + j] = keep(gen) ? 1 : 0;
      allowed[i * c.Tk + (i * 7) % c.Tk] = 1;  // every row sees a key...
    }
    if (c.empty_row) std::fill_n(allowed.begin() + (c.Tq / 2) * c.Tk, c.Tk, 0);  // ...but this one
  }
  const float scale = 1.0f / std::sqrt(static_cast<float>(c.hd));

  DeviceBuffer dmask((static_cast<int64_t>(allowed.size()) + 3) / 4);
  if (!allowed.empty()) p.gpu->upload_bytes(dmask.data(), allowed.data(), allowed.size());
  AttentionMask dev_mask = mask;
  mask.allowed = allowed.empty() ? nullptr : allowed.data();
  dev_mask.allowed = allowed.empty() ? nullptr : reinterpret_cast<const uint8_t*>(dmask.data());
  DeviceBuffer dout = p.put(out);
  if (c.fused) {
    DeviceBuffer d = p.put(qkv);
    p.cpu->attention(cv(qkv.data(), c.B * c.Tq, D, ldq), cv(qkv.data() + koff, c.B * c.Tk, D, ldk),
                     cv(qkv.data() + voff, c.B * c.Tk, D, ldv), attn_params(c.B, c.heads, scale, mask),
                     mv(out.data(), c.B * c.Tq, D, ldo));
    p.gpu->attention(cv(d.data() + qoff, c.B * c.Tq, D, ldq), cv(d.data() + koff, c.B * c.Tk, D, ldk),
                     cv(d.data() + voff, c.B * c.Tk, D, ldv), attn_params(c.B, c.heads, scale, dev_mask),
                     mv(dout.data(), c.B * c.Tq, D, ldo));
    p.gpu->synchronize();
  } else {
    DeviceBuffer dq = p.put(q), dk = p.put(k), dv = p.put(v);
    p.cpu->attention(cv(q.data(), c.B * c.Tq, D, ldq), cv(k.data(), c.B * c.Tk, D, ldk),
                     cv(v.data(), c.B * c.Tk, D, ldv), attn_params(c.B, c.heads, scale, mask),
                     mv(out.data(), c.B * c.Tq, D, ldo));
    p.gpu->attention(cv(dq.data(), c.B * c.Tq, D, ldq), cv(dk.data(), c.B * c.Tk, D, ldk),
                     cv(dv.data(), c.B * c.Tk, D, ldv), attn_params(c.B, c.heads, scale, dev_mask),
                     mv(dout.data(), c.B * c.Tq, D, ldo));
    p.gpu->synchronize();
  }
  auto res = close(out, p.get(dout), kFp32Tol);
  if (!res) {
    res << " [B " << c.B << " Tq " << c.Tq << " Tk " << c.Tk << " heads " << c.heads << " hd " << c.hd << " mask "
        << kind_name(c.kind) << " frame " << c.frame_tokens << " offset " << c.query_offset << "]";
  }
  return res;
}

TEST(CudaAttention, HeadDim64EveryMaskKindMatchesCpu) {
  std::string why;
  if (!pp::engine::cuda_available(&why)) GTEST_SKIP() << "no GPU: " << why;
  Pair p;
  p.cpu->reserve_attention(2, 6, 600);
  p.gpu->reserve_attention(2, 6, 600);
  uint32_t seed = 6000;
  // ViT-S self-attention on a fused QKV buffer, every mask kind.
  for (Kind kind : {Kind::kNone, Kind::kBlockCausal, Kind::kTokenCausal, Kind::kExplicit}) {
    EXPECT_TRUE(run_attention(p, {2, 257, 257, 6, 64, kind, 50, 0, true}, seed += 10));
  }
  // Policy-trunk sizes: 600 tokens in frames of 60 / causal over tokens.
  EXPECT_TRUE(run_attention(p, {1, 600, 600, 6, 64, Kind::kBlockCausal, 60, 0, true}, seed += 10));
  EXPECT_TRUE(run_attention(p, {1, 600, 600, 6, 64, Kind::kTokenCausal, 1, 0, false}, seed += 10));
  EXPECT_TRUE(run_attention(p, {2, 600, 600, 6, 64, Kind::kNone, 1, 0, false}, seed += 10));
  // Short sequences (one partial query block, one partial key tile).
  EXPECT_TRUE(run_attention(p, {3, 5, 5, 6, 64, Kind::kTokenCausal, 1, 0, true}, seed += 10));
  EXPECT_TRUE(run_attention(p, {1, 1, 1, 6, 64, Kind::kNone, 1, 0, true}, seed += 10));
}

TEST(CudaAttention, SuffixQueriesWithQueryOffsetMatchCpu) {
  std::string why;
  if (!pp::engine::cuda_available(&why)) GTEST_SKIP() << "no GPU: " << why;
  Pair p;
  p.cpu->reserve_attention(2, 6, 600);
  uint32_t seed = 7000;
  // Tq < Tk: the queries are the last Tq positions (query_offset = Tk - Tq),
  // e.g. only the last token in a network's last layer.
  for (Kind kind : {Kind::kNone, Kind::kBlockCausal, Kind::kTokenCausal, Kind::kExplicit}) {
    for (int64_t Tq : {int64_t{1}, int64_t{37}, int64_t{130}}) {
      const int64_t Tk = 300;
      EXPECT_TRUE(run_attention(p, {2, Tq, Tk, 6, 64, kind, 30, Tk - Tq, false}, seed += 10));
    }
  }
  // An offset that is not the whole suffix, and frames that do not divide it.
  EXPECT_TRUE(run_attention(p, {2, 40, 300, 6, 64, Kind::kBlockCausal, 7, 100, false}, seed += 10));
  EXPECT_TRUE(run_attention(p, {2, 40, 300, 6, 64, Kind::kTokenCausal, 1, 45, false}, seed += 10));
  // Cross-attention shape (Tq != Tk, no mask) and an explicit mask.
  EXPECT_TRUE(run_attention(p, {2, 16, 520, 6, 64, Kind::kNone, 1, 0, false}, seed += 10));
  EXPECT_TRUE(run_attention(p, {2, 16, 520, 6, 64, Kind::kExplicit, 1, 0, false}, seed += 10));
}

TEST(CudaAttention, OtherHeadDimsMatchCpu) {
  std::string why;
  if (!pp::engine::cuda_available(&why)) GTEST_SKIP() << "no GPU: " << why;
  Pair p;
  p.cpu->reserve_attention(2, 3, 200);
  uint32_t seed = 8000;
  // Padded flash kernels (<= 256) and the block-per-query kernel (> 256).
  for (int64_t hd : {4, 8, 16, 24, 32, 48, 80, 96, 128, 200, 256, 272, 320}) {
    EXPECT_TRUE(run_attention(p, {2, 70, 70, 3, hd, Kind::kNone, 1, 0, true}, seed += 10));
    EXPECT_TRUE(run_attention(p, {2, 70, 70, 3, hd, Kind::kBlockCausal, 9, 0, true}, seed += 10));
    EXPECT_TRUE(run_attention(p, {2, 23, 150, 3, hd, Kind::kTokenCausal, 1, 127, false}, seed += 10));
    EXPECT_TRUE(run_attention(p, {1, 23, 150, 3, hd, Kind::kExplicit, 1, 0, false}, seed += 10));
  }
}

TEST(CudaAttention, QueryThatSeesNoKeyIsNanLikeCpu) {
  std::string why;
  if (!pp::engine::cuda_available(&why)) GTEST_SKIP() << "no GPU: " << why;
  Pair p;
  p.cpu->reserve_attention(1, 2, 100);
  AttnCase c{1, 20, 90, 2, 64, Kind::kExplicit, 1, 0, false, true};
  EXPECT_TRUE(run_attention(p, c, 9000));
  c.hd = 300;  // the block-per-query kernel
  EXPECT_TRUE(run_attention(p, c, 9010));
}

TEST(CudaAttention, InvalidArgumentsThrow) {
  std::string why;
  if (!pp::engine::cuda_available(&why)) GTEST_SKIP() << "no GPU: " << why;
  Pair p;
  DeviceBuffer buf(64 * 64);
  AttentionMask m;
  m.kind = Kind::kExplicit;  // without `allowed`
  const ConstMatrixView in = cv(buf.data(), 4, 64, 64);
  EXPECT_THROW(p.gpu->attention(in, in, in, attn_params(1, 1, 1.0f, m), mv(buf.data(), 4, 64, 64)), pp::Error);
  m.kind = Kind::kBlockCausal;
  m.frame_tokens = 0;
  EXPECT_THROW(p.gpu->attention(in, in, in, attn_params(1, 1, 1.0f, m), mv(buf.data(), 4, 64, 64)), pp::Error);
}

// ------------------------------------------------------------------ timings
// Not a parity check: wall time per operator at ViT-S shapes (4 views of
// 257 tokens) and a 600-token causal trunk, printed for tools/gpu-check.sh.

TEST(CudaTiming, VitSmallOperators) {
  std::string why;
  if (!pp::engine::cuda_available(&why)) GTEST_SKIP() << "no GPU: " << why;
  const int64_t M = 4 * 257, D = 384, H = 6;  // heads of 64
  auto time_us = [](CudaBackend& be, auto&& op) {
    for (int i = 0; i < 3; ++i) op();
    be.synchronize();
    const int iters = 50;
    const auto t0 = std::chrono::steady_clock::now();
    for (int i = 0; i < iters; ++i) op();
    be.synchronize();
    return std::chrono::duration<double, std::micro>(std::chrono::steady_clock::now() - t0).count() / iters;
  };
  for (GemmPrecision prec : {GemmPrecision::kFp32, GemmPrecision::kTf32, GemmPrecision::kFp16, GemmPrecision::kBf16}) {
    auto be = pp::engine::make_cuda_backend(0, prec);
    DeviceBuffer x(M * 4 * D), w(4 * D * D), b(4 * D), y(M * 4 * D);
    const auto hx = uniform(M * 4 * D, 1), hw = uniform(4 * D * D, 2, -0.05f, 0.05f);
    be->upload(x.data(), hx.data(), M * 4 * D);
    be->upload(y.data(), hx.data(), M * 4 * D);
    be->upload(w.data(), hw.data(), 4 * D * D);
    be->upload(b.data(), hw.data(), 4 * D);
    const double qkv = time_us(*be, [&] {
      be->linear(cv(x.data(), M, D, D), cv(w.data(), 3 * D, D, D), b.data(), mv(y.data(), M, 3 * D, 3 * D));
    });
    const double fc1 = time_us(*be, [&] {
      be->linear(cv(x.data(), M, D, D), cv(w.data(), 4 * D, D, D), b.data(), mv(y.data(), M, 4 * D, 4 * D),
                 Activation::kGeluExact);
    });
    const double fc2 = time_us(*be, [&] {
      be->linear(cv(y.data(), M, 4 * D, 4 * D), cv(w.data(), D, 4 * D, 4 * D), b.data(), mv(x.data(), M, D, D));
    });
    std::printf("[ timing ] %s linear M %lld: qkv %.1f us, fc1+gelu %.1f us, fc2 %.1f us\n",
                pp::engine::to_string(prec), static_cast<long long>(M), qkv, fc1, fc2);
    RecordProperty(std::string("linear_qkv_us_") + pp::engine::to_string(prec), std::to_string(qkv));
    if (prec != GemmPrecision::kFp32) continue;
    AttentionMask none;
    const double attn = time_us(*be, [&] {
      be->attention(cv(y.data(), M, D, 3 * D), cv(y.data() + D, M, D, 3 * D), cv(y.data() + 2 * D, M, D, 3 * D),
                    attn_params(4, H, 0.125f, none), mv(x.data(), M, D, D));
    });
    AttentionMask causal;
    causal.kind = Kind::kTokenCausal;
    const double attn_causal = time_us(*be, [&] {
      be->attention(cv(y.data(), 600, D, 3 * D), cv(y.data() + D, 600, D, 3 * D), cv(y.data() + 2 * D, 600, D, 3 * D),
                    attn_params(1, H, 0.125f, causal), mv(x.data(), 600, D, D));
    });
    const double ln = time_us(*be, [&] {
      be->add_scaled_layernorm(mv(x.data(), M, D, D), cv(y.data(), M, D, D), b.data(), {w.data(), b.data(), 1e-6f},
                               mv(y.data() + M * D, M, D, D));
    });
    std::printf("[ timing ] attention 4x257 tokens, 6x64: %.1f us; token-causal 600 tokens: %.1f us; "
                "add_scaled_layernorm %lldx%lld: %.1f us\n",
                attn, attn_causal, static_cast<long long>(M), static_cast<long long>(D), ln);
    RecordProperty("attention_vit_s_us", std::to_string(attn));
    RecordProperty("attention_causal_600_us", std::to_string(attn_causal));
    RecordProperty("add_scaled_layernorm_us", std::to_string(ln));
  }
}

}  // namespace
