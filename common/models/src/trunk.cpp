// The policy's trunk (trunk.hpp).

#include "trunk.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <tuple>
#include <utility>

#include "pp/util/error.hpp"
#include "policy_keys.hpp"

namespace pp::models::detail {

// Longer than 80 lines: the trunk's weights and workspaces in the order of
// the computation (compression, input projection, blocks, output).
Trunk::Trunk(const PolicyConfig& config, Runtime& rt, Weights& w) : cfg(config), rt_(rt) {
  const auto& o = cfg.obs;
  T = o.frames;
  Pin = o.tokens_per_frame();
  Din = o.token_dim;
  P = o.trunk_tokens_per_frame();
  N = T * P;
  D = o.trunk_token_dim();
  const auto [ch, cw] = o.trunk_grid();
  if (o.compress.kind != CompressKind::kNone) {
    raw = Tensor({T * Pin, Din});
  }
  if (o.compress.kind == CompressKind::kAvgPool) {
    // PyTorch adaptive pooling: bin i covers floor(i*n/k) .. ceil((i+1)*n/k).
    auto bins = [](int64_t n, int64_t k) {
      std::vector<Bin> b;
      for (int64_t i = 0; i < k; ++i) b.push_back({i * n / k, ((i + 1) * n + k - 1) / k});
      return b;
    };
    bins_h = bins(o.grid_h, ch);
    bins_w = bins(o.grid_w, cw);
  } else if (o.compress.kind == CompressKind::kConv) {
    const int64_t k = o.compress.kernel;
    conv_w = w.take(std::string(keys::kCompressConv) + ".weight");
    conv_w.reshape({D, Din * k * k});
    conv_b = w.take(std::string(keys::kCompressConv) + ".bias");
    d_conv_w = w.place(conv_w);
    d_conv_b = w.place(conv_b);
    // The window's im2col rows, then an image goal's (both uploaded
    // before the trunk's graph runs their products).
    cols = rt_.work((T + (o.goal == GoalKind::kImage ? 1 : 0)) * P * Din * k * k, true);
  }
  E = cfg.trunk.d_model;
  R = cfg.trunk.out_dim();
  Hm = cfg.trunk.mlp_hidden;
  {
    // Only its column blocks are used (placed below), not the whole matrix.
    Lin in;
    in.w = w.take(std::string(keys::kTrunkInput) + ".weight");
    in.b = w.take(std::string(keys::kTrunkInput) + ".bias");
    // The goal part of the input: an image goal has the trunk's
    // (compressed) width, a vector goal its own.
    const int64_t g = o.goal == GoalKind::kImage ? D : o.goal_width();
    if (g > 0) in_goal = columns(in.w, 0, g);
    in_feat = columns(in.w, g, D);
    if (o.proprio_dim > 0) in_prop = columns(in.w, g + D, o.proprio_dim);
    in_b = std::move(in.b);
    d_in_goal = w.place(in_goal);
    d_in_feat = w.place(in_feat);
    d_in_prop = w.place(in_prop);
    d_in_b = w.place(in_b);
  }
  pos = w.take(keys::kTrunkPos);
  d_pos = w.place(pos);
  for (int64_t l = 0; l < cfg.trunk.layers; ++l) {
    const std::string p = keys::trunk_block(l);
    Block b{w.norm(p + keys::kLn1), w.norm(p + keys::kLn2), w.lin(p + keys::kAttnQkv), w.lin(p + keys::kAttnProj),
            w.lin(p + keys::kMlpFc), w.lin(p + keys::kMlpProj), {}};
    b.pre = pre_norm_block(b.qkv, b.proj, b.fc, b.cproj, cfg.trunk.activation);
    blocks.push_back(std::move(b));
  }
  if (!blocks.empty()) {
    // The VQ-BeT head prunes the last block to keys/values for all tokens
    // and the query of the last one: those weight slices, converted at load.
    const Lin& q = blocks.back().qkv;
    rt_.be.prepare_weight(q.dw + E * E, 2 * E, E);
    rt_.be.prepare_weight(q.dw, E, E);
  }
  if (cfg.trunk.final_norm) ln_f = w.norm(keys::kTrunkLnF);
  if (cfg.trunk.output_dim > 0) lm_head = w.lin(keys::kTrunkLmHead, false);

  feats = rt_.work(N * D, true);
  if (o.proprio_dim > 0) {
    prop = rt_.work(T * o.proprio_dim, true);
    prop_rows = rt_.work(T * E);
  }
  if (o.goal != GoalKind::kNone) {
    goal_rows = rt_.work(P * E);
    goal_in = rt_.work(std::max(P * D, o.goal_dim), true);
  }
  std::tie(x, h, qkv, att, y, mlp) = rt_.block_work(N, E, Hm);
  out = rt_.work(N * R);
  rt_.be.reserve_attention(1, cfg.trunk.heads, N);
  ops_[0] = [this] { layers(false); };
  ops_[1] = [this] { layers(true); };
}

// observation.compress over `frames` frames of [views, grid_h, grid_w,
// Din] tokens (src, host) into [frames, P, D] (dst.p, backend memory),
// host part: average pooling uploads the pooled rows to dst.p; the conv
// uploads its im2col rows to cols from row `col_row0` on, and
// compress_conv() (an operator, in the trunk's graph) computes dst.
void Trunk::compress(const float* src, int64_t frames, Work& dst, int64_t col_row0) {
  const auto& o = cfg.obs;
  const int64_t gh = o.grid_h, gw = o.grid_w, V = o.views, grids = frames * V;
  const auto [oh, ow] = o.trunk_grid();
  if (o.compress.kind == CompressKind::kAvgPool) {
    for (int64_t g = 0; g < grids; ++g) {
      const float* in = src + g * gh * gw * Din;
      float* grid_out = dst.h() + g * oh * ow * D;
      for (int64_t i = 0; i < oh; ++i) {
        for (int64_t j = 0; j < ow; ++j) {
          float* o_row = grid_out + (i * ow + j) * D;
          std::fill(o_row, o_row + D, 0.0f);
          const Bin bh = bins_h[static_cast<size_t>(i)], bw = bins_w[static_cast<size_t>(j)];
          for (int64_t yy = bh.begin; yy < bh.end; ++yy)
            for (int64_t xx = bw.begin; xx < bw.end; ++xx) {
              const float* r = in + (yy * gw + xx) * Din;
              for (int64_t d = 0; d < D; ++d) o_row[d] += r[d];
            }
          const float inv = 1.0f / static_cast<float>((bh.end - bh.begin) * (bw.end - bw.begin));
          for (int64_t d = 0; d < D; ++d) o_row[d] *= inv;
        }
      }
    }
    rt_.be.upload(dst.p, dst.h(), grids * oh * ow * D);
    return;
  }
  // Conv2d(Din, D, k, stride): im2col rows in the weight's (c, ky, kx)
  // order, then one GEMM (+ GELU).
  const int64_t k = o.compress.kernel, s = o.compress.stride, K = Din * k * k;
  float* rows = cols.h() + col_row0 * K;
  for (int64_t g = 0; g < grids; ++g) {
    const float* in = src + g * gh * gw * Din;
    for (int64_t i = 0; i < oh; ++i) {
      for (int64_t j = 0; j < ow; ++j) {
        float* col = rows + ((g * oh + i) * ow + j) * K;
        for (int64_t ky = 0; ky < k; ++ky)
          for (int64_t kx = 0; kx < k; ++kx) {
            const float* r = in + ((i * s + ky) * gw + j * s + kx) * Din;
            for (int64_t c = 0; c < Din; ++c) col[(c * k + ky) * k + kx] = r[c];
          }
      }
    }
  }
  rt_.be.upload(cols.p + col_row0 * K, rows, grids * oh * ow * K);
}
void Trunk::compress_conv(int64_t frames, Work& dst, int64_t col_row0) {
  const auto& o = cfg.obs;
  const auto [oh, ow] = o.trunk_grid();
  const int64_t rows = frames * o.views * oh * ow, K = Din * o.compress.kernel * o.compress.kernel;
  rt_.linear(ConstMatrixView(cols.p + col_row0 * K, rows, K), ConstMatrixView(d_conv_w, D, K), d_conv_b,
         MatrixView(dst.p, rows, D), o.compress.gelu ? Activation::kGeluExact : Activation::kNone);
}

// Trunk over the window; returns the output rows (all N, or only the last
// when `last_only`), which are output(last_only). The inputs are
// uploaded here; the operators run in the trunk's region.
const float* Trunk::run(const PolicyInput& in, bool last_only) {
  const auto& o = cfg.obs;
  const int64_t pad = T - in.frames;
  const bool compressing = o.compress.kind != CompressKind::kNone;
  float* window = compressing ? raw.data() : feats.h();
  for (int64_t t = 0; t < T; ++t) {
    const int64_t src = std::max<int64_t>(0, t - pad);
    std::memcpy(window + t * Pin * Din, in.features + src * Pin * Din, static_cast<size_t>(Pin * Din) * sizeof(float));
    if (o.proprio_dim > 0) {
      std::memcpy(prop.h() + t * o.proprio_dim, in.proprio + src * o.proprio_dim,
                  static_cast<size_t>(o.proprio_dim) * sizeof(float));
    }
  }
  // The inputs in backend memory (no copies on the CPU backend).
  const float* goal = in.goal;
  if (compressing) {
    compress(raw.data(), T, feats, 0);
    if (o.goal == GoalKind::kImage) {
      compress(in.goal, 1, goal_in, T * P);
      goal = goal_in.p;
    }
  } else {
    rt_.be.upload(feats.p, feats.h(), N * D);
  }
  if (o.goal != GoalKind::kNone && goal == in.goal && !rt_.be.host_memory()) {
    rt_.be.upload(goal_in.p, in.goal, o.goal == GoalKind::kImage ? P * D : o.goal_dim);
    goal = goal_in.p;
  }
  if (o.proprio_dim > 0) rt_.be.upload(prop.p, prop.h(), T * o.proprio_dim);
  // The goal pointer is the caller's own array on a host-memory backend:
  // part of the key (on a device backend it is always goal_in.p).
  goal_ = goal;
  rt_.region(Runtime::key(Region::kTrunk, last_only ? 1 : 0, reinterpret_cast<uintptr_t>(goal)), ops_[last_only ? 1 : 0]);
  return output(last_only);
}

const float* Trunk::output(bool last_only) const {
  const float* src = last_only ? x.p + (N - 1) * E : x.p;
  if (cfg.trunk.final_norm) src = h.p;
  if (cfg.trunk.output_dim > 0) src = out.p;
  return src;
}

// The trunk's operators, from the uploaded inputs to its output rows.
void Trunk::layers(bool last_only) {
  const auto& o = cfg.obs;
  const float* goal = goal_;
  if (o.compress.kind == CompressKind::kConv) {
    compress_conv(T, feats, 0);
    if (o.goal == GoalKind::kImage) compress_conv(1, goal_in, T * P);
  }
  const MatrixView xm(x.p, N, E), hm(h.p, N, E), ym(y.p, N, E), qkvm(qkv.p, N, 3 * E), attm(att.p, N, E);
  rt_.linear(ConstMatrixView(feats.p, N, D), ConstMatrixView(d_in_feat, E, D), d_in_b, xm);
  if (o.goal == GoalKind::kImage) {
    rt_.linear(ConstMatrixView(goal, P, D), ConstMatrixView(d_in_goal, E, D), nullptr, MatrixView(goal_rows.p, P, E));
    rt_.be.add_rows(xm, ConstMatrixView(goal_rows.p, P, E), {1, P});
  } else if (o.goal == GoalKind::kVector) {
    rt_.linear(ConstMatrixView(goal, 1, o.goal_dim), ConstMatrixView(d_in_goal, E, o.goal_dim), nullptr,
           MatrixView(goal_rows.p, 1, E));
    rt_.be.add_rows(xm, ConstMatrixView(goal_rows.p, 1, E), {1, 1});
  }
  if (o.proprio_dim > 0) {
    rt_.linear(ConstMatrixView(prop.p, T, o.proprio_dim), ConstMatrixView(d_in_prop, E, o.proprio_dim), nullptr,
           MatrixView(prop_rows.p, T, E));
    rt_.be.add_rows(xm, ConstMatrixView(prop_rows.p, T, E), {P, T});  // one row per frame
  }
  rt_.be.add_rows(xm, ConstMatrixView(d_pos, N, E), {1, N});

  AttentionMask mask;
  mask.frame_tokens = P;
  mask.kind = cfg.trunk.mask == TrunkMask::kBlockCausal   ? AttentionMask::Kind::kBlockCausal
              : cfg.trunk.mask == TrunkMask::kTokenCausal ? AttentionMask::Kind::kTokenCausal
                                                          : AttentionMask::Kind::kNone;
  const float eps_ln = static_cast<float>(cfg.trunk.eps);
  const int64_t L = static_cast<int64_t>(blocks.size());
  const BlockBuffers buf{hm, qkvm, attm, ym, MatrixView(mlp.p, N, Hm), MatrixView()};
  SelfAttentionSpec spec;
  spec.params.heads = cfg.trunk.heads;
  spec.params.scale = 1.0f / std::sqrt(static_cast<float>(E / cfg.trunk.heads));
  spec.params.mask = mask;
  if (L > 0) rt_.be.layernorm(xm, blocks[0].ln1.with_eps(eps_ln), hm);
  for (int64_t l = 0; l < L; ++l) {
    const Block& b = blocks[static_cast<size_t>(l)];
    // The last layer of a read-out of the newest token only: keys and
    // values of every token, the rest for that token.
    spec.first_query = last_only && l == L - 1 ? N - 1 : 0;
    self_attention_sublayer(rt_, b.pre, spec, xm, buf, b.ln2.with_eps(eps_ln));
    const int64_t n = N - spec.first_query;
    if (l + 1 < L) {
      const engine::Norm next = blocks[static_cast<size_t>(l + 1)].ln1.with_eps(eps_ln);
      mlp_sublayer(rt_, b.pre, xm, buf, &next, hm);
    } else {
      mlp_sublayer(rt_, b.pre, xm.rows_from(spec.first_query, n), buf.first_rows(n), nullptr, MatrixView());
    }
  }
  const int64_t rows = last_only ? 1 : N;
  const float* src = last_only ? x.p + (N - 1) * E : x.p;
  if (cfg.trunk.final_norm) {
    rt_.be.layernorm(ConstMatrixView(src, rows, E), ln_f.with_eps(eps_ln), hm.rows_from(0, rows));
    src = h.p;
  }
  if (cfg.trunk.output_dim > 0) rt_.lin(lm_head, src, rows, out.p);
}


double Trunk::dense_flops() const {
  const double n = static_cast<double>(N), e = static_cast<double>(E);
  const double hm = static_cast<double>(Hm), r = static_cast<double>(R);
  double f = 2 * n * static_cast<double>(cfg.obs.input_dim()) * e;
  f += static_cast<double>(cfg.trunk.layers) * (2 * n * e * 3 * e + 4 * n * n * e + 2 * n * e * e + 4 * n * e * hm);
  if (cfg.trunk.output_dim > 0) f += 2 * n * e * r;
  return f;
}

}  // namespace pp::models::detail
