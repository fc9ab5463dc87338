// The Patch Policy over the backend seam: Policy = Trunk (trunk.hpp: GPT,
// block-causal) + one ActionHead (action_head.hpp: VqBetHead in
// vqbet_head.cpp, DiffusionHead in diffusion_head.cpp), sharing one Runtime
// (policy_parts.hpp: backend memory, executed flops, graph regions, the
// sampling stream). tools/patch_policy/model.py is the reference of every
// step.
//
// Work saved against the dense computation (same results):
// - attention skips key blocks the causal masks hide (backend);
// - with the VQ-BeT head only the newest frame's last token is read out, so
//   the last layer computes queries, MLP and norms for that row only;
// - the VQ-BeT offset head's last layer computes only the chosen codes' rows;
// - the diffusion condition is computed once per run, the time token's keys
//   and values tabulated at load; only the decoder runs per step.
//
// Graphs (engine::GraphCache, on backends that have them): the device work
// between host round trips runs as recorded graphs: the trunk (key:
// last_only), each head's regions (vqbet_head.cpp, diffusion_head.cpp).
// Regions read only backend memory fixed at load; host values they bake in
// are in their keys.

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <map>
#include <random>

#include "action_head.hpp"
#include "policy_keys.hpp"
#include "policy_parts.hpp"
#include "pp/engine/safetensors.hpp"
#include "pp/models/policy.hpp"
#include "pp/util/checksum.hpp"
#include "pp/util/error.hpp"
#include "trunk.hpp"

namespace pp::models {

using engine::Backend;
using engine::Tensor;

namespace detail {

void unnormalize(const PolicyConfig& cfg, const float* n, int64_t rows, float* out) {
  const int64_t A = cfg.action.dim;
  for (int64_t r = 0; r < rows; ++r) {
    for (int64_t a = 0; a < A; ++a) {
      out[r * A + a] = (n[r * A + a] - cfg.action.offset[static_cast<size_t>(a)]) / cfg.action.scale[static_cast<size_t>(a)];
    }
  }
}

double mlp_flops(double in, const std::vector<int64_t>& hidden, double out) {
  double s = 0, prev = in;
  for (int64_t h : hidden) s += 2 * prev * static_cast<double>(h), prev = static_cast<double>(h);
  return s + 2 * prev * out;
}

}  // namespace detail

struct Policy::Impl {
  PolicyConfig cfg;
  detail::Runtime rt;
  uint64_t fingerprint = 0;
  std::string who_;  // "policy <id>: ", the prefix of input errors
  std::unique_ptr<detail::Trunk> trunk;
  std::unique_ptr<detail::ActionHead> head;

  Impl(const std::string& dir, Backend& backend, uint64_t seed) : cfg(PolicyConfig::load(dir)), rt(backend, seed) {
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
    who_ = "policy " + cfg.policy_id + ": ";
    detail::Weights w(std::move(m), backend, rt.memory);
    trunk = std::make_unique<detail::Trunk>(cfg, rt, w);
    head = cfg.head == HeadKind::kVqBet ? detail::make_vqbet_head(cfg, rt, *trunk, w)
                                        : detail::make_diffusion_head(cfg, rt, *trunk, w);
    rt.set_graphs(true);
  }

  void check(const PolicyInput& in, const SampleOptions& opt) const {
    const auto& o = cfg.obs;
    // Messages are built only on failure: the checks run on every inference.
    const auto who = [this] { return who_; };
    if (in.features == nullptr) throw Error(who() + "features missing");
    if (in.frames < 1 || in.frames > cfg.obs.frames) {
      throw Error(who() + "features: expected 1.." + std::to_string(cfg.obs.frames) + " frames, got " + std::to_string(in.frames));
    }
    auto finite = [&](const float* p, int64_t n, const char* what) {
      for (int64_t i = 0; i < n; ++i) {
        if (!std::isfinite(p[i])) {
          throw Error(who() + what + ": element " + std::to_string(i) + " is not finite (" + std::to_string(p[i]) + ")");
        }
      }
    };
    finite(in.features, in.frames * o.tokens_per_frame() * o.token_dim, "features");
    if (o.goal != GoalKind::kNone) {
      if (in.goal == nullptr) throw Error(who() + "goal-conditioned (" + to_string(o.goal) + " goal) but no goal given");
      finite(in.goal, o.goal_width() * (o.goal == GoalKind::kImage ? o.tokens_per_frame() : 1), "goal");
    }
    if (o.proprio_dim > 0) {
      if (in.proprio == nullptr) {
        throw Error(who() + "needs proprio [" + std::to_string(in.frames) + ", " + std::to_string(o.proprio_dim) +
                    "] but none given");
      }
      finite(in.proprio, in.frames * o.proprio_dim, "proprio");
    }
    head->check(in, opt, who_.c_str());
  }
};

Policy::Policy(const std::string& dir, Backend& backend, uint64_t seed)
    : impl_(std::make_unique<Impl>(dir, backend, seed)) {}
Policy::~Policy() = default;

PolicyOutput Policy::run(const PolicyInput& in, const SampleOptions& options) {
  impl_->check(in, options);
  impl_->rt.flops = 0;
  impl_->trunk->run(in, impl_->head->reads_last_token_only());
  return impl_->head->run(in, options);
}

void Policy::reseed(uint64_t seed) noexcept {
  impl_->rt.rng.seed(seed);
  impl_->rt.seed0 = seed;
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
  if (impl_->rt.graphs->active() && !impl_->rt.be.host_memory()) run(in, opt);
  impl_->rt.be.synchronize();
  impl_->rt.rng.seed(impl_->rt.seed0);  // the warm-up leaves the sampling stream as it was
}
const PolicyConfig& Policy::config() const noexcept { return impl_->cfg; }
uint64_t Policy::fingerprint() const noexcept { return impl_->fingerprint; }
double Policy::last_run_flops() const noexcept { return impl_->rt.flops; }
void Policy::set_graphs(bool on) { impl_->rt.set_graphs(on); }
const engine::GraphCache& Policy::graphs() const noexcept { return *impl_->rt.graphs; }

double Policy::dense_flops(const SampleOptions& options) const {
  return impl_->trunk->dense_flops() + impl_->head->dense_flops(options);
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
    } else if (shape.size() >= 2 && name != keys::kCodebooks) {
      const float s = 1.0f / std::sqrt(static_cast<float>(shape.back()));
      for (int64_t i = 0; i < t.size(); ++i) p[i] = nd(rng) * s;
    } else {
      const float s = name == keys::kCodebooks ? 1.0f : 0.02f;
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
