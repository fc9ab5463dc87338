// What the policy's trunk and heads share (policy_parts.hpp).

#include "policy_parts.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>

#include "pp/util/checksum.hpp"
#include "pp/util/error.hpp"

namespace pp::models::detail {

PreNormBlock pre_norm_block(const Lin& qkv, const Lin& o, const Lin& fc1, const Lin& fc2, Activation act) {
  PreNormBlock b;
  b.qkv_w = qkv.weight();
  b.qkv_b = qkv.bias();
  b.o_w = o.weight();
  b.o_b = o.bias();
  b.fc1_w = fc1.weight();
  b.fc1_b = fc1.bias();
  b.fc2_w = fc2.weight();
  b.fc2_b = fc2.bias();
  b.act = act;
  return b;
}

Tensor columns(const Tensor& w, int64_t c0, int64_t n) {
  Tensor out({w.dim(0), n});
  for (int64_t r = 0; r < w.dim(0); ++r) {
    std::memcpy(out.data() + r * n, w.data() + r * w.dim(1) + c0, static_cast<size_t>(n) * sizeof(float));
  }
  return out;
}

Tensor Weights::take(const std::string& name) {
  auto it = m_.find(name);
  if (it == m_.end()) throw Error("policy: internal: tensor " + name + " not loaded");
  Tensor t = std::move(it->second);
  m_.erase(it);
  return t;
}

Lin Weights::lin(const std::string& name, bool bias) {
  Lin l;
  l.w = take(name + ".weight");
  l.out = l.w.dim(0);
  l.in = l.w.dim(1);
  if (bias) l.b = take(name + ".bias");
  l.dw = place_weight(be_, store_, l.w);
  l.db = place_weight(be_, store_, l.b);
  return l;
}

LayerNormW Weights::norm(const std::string& name) {
  LayerNormW n{take(name + ".weight"), take(name + ".bias")};
  n.dg = place_weight(be_, store_, n.g);
  n.db = place_weight(be_, store_, n.b);
  return n;
}

std::vector<Lin> Weights::mlp(const std::string& name, size_t hidden_layers) {
  std::vector<Lin> v;
  for (size_t i = 0; i <= hidden_layers; ++i) v.push_back(lin(name + "." + std::to_string(i)));
  return v;
}

Work Runtime::work(int64_t n, bool host_side) {
  Work w;
  const int64_t n1 = std::max<int64_t>(n, 1);
  if (be.host_memory()) {
    w.host = be.allocate(n1);
    std::fill(w.host.data(), w.host.data() + n1, 0.0f);
    w.p = w.host.data();
  } else {
    if (host_side) w.host = be.allocate_host(n1);
    memory.push_back(be.allocate(n));
    w.p = memory.back().data();
  }
  return w;
}

std::tuple<Work, Work, Work, Work, Work, Work> Runtime::block_work(int64_t rows, int64_t width, int64_t hidden) {
  return {work(rows * width), work(rows * width), work(rows * 3 * width), work(rows * width), work(rows * width),
          work(rows * hidden)};
}

void Runtime::set_graphs(bool on) {
  graphs = std::make_unique<engine::GraphCache>(be, on);
  region_flops.clear();
}

void Runtime::lin(const Lin& l, const float* x, int64_t M, float* y, Activation act) {
  linear(ConstMatrixView(x, M, l.in), l.weight(), l.bias(), MatrixView(y, M, l.out), act);
}

void Runtime::attention(ConstMatrixView q, ConstMatrixView k, ConstMatrixView v, int64_t heads,
                        const AttentionMask& mask, MatrixView out) {
  engine::AttentionParams ap;
  ap.heads = heads;
  ap.scale = 1.0f / std::sqrt(static_cast<float>(q.cols / heads));
  ap.mask = mask;
  OpCounter::attention(q, k, v, ap, out);
}

const float* Runtime::run_mlp(const std::vector<Lin>& layers, const float* in, size_t count, float* a, float* b) {
  const float* cur = in;
  for (size_t i = 0; i < count; ++i) {
    float* dst = i % 2 == 0 ? a : b;
    lin(layers[i], cur, 1, dst, i + 1 < layers.size() ? Activation::kRelu : Activation::kNone);
    cur = dst;
  }
  return cur;
}

uint64_t Runtime::key(Region r, uint64_t a, uint64_t b) noexcept {
  const uint64_t k[3] = {static_cast<uint64_t>(r), a, b};
  return hash64(k, sizeof(k));
}

void Runtime::region(uint64_t k, const std::function<void()>& ops) {
  counted_region(*graphs, k, ops, flops, region_flops, k);
}

float Runtime::normal() {
  const double u1 = 1.0 - std::generate_canonical<double, 53>(rng);
  const double u2 = std::generate_canonical<double, 53>(rng);
  return static_cast<float>(std::sqrt(-2.0 * std::log(u1)) * std::cos(2.0 * M_PI * u2));
}

}  // namespace pp::models::detail
