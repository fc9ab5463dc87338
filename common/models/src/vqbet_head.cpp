// The VQ-BeT action head over the trunk's newest token (action_head.hpp):
// the bin MLP(s) choose a code per residual-VQ group (argmax or sampled),
// the codebook sum is decoded to a chunk, and the offset MLP's rows of the
// chosen codes correct it. tools/patch_policy/model.py (VqBetHead) is the
// reference.
//
// Regions (graphs on device backends): the read-out (the bin MLP, bin1
// with sequential select, which also copies the read-out row into bin2's
// input, and the offset MLP's hidden layers), the bin2 MLP on [row,
// one-hot(first code)], and the decoder. The offset rows of the chosen codes
// stay eager: they depend on host-chosen codes (a key per code combination,
// codes^groups of them) and are one small product per group.

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>

#include "action_head.hpp"
#include "policy_keys.hpp"
#include "pp/util/error.hpp"

namespace pp::models::detail {

namespace {

class VqBetHead final : public ActionHead {
 public:
  VqBetHead(const PolicyConfig& config, Runtime& rt, const Trunk& trunk, Weights& w)
      : cfg(config), rt_(rt), trunk_(trunk), R(trunk.out_width()) {
    const auto& v = cfg.vqbet;
    int64_t widest = R + v.codes;
    auto widen = [&](const std::vector<Lin>& layers) {
      for (const auto& l : layers) widest = std::max(widest, l.out);
    };
    if (v.sequential_select) {
      bin1 = w.mlp(keys::kBin1, v.bin1_hidden.size());
      bin2 = w.mlp(keys::kBin2, v.bin2_hidden.size());
      widen(bin1);
      widen(bin2);
    } else {
      bin = w.mlp(keys::kBin, v.bin_hidden.size());
      widen(bin);
    }
    offset = w.mlp(keys::kOffset, v.offset_hidden.size());
    for (size_t i = 0; i + 1 < offset.size(); ++i) widest = std::max(widest, offset[i].out);
    {
      // The head's last offset layer is used one (group, code) row block at
      // a time: reduced-precision backends convert each block at load.
      const Lin& last = offset.back();
      const int64_t WA = cfg.action.chunk * cfg.action.dim;
      for (int64_t row0 = 0; row0 < last.out; row0 += WA) rt_.be.prepare_weight(last.dw + row0 * last.in, WA, last.in);
    }
    codebooks = w.take(keys::kCodebooks);
    decoder = w.mlp(keys::kDecoder, v.decoder_hidden.size());
    widen(decoder);
    mlp_a = rt_.work(widest);
    mlp_b = rt_.work(widest);
    int64_t offset_widest = 1;
    for (size_t i = 0; i + 1 < offset.size(); ++i) offset_widest = std::max(offset_widest, offset[i].out);
    off_a = rt_.work(offset_widest);
    off_b = rt_.work(offset_widest);
    bin2_in = rt_.work(R + v.codes, true);
    logits = rt_.work(v.groups * v.codes, true);
    offs = rt_.work(v.groups * cfg.action.chunk * cfg.action.dim, true);
    offsum = Tensor({cfg.action.chunk * cfg.action.dim});
    latent = rt_.work(v.latent, true);
    codes.assign(static_cast<size_t>(v.groups), 0);
    actions_n = Tensor({cfg.action.chunk, cfg.action.dim});
    actions = Tensor({cfg.action.chunk, cfg.action.dim});
    readout_ops = [this] { readout(); };
    bin2_ops = [this] { mlp(bin2, bin2_in.p, bin2.size()); };
    decoder_ops = [this] { mlp(decoder, latent.p, decoder.size()); };
  }

  bool reads_last_token_only() const noexcept override { return true; }

  void check(const PolicyInput& in, const SampleOptions& opt, const char* who) const override {
    if (in.codes != nullptr) {
      for (int64_t g = 0; g < cfg.vqbet.groups; ++g) {
        if (in.codes[g] < 0 || in.codes[g] >= cfg.vqbet.codes) {
          throw Error(std::string(who) + "codes[" + std::to_string(g) + "]: expected 0.." +
                      std::to_string(cfg.vqbet.codes - 1) + ", got " + std::to_string(in.codes[g]));
        }
      }
    }
    if (!opt.argmax && !(opt.temperature > 0 && std::isfinite(opt.temperature))) {
      throw Error(std::string(who) + "temperature: expected > 0, got " + std::to_string(opt.temperature));
    }
  }

  double dense_flops(const SampleOptions&) const override {
    const auto& v = cfg.vqbet;
    const double r = static_cast<double>(R), nc = static_cast<double>(v.codes);
    const double WA = static_cast<double>(cfg.action.chunk * cfg.action.dim);
    double f = v.sequential_select ? mlp_flops(r, v.bin1_hidden, nc) + mlp_flops(r + nc, v.bin2_hidden, nc)
                                   : mlp_flops(r, v.bin_hidden, static_cast<double>(v.groups) * nc);
    f += mlp_flops(r, v.offset_hidden, static_cast<double>(v.groups) * nc * WA);
    f += mlp_flops(static_cast<double>(v.latent), v.decoder_hidden, WA);
    return f;
  }

  // VQ-BeT, device parts (regions):
  // - read-out: the bin MLP (bin1 with sequential select, which also copies
  //   the read-out row into bin2's input) and the offset MLP's hidden layers
  //   (into off_a / off_b, so that the bin MLPs can reuse mlp_a / mlp_b);
  // - bin2 MLP (sequential select) on [row, one-hot(first code)];
  // - decoder on the latent.
  const float* row() const { return trunk_.output(true); }
  void readout() {
    const auto& v = cfg.vqbet;
    const float* r = row();
    if (v.sequential_select) {
      mlp(bin1, r, bin1.size());
      rt_.be.copy(bin2_in.p, r, R);
    } else {
      mlp(bin, r, bin.size());
    }
    rt_.run_mlp(offset, r, offset.size() - 1, off_a.p, off_b.p);
  }

  PolicyOutput run(const PolicyInput& in, const SampleOptions& opt) override {
    // The code choice, the codebook sum and the offsets' accumulation run on
    // the host.
    const auto& v = cfg.vqbet;
    const int64_t C = v.codes, G = v.groups, WA = cfg.action.chunk * cfg.action.dim;
    const float* r = row();
    rt_.region(Runtime::key(Region::kVqReadout), readout_ops);
    if (v.sequential_select) {
      rt_.be.download(logits.h(), Runtime::mlp_output(r, bin1.size(), mlp_a.p, mlp_b.p), C);
      codes[0] = in.codes != nullptr ? in.codes[0] : choose(logits.h(), C, opt);
      std::fill(bin2_in.h() + R, bin2_in.h() + R + C, 0.0f);
      bin2_in.h()[R + codes[0]] = 1.0f;
      rt_.be.upload(bin2_in.p + R, bin2_in.h() + R, C);  // the row itself was copied on the device
      rt_.region(Runtime::key(Region::kVqBin2), bin2_ops);
      rt_.be.download(logits.h() + C, Runtime::mlp_output(bin2_in.p, bin2.size(), mlp_a.p, mlp_b.p), C);
      codes[1] = in.codes != nullptr ? in.codes[1] : choose(logits.h() + C, C, opt);
    } else {
      rt_.be.download(logits.h(), Runtime::mlp_output(r, bin.size(), mlp_a.p, mlp_b.p), G * C);
      for (int64_t g = 0; g < G; ++g) {
        codes[static_cast<size_t>(g)] = in.codes != nullptr ? in.codes[g] : choose(logits.h() + g * C, C, opt);
      }
    }
    // Offsets: only the chosen (group, code) rows of the last layer (eager:
    // they depend on the codes), one group after the other into offs.
    const float* hid = Runtime::mlp_output(r, offset.size() - 1, off_a.p, off_b.p);
    const Lin& last = offset.back();
    std::fill(latent.h(), latent.h() + v.latent, 0.0f);
    for (int64_t g = 0; g < G; ++g) {
      const int64_t c = codes[static_cast<size_t>(g)];
      const int64_t row0 = (g * C + c) * WA;
      rt_.linear(ConstMatrixView(hid, 1, last.in), last.weight().rows_from(row0, WA), last.db + row0,
             MatrixView(offs.p + g * WA, 1, WA));
      const float* code = codebooks.data() + (g * C + c) * v.latent;
      for (int64_t i = 0; i < v.latent; ++i) latent.h()[i] += code[i];
    }
    rt_.be.upload(latent.p, latent.h(), v.latent);
    rt_.region(Runtime::key(Region::kVqDecoder), decoder_ops);
    rt_.be.download(offs.h(), offs.p, G * WA);
    rt_.be.download(actions_n.data(), Runtime::mlp_output(latent.p, decoder.size(), mlp_a.p, mlp_b.p), WA);
    std::fill(offsum.data(), offsum.data() + WA, 0.0f);
    for (int64_t g = 0; g < G; ++g) {
      for (int64_t i = 0; i < WA; ++i) offsum.data()[i] += offs.h()[g * WA + i];
    }
    const float s = static_cast<float>(v.act_scale);
    for (int64_t i = 0; i < WA; ++i) actions_n.data()[i] = actions_n.data()[i] * s + offsum.data()[i];
    unnormalize(cfg, actions_n.data(), cfg.action.chunk, actions.data());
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
    double u = std::generate_canonical<double, 53>(rt_.rng) * sum;
    for (int64_t c = 0; c < C; ++c) {
      u -= std::exp(static_cast<double>(l[c]) * inv_t - mx);
      if (u < 0) return c;
    }
    return C - 1;
  }


 private:
  // An MLP on one row through mlp_a / mlp_b.
  const float* mlp(const std::vector<Lin>& layers, const float* in, size_t count) {
    return rt_.run_mlp(layers, in, count, mlp_a.p, mlp_b.p);
  }

  const PolicyConfig& cfg;
  Runtime& rt_;
  const Trunk& trunk_;
  const int64_t R;  // width of the trunk's output row
  std::vector<Lin> bin, bin1, bin2, offset, decoder;
  Tensor codebooks;
  // workspaces; host side: logits, bin2_in, offs, latent
  Work mlp_a, mlp_b, off_a, off_b, logits, bin2_in, offs, latent;
  Tensor offsum, actions_n, actions;
  std::vector<int64_t> codes;
  std::function<void()> readout_ops, bin2_ops, decoder_ops;
};

}  // namespace

std::unique_ptr<ActionHead> make_vqbet_head(const PolicyConfig& cfg, Runtime& rt, const Trunk& trunk, Weights& w) {
  return std::make_unique<VqBetHead>(cfg, rt, trunk, w);
}

}  // namespace pp::models::detail
