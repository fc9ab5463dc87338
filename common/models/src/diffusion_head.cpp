// The Diffusion Policy action head over every trunk row (action_head.hpp):
// a transformer denoiser (self-attention over the horizon, cross-attention
// to [time token, trunk rows]) run by a DDPM or DDIM sampler.
// tools/patch_policy/model.py (DiffusionHead) is the reference.
//
// Work saved against the dense computation (same results): the condition
// (condition encoder, cross-attention keys and values of the trunk rows) is
// computed once per run; the time token's keys and values are tabulated for
// every timestep at load; only the decoder runs per step. Regions: the
// condition, and each denoiser step (key: the timestep); the sampler update
// is a seam operator after each step, so the sample stays in backend memory.

#include <algorithm>
#include <cmath>
#include <string>
#include <tuple>
#include <utility>

#include "action_head.hpp"
#include "policy_keys.hpp"
#include "pp/util/error.hpp"

namespace pp::models::detail {

namespace {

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

class DiffusionHead final : public ActionHead {
 public:
  // Longer than 80 lines: the denoiser's weights, time table, workspaces
  // and causal masks, built at load in the order the steps use them.
  DiffusionHead(const PolicyConfig& config, Runtime& rt, const Trunk& trunk, Weights& w)
      : cfg(config), rt_(rt), trunk_(trunk), N(trunk.tokens()), P(trunk.tokens_per_frame()), R(trunk.out_width()) {
    const auto& d = cfg.diffusion;
    const int64_t Dd = d.d_model, H = d.horizon, A = cfg.action.dim;
    input_emb = w.lin(keys::kInputEmb);
    pos_emb = w.take(keys::kPosEmb);
    d_pos_emb = w.place(pos_emb);
    time_pos = w.take(keys::kTimePosEmb);
    if (d.cond_obs_emb) cond_obs = w.lin(keys::kCondObsEmb);
    if (d.cond_mlp) {
      cond0 = w.lin(keys::kCondEncoder0);
      cond1 = w.lin(keys::kCondEncoder1);
    }
    for (int64_t l = 0; l < d.layers; ++l) {
      const std::string p = keys::denoiser_layer(l);
      DLayer ly{w.norm(p + keys::kNorm1),  w.norm(p + keys::kNorm2), w.norm(p + keys::kNorm3),
                w.lin(p + keys::kSelfQkv), w.lin(p + keys::kSelfOut), w.lin(p + keys::kCrossQ),
                w.lin(p + keys::kCrossKv), w.lin(p + keys::kCrossOut), w.lin(p + keys::kFf1),
                w.lin(p + keys::kFf2), {}};
      ly.pre = pre_norm_block(ly.qkv, ly.out, ly.ff1, ly.ff2, Activation::kGeluExact);
      dlayers.push_back(std::move(ly));
    }
    dln_f = w.norm(keys::kHeadLnF);
    dhead = w.lin(keys::kHeadOut);
    ac = alphas_cumprod(d.train_steps);

    const int64_t M = 1 + N;  // memory: time token, then the trunk's tokens
    mem = rt_.work(N * Dd);
    cbuf = rt_.work(std::max(N, d.train_steps) * 4 * Dd);
    mem2 = rt_.work(std::max(N, d.train_steps) * Dd);
    kv = rt_.work(d.layers * M * 2 * Dd);
    sample = rt_.work(H * A, true);
    std::tie(dx, dh, dqkv, da, dy, dm) = rt_.block_work(H, Dd, d.mlp_hidden);
    dq = rt_.work(H * Dd);
    eps = rt_.work(H * A);
    step_noise = rt_.work(d.train_steps * H * A, true);
    rt_.be.reserve_attention(1, std::max(cfg.trunk.heads, d.heads), std::max({N, M, H}));  // trunk, cross- and self-attention
    if (d.causal_attn) {
      cross_allowed.assign(static_cast<size_t>(H * M), 0);
      for (int64_t t = 0; t < H; ++t) {
        cross_allowed[static_cast<size_t>(t * M)] = 1;
        for (int64_t j = 0; j < N; ++j) cross_allowed[static_cast<size_t>(t * M + 1 + j)] = (j / P) <= t ? 1 : 0;
      }
      if (rt_.be.host_memory()) {
        d_cross_allowed = cross_allowed.data();
      } else {
        cross_allowed_dev = rt_.be.allocate_bytes(static_cast<int64_t>(cross_allowed.size()));
        rt_.be.upload_bytes(cross_allowed_dev.data(), cross_allowed.data(), cross_allowed.size());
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
    d_time_emb = w.place(te);
    const float* tm = d_time_emb;
    if (d.cond_mlp) {
      rt_.be.linear(ConstMatrixView(tm, S, Dd), cond0.weight(), cond0.bias(), MatrixView(cbuf.p, S, 4 * Dd),
                Activation::kMish);
      rt_.be.linear(ConstMatrixView(cbuf.p, S, 4 * Dd), cond1.weight(), cond1.bias(), MatrixView(mem2.p, S, Dd));
      tm = mem2.p;
    }
    time_kv = rt_.work(d.layers * S * 2 * Dd);
    for (int64_t l = 0; l < d.layers; ++l) {
      const Lin& k = dlayers[static_cast<size_t>(l)].ckv;
      rt_.be.linear(ConstMatrixView(tm, S, Dd), k.weight(), k.bias(), MatrixView(time_kv.p + l * S * 2 * Dd, S, 2 * Dd));
    }
    actions = Tensor({cfg.action.chunk, cfg.action.dim});
    condition_ops = [this] { condition(); };
    denoise_ops = [this] { denoise(denoise_t); };
  }

  bool reads_last_token_only() const noexcept override { return false; }

  void check(const PolicyInput&, const SampleOptions& opt, const char* who) const override {
    if (opt.steps < 0 || opt.steps > cfg.diffusion.train_steps) {
      throw Error(std::string(who) + "diffusion steps: expected 1.." + std::to_string(cfg.diffusion.train_steps) +
                  " (0: " + std::to_string(cfg.diffusion.inference_steps) + "), got " + std::to_string(opt.steps));
    }
  }

  double dense_flops(const SampleOptions& options) const override {
    const auto& d = cfg.diffusion;
    const double n = static_cast<double>(N), r = static_cast<double>(R);
    const double D = static_cast<double>(d.d_model), H = static_cast<double>(d.horizon);
    const double A = static_cast<double>(cfg.action.dim), M = n + 1, Dm = static_cast<double>(d.mlp_hidden);
    double f = 0;
    if (d.cond_obs_emb) f += 2 * n * r * D;
    if (d.cond_mlp) f += 2 * n * D * 4 * D * 2;
    f += static_cast<double>(d.layers) * 2 * n * D * 2 * D;
    const double steps = static_cast<double>(options.steps > 0 ? options.steps : d.inference_steps);
    const double per_layer = 2 * H * D * 3 * D + 4 * H * H * D + 2 * H * D * D + 2 * H * D * D + 4 * H * M * D +
                             2 * H * D * D + 4 * H * D * Dm;
    const double per_step = 2 * H * A * D + static_cast<double>(d.layers) * per_layer + 2 * H * D * A;
    return f + steps * per_step;
  }

  void denoise(int64_t t) {
    const auto& d = cfg.diffusion;
    const int64_t Dd = d.d_model, H = d.horizon, A = cfg.action.dim, M = 1 + N;
    const float e = static_cast<float>(d.eps);
    const MatrixView dxm(dx.p, H, Dd), dhm(dh.p, H, Dd), dym(dy.p, H, Dd), dam(da.p, H, Dd);
    const MatrixView dqkvm(dqkv.p, H, 3 * Dd);
    rt_.lin(input_emb, sample.p, H, dx.p);
    rt_.be.add_rows(dxm, ConstMatrixView(d_pos_emb, H, Dd), {1, H});
    AttentionMask self_mask, cross_mask;
    if (d.causal_attn) {
      self_mask.kind = AttentionMask::Kind::kTokenCausal;
      cross_mask.kind = AttentionMask::Kind::kExplicit;
      cross_mask.allowed = d_cross_allowed;
    }
    const int64_t L = static_cast<int64_t>(dlayers.size());
    const BlockBuffers buf{dhm, dqkvm, dam, dym, MatrixView(dm.p, H, d.mlp_hidden), MatrixView()};
    SelfAttentionSpec self;
    self.params.heads = d.heads;
    self.params.scale = 1.0f / std::sqrt(static_cast<float>(Dd / d.heads));
    self.params.mask = self_mask;
    rt_.be.layernorm(dxm, dlayers[0].n1.with_eps(e), dhm);
    for (int64_t l = 0; l < L; ++l) {
      const DLayer& ly = dlayers[static_cast<size_t>(l)];
      float* kvl = kv.p + l * M * 2 * Dd;
      rt_.be.copy(kvl, time_kv.p + (l * d.train_steps + t) * 2 * Dd, 2 * Dd);
      self_attention_sublayer(rt_, ly.pre, self, dxm, buf, ly.n2.with_eps(e));
      // Cross-attention to [time token, obs tokens], between the block's
      // two sublayers.
      rt_.lin(ly.cq, dh.p, H, dq.p);
      const MatrixView kvm(kvl, M, 2 * Dd);  // [time token, obs tokens] x [keys, values]
      rt_.attention(ConstMatrixView(dq.p, H, Dd), kvm.cols_from(0, Dd), kvm.cols_from(Dd, Dd), d.heads, cross_mask, dam);
      rt_.lin(ly.cout, da.p, H, dy.p);
      rt_.be.add_scaled_layernorm(dxm, dym, nullptr, ly.n3.with_eps(e), dhm);
      if (l + 1 < L) {
        const engine::Norm next = dlayers[static_cast<size_t>(l + 1)].n1.with_eps(e);
        mlp_sublayer(rt_, ly.pre, dxm, buf, &next, dhm);
      } else {
        mlp_sublayer(rt_, ly.pre, dxm, buf, nullptr, MatrixView());
      }
    }
    rt_.be.layernorm(dxm, dln_f.with_eps(e), dhm);
    rt_.lin(dhead, dh.p, H, eps.p);
    (void)A;
  }

  // The diffusion condition from the trunk's rows: the obs tokens'
  // cross-attention keys and values of every decoder layer (region).
  void condition() {
    const auto& d = cfg.diffusion;
    const int64_t Dd = d.d_model, M = 1 + N;
    const float* m = trunk_.output(false);
    if (d.cond_obs_emb) {
      rt_.lin(cond_obs, m, N, mem.p);
      m = mem.p;
    }
    if (d.cond_mlp) {
      rt_.lin(cond0, m, N, cbuf.p, Activation::kMish);
      rt_.lin(cond1, cbuf.p, N, mem2.p);
      m = mem2.p;
    }
    for (int64_t l = 0; l < d.layers; ++l) {
      const Lin& k = dlayers[static_cast<size_t>(l)].ckv;
      rt_.linear(ConstMatrixView(m, N, Dd), k.weight(), k.bias(), MatrixView(kv.p + (l * M + 1) * 2 * Dd, N, 2 * Dd));
    }
  }

  PolicyOutput run(const PolicyInput& in, const SampleOptions& opt) override {
    const auto& d = cfg.diffusion;
    const int64_t H = d.horizon, A = cfg.action.dim;
    rt_.region(Runtime::key(Region::kCondition), condition_ops);
    const SchedulerKind kind = opt.scheduler >= 0 ? static_cast<SchedulerKind>(opt.scheduler) : d.scheduler;
    const int64_t steps = opt.steps > 0 ? opt.steps : d.inference_steps;
    const int64_t ratio = d.train_steps / steps;
    const int64_t n = H * A;
    // The initial sample, then the noise of every DDPM step (t > 0), drawn
    // in that order; one upload each. The sampler updates run on the
    // backend after each denoiser pass, so the sample stays in backend
    // memory until the end (no per-step round trip).
    float* s = sample.h();
    for (int64_t i = 0; i < n; ++i) s[i] = in.noise != nullptr ? in.noise[i] : rt_.normal();
    const bool ddim = kind == SchedulerKind::kDdim;
    int64_t noisy_steps = 0;
    if (!ddim) {
      for (int64_t k = 0; k < steps; ++k) {
        if ((steps - 1 - k) * ratio == 0) continue;
        float* z = step_noise.h() + k * n;
        const float* given = in.noise != nullptr ? in.noise + (1 + k) * n : nullptr;
        for (int64_t i = 0; i < n; ++i) z[i] = given != nullptr ? given[i] : rt_.normal();
        noisy_steps = k + 1;
      }
      rt_.be.upload(step_noise.p, step_noise.h(), noisy_steps * n);
    }
    rt_.be.upload(sample.p, s, n);
    for (int64_t k = 0; k < steps; ++k) {
      const int64_t t = (steps - 1 - k) * ratio;
      denoise_t = t;  // baked into the step's graph: its key
      rt_.region(Runtime::key(Region::kDenoise, static_cast<uint64_t>(t)), denoise_ops);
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
      rt_.be.sampler_step(sample.p, eps.p, n, st, !ddim && t > 0 ? step_noise.p + k * n : nullptr);
    }
    rt_.be.download(s, sample.p, n);
    unnormalize(cfg, s + d.action_start * A, cfg.action.chunk, actions.data());
    PolicyOutput outp;
    outp.actions = actions.data();
    outp.chunk = cfg.action.chunk;
    outp.dim = A;
    return outp;
  }


 private:
  const PolicyConfig& cfg;
  Runtime& rt_;
  const Trunk& trunk_;
  const int64_t N, P, R;  // the trunk's rows, rows per frame, row width
  Lin input_emb, cond_obs, cond0, cond1, dhead;
  Tensor pos_emb, time_pos, time_emb;
  const float *d_pos_emb = nullptr, *d_time_emb = nullptr;
  struct DLayer {
    LayerNormW n1, n2, n3;
    Lin qkv, out, cq, ckv, cout, ff1, ff2;
    PreNormBlock pre;  // qkv, out, ff1, ff2 as a shared block (blocks.hpp)
  };
  std::vector<DLayer> dlayers;
  LayerNormW dln_f;
  Work time_kv;  // [layers, train_steps, 2 Dd]
  std::vector<uint8_t> cross_allowed;
  engine::ByteBuffer cross_allowed_dev;  // its copy in backend memory (device backends)
  const uint8_t* d_cross_allowed = nullptr;
  std::vector<float> ac;
  // workspaces; host side: sample, step_noise (DDPM: every step's noise,
  // [train_steps, horizon * dim])
  Work mem, cbuf, mem2, kv, sample, dx, dh, dqkv, da, dy, dq, dm, eps, step_noise;
  Tensor actions;
  std::function<void()> condition_ops, denoise_ops;
  int64_t denoise_t = 0;  // the denoiser step's timestep
};

}  // namespace

std::unique_ptr<ActionHead> make_diffusion_head(const PolicyConfig& cfg, Runtime& rt, const Trunk& trunk,
                                                Weights& w) {
  return std::make_unique<DiffusionHead>(cfg, rt, trunk, w);
}

}  // namespace pp::models::detail
