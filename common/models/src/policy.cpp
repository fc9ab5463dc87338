// The Patch Policy over the backend seam: trunk (GPT, block-causal), VQ-BeT
// head, Diffusion head with DDPM/DDIM. tools/patch_policy/model.py is the
// reference of every step here.
//
// Work saved against the dense computation (same results):
// - attention skips key blocks the causal masks hide (backend);
// - with the VQ-BeT head only the newest frame's last token is read out, so
//   the last layer computes queries, MLP and norms for that row only;
// - the VQ-BeT offset head's last layer computes only the chosen codes' rows;
// - the diffusion condition (trunk, condition encoder, cross-attention keys
//   and values) is computed once per run; the time token's keys and values
//   are tabulated for every timestep at load; only the decoder runs per step.
//
// Graphs (engine::GraphCache, on backends that have them): the device work
// between host round trips runs as recorded graphs: the trunk (key:
// last_only), the VQ-BeT head's read-out MLPs (bin MLP(s) and the offset
// MLP's hidden layers), its bin2 MLP (sequential select) and its decoder,
// the diffusion condition, and each denoiser step (key: the timestep). The
// offset rows of the chosen codes stay eager: they depend on host-chosen
// codes (a key per code combination, codes^groups of them, each seen twice
// before it pays) and are one small product per group. Regions read only
// backend memory fixed at load; host values they bake in are in their keys.

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <map>
#include <random>
#include <unordered_map>

#include "pp/engine/graph_cache.hpp"
#include "pp/engine/safetensors.hpp"
#include "pp/models/policy.hpp"
#include "pp/util/checksum.hpp"
#include "pp/util/error.hpp"

namespace pp::models {

using engine::Activation;
using engine::AttentionMask;
using engine::Backend;
using engine::ConstMatrixView;
using engine::MatrixView;
using engine::Tensor;

namespace {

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

// `t` in backend memory: t itself on a host-memory backend, else an uploaded
// copy kept in `store`. Empty tensors give null.
const float* place(Backend& be, std::vector<engine::Buffer>& store, const Tensor& t) {
  if (t.empty()) return nullptr;
  if (be.host_memory()) return t.data();
  store.push_back(be.allocate(t.size()));
  be.upload(store.back().data(), t.data(), t.size());
  return store.back().data();
}

// Draws from the weights read at load, placing linear layers and norms in
// backend memory.
class Weights {
 public:
  Weights(std::map<std::string, Tensor>&& m, Backend& be, std::vector<engine::Buffer>& store)
      : m_(std::move(m)), be_(be), store_(store) {}
  Tensor take(const std::string& name) {
    auto it = m_.find(name);
    if (it == m_.end()) throw Error("policy: internal: tensor " + name + " not loaded");
    Tensor t = std::move(it->second);
    m_.erase(it);
    return t;
  }
  bool has(const std::string& name) const { return m_.count(name) != 0; }
  Lin lin(const std::string& name, bool bias = true) {
    Lin l;
    l.w = take(name + ".weight");
    l.out = l.w.dim(0);
    l.in = l.w.dim(1);
    if (bias) l.b = take(name + ".bias");
    l.dw = place(be_, store_, l.w);
    l.db = place(be_, store_, l.b);
    return l;
  }
  LayerNormW norm(const std::string& name) {
    LayerNormW n{take(name + ".weight"), take(name + ".bias")};
    n.dg = place(be_, store_, n.g);
    n.db = place(be_, store_, n.b);
    return n;
  }
  std::vector<Lin> mlp(const std::string& name, size_t hidden_layers) {
    std::vector<Lin> v;
    for (size_t i = 0; i <= hidden_layers; ++i) v.push_back(lin(name + "." + std::to_string(i)));
    return v;
  }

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

// Columns [c0, c0+n) of a row-major [rows, cols] matrix, as its own matrix.
Tensor columns(const Tensor& w, int64_t c0, int64_t n) {
  Tensor out({w.dim(0), n});
  for (int64_t r = 0; r < w.dim(0); ++r) {
    std::memcpy(out.data() + r * n, w.data() + r * w.dim(1) + c0, static_cast<size_t>(n) * sizeof(float));
  }
  return out;
}

// diffusers' squaredcos_cap_v2 betas (computed in double, stored as float
// like torch.tensor(betas, dtype=float32)) and their float32 cumprod.
std::vector<float> alphas_cumprod(int64_t n) {
  auto abar = [](double t) {
    const double c = std::cos((t + 0.008) / 1.008 * M_PI / 2);
    return c * c;
  };
  std::vector<float> ac(static_cast<size_t>(n));
  float acc = 1.0f;
  for (int64_t i = 0; i < n; ++i) {
    const double beta = std::min(1.0 - abar(static_cast<double>(i + 1) / n) / abar(static_cast<double>(i) / n), 0.999);
    acc *= 1.0f - static_cast<float>(beta);
    ac[static_cast<size_t>(i)] = acc;
  }
  return ac;
}

}  // namespace

struct Policy::Impl {
  PolicyConfig cfg;
  Backend& be;
  std::vector<engine::Buffer> memory;  // backend memory (device backends)
  uint64_t fingerprint = 0;
  std::mt19937_64 rng;
  double flops = 0;
  // Graphs of the device regions, and the flops each region counted when it
  // last ran its operators (added again when it is only replayed).
  std::unique_ptr<engine::GraphCache> graphs;
  std::unordered_map<uint64_t, double> region_flops;
  // The regions' operators, made once (a std::function per call would
  // allocate): trunk (all rows, last row only), condition, VQ-BeT parts.
  std::function<void()> trunk_ops[2], condition_ops, vq_readout_ops, vq_bin2_ops, vq_decoder_ops;
  const float* trunk_goal = nullptr;  // the trunk region's goal rows (backend memory)
  int64_t denoise_t = 0;              // the denoiser step's timestep
  std::function<void()> denoise_ops;

  // sizes: P tokens of D channels per frame as the trunk sees them; Pin x
  // Din as the encoder publishes them (different with compression)
  int64_t T = 0, P = 0, N = 0, D = 0, E = 0, R = 0, Hm = 0, Pin = 0, Din = 0;

  // observation.compress
  Tensor raw, conv_w, conv_b;
  Work cols;
  const float *d_conv_w = nullptr, *d_conv_b = nullptr;
  struct Bin {
    int64_t begin, end;
  };
  std::vector<Bin> bins_h, bins_w;  // avg_pool: adaptive_avg_pool2d bins

  // trunk
  Tensor in_goal, in_feat, in_prop, in_b, pos;
  const float *d_in_goal = nullptr, *d_in_feat = nullptr, *d_in_prop = nullptr, *d_in_b = nullptr, *d_pos = nullptr;
  struct Block {
    LayerNormW ln1, ln2;
    Lin qkv, proj, fc, cproj;
  };
  std::vector<Block> blocks;
  LayerNormW ln_f;
  Lin lm_head;

  // VQ-BeT
  std::vector<Lin> bin, bin1, bin2, offset, decoder;
  Tensor codebooks;

  // Diffusion
  Lin input_emb, cond_obs, cond0, cond1, dhead;
  Tensor pos_emb, time_pos, time_emb;
  const float *d_pos_emb = nullptr, *d_time_emb = nullptr;
  struct DLayer {
    LayerNormW n1, n2, n3;
    Lin qkv, out, cq, ckv, cout, ff1, ff2;
  };
  std::vector<DLayer> dlayers;
  LayerNormW dln_f;
  Work time_kv;  // [layers, train_steps, 2 Dd]
  std::vector<uint8_t> cross_allowed;
  engine::ByteBuffer cross_allowed_dev;  // its copy in backend memory (device backends)
  const uint8_t* d_cross_allowed = nullptr;
  std::vector<float> ac;

  // workspaces (Work: backend memory, with a host side where noted)
  Work feats, prop, goal_in;                        // host side: the window, proprio and goal as given
  Work x, h, qkv, att, y, mlp, goal_rows, prop_rows, out;
  Work mlp_a, mlp_b, off_a, off_b, logits, bin2_in, offs, latent;  // host side: logits, bin2_in, offs, latent
  Tensor offsum, actions_n, actions;
  std::vector<int64_t> codes;
  Work mem, cbuf, mem2, kv, sample, dx, dh, dqkv, da, dy, dq, dm, eps;  // host side: sample
  Work step_noise;  // DDPM: every step's noise, [train_steps, horizon * dim], host side

  // Backend memory for n floats; `host_side`: also readable on the host.
  Work work(int64_t n, bool host_side = false) {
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

  uint64_t seed0 = 0;

  Impl(const std::string& dir, Backend& backend, uint64_t seed)
      : cfg(PolicyConfig::load(dir)), be(backend), rng(seed), seed0(seed) {
    engine::WeightStore store(dir);
    std::map<std::string, Tensor> m;
    for (const auto& [name, shape] : cfg.tensors()) {
      Tensor t = store.read(name, shape);
      for (int64_t i = 0; i < t.size(); ++i) {
        if (!std::isfinite(t.data()[i])) {
          throw Error(store.dir() + "/model.safetensors: tensor " + name + ": element " + std::to_string(i) +
                      " is not finite (" + std::to_string(t.data()[i]) + ")");
        }
      }
      m.emplace(name, std::move(t));
    }
    fingerprint = hash64(cfg.to_json().data(), cfg.to_json().size(), store.content_hash());
    Weights w(std::move(m), be, memory);
    build(w);
    trunk_ops[0] = [this] { trunk_layers(false); };
    trunk_ops[1] = [this] { trunk_layers(true); };
    condition_ops = [this] { condition(); };
    denoise_ops = [this] { denoise(denoise_t); };
    vq_readout_ops = [this] { vq_readout(); };
    vq_bin2_ops = [this] { run_mlp(bin2, bin2_in.p, bin2.size()); };
    vq_decoder_ops = [this] { run_mlp(decoder, latent.p, decoder.size()); };
    set_graphs(true);
  }

  void set_graphs(bool on) {
    graphs = std::make_unique<engine::GraphCache>(be, on);
    region_flops.clear();
  }

  void build(Weights& w) {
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
      conv_w = w.take("trunk.compress.conv.weight");
      conv_w.reshape({D, Din * k * k});
      conv_b = w.take("trunk.compress.conv.bias");
      d_conv_w = place(be, memory, conv_w);
      d_conv_b = place(be, memory, conv_b);
      // The window's im2col rows, then an image goal's (both uploaded
      // before the trunk's graph runs their products).
      cols = work((T + (o.goal == GoalKind::kImage ? 1 : 0)) * P * Din * k * k, true);
    }
    E = cfg.trunk.d_model;
    R = cfg.trunk.out_dim();
    Hm = cfg.trunk.mlp_hidden;
    {
      // Only its column blocks are used (placed below), not the whole matrix.
      Lin in;
      in.w = w.take("trunk.input.weight");
      in.b = w.take("trunk.input.bias");
      // The goal part of the input: an image goal has the trunk's
      // (compressed) width, a vector goal its own.
      const int64_t g = o.goal == GoalKind::kImage ? D : o.goal_width();
      if (g > 0) in_goal = columns(in.w, 0, g);
      in_feat = columns(in.w, g, D);
      if (o.proprio_dim > 0) in_prop = columns(in.w, g + D, o.proprio_dim);
      in_b = std::move(in.b);
      d_in_goal = place(be, memory, in_goal);
      d_in_feat = place(be, memory, in_feat);
      d_in_prop = place(be, memory, in_prop);
      d_in_b = place(be, memory, in_b);
    }
    pos = w.take("trunk.pos_embed");
    d_pos = place(be, memory, pos);
    for (int64_t l = 0; l < cfg.trunk.layers; ++l) {
      const std::string p = "trunk.blocks." + std::to_string(l);
      blocks.push_back({w.norm(p + ".ln_1"), w.norm(p + ".ln_2"), w.lin(p + ".attn.c_attn"), w.lin(p + ".attn.c_proj"),
                        w.lin(p + ".mlp.c_fc"), w.lin(p + ".mlp.c_proj")});
    }
    if (!blocks.empty()) {
      // The VQ-BeT head prunes the last block to keys/values for all tokens
      // and the query of the last one: those weight slices, converted at load.
      const Lin& q = blocks.back().qkv;
      be.prepare_weight(q.dw + E * E, 2 * E, E);
      be.prepare_weight(q.dw, E, E);
    }
    if (cfg.trunk.final_norm) ln_f = w.norm("trunk.ln_f");
    if (cfg.trunk.output_dim > 0) lm_head = w.lin("trunk.lm_head", false);

    feats = work(N * D, true);
    if (o.proprio_dim > 0) {
      prop = work(T * o.proprio_dim, true);
      prop_rows = work(T * E);
    }
    if (o.goal != GoalKind::kNone) {
      goal_rows = work(P * E);
      goal_in = work(std::max(P * D, o.goal_dim), true);
    }
    x = work(N * E);
    h = work(N * E);
    qkv = work(N * 3 * E);
    att = work(N * E);
    y = work(N * E);
    mlp = work(N * Hm);
    out = work(N * R);
    be.reserve_attention(1, cfg.trunk.heads, N);
    actions_n = Tensor({cfg.action.chunk, cfg.action.dim});
    actions = Tensor({cfg.action.chunk, cfg.action.dim});

    if (cfg.head == HeadKind::kVqBet) build_vqbet(w);
    else build_diffusion(w);
  }

  void build_vqbet(Weights& w) {
    const auto& v = cfg.vqbet;
    int64_t widest = R + v.codes;
    auto widen = [&](const std::vector<Lin>& layers) {
      for (const auto& l : layers) widest = std::max(widest, l.out);
    };
    if (v.sequential_select) {
      bin1 = w.mlp("head.bin1", v.bin1_hidden.size());
      bin2 = w.mlp("head.bin2", v.bin2_hidden.size());
      widen(bin1);
      widen(bin2);
    } else {
      bin = w.mlp("head.bin", v.bin_hidden.size());
      widen(bin);
    }
    offset = w.mlp("head.offset", v.offset_hidden.size());
    for (size_t i = 0; i + 1 < offset.size(); ++i) widest = std::max(widest, offset[i].out);
    {
      // The head's last offset layer is used one (group, code) row block at
      // a time: reduced-precision backends convert each block at load.
      const Lin& last = offset.back();
      const int64_t WA = cfg.action.chunk * cfg.action.dim;
      for (int64_t row0 = 0; row0 < last.out; row0 += WA) be.prepare_weight(last.dw + row0 * last.in, WA, last.in);
    }
    codebooks = w.take("head.codebooks");
    decoder = w.mlp("head.decoder", v.decoder_hidden.size());
    widen(decoder);
    mlp_a = work(widest);
    mlp_b = work(widest);
    int64_t offset_widest = 1;
    for (size_t i = 0; i + 1 < offset.size(); ++i) offset_widest = std::max(offset_widest, offset[i].out);
    off_a = work(offset_widest);
    off_b = work(offset_widest);
    bin2_in = work(R + v.codes, true);
    logits = work(v.groups * v.codes, true);
    offs = work(v.groups * cfg.action.chunk * cfg.action.dim, true);
    offsum = Tensor({cfg.action.chunk * cfg.action.dim});
    latent = work(v.latent, true);
    codes.assign(static_cast<size_t>(v.groups), 0);
  }

  void build_diffusion(Weights& w) {
    const auto& d = cfg.diffusion;
    const int64_t Dd = d.d_model, H = d.horizon, A = cfg.action.dim;
    input_emb = w.lin("head.input_emb");
    pos_emb = w.take("head.pos_emb");
    d_pos_emb = place(be, memory, pos_emb);
    time_pos = w.take("head.time_pos_emb");
    if (d.cond_obs_emb) cond_obs = w.lin("head.cond_obs_emb");
    if (d.cond_mlp) {
      cond0 = w.lin("head.cond_encoder.0");
      cond1 = w.lin("head.cond_encoder.1");
    }
    for (int64_t l = 0; l < d.layers; ++l) {
      const std::string p = "head.layers." + std::to_string(l);
      dlayers.push_back({w.norm(p + ".norm1"), w.norm(p + ".norm2"), w.norm(p + ".norm3"), w.lin(p + ".self_attn.qkv"),
                         w.lin(p + ".self_attn.out"), w.lin(p + ".cross_attn.q"), w.lin(p + ".cross_attn.kv"),
                         w.lin(p + ".cross_attn.out"), w.lin(p + ".ff1"), w.lin(p + ".ff2")});
    }
    dln_f = w.norm("head.ln_f");
    dhead = w.lin("head.head");
    ac = alphas_cumprod(d.train_steps);

    const int64_t M = 1 + N;  // memory: time token, then the trunk's tokens
    mem = work(N * Dd);
    cbuf = work(std::max(N, d.train_steps) * 4 * Dd);
    mem2 = work(std::max(N, d.train_steps) * Dd);
    kv = work(d.layers * M * 2 * Dd);
    sample = work(H * A, true);
    dx = work(H * Dd);
    dh = work(H * Dd);
    dqkv = work(H * 3 * Dd);
    da = work(H * Dd);
    dy = work(H * Dd);
    dq = work(H * Dd);
    dm = work(H * d.mlp_hidden);
    eps = work(H * A);
    step_noise = work(d.train_steps * H * A, true);
    be.reserve_attention(1, std::max(cfg.trunk.heads, d.heads), std::max({N, M, H}));  // trunk, cross- and self-attention
    if (d.causal_attn) {
      cross_allowed.assign(static_cast<size_t>(H * M), 0);
      for (int64_t t = 0; t < H; ++t) {
        cross_allowed[static_cast<size_t>(t * M)] = 1;
        for (int64_t j = 0; j < N; ++j) cross_allowed[static_cast<size_t>(t * M + 1 + j)] = (j / P) <= t ? 1 : 0;
      }
      if (be.host_memory()) {
        d_cross_allowed = cross_allowed.data();
      } else {
        cross_allowed_dev = be.allocate_bytes(static_cast<int64_t>(cross_allowed.size()));
        be.upload_bytes(cross_allowed_dev.data(), cross_allowed.data(), cross_allowed.size());
        d_cross_allowed = cross_allowed_dev.data();
      }
    }
    // The time token's memory row, then its cross-attention keys and values,
    // for every timestep.
    const int64_t S = d.train_steps, half = Dd / 2;
    time_emb = Tensor({S, Dd});
    Tensor& te = time_emb;
    const float step = -static_cast<float>(std::log(10000.0) / static_cast<double>(half - 1));
    for (int64_t t = 0; t < S; ++t) {
      for (int64_t k = 0; k < half; ++k) {
        const float a = static_cast<float>(t) * std::exp(static_cast<float>(k) * step);
        te.data()[t * Dd + k] = std::sin(a) + time_pos.data()[k];
        te.data()[t * Dd + half + k] = std::cos(a) + time_pos.data()[half + k];
      }
    }
    d_time_emb = place(be, memory, te);
    const float* tm = d_time_emb;
    if (d.cond_mlp) {
      be.linear(ConstMatrixView(tm, S, Dd), cond0.weight(), cond0.bias(), MatrixView(cbuf.p, S, 4 * Dd),
                Activation::kMish);
      be.linear(ConstMatrixView(cbuf.p, S, 4 * Dd), cond1.weight(), cond1.bias(), MatrixView(mem2.p, S, Dd));
      tm = mem2.p;
    }
    time_kv = work(d.layers * S * 2 * Dd);
    for (int64_t l = 0; l < d.layers; ++l) {
      const Lin& k = dlayers[static_cast<size_t>(l)].ckv;
      be.linear(ConstMatrixView(tm, S, Dd), k.weight(), k.bias(), MatrixView(time_kv.p + l * S * 2 * Dd, S, 2 * Dd));
    }
  }

  // ---- helpers counting executed work ----
  void linear(ConstMatrixView xin, ConstMatrixView w, const float* b, MatrixView yout,
              Activation act = Activation::kNone) {
    be.linear(xin, w, b, yout, act);
    flops += 2.0 * static_cast<double>(xin.rows) * static_cast<double>(xin.cols) * static_cast<double>(w.rows);
  }
  // Layer `l` on M dense rows.
  void lin(const Lin& l, const float* xin, int64_t M, float* yout, Activation act = Activation::kNone) {
    linear(ConstMatrixView(xin, M, l.in), l.weight(), l.bias(), MatrixView(yout, M, l.out), act);
  }
  void attention(ConstMatrixView q, ConstMatrixView k, ConstMatrixView v, int64_t heads, const AttentionMask& mask,
                 MatrixView o) {
    engine::AttentionParams ap;
    ap.heads = heads;
    ap.scale = 1.0f / std::sqrt(static_cast<float>(q.cols / heads));
    ap.mask = mask;
    be.attention(q, k, v, ap, o);
    double keys = 0;
    for (int64_t i = 0; i < q.rows; ++i) keys += static_cast<double>(mask.key_end(i, k.rows));
    flops += 4.0 * keys * static_cast<double>(q.cols);
  }

  // Runs the first `count` layers of an MLP (ReLU between layers) on one
  // row, alternating between buffers a and b; returns the output, which is
  // mlp_output(in, count, a, b).
  const float* run_mlp(const std::vector<Lin>& layers, const float* in, size_t count, float* a, float* b) {
    const float* cur = in;
    for (size_t i = 0; i < count; ++i) {
      float* dst = i % 2 == 0 ? a : b;
      lin(layers[i], cur, 1, dst, i + 1 < layers.size() ? Activation::kRelu : Activation::kNone);
      cur = dst;
    }
    return cur;
  }
  const float* run_mlp(const std::vector<Lin>& layers, const float* in, size_t count) {
    return run_mlp(layers, in, count, mlp_a.p, mlp_b.p);
  }
  static const float* mlp_output(const float* in, size_t count, const float* a, const float* b) {
    return count == 0 ? in : count % 2 == 1 ? a : b;
  }

  // ---- graphs ----
  enum Region : uint64_t { kTrunk = 1, kCondition, kDenoise, kVqReadout, kVqBin2, kVqDecoder };
  static uint64_t key(Region r, uint64_t a = 0, uint64_t b = 0) noexcept {
    const uint64_t k[3] = {static_cast<uint64_t>(r), a, b};
    return hash64(k, sizeof(k));
  }
  // Runs `ops` (operators only) through the graph cache under `k`; the
  // flops it counts when it runs are remembered and counted again on a
  // replay, so last_run_flops() is the same with graphs on or off.
  void region(uint64_t k, const std::function<void()>& ops) {
    struct Ctx {
      Impl* self;
      const std::function<void()>* ops;
      double before;
      bool ran;
    } ctx{this, &ops, flops, false};
    Ctx* c = &ctx;  // captured alone: the std::function stores it without allocating
    graphs->run(k, [c] {
      c->self->flops = c->before;  // a failed recording counted too: start again
      c->ran = true;
      (*c->ops)();
    });
    auto it = region_flops.find(k);
    if (ctx.ran) {
      if (it == region_flops.end()) {
        region_flops.emplace(k, flops - ctx.before);
      } else {
        it->second = flops - ctx.before;
      }
    } else {
      flops = ctx.before + (it != region_flops.end() ? it->second : 0.0);
    }
  }

  int64_t choose(const float* l, int64_t C, const SampleOptions& opt) {
    if (opt.argmax) {
      int64_t best = 0;
      for (int64_t c = 1; c < C; ++c) {
        if (l[c] > l[best]) best = c;
      }
      return best;
    }
    const double inv_t = 1.0 / opt.temperature;
    double mx = -std::numeric_limits<double>::infinity();
    for (int64_t c = 0; c < C; ++c) mx = std::max(mx, static_cast<double>(l[c]) * inv_t);
    double sum = 0;
    for (int64_t c = 0; c < C; ++c) sum += std::exp(static_cast<double>(l[c]) * inv_t - mx);
    double u = std::generate_canonical<double, 53>(rng) * sum;
    for (int64_t c = 0; c < C; ++c) {
      u -= std::exp(static_cast<double>(l[c]) * inv_t - mx);
      if (u < 0) return c;
    }
    return C - 1;
  }

  float normal() {
    // Box-Muller on the standard (portable) mt19937_64 stream.
    const double u1 = 1.0 - std::generate_canonical<double, 53>(rng);
    const double u2 = std::generate_canonical<double, 53>(rng);
    return static_cast<float>(std::sqrt(-2.0 * std::log(u1)) * std::cos(2.0 * M_PI * u2));
  }

  // observation.compress over `frames` frames of [views, grid_h, grid_w,
  // Din] tokens (src, host) into [frames, P, D] (dst.p, backend memory),
  // host part: average pooling uploads the pooled rows to dst.p; the conv
  // uploads its im2col rows to cols from row `col_row0` on, and
  // compress_conv() (an operator, in the trunk's graph) computes dst.
  void compress(const float* src, int64_t frames, Work& dst, int64_t col_row0) {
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
      be.upload(dst.p, dst.h(), grids * oh * ow * D);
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
    be.upload(cols.p + col_row0 * K, rows, grids * oh * ow * K);
  }
  void compress_conv(int64_t frames, Work& dst, int64_t col_row0) {
    const auto& o = cfg.obs;
    const auto [oh, ow] = o.trunk_grid();
    const int64_t rows = frames * o.views * oh * ow, K = Din * o.compress.kernel * o.compress.kernel;
    linear(ConstMatrixView(cols.p + col_row0 * K, rows, K), ConstMatrixView(d_conv_w, D, K), d_conv_b,
           MatrixView(dst.p, rows, D), o.compress.gelu ? Activation::kGeluExact : Activation::kNone);
  }

  // Trunk over the window; returns the output rows (all N, or only the last
  // when `last_only`), which are trunk_output(last_only). The inputs are
  // uploaded here; the operators run in the trunk's region.
  const float* trunk(const PolicyInput& in, bool last_only) {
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
      be.upload(feats.p, feats.h(), N * D);
    }
    if (o.goal != GoalKind::kNone && goal == in.goal && !be.host_memory()) {
      be.upload(goal_in.p, in.goal, o.goal == GoalKind::kImage ? P * D : o.goal_dim);
      goal = goal_in.p;
    }
    if (o.proprio_dim > 0) be.upload(prop.p, prop.h(), T * o.proprio_dim);
    // The goal pointer is the caller's own array on a host-memory backend:
    // part of the key (on a device backend it is always goal_in.p).
    trunk_goal = goal;
    region(key(kTrunk, last_only ? 1 : 0, reinterpret_cast<uintptr_t>(goal)), trunk_ops[last_only ? 1 : 0]);
    return trunk_output(last_only);
  }

  const float* trunk_output(bool last_only) {
    const float* src = last_only ? x.p + (N - 1) * E : x.p;
    if (cfg.trunk.final_norm) src = h.p;
    if (cfg.trunk.output_dim > 0) src = out.p;
    return src;
  }

  // The trunk's operators, from the uploaded inputs to its output rows.
  void trunk_layers(bool last_only) {
    const auto& o = cfg.obs;
    const float* goal = trunk_goal;
    if (o.compress.kind == CompressKind::kConv) {
      compress_conv(T, feats, 0);
      if (o.goal == GoalKind::kImage) compress_conv(1, goal_in, T * P);
    }
    const MatrixView xm(x.p, N, E), hm(h.p, N, E), ym(y.p, N, E), qkvm(qkv.p, N, 3 * E), attm(att.p, N, E);
    linear(ConstMatrixView(feats.p, N, D), ConstMatrixView(d_in_feat, E, D), d_in_b, xm);
    if (o.goal == GoalKind::kImage) {
      linear(ConstMatrixView(goal, P, D), ConstMatrixView(d_in_goal, E, D), nullptr, MatrixView(goal_rows.p, P, E));
      be.add_rows(xm, ConstMatrixView(goal_rows.p, P, E), {1, P});
    } else if (o.goal == GoalKind::kVector) {
      linear(ConstMatrixView(goal, 1, o.goal_dim), ConstMatrixView(d_in_goal, E, o.goal_dim), nullptr,
             MatrixView(goal_rows.p, 1, E));
      be.add_rows(xm, ConstMatrixView(goal_rows.p, 1, E), {1, 1});
    }
    if (o.proprio_dim > 0) {
      linear(ConstMatrixView(prop.p, T, o.proprio_dim), ConstMatrixView(d_in_prop, E, o.proprio_dim), nullptr,
             MatrixView(prop_rows.p, T, E));
      be.add_rows(xm, ConstMatrixView(prop_rows.p, T, E), {P, T});  // one row per frame
    }
    be.add_rows(xm, ConstMatrixView(d_pos, N, E), {1, N});

    AttentionMask mask;
    mask.frame_tokens = P;
    mask.kind = cfg.trunk.mask == TrunkMask::kBlockCausal   ? AttentionMask::Kind::kBlockCausal
                : cfg.trunk.mask == TrunkMask::kTokenCausal ? AttentionMask::Kind::kTokenCausal
                                                            : AttentionMask::Kind::kNone;
    const float eps_ln = static_cast<float>(cfg.trunk.eps);
    const int64_t L = static_cast<int64_t>(blocks.size());
    const auto act = cfg.trunk.activation;
    if (L > 0) be.layernorm(xm, blocks[0].ln1.with_eps(eps_ln), hm);
    for (int64_t l = 0; l < L; ++l) {
      const Block& b = blocks[static_cast<size_t>(l)];
      const bool prune = last_only && l == L - 1;
      if (!prune) {
        lin(b.qkv, h.p, N, qkv.p);
        attention(qkvm.cols_from(0, E), qkvm.cols_from(E, E), qkvm.cols_from(2 * E, E), cfg.trunk.heads, mask, attm);
        lin(b.proj, att.p, N, y.p);
        be.add_scaled_layernorm(xm, ym, nullptr, b.ln2.with_eps(eps_ln), hm);
        lin(b.fc, h.p, N, mlp.p, act);
        lin(b.cproj, mlp.p, N, y.p);
        if (l + 1 < L) {
          const Block& nb = blocks[static_cast<size_t>(l + 1)];
          be.add_scaled_layernorm(xm, ym, nullptr, nb.ln1.with_eps(eps_ln), hm);
        } else {
          be.add_scaled(xm, ym, nullptr);
        }
      } else {
        // Keys and values of every token; the query and everything after it
        // for the last token only.
        // (rows E..3E of the fused weight: keys and values; rows 0..E: queries)
        linear(hm, b.qkv.weight().rows_from(E, 2 * E), b.qkv.db + E, qkvm.cols_from(E, 2 * E));
        const MatrixView q_last = qkvm.rows_from(N - 1, 1).cols_from(0, E);
        linear(hm.rows_from(N - 1, 1), b.qkv.weight().rows_from(0, E), b.qkv.db, q_last);
        AttentionMask m1 = mask;
        m1.query_offset = N - 1;
        attention(q_last, qkvm.cols_from(E, E), qkvm.cols_from(2 * E, E), cfg.trunk.heads, m1, attm.rows_from(0, 1));
        const MatrixView x_last = xm.rows_from(N - 1, 1);
        lin(b.proj, att.p, 1, y.p);
        be.add_scaled_layernorm(x_last, ym.rows_from(0, 1), nullptr, b.ln2.with_eps(eps_ln), hm.rows_from(0, 1));
        lin(b.fc, h.p, 1, mlp.p, act);
        lin(b.cproj, mlp.p, 1, y.p);
        be.add_scaled(x_last, ym.rows_from(0, 1), nullptr);
      }
    }
    const int64_t rows = last_only ? 1 : N;
    const float* src = last_only ? x.p + (N - 1) * E : x.p;
    if (cfg.trunk.final_norm) {
      be.layernorm(ConstMatrixView(src, rows, E), ln_f.with_eps(eps_ln), hm.rows_from(0, rows));
      src = h.p;
    }
    if (cfg.trunk.output_dim > 0) lin(lm_head, src, rows, out.p);
  }

  void unnormalize(const float* n, int64_t rows) {
    const int64_t A = cfg.action.dim;
    for (int64_t r = 0; r < rows; ++r) {
      for (int64_t a = 0; a < A; ++a) {
        actions.data()[r * A + a] =
            (n[r * A + a] - cfg.action.offset[static_cast<size_t>(a)]) / cfg.action.scale[static_cast<size_t>(a)];
      }
    }
  }

  // VQ-BeT, device parts (regions):
  // - read-out: the bin MLP (bin1 with sequential select, which also copies
  //   the read-out row into bin2's input) and the offset MLP's hidden layers
  //   (into off_a / off_b, so that the bin MLPs can reuse mlp_a / mlp_b);
  // - bin2 MLP (sequential select) on [row, one-hot(first code)];
  // - decoder on the latent.
  const float* vq_row() { return trunk_output(true); }
  void vq_readout() {
    const auto& v = cfg.vqbet;
    const float* r = vq_row();
    if (v.sequential_select) {
      run_mlp(bin1, r, bin1.size());
      be.copy(bin2_in.p, r, R);
    } else {
      run_mlp(bin, r, bin.size());
    }
    run_mlp(offset, r, offset.size() - 1, off_a.p, off_b.p);
  }

  PolicyOutput vqbet_head(const PolicyInput& in, const SampleOptions& opt) {
    // The code choice, the codebook sum and the offsets' accumulation run on
    // the host.
    const auto& v = cfg.vqbet;
    const int64_t C = v.codes, G = v.groups, WA = cfg.action.chunk * cfg.action.dim;
    const float* r = vq_row();
    region(key(kVqReadout), vq_readout_ops);
    if (v.sequential_select) {
      be.download(logits.h(), mlp_output(r, bin1.size(), mlp_a.p, mlp_b.p), C);
      codes[0] = in.codes != nullptr ? in.codes[0] : choose(logits.h(), C, opt);
      std::fill(bin2_in.h() + R, bin2_in.h() + R + C, 0.0f);
      bin2_in.h()[R + codes[0]] = 1.0f;
      be.upload(bin2_in.p + R, bin2_in.h() + R, C);  // the row itself was copied on the device
      region(key(kVqBin2), vq_bin2_ops);
      be.download(logits.h() + C, mlp_output(bin2_in.p, bin2.size(), mlp_a.p, mlp_b.p), C);
      codes[1] = in.codes != nullptr ? in.codes[1] : choose(logits.h() + C, C, opt);
    } else {
      be.download(logits.h(), mlp_output(r, bin.size(), mlp_a.p, mlp_b.p), G * C);
      for (int64_t g = 0; g < G; ++g) {
        codes[static_cast<size_t>(g)] = in.codes != nullptr ? in.codes[g] : choose(logits.h() + g * C, C, opt);
      }
    }
    // Offsets: only the chosen (group, code) rows of the last layer (eager:
    // they depend on the codes), one group after the other into offs.
    const float* hid = mlp_output(r, offset.size() - 1, off_a.p, off_b.p);
    const Lin& last = offset.back();
    std::fill(latent.h(), latent.h() + v.latent, 0.0f);
    for (int64_t g = 0; g < G; ++g) {
      const int64_t c = codes[static_cast<size_t>(g)];
      const int64_t row0 = (g * C + c) * WA;
      linear(ConstMatrixView(hid, 1, last.in), last.weight().rows_from(row0, WA), last.db + row0,
             MatrixView(offs.p + g * WA, 1, WA));
      const float* code = codebooks.data() + (g * C + c) * v.latent;
      for (int64_t i = 0; i < v.latent; ++i) latent.h()[i] += code[i];
    }
    be.upload(latent.p, latent.h(), v.latent);
    region(key(kVqDecoder), vq_decoder_ops);
    be.download(offs.h(), offs.p, G * WA);
    be.download(actions_n.data(), mlp_output(latent.p, decoder.size(), mlp_a.p, mlp_b.p), WA);
    std::fill(offsum.data(), offsum.data() + WA, 0.0f);
    for (int64_t g = 0; g < G; ++g) {
      for (int64_t i = 0; i < WA; ++i) offsum.data()[i] += offs.h()[g * WA + i];
    }
    const float s = static_cast<float>(v.act_scale);
    for (int64_t i = 0; i < WA; ++i) actions_n.data()[i] = actions_n.data()[i] * s + offsum.data()[i];
    unnormalize(actions_n.data(), cfg.action.chunk);
    PolicyOutput outp;
    outp.actions = actions.data();
    outp.chunk = cfg.action.chunk;
    outp.dim = cfg.action.dim;
    outp.code_logits = logits.h();
    outp.codes = codes.data();
    outp.groups = G;
    outp.codes_per_group = C;
    return outp;
  }

  void denoise(int64_t t) {
    const auto& d = cfg.diffusion;
    const int64_t Dd = d.d_model, H = d.horizon, A = cfg.action.dim, M = 1 + N;
    const float e = static_cast<float>(d.eps);
    const MatrixView dxm(dx.p, H, Dd), dhm(dh.p, H, Dd), dym(dy.p, H, Dd), dam(da.p, H, Dd);
    const MatrixView dqkvm(dqkv.p, H, 3 * Dd);
    lin(input_emb, sample.p, H, dx.p);
    be.add_rows(dxm, ConstMatrixView(d_pos_emb, H, Dd), {1, H});
    AttentionMask self_mask, cross_mask;
    if (d.causal_attn) {
      self_mask.kind = AttentionMask::Kind::kTokenCausal;
      cross_mask.kind = AttentionMask::Kind::kExplicit;
      cross_mask.allowed = d_cross_allowed;
    }
    const int64_t L = static_cast<int64_t>(dlayers.size());
    be.layernorm(dxm, dlayers[0].n1.with_eps(e), dhm);
    for (int64_t l = 0; l < L; ++l) {
      const DLayer& ly = dlayers[static_cast<size_t>(l)];
      float* kvl = kv.p + l * M * 2 * Dd;
      be.copy(kvl, time_kv.p + (l * d.train_steps + t) * 2 * Dd, 2 * Dd);
      lin(ly.qkv, dh.p, H, dqkv.p);
      attention(dqkvm.cols_from(0, Dd), dqkvm.cols_from(Dd, Dd), dqkvm.cols_from(2 * Dd, Dd), d.heads, self_mask,
                dam);
      lin(ly.out, da.p, H, dy.p);
      be.add_scaled_layernorm(dxm, dym, nullptr, ly.n2.with_eps(e), dhm);
      lin(ly.cq, dh.p, H, dq.p);
      const MatrixView kvm(kvl, M, 2 * Dd);  // [time token, obs tokens] x [keys, values]
      attention(ConstMatrixView(dq.p, H, Dd), kvm.cols_from(0, Dd), kvm.cols_from(Dd, Dd), d.heads, cross_mask, dam);
      lin(ly.cout, da.p, H, dy.p);
      be.add_scaled_layernorm(dxm, dym, nullptr, ly.n3.with_eps(e), dhm);
      lin(ly.ff1, dh.p, H, dm.p, Activation::kGeluExact);
      lin(ly.ff2, dm.p, H, dy.p);
      if (l + 1 < L) {
        const DLayer& nx = dlayers[static_cast<size_t>(l + 1)];
        be.add_scaled_layernorm(dxm, dym, nullptr, nx.n1.with_eps(e), dhm);
      } else {
        be.add_scaled(dxm, dym, nullptr);
      }
    }
    be.layernorm(dxm, dln_f.with_eps(e), dhm);
    lin(dhead, dh.p, H, eps.p);
    (void)A;
  }

  // The diffusion condition from the trunk's rows: the obs tokens'
  // cross-attention keys and values of every decoder layer (region).
  void condition() {
    const auto& d = cfg.diffusion;
    const int64_t Dd = d.d_model, M = 1 + N;
    const float* m = trunk_output(false);
    if (d.cond_obs_emb) {
      lin(cond_obs, m, N, mem.p);
      m = mem.p;
    }
    if (d.cond_mlp) {
      lin(cond0, m, N, cbuf.p, Activation::kMish);
      lin(cond1, cbuf.p, N, mem2.p);
      m = mem2.p;
    }
    for (int64_t l = 0; l < d.layers; ++l) {
      const Lin& k = dlayers[static_cast<size_t>(l)].ckv;
      linear(ConstMatrixView(m, N, Dd), k.weight(), k.bias(), MatrixView(kv.p + (l * M + 1) * 2 * Dd, N, 2 * Dd));
    }
  }

  PolicyOutput diffusion_head(const PolicyInput& in, const SampleOptions& opt) {
    const auto& d = cfg.diffusion;
    const int64_t H = d.horizon, A = cfg.action.dim;
    region(key(kCondition), condition_ops);
    const SchedulerKind kind = opt.scheduler >= 0 ? static_cast<SchedulerKind>(opt.scheduler) : d.scheduler;
    const int64_t steps = opt.steps > 0 ? opt.steps : d.inference_steps;
    const int64_t ratio = d.train_steps / steps;
    const int64_t n = H * A;
    // The initial sample, then the noise of every DDPM step (t > 0), drawn
    // in that order; one upload each. The sampler updates run on the
    // backend after each denoiser pass, so the sample stays in backend
    // memory until the end (no per-step round trip).
    float* s = sample.h();
    for (int64_t i = 0; i < n; ++i) s[i] = in.noise != nullptr ? in.noise[i] : normal();
    const bool ddim = kind == SchedulerKind::kDdim;
    int64_t noisy_steps = 0;
    if (!ddim) {
      for (int64_t k = 0; k < steps; ++k) {
        if ((steps - 1 - k) * ratio == 0) continue;
        float* z = step_noise.h() + k * n;
        const float* given = in.noise != nullptr ? in.noise + (1 + k) * n : nullptr;
        for (int64_t i = 0; i < n; ++i) z[i] = given != nullptr ? given[i] : normal();
        noisy_steps = k + 1;
      }
      be.upload(step_noise.p, step_noise.h(), noisy_steps * n);
    }
    be.upload(sample.p, s, n);
    for (int64_t k = 0; k < steps; ++k) {
      const int64_t t = (steps - 1 - k) * ratio;
      denoise_t = t;  // baked into the step's graph: its key
      region(key(kDenoise, static_cast<uint64_t>(t)), denoise_ops);
      const int64_t prev = t - ratio;
      const float a_t = ac[static_cast<size_t>(t)];
      const float a_prev = prev >= 0 ? ac[static_cast<size_t>(prev)] : 1.0f;
      const float b_t = 1.0f - a_t;
      engine::SamplerStep st;
      st.sb = std::sqrt(b_t);
      st.sa = std::sqrt(a_t);
      st.sap = std::sqrt(a_prev);
      st.s1ap = std::sqrt(1.0f - a_prev);
      const float cur_alpha = a_t / a_prev, cur_beta = 1.0f - cur_alpha;
      st.c0 = st.sap * cur_beta / b_t;
      st.c1 = std::sqrt(cur_alpha) * (1.0f - a_prev) / b_t;
      st.sd = std::sqrt(std::max((1.0f - a_prev) / (1.0f - a_t) * cur_beta, 1e-20f));
      st.ddim = ddim;
      st.clip = d.clip_sample;
      be.sampler_step(sample.p, eps.p, n, st, !ddim && t > 0 ? step_noise.p + k * n : nullptr);
    }
    be.download(s, sample.p, n);
    unnormalize(s + d.action_start * A, cfg.action.chunk);
    PolicyOutput outp;
    outp.actions = actions.data();
    outp.chunk = cfg.action.chunk;
    outp.dim = A;
    return outp;
  }

  void check(const PolicyInput& in, const SampleOptions& opt) const {
    const auto& o = cfg.obs;
    // Messages are built only on failure: the checks run on every inference.
    const auto who = [this] { return "policy " + cfg.policy_id + ": "; };
    if (in.features == nullptr) throw Error(who() + "features missing");
    if (in.frames < 1 || in.frames > T) {
      throw Error(who() + "features: expected 1.." + std::to_string(T) + " frames, got " + std::to_string(in.frames));
    }
    auto finite = [&](const float* p, int64_t n, const char* what) {
      for (int64_t i = 0; i < n; ++i) {
        if (!std::isfinite(p[i])) {
          throw Error(who() + what + ": element " + std::to_string(i) + " is not finite (" + std::to_string(p[i]) + ")");
        }
      }
    };
    finite(in.features, in.frames * Pin * Din, "features");
    if (o.goal != GoalKind::kNone) {
      if (in.goal == nullptr) throw Error(who() + "goal-conditioned (" + to_string(o.goal) + " goal) but no goal given");
      finite(in.goal, o.goal_width() * (o.goal == GoalKind::kImage ? Pin : 1), "goal");
    }
    if (o.proprio_dim > 0) {
      if (in.proprio == nullptr) {
        throw Error(who() + "needs proprio [" + std::to_string(in.frames) + ", " + std::to_string(o.proprio_dim) +
                    "] but none given");
      }
      finite(in.proprio, in.frames * o.proprio_dim, "proprio");
    }
    if (cfg.head == HeadKind::kVqBet && in.codes != nullptr) {
      for (int64_t g = 0; g < cfg.vqbet.groups; ++g) {
        if (in.codes[g] < 0 || in.codes[g] >= cfg.vqbet.codes) {
          throw Error(who() + "codes[" + std::to_string(g) + "]: expected 0.." + std::to_string(cfg.vqbet.codes - 1) +
                      ", got " + std::to_string(in.codes[g]));
        }
      }
    }
    if (cfg.head == HeadKind::kVqBet && !opt.argmax && !(opt.temperature > 0 && std::isfinite(opt.temperature))) {
      throw Error(who() + "temperature: expected > 0, got " + std::to_string(opt.temperature));
    }
    if (cfg.head == HeadKind::kDiffusion && (opt.steps < 0 || opt.steps > cfg.diffusion.train_steps)) {
      throw Error(who() + "diffusion steps: expected 1.." + std::to_string(cfg.diffusion.train_steps) + " (0: " +
                  std::to_string(cfg.diffusion.inference_steps) + "), got " + std::to_string(opt.steps));
    }
  }
};

Policy::Policy(const std::string& dir, Backend& backend, uint64_t seed)
    : impl_(std::make_unique<Impl>(dir, backend, seed)) {}
Policy::~Policy() = default;

PolicyOutput Policy::run(const PolicyInput& in, const SampleOptions& options) {
  impl_->check(in, options);
  impl_->flops = 0;
  const bool vq = impl_->cfg.head == HeadKind::kVqBet;
  impl_->trunk(in, vq);
  return vq ? impl_->vqbet_head(in, options) : impl_->diffusion_head(in, options);
}

void Policy::reseed(uint64_t seed) noexcept {
  impl_->rng.seed(seed);
  impl_->seed0 = seed;
}

void Policy::warm_up() {
  const auto& o = impl_->cfg.obs;
  std::vector<float> feats(static_cast<size_t>(o.frames * o.tokens_per_frame() * o.token_dim), 0.0f);
  std::vector<float> goal(static_cast<size_t>(std::max<int64_t>(o.goal_width() * o.tokens_per_frame(), 1)), 0.0f);
  std::vector<float> prop(static_cast<size_t>(std::max<int64_t>(o.frames * o.proprio_dim, 1)), 0.0f);
  PolicyInput in;
  in.features = feats.data();
  in.frames = o.frames;
  in.goal = o.goal != GoalKind::kNone ? goal.data() : nullptr;
  in.proprio = o.proprio_dim > 0 ? prop.data() : nullptr;
  SampleOptions opt;
  opt.argmax = true;
  run(in, opt);
  // On a device backend with graphs on, the second run records them (the
  // CPU backend has none: no second run there).
  if (impl_->graphs->active() && !impl_->be.host_memory()) run(in, opt);
  impl_->be.synchronize();
  impl_->rng.seed(impl_->seed0);  // the warm-up leaves the sampling stream as it was
}
const PolicyConfig& Policy::config() const noexcept { return impl_->cfg; }
uint64_t Policy::fingerprint() const noexcept { return impl_->fingerprint; }
double Policy::last_run_flops() const noexcept { return impl_->flops; }
void Policy::set_graphs(bool on) { impl_->set_graphs(on); }
const engine::GraphCache& Policy::graphs() const noexcept { return *impl_->graphs; }

double Policy::dense_flops(const SampleOptions& options) const {
  const auto& c = impl_->cfg;
  const double N = static_cast<double>(impl_->N), E = static_cast<double>(c.trunk.d_model);
  const double Hm = static_cast<double>(c.trunk.mlp_hidden), R = static_cast<double>(c.trunk.out_dim());
  double f = 2 * N * static_cast<double>(c.obs.input_dim()) * E;
  f += static_cast<double>(c.trunk.layers) * (2 * N * E * 3 * E + 4 * N * N * E + 2 * N * E * E + 4 * N * E * Hm);
  if (c.trunk.output_dim > 0) f += 2 * N * E * R;
  auto mlp = [](double in, const std::vector<int64_t>& hidden, double out) {
    double s = 0, prev = in;
    for (int64_t h : hidden) s += 2 * prev * static_cast<double>(h), prev = static_cast<double>(h);
    return s + 2 * prev * out;
  };
  if (c.head == HeadKind::kVqBet) {
    const auto& v = c.vqbet;
    const double WA = static_cast<double>(c.action.chunk * c.action.dim);
    f += v.sequential_select ? mlp(R, v.bin1_hidden, static_cast<double>(v.codes)) +
                                   mlp(R + static_cast<double>(v.codes), v.bin2_hidden, static_cast<double>(v.codes))
                             : mlp(R, v.bin_hidden, static_cast<double>(v.groups * v.codes));
    f += mlp(R, v.offset_hidden, static_cast<double>(v.groups * v.codes) * WA);
    f += mlp(static_cast<double>(v.latent), v.decoder_hidden, WA);
  } else {
    const auto& d = c.diffusion;
    const double D = static_cast<double>(d.d_model), H = static_cast<double>(d.horizon), A = static_cast<double>(c.action.dim);
    const double M = N + 1, Dm = static_cast<double>(d.mlp_hidden);
    if (d.cond_obs_emb) f += 2 * N * R * D;
    if (d.cond_mlp) f += 2 * N * D * 4 * D * 2;
    f += static_cast<double>(d.layers) * 2 * N * D * 2 * D;
    const double steps = static_cast<double>(options.steps > 0 ? options.steps : d.inference_steps);
    const double per_step = 2 * H * A * D +
                            static_cast<double>(d.layers) * (2 * H * D * 3 * D + 4 * H * H * D + 2 * H * D * D +
                                                             2 * H * D * D + 4 * H * M * D + 2 * H * D * D + 4 * H * D * Dm) +
                            2 * H * D * A;
    f += steps * per_step;
  }
  return f;
}

void write_random_policy(const std::string& dir, const PolicyConfig& config, uint64_t seed) {
  PolicyConfig c = config;
  c.random_weights = true;
  std::mt19937_64 rng(seed);
  std::normal_distribution<float> nd(0.0f, 1.0f);
  std::vector<std::pair<std::string, Tensor>> owned;
  for (const auto& [name, shape] : c.tensors()) {
    Tensor t(shape);
    const bool norm = name.find(".ln_") != std::string::npos || name.find(".norm") != std::string::npos ||
                      name.find("ln_f") != std::string::npos;
    const bool weight = name.size() > 7 && name.compare(name.size() - 7, 7, ".weight") == 0;
    float* p = t.data();
    if (norm) {
      std::fill(p, p + t.size(), weight ? 1.0f : 0.0f);
    } else if (shape.size() >= 2 && name != "head.codebooks") {
      const float s = 1.0f / std::sqrt(static_cast<float>(shape.back()));
      for (int64_t i = 0; i < t.size(); ++i) p[i] = nd(rng) * s;
    } else {
      const float s = name == "head.codebooks" ? 1.0f : 0.02f;
      for (int64_t i = 0; i < t.size(); ++i) p[i] = nd(rng) * s;
    }
    owned.emplace_back(name, std::move(t));
  }
  std::vector<std::pair<std::string, const Tensor*>> refs;
  for (const auto& [n, t] : owned) refs.emplace_back(n, &t);
  std::error_code ec;
  std::filesystem::create_directories(dir, ec);
  {
    std::ofstream f(dir + "/config.json");
    if (!f) throw Error(dir + "/config.json: cannot write");
    f << c.to_json();
  }
  engine::write_safetensors(dir + "/model.safetensors", refs, {{"format", "pt"}, {"pp_random_weights", "true"}});
}

}  // namespace pp::models
