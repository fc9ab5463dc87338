// The transformer pieces the models share (blocks.hpp).

#include "blocks.hpp"

#include <utility>

namespace pp::models::detail {

using engine::ConstMatrixView;
using engine::MatrixView;

const float* place_weight(engine::Backend& be, std::vector<engine::Buffer>& store, engine::Tensor& t) {
  if (t.empty()) return nullptr;
  // Host-memory backends read the tensor in place, unless they keep
  // converted copies of weights, which they can only do for their own memory.
  if (be.host_memory() && !be.converts_weights()) return t.data();
  engine::Buffer b = be.allocate(t.size());
  be.upload(b.data(), t.data(), t.size());
  t = engine::Tensor();
  store.push_back(std::move(b));
  return store.back().data();
}

void OpCounter::linear(ConstMatrixView x, ConstMatrixView w, const float* b, MatrixView y, engine::Activation act) {
  be.linear(x, w, b, y, act);
  flops += 2.0 * static_cast<double>(x.rows) * static_cast<double>(x.cols) * static_cast<double>(w.rows);
}

void OpCounter::attention(ConstMatrixView q, ConstMatrixView k, ConstMatrixView v, const engine::AttentionParams& p,
                          MatrixView out) {
  be.attention(q, k, v, p, out);
  // Keys each query of one sequence sees, times the sequences.
  const int64_t tq = q.rows / p.batch, tk = k.rows / p.batch;
  double keys = 0;
  for (int64_t i = 0; i < tq; ++i) keys += static_cast<double>(p.mask.key_end(i, tk));
  flops += 4.0 * keys * static_cast<double>(p.batch) * static_cast<double>(q.cols);
}

void counted_region(engine::GraphCache& graphs, uint64_t key, const std::function<void()>& ops, double& flops,
                    std::unordered_map<uint64_t, double>& region_flops, uint64_t flop_key) {
  struct Ctx {
    const std::function<void()>* ops;
    double* flops;
    double before;
    bool ran;
  } ctx{&ops, &flops, flops, false};
  Ctx* c = &ctx;  // captured alone: the std::function stores it without allocating
  graphs.run(key, [c] {
    *c->flops = c->before;  // a failed recording counted too: start again
    c->ran = true;
    (*c->ops)();
  });
  auto it = region_flops.find(flop_key);
  if (ctx.ran) {
    if (it == region_flops.end()) {
      region_flops.emplace(flop_key, flops - ctx.before);
    } else {
      it->second = flops - ctx.before;
    }
  } else {
    flops = ctx.before + (it != region_flops.end() ? it->second : 0.0);
  }
}

BlockBuffers BlockBuffers::first_rows(int64_t n) const {
  BlockBuffers b = *this;
  for (MatrixView* m : {&b.h, &b.qkv, &b.attn, &b.y, &b.mlp, &b.gate}) {
    if (m->data != nullptr) *m = m->rows_from(0, n);
  }
  return b;
}

void self_attention_sublayer(OpCounter& ops, const PreNormBlock& w, const SelfAttentionSpec& spec, MatrixView x,
                             const BlockBuffers& s, const engine::Norm& after) {
  const int64_t M = x.rows, D = x.cols, fq = spec.first_query, n = M - fq;
  const MatrixView q = s.qkv.cols_from(0, D), k = s.qkv.cols_from(D, D), v = s.qkv.cols_from(2 * D, D);
  engine::AttentionParams p = spec.params;
  if (fq == 0) {
    ops.linear(s.h, w.qkv_w, w.qkv_b, s.qkv);
    if (spec.rope != nullptr) {
      ops.be.rope(q, *spec.rope);
      ops.be.rope(k, *spec.rope);
    }
  } else {
    // Keys and values of every token (weight rows D..3D); queries of the
    // rows from fq on (rows 0..D).
    ops.linear(s.h, w.qkv_w.rows_from(D, 2 * D), w.qkv_b != nullptr ? w.qkv_b + D : nullptr, s.qkv.cols_from(D, 2 * D));
    ops.linear(s.h.rows_from(fq, n), w.qkv_w.rows_from(0, D), w.qkv_b, q.rows_from(fq, n));
    p.mask.query_offset += fq;
  }
  ops.attention(q.rows_from(fq, n), k, v, p, s.attn.rows_from(0, n));
  ops.linear(s.attn.rows_from(0, n), w.o_w, w.o_b, s.y.rows_from(0, n));
  ops.be.add_scaled_layernorm(x.rows_from(fq, n), s.y.rows_from(0, n), w.ls1, after, s.h.rows_from(0, n));
}

void mlp_sublayer(OpCounter& ops, const PreNormBlock& w, MatrixView x, const BlockBuffers& s,
                  const engine::Norm* next, MatrixView out) {
  if (w.gated) {
    ops.linear(s.h, w.fc1_w, w.fc1_b, s.mlp);
    ops.be.swiglu(s.mlp, s.gate);
    ops.linear(s.gate, w.fc2_w, w.fc2_b, s.y);
  } else {
    ops.linear(s.h, w.fc1_w, w.fc1_b, s.mlp, w.act);
    ops.linear(s.mlp, w.fc2_w, w.fc2_b, s.y);
  }
  if (next != nullptr) {
    ops.be.add_scaled_layernorm(x, s.y, w.ls2, *next, out);
  } else {
    ops.be.add_scaled(x, s.y, w.ls2);
  }
}

}  // namespace pp::models::detail
