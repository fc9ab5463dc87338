#pragma once
// Private to pp::models: the pieces every transformer of the models is made
// of, written once over the backend seam and used by the ViT (vit.cpp), the
// policy's trunk (trunk.cpp) and the diffusion denoiser (diffusion_head.cpp):
//
// - place_weight(): a weight in backend memory, its host copy freed on
//   device backends;
// - OpCounter: the backend's products, counting the flops they execute;
// - the pre-norm block, as two sublayers that each end in the fused
//   residual add + the norm that opens what follows:
//     self_attention_sublayer: x += ls1 * o(Attn(h)),   h = after(x)
//     mlp_sublayer:            x += ls2 * fc2(act(fc1(h))), out = next(x)
//   where h holds the block's first norm of x on entry. A block whose
//   output feeds only the last token (the VQ-BeT trunk's last layer) runs
//   the attention sublayer with `first_query`: keys and values of every
//   token, everything else for the rows from first_query on.

#include <cstdint>
#include <functional>
#include <unordered_map>
#include <vector>

#include "pp/engine/backend.hpp"
#include "pp/engine/graph_cache.hpp"
#include "pp/engine/tensor.hpp"

namespace pp::models::detail {

// `t` in backend memory: t's own data on a host-memory backend (the CPU);
// else an uploaded copy kept in `store`, and t's host copy is freed (a
// model keeps no second copy of its weights in host RAM). Empty: null.
const float* place_weight(engine::Backend& be, std::vector<engine::Buffer>& store, engine::Tensor& t);

// The backend's operators, counting the flops (multiply-add = 2) of the
// products they execute: linear layers, and attention over the keys its mask
// lets each query see.
class OpCounter {
 public:
  explicit OpCounter(engine::Backend& backend) : be(backend) {}
  engine::Backend& be;
  double flops = 0;

  void linear(engine::ConstMatrixView x, engine::ConstMatrixView w, const float* b, engine::MatrixView y,
              engine::Activation act = engine::Activation::kNone);
  void attention(engine::ConstMatrixView q, engine::ConstMatrixView k, engine::ConstMatrixView v,
                 const engine::AttentionParams& p, engine::MatrixView out);
};

// Runs `ops` (operators only) through `graphs` under `key`. The flops ops
// add to `flops` when they run are remembered under `flop_key` and added
// again when the graph is only replayed, so a run counts the same with
// graphs on or off (the policy's regions, the ViT's forward).
void counted_region(engine::GraphCache& graphs, uint64_t key, const std::function<void()>& ops, double& flops,
                    std::unordered_map<uint64_t, double>& region_flops, uint64_t flop_key);

// One pre-norm block's weights in backend memory (biases and LayerScale
// may be null). The fused QKV weight is [3D, D]: queries, keys, values.
struct PreNormBlock {
  engine::ConstMatrixView qkv_w;
  const float* qkv_b = nullptr;
  engine::ConstMatrixView o_w;
  const float* o_b = nullptr;
  const float* ls1 = nullptr;
  engine::ConstMatrixView fc1_w;  // [H, D], or [2H, D] gated (SwiGLU: gate and value side by side)
  const float* fc1_b = nullptr;
  engine::ConstMatrixView fc2_w;  // [D, H]
  const float* fc2_b = nullptr;
  const float* ls2 = nullptr;
  bool gated = false;
  engine::Activation act = engine::Activation::kGeluExact;  // of fc1 when not gated
};

// Workspaces of a block over M rows of width D (y may be h: the ViT writes
// each sublayer's output over its input norm).
struct BlockBuffers {
  engine::MatrixView h;     // [M, D] the normed input of a sublayer
  engine::MatrixView qkv;   // [M, 3D]
  engine::MatrixView attn;  // [M, D]
  engine::MatrixView y;     // [M, D] a sublayer's output before the residual
  engine::MatrixView mlp;   // [M, H] or [M, 2H] gated
  engine::MatrixView gate;  // [M, H] gated only
  // The first n rows of each.
  BlockBuffers first_rows(int64_t n) const;
};

struct SelfAttentionSpec {
  engine::AttentionParams params;              // batch, heads, scale, mask
  const engine::RopeParams* rope = nullptr;    // rotary embedding of q and k
  int64_t first_query = 0;  // > 0 (batch 1): only rows first_query.. get queries and what follows
};

// x [M, D] += ls1 * o(Attn(h)); then h.first_rows(n) = after(x rows
// first_query..), n = M - first_query. With first_query > 0 the rows of x
// from first_query on are the ones updated, and the sublayers that follow
// get x.rows_from(first_query, n) and buffers.first_rows(n).
void self_attention_sublayer(OpCounter& ops, const PreNormBlock& w, const SelfAttentionSpec& spec,
                             engine::MatrixView x, const BlockBuffers& s, const engine::Norm& after);

// x += ls2 * fc2(act(fc1(h))) (SwiGLU when gated); then out = next(x), or
// only the residual add when `next` is null.
void mlp_sublayer(OpCounter& ops, const PreNormBlock& w, engine::MatrixView x, const BlockBuffers& s,
                  const engine::Norm* next, engine::MatrixView out);

}  // namespace pp::models::detail
