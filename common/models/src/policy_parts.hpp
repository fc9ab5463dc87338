#pragma once
// Private to pp::models: what the policy's trunk (trunk.hpp) and its action
// heads (action_head.hpp) share. Weights as loaded and placed in backend
// memory (Lin, LayerNormW, Weights), workspaces (Work), and the Runtime: the
// backend with its memory, the executed-flop count, the graph regions and
// the sampling stream of one Policy.

#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <random>
#include <string>
#include <tuple>
#include <unordered_map>
#include <vector>

#include "blocks.hpp"
#include "pp/engine/backend.hpp"
#include "pp/engine/graph_cache.hpp"
#include "pp/engine/tensor.hpp"

namespace pp::models::detail {

using engine::Activation;
using engine::AttentionMask;
using engine::Backend;
using engine::ConstMatrixView;
using engine::MatrixView;
using engine::Tensor;

// Weights keep their host copy (w, b, g) and point at their values in
// backend memory (dw, db, dg: the host copy itself on the CPU backend).
struct Lin {
  Tensor w, b;
  int64_t in = 0, out = 0;
  const float* dw = nullptr;
  const float* db = nullptr;
  const float* bias() const noexcept { return db; }
  ConstMatrixView weight() const noexcept { return ConstMatrixView(dw, out, in); }
};
struct LayerNormW {
  Tensor g, b;
  const float* dg = nullptr;
  const float* db = nullptr;
  engine::Norm with_eps(float eps) const noexcept { return engine::Norm{dg, db, eps}; }
};

// A pre-norm block (blocks.hpp) over placed layers: fused QKV, output
// projection, MLP in and out (no LayerScale, not gated).
PreNormBlock pre_norm_block(const Lin& qkv, const Lin& o, const Lin& fc1, const Lin& fc2, Activation act);

// Columns [c0, c0+n) of a row-major [rows, cols] matrix, as its own matrix.
Tensor columns(const Tensor& w, int64_t c0, int64_t n);

// Draws from the weights read at load, placing linear layers and norms in
// backend memory.
class Weights {
 public:
  Weights(std::map<std::string, Tensor>&& m, Backend& be, std::vector<engine::Buffer>& store)
      : m_(std::move(m)), be_(be), store_(store) {}
  Tensor take(const std::string& name);
  bool has(const std::string& name) const { return m_.count(name) != 0; }
  Lin lin(const std::string& name, bool bias = true);
  LayerNormW norm(const std::string& name);
  // Layers name.0 .. name.<hidden_layers>.
  std::vector<Lin> mlp(const std::string& name, size_t hidden_layers);
  // Places a tensor taken with take() in backend memory (place_weight:
  // its host copy is freed on device backends).
  const float* place(Tensor& t) { return place_weight(be_, store_, t); }

 private:
  std::map<std::string, Tensor> m_;
  Backend& be_;
  std::vector<engine::Buffer>& store_;
};

// A workspace: `p` in backend memory and, where the host reads or writes it,
// `host` (on the CPU backend both are the same array, so the explicit
// upload()/download() calls around host work copy nothing).
struct Work {
  engine::Buffer host;  // host side (page-locked on a CUDA backend)
  float* p = nullptr;
  float* h() noexcept { return host.data(); }
};

// The device regions of a policy (engine::GraphCache keys).
enum class Region : uint64_t { kTrunk = 1, kCondition, kDenoise, kVqReadout, kVqBin2, kVqDecoder };

// OpCounter's `be` and `flops` (of the current run, as executed) are the
// policy's backend and flop count.
class Runtime : public OpCounter {
 public:
  Runtime(Backend& backend, uint64_t seed) : OpCounter(backend), rng(seed), seed0(seed) {}

  std::vector<engine::Buffer> memory;  // backend memory (device backends)
  std::mt19937_64 rng;
  uint64_t seed0 = 0;
  // Graphs of the device regions, and the flops each region counted when it
  // last ran its operators (added again when it is only replayed).
  std::unique_ptr<engine::GraphCache> graphs;
  std::unordered_map<uint64_t, double> region_flops;

  // Backend memory for n floats; `host_side`: also readable on the host.
  Work work(int64_t n, bool host_side = false);
  void set_graphs(bool on);
  // The workspaces of a block over `rows` rows of `width` with an MLP of
  // `hidden`: x, h, qkv, attn, y, mlp.
  std::tuple<Work, Work, Work, Work, Work, Work> block_work(int64_t rows, int64_t width, int64_t hidden);

  // Operators that count the work they execute.
  using OpCounter::attention;
  using OpCounter::linear;
  // Layer `l` on M dense rows.
  void lin(const Lin& l, const float* x, int64_t M, float* y, Activation act = Activation::kNone);
  // Scaled (1/sqrt(head_dim)) attention of one sequence.
  void attention(ConstMatrixView q, ConstMatrixView k, ConstMatrixView v, int64_t heads, const AttentionMask& mask,
                 MatrixView out);
  // Runs the first `count` layers of an MLP (ReLU between layers) on one
  // row, alternating between buffers a and b; returns the output, which is
  // mlp_output(in, count, a, b).
  const float* run_mlp(const std::vector<Lin>& layers, const float* in, size_t count, float* a, float* b);
  static const float* mlp_output(const float* in, size_t count, const float* a, const float* b) {
    return count == 0 ? in : count % 2 == 1 ? a : b;
  }

  static uint64_t key(Region r, uint64_t a = 0, uint64_t b = 0) noexcept;
  // Runs `ops` (operators only) through the graph cache under `k`; the
  // flops it counts when it runs are remembered and counted again on a
  // replay, so the run's flops are the same with graphs on or off.
  void region(uint64_t k, const std::function<void()>& ops);

  // A standard normal draw (Box-Muller on the portable mt19937_64 stream).
  float normal();
};

}  // namespace pp::models::detail
