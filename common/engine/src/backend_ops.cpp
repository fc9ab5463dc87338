// The checked layer of the backend seam (pp/engine/backend.hpp): every
// public operator validates its operands once, for every backend, then calls
// the backend's do_*() implementation. Errors name the operator, the operand,
// the expected and the given value.

#include <algorithm>
#include <cmath>
#include <string>

#include "pp/engine/backend.hpp"
#include "pp/util/error.hpp"

namespace pp::engine {

namespace {

[[noreturn]] void fail(const char* op, const std::string& what) {
  throw Error(std::string("backend ") + op + ": " + what);
}

template <class T>
void check_view(const char* op, const char* name, const Matrix<T>& m) {
  if (m.rows < 0 || m.cols < 0) {
    fail(op, std::string(name) + ": negative shape " + std::to_string(m.rows) + " x " + std::to_string(m.cols));
  }
  if (m.empty()) return;
  if (m.ld < m.cols) {
    fail(op, std::string(name) + ": row stride " + std::to_string(m.ld) + " is less than its " +
                 std::to_string(m.cols) + " columns");
  }
  if (m.data == nullptr) fail(op, std::string(name) + ": null data for " + std::to_string(m.rows) + " x " +
                                      std::to_string(m.cols));
}

// `what` is a C string: these checks run on every operator call and must not
// allocate (a std::string parameter would, for names past the SSO length).
void expect_eq(const char* op, const char* what, int64_t expected, int64_t actual) {
  if (expected != actual) {
    fail(op, std::string(what) + ": expected " + std::to_string(expected) + ", got " + std::to_string(actual));
  }
}

template <class A, class B>
void expect_same_shape(const char* op, const char* a_name, const Matrix<A>& a, const char* b_name,
                       const Matrix<B>& b) {
  if (a.rows != b.rows || a.cols != b.cols) {
    fail(op, std::string(b_name) + " is " + std::to_string(b.rows) + " x " + std::to_string(b.cols) + ", expected " +
                 a_name + "'s " + std::to_string(a.rows) + " x " + std::to_string(a.cols));
  }
}

void expect_ptr(const char* op, const char* name, const void* p) {
  if (p == nullptr) fail(op, std::string(name) + " is null");
}

void check_norm(const char* op, const Norm& n) {
  expect_ptr(op, "norm.gamma", n.gamma);
  expect_ptr(op, "norm.beta", n.beta);
  if (!(n.eps >= 0.0f) || !std::isfinite(n.eps)) fail(op, "norm.eps must be finite and >= 0, got " + std::to_string(n.eps));
}

}  // namespace

const char* to_string(Activation a) noexcept {
  switch (a) {
    case Activation::kNone: return "none";
    case Activation::kGeluExact: return "gelu";
    case Activation::kGeluTanh: return "gelu_pytorch_tanh";
    case Activation::kRelu: return "relu";
    case Activation::kSilu: return "silu";
    case Activation::kMish: return "mish";
  }
  return "?";
}

bool parse_activation(std::string_view name, Activation& out) noexcept {
  struct Entry {
    std::string_view name;
    Activation a;
  };
  static constexpr Entry kNames[] = {
      {"gelu", Activation::kGeluExact}, {"gelu_pytorch_tanh", Activation::kGeluTanh},
      {"gelu_new", Activation::kGeluTanh}, {"gelu_fast", Activation::kGeluTanh},
      {"relu", Activation::kRelu},       {"silu", Activation::kSilu},
      {"swish", Activation::kSilu},      {"mish", Activation::kMish},
      {"none", Activation::kNone}};
  for (const Entry& e : kNames) {
    if (e.name == name) {
      out = e.a;
      return true;
    }
  }
  return false;
}

const char* to_string(GemmPrecision p) noexcept {
  switch (p) {
    case GemmPrecision::kFp32: return "fp32";
    case GemmPrecision::kTf32: return "tf32";
    case GemmPrecision::kFp16: return "fp16";
    case GemmPrecision::kBf16: return "bf16";
  }
  return "?";
}

ByteBuffer Backend::allocate_bytes(int64_t n) {
  if (n < 0) fail("allocate_bytes", "negative size " + std::to_string(n));
  const Buffer f = allocate((n + 3) / 4);
  // Keep the float buffer's owner: the bytes live as long as any copy.
  auto owner = std::make_shared<Buffer>(f);
  return ByteBuffer(reinterpret_cast<uint8_t*>(f.data()), n, std::move(owner));
}

namespace {
// n values of T (2 bytes) carved from a float buffer that stays their owner.
template <class T>
TypedBuffer<T> from_floats(Backend& be, const char* op, int64_t n) {
  static_assert(sizeof(T) == 2, "16-bit element types only");
  if (n < 0) fail(op, "negative size " + std::to_string(n));
  const Buffer f = be.allocate((n + 1) / 2);
  auto owner = std::make_shared<Buffer>(f);
  return TypedBuffer<T>(reinterpret_cast<T*>(f.data()), n, std::move(owner));
}
}  // namespace

HalfBuffer Backend::allocate_fp16(int64_t n) { return from_floats<Fp16>(*this, "allocate_fp16", n); }
Bf16Buffer Backend::allocate_bf16(int64_t n) { return from_floats<Bf16>(*this, "allocate_bf16", n); }

void Backend::linear(ConstMatrixView x, ConstMatrixView w, const float* bias, MatrixView y, Activation act) {
  const char* op = "linear";
  check_view(op, "x", x);
  check_view(op, "w", w);
  check_view(op, "y", y);
  expect_eq(op, "x.cols (the weight's input width w.cols)", w.cols, x.cols);
  expect_eq(op, "y.rows (x.rows)", x.rows, y.rows);
  expect_eq(op, "y.cols (the weight's output width w.rows)", w.rows, y.cols);
  if (!w.empty()) expect_eq(op, "w.ld (weights are dense rows)", w.cols, w.ld);
  if (y.empty()) return;
  do_linear(x, w, bias, y, act);
}

void Backend::layernorm(ConstMatrixView x, const Norm& norm, MatrixView y) {
  const char* op = "layernorm";
  check_view(op, "x", x);
  check_view(op, "y", y);
  expect_same_shape(op, "x", x, "y", y);
  if (y.empty()) return;
  check_norm(op, norm);
  do_layernorm(x, norm, y);
}

void Backend::add_scaled_layernorm(MatrixView x, ConstMatrixView y, const float* scale, const Norm& norm,
                                   MatrixView out) {
  const char* op = "add_scaled_layernorm";
  check_view(op, "x", x);
  check_view(op, "y", y);
  check_view(op, "out", out);
  expect_same_shape(op, "x", x, "y", y);
  expect_same_shape(op, "x", x, "out", out);
  if (x.empty()) return;
  check_norm(op, norm);
  do_add_scaled_layernorm(x, y, scale, norm, out);
}

void Backend::add_rows(MatrixView x, ConstMatrixView y, RowBroadcast rows) {
  const char* op = "add_rows";
  check_view(op, "x", x);
  if (rows.div <= 0 || rows.mod <= 0) {
    fail(op, "rows.div and rows.mod must be positive, got div " + std::to_string(rows.div) + ", mod " +
                 std::to_string(rows.mod));
  }
  if (x.empty()) return;
  check_view(op, "y", y);
  expect_eq(op, "y.cols (x.cols)", x.cols, y.cols);
  // Rows of y that (i / div) % mod reaches for i < x.rows.
  const int64_t reached = std::min(rows.mod, (x.rows - 1) / rows.div + 1);
  if (y.rows < reached) {
    fail(op, "y has " + std::to_string(y.rows) + " rows, the broadcast {div " + std::to_string(rows.div) + ", mod " +
                 std::to_string(rows.mod) + "} of " + std::to_string(x.rows) + " rows reads " + std::to_string(reached));
  }
  do_add_rows(x, y, rows);
}

void Backend::copy(float* dst, const float* src, int64_t n) {
  const char* op = "copy";
  if (n < 0) fail(op, "negative count " + std::to_string(n));
  if (n == 0) return;
  expect_ptr(op, "dst", dst);
  expect_ptr(op, "src", src);
  do_copy(dst, src, n);
}

void Backend::activate(float* x, int64_t n, Activation act) {
  const char* op = "activate";
  if (n < 0) fail(op, "negative count " + std::to_string(n));
  if (n == 0 || act == Activation::kNone) return;
  expect_ptr(op, "x", x);
  do_activate(x, n, act);
}

void Backend::swiglu(ConstMatrixView x, MatrixView y) {
  const char* op = "swiglu";
  check_view(op, "x", x);
  check_view(op, "y", y);
  expect_eq(op, "y.rows (x.rows)", x.rows, y.rows);
  expect_eq(op, "x.cols (2 x y.cols: the gate and the value side by side)", 2 * y.cols, x.cols);
  if (y.empty()) return;
  do_swiglu(x, y);
}

void Backend::add_scaled(MatrixView x, ConstMatrixView y, const float* scale) {
  const char* op = "add_scaled";
  check_view(op, "x", x);
  check_view(op, "y", y);
  expect_same_shape(op, "x", x, "y", y);
  if (x.empty()) return;
  do_add_scaled(x, y, scale);
}

void Backend::attention(ConstMatrixView q, ConstMatrixView k, ConstMatrixView v, const AttentionParams& p,
                        MatrixView out) {
  const char* op = "attention";
  if (p.batch <= 0) fail(op, "batch must be positive, got " + std::to_string(p.batch));
  if (p.heads <= 0) fail(op, "heads must be positive, got " + std::to_string(p.heads));
  check_view(op, "q", q);
  check_view(op, "k", k);
  check_view(op, "v", v);
  check_view(op, "out", out);
  expect_same_shape(op, "q", q, "out", out);
  expect_same_shape(op, "k", k, "v", v);
  expect_eq(op, "k.cols (q.cols)", q.cols, k.cols);
  if (q.rows % p.batch != 0) {
    fail(op, "q.rows " + std::to_string(q.rows) + " is not a multiple of batch " + std::to_string(p.batch));
  }
  if (k.rows % p.batch != 0) {
    fail(op, "k.rows " + std::to_string(k.rows) + " is not a multiple of batch " + std::to_string(p.batch));
  }
  if (q.cols % p.heads != 0) {
    fail(op, "q.cols " + std::to_string(q.cols) + " is not a multiple of heads " + std::to_string(p.heads));
  }
  if (out.empty()) return;
  if (k.rows == 0) fail(op, "no keys for " + std::to_string(q.rows) + " queries");
  const AttentionMask& m = p.mask;
  if (m.query_offset < 0) fail(op, "mask.query_offset must be >= 0, got " + std::to_string(m.query_offset));
  if (m.kind == AttentionMask::Kind::kBlockCausal && m.frame_tokens <= 0) {
    fail(op, "block-causal mask.frame_tokens must be positive, got " + std::to_string(m.frame_tokens));
  }
  if (m.kind == AttentionMask::Kind::kExplicit && m.allowed == nullptr) {
    fail(op, "explicit mask without mask.allowed (a byte array [Tq, Tk] in backend memory)");
  }
  do_attention(q, k, v, p, out);
}

void Backend::rope(MatrixView x, const RopeParams& p) {
  const char* op = "rope";
  if (p.batch <= 0) fail(op, "batch must be positive, got " + std::to_string(p.batch));
  if (p.heads <= 0) fail(op, "heads must be positive, got " + std::to_string(p.heads));
  check_view(op, "x", x);
  if (x.rows % p.batch != 0) {
    fail(op, "x.rows " + std::to_string(x.rows) + " is not a multiple of batch " + std::to_string(p.batch));
  }
  if (x.cols % p.heads != 0) {
    fail(op, "x.cols " + std::to_string(x.cols) + " is not a multiple of heads " + std::to_string(p.heads));
  }
  const int64_t T = x.rows / p.batch, hd = x.cols / p.heads;
  if (p.first < 0 || p.first > T) {
    fail(op, "first must be in [0, " + std::to_string(T) + "] (tokens per sequence), got " + std::to_string(p.first));
  }
  if (p.rot_dims < 0 || p.rot_dims > hd || p.rot_dims % 2 != 0) {
    fail(op, "rot_dims must be even and in [0, head_dim " + std::to_string(hd) + "], got " +
                 std::to_string(p.rot_dims));
  }
  if (x.empty() || p.rot_dims == 0 || p.first == T) return;
  expect_ptr(op, "cos", p.cos);
  expect_ptr(op, "sin", p.sin);
  do_rope(x, p);
}

void Backend::sampler_step(float* x, const float* eps, int64_t n, const SamplerStep& k, const float* noise) {
  const char* op = "sampler_step";
  if (n < 0) fail(op, "negative count " + std::to_string(n));
  if (n == 0) return;
  expect_ptr(op, "x", x);
  expect_ptr(op, "eps", eps);
  if (k.sa == 0.0f) fail(op, "sqrt(alphabar_t) (sa) is 0");
  do_sampler_step(x, eps, n, k, noise);
}

void Backend::patch_embed(const ImageBatch& images, int64_t patch, ConstMatrixView weight, const float* bias,
                          float* scratch, MatrixView out) {
  const char* op = "patch_embed";
  if (patch <= 0) fail(op, "patch size must be positive, got " + std::to_string(patch));
  if (images.batch < 0 || images.channels <= 0 || images.height < patch || images.width < patch) {
    fail(op, "images must be batch >= 0 x channels > 0 x at least one patch (" + std::to_string(patch) +
                 ") high and wide, got " + std::to_string(images.batch) + " x " + std::to_string(images.channels) +
                 " x " + std::to_string(images.height) + " x " + std::to_string(images.width));
  }
  check_view(op, "weight", weight);
  check_view(op, "out", out);
  const int64_t patches = images.batch * (images.height / patch) * (images.width / patch);
  expect_eq(op, "weight.cols (channels x patch x patch)", images.channels * patch * patch, weight.cols);
  expect_eq(op, "weight.ld (dense rows)", weight.cols, weight.ld);
  expect_eq(op, "out.rows (batch x patches per image)", patches, out.rows);
  expect_eq(op, "out.cols (weight.rows)", weight.rows, out.cols);
  if (out.empty()) return;
  expect_ptr(op, "images.pixels", images.pixels);
  expect_ptr(op, "scratch", scratch);
  do_patch_embed(images, patch, weight, bias, scratch, out);
}

}  // namespace pp::engine
