// config.json of a policy checkpoint: strict parsing (unknown keys are
// errors with a did-you-mean hint), serialization, the tensor list and the
// paper's configurations.

#include <cinttypes>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <initializer_list>
#include <nlohmann/json.hpp>
#include <sstream>

#include "pp/models/policy.hpp"
#include "pp/util/args.hpp"
#include "pp/util/error.hpp"
#include "pp/util/json.hpp"
#include "policy_keys.hpp"

namespace pp::models {

using nlohmann::json;

const char* to_string(TrunkMask m) noexcept {
  switch (m) {
    case TrunkMask::kBlockCausal: return "block_causal";
    case TrunkMask::kFull: return "full";
    case TrunkMask::kTokenCausal: return "token_causal";
  }
  return "?";
}
const char* to_string(GoalKind g) noexcept {
  switch (g) {
    case GoalKind::kNone: return "none";
    case GoalKind::kImage: return "image";
    case GoalKind::kVector: return "vector";
  }
  return "?";
}
const char* to_string(ObsTokens t) noexcept {
  switch (t) {
    case ObsTokens::kPatches: return "patches";
    case ObsTokens::kCls: return "cls";
    case ObsTokens::kPooled: return "pooled";
  }
  return "?";
}
const char* to_string(ActionSpaceKind a) noexcept {
  switch (a) {
    case ActionSpaceKind::kEeDeltaPose: return "ee_delta_pose";
    case ActionSpaceKind::kEeAbsolutePose: return "ee_absolute_pose";
    case ActionSpaceKind::kJointPosition: return "joint_position";
    case ActionSpaceKind::kJointVelocity: return "joint_velocity";
  }
  return "?";
}
const char* to_string(SchedulerKind s) noexcept { return s == SchedulerKind::kDdpm ? "ddpm" : "ddim"; }

const char* to_string(CompressKind k) noexcept {
  switch (k) {
    case CompressKind::kNone: return "none";
    case CompressKind::kAvgPool: return "avg_pool";
    case CompressKind::kConv: return "conv";
  }
  return "?";
}

int64_t PolicyConfig::Observation::tokens_per_frame() const noexcept {
  return tokens == ObsTokens::kPatches ? views * grid_h * grid_w : views;
}
int64_t PolicyConfig::Observation::goal_width() const noexcept {
  return goal == GoalKind::kImage ? token_dim : goal == GoalKind::kVector ? goal_dim : 0;
}
std::pair<int64_t, int64_t> PolicyConfig::Observation::trunk_grid() const noexcept {
  switch (compress.kind) {
    case CompressKind::kAvgPool: return {compress.out_h, compress.out_w};
    case CompressKind::kConv:
      return {(grid_h - compress.kernel) / compress.stride + 1, (grid_w - compress.kernel) / compress.stride + 1};
    case CompressKind::kNone: break;
  }
  return {grid_h, grid_w};
}
int64_t PolicyConfig::Observation::trunk_tokens_per_frame() const noexcept {
  if (tokens != ObsTokens::kPatches) return views;
  const auto [h, w] = trunk_grid();
  return views * h * w;
}
int64_t PolicyConfig::Observation::trunk_token_dim() const noexcept {
  return compress.kind == CompressKind::kConv ? compress.channels : token_dim;
}
int64_t PolicyConfig::Observation::input_dim() const noexcept {
  const int64_t g = goal == GoalKind::kImage ? trunk_token_dim() : goal == GoalKind::kVector ? goal_dim : 0;
  return g + trunk_token_dim() + proprio_dim;
}

namespace {

// One JSON object being read: remembers the keys used so that leftovers
// (typos) can be reported with the closest known key.
class Obj {
 public:
  Obj(const json& j, std::string origin, std::string path) : j_(j), origin_(std::move(origin)), path_(std::move(path)) {
    if (!j_.is_object()) fail("expected an object", j_);
  }
  [[noreturn]] void fail(const std::string& what, const json& got) const {
    throw Error(origin_ + ": " + (path_.empty() ? std::string("top level") : path_) + ": " + what + ", got " +
                pp::json::excerpt(got));
  }
  [[noreturn]] void fail_key(const std::string& key, const std::string& what, const json& got) const {
    throw Error(origin_ + ": " + name(key) + ": expected " + what + ", got " + pp::json::excerpt(got));
  }
  std::string name(const std::string& key) const { return path_.empty() ? key : path_ + "." + key; }
  const json* find(const std::string& key) {
    used_.push_back(key);
    auto it = j_.find(key);
    return it == j_.end() || it->is_null() ? nullptr : &*it;
  }
  const json& need(const std::string& key, const char* what) {
    const json* v = find(key);
    if (v == nullptr) throw Error(origin_ + ": missing required key '" + name(key) + "' (" + what + ")");
    return *v;
  }
  int64_t integer(const std::string& key, int64_t min, int64_t max, const int64_t* fallback = nullptr) {
    const json* v = fallback != nullptr ? find(key) : &need(key, "an integer");
    if (v == nullptr) return *fallback;
    if (!v->is_number_integer()) fail_key(key, "an integer", *v);
    const int64_t x = v->get<int64_t>();
    if (x < min || x > max) fail_key(key, "an integer in [" + std::to_string(min) + ", " + std::to_string(max) + "]", *v);
    return x;
  }
  int64_t integer_or(const std::string& key, int64_t fallback, int64_t min, int64_t max) {
    return integer(key, min, max, &fallback);
  }
  double number_or(const std::string& key, double fallback, double min, double max) {
    const json* v = find(key);
    if (v == nullptr) return fallback;
    if (!v->is_number()) fail_key(key, "a number", *v);
    const double x = v->get<double>();
    if (!std::isfinite(x) || x < min || x > max) {
      fail_key(key, "a number in [" + std::to_string(min) + ", " + std::to_string(max) + "]", *v);
    }
    return x;
  }
  bool boolean_or(const std::string& key, bool fallback) {
    const json* v = find(key);
    if (v == nullptr) return fallback;
    if (!v->is_boolean()) fail_key(key, "true or false", *v);
    return v->get<bool>();
  }
  std::string string(const std::string& key, const std::string* fallback = nullptr) {
    const json* v = fallback != nullptr ? find(key) : &need(key, "a string");
    if (v == nullptr) return *fallback;
    if (!v->is_string()) fail_key(key, "a string", *v);
    return v->get<std::string>();
  }
  template <class E>
  E choice(const std::string& key, E fallback, std::initializer_list<std::pair<const char*, E>> options) {
    const json* v = find(key);
    if (v == nullptr) return fallback;
    std::string all;
    for (const auto& [n, e] : options) {
      if (v->is_string() && v->get<std::string>() == n) return e;
      all += (all.empty() ? "" : " | ") + std::string(n);
    }
    fail_key(key, "one of " + all, *v);
  }
  std::vector<int64_t> ints_or(const std::string& key, const std::vector<int64_t>& fallback) {
    const json* v = find(key);
    if (v == nullptr) return fallback;
    if (!v->is_array() || v->empty()) fail_key(key, "a non-empty array of positive integers", *v);
    std::vector<int64_t> out;
    for (const auto& e : *v) {
      if (!e.is_number_integer() || e.get<int64_t>() < 1 || e.get<int64_t>() > (1 << 20)) {
        fail_key(key, "a non-empty array of positive integers", *v);
      }
      out.push_back(e.get<int64_t>());
    }
    return out;
  }
  std::vector<float> floats_or(const std::string& key, size_t n, float fallback, bool nonzero) {
    const json* v = find(key);
    if (v == nullptr) return std::vector<float>(n, fallback);
    const std::string what = "an array of " + std::to_string(n) + " finite" + (nonzero ? " non-zero" : "") + " numbers";
    if (!v->is_array() || v->size() != n) fail_key(key, what, *v);
    std::vector<float> out;
    for (const auto& e : *v) {
      if (!e.is_number() || !std::isfinite(e.get<double>()) || (nonzero && e.get<double>() == 0.0)) {
        fail_key(key, what, *v);
      }
      out.push_back(static_cast<float>(e.get<double>()));
    }
    return out;
  }
  Obj child(const std::string& key, bool required) {
    static const json empty = json::object();
    const json* v = required ? &need(key, "an object") : find(key);
    return Obj(v != nullptr ? *v : empty, origin_, name(key));
  }
  // Every key of the object must have been read.
  void finish() const {
    for (auto it = j_.begin(); it != j_.end(); ++it) {
      bool known = false;
      for (const auto& u : used_) known = known || u == it.key();
      if (known) continue;
      std::string best;
      size_t best_d = 1000;
      for (const auto& u : used_) {
        const size_t d = edit_distance(u, it.key());
        if (d < best_d) best_d = d, best = u;
      }
      throw Error(origin_ + ": unknown key '" + name(it.key()) + "'" +
                  (best_d <= 3 ? " (did you mean '" + name(best) + "'?)" : std::string()));
    }
  }

 private:
  const json& j_;
  std::string origin_, path_;
  std::vector<std::string> used_;
};

uint64_t parse_fingerprint(const std::string& s, const std::string& origin) {
  char* end = nullptr;
  const unsigned long long v = std::strtoull(s.c_str(), &end, 0);
  if (s.empty() || end == nullptr || *end != '\0') {
    throw Error(origin + ": encoder.fingerprint: expected a decimal or 0x-hex 64-bit number as a string, got \"" + s +
                "\"");
  }
  return v;
}

}  // namespace

// Longer than 80 lines: the checkpoint schema, field by field in the order
// of docs/POLICY_CHECKPOINT.md, each with its check and error.
PolicyConfig PolicyConfig::parse(const std::string& text, const std::string& origin) {
  const json j = pp::json::parse(text, origin);
  PolicyConfig c;
  Obj top(j, origin, "");
  const std::string fmt = top.string("format");
  if (fmt != "patch_policy") top.fail_key("format", "\"patch_policy\"", j["format"]);
  top.integer("format_version", 1, 1);
  const std::string none;
  c.policy_id = top.string("policy_id");
  if (c.policy_id.empty() || c.policy_id.size() > 63) top.fail_key("policy_id", "1 to 63 characters", j["policy_id"]);
  c.random_weights = top.boolean_or("pp_random_weights", false);
  {
    Obj e = top.child("encoder", true);
    c.encoder_id = e.string("id");
    const std::string zero = "0";
    c.encoder_fingerprint = parse_fingerprint(e.string("fingerprint", &zero), origin);
    e.finish();
  }
  {
    Obj o = top.child("observation", true);
    c.obs.frames = o.integer("frames", 1, 256);
    c.obs.views = o.integer_or("views", 1, 1, 8);
    c.obs.tokens = o.choice("tokens", ObsTokens::kPatches,
                            {{"patches", ObsTokens::kPatches}, {"cls", ObsTokens::kCls}, {"pooled", ObsTokens::kPooled}});
    const bool patches = c.obs.tokens == ObsTokens::kPatches;
    c.obs.grid_h = patches ? o.integer("grid_h", 1, 1024) : o.integer_or("grid_h", 1, 1, 1024);
    c.obs.grid_w = patches ? o.integer("grid_w", 1, 1024) : o.integer_or("grid_w", 1, 1, 1024);
    c.obs.token_dim = o.integer("token_dim", 1, 1 << 16);
    c.obs.goal = o.choice("goal", GoalKind::kNone,
                          {{"none", GoalKind::kNone}, {"image", GoalKind::kImage}, {"vector", GoalKind::kVector}});
    c.obs.goal_dim = o.integer_or("goal_dim", 0, 0, 1 << 16);
    if (c.obs.goal == GoalKind::kVector && c.obs.goal_dim == 0) {
      o.fail_key("goal_dim", "a positive integer for a vector goal", j["observation"].value("goal_dim", json(0)));
    }
    c.obs.proprio_dim = o.integer_or("proprio_dim", 0, 0, 1024);
    {
      Obj k = o.child("compress", false);
      auto& cp = c.obs.compress;
      cp.kind = k.choice("type", CompressKind::kNone,
                         {{"none", CompressKind::kNone}, {"avg_pool", CompressKind::kAvgPool}, {"conv", CompressKind::kConv}});
      if (cp.kind != CompressKind::kNone && !patches) {
        k.fail_key("type", "\"none\" for tokens \"" + std::string(to_string(c.obs.tokens)) + "\" (compression pools patch grids)",
                   j["observation"]["compress"]["type"]);
      }
      if (cp.kind == CompressKind::kAvgPool) {
        cp.out_h = k.integer("grid_h", 1, c.obs.grid_h);
        cp.out_w = k.integer("grid_w", 1, c.obs.grid_w);
      } else if (cp.kind == CompressKind::kConv) {
        cp.kernel = k.integer("kernel", 1, std::min(c.obs.grid_h, c.obs.grid_w));
        cp.stride = k.integer_or("stride", cp.kernel, 1, 1024);
        cp.channels = k.integer("channels", 1, 1 << 16);
        cp.gelu = k.choice("activation", false, {{"none", false}, {"gelu", true}});
      }
      k.finish();
    }
    o.finish();
  }
  {
    Obj a = top.child("action", true);
    c.action.dim = a.integer("dim", 1, 64);
    c.action.chunk = a.integer("chunk", 1, 1024);
    c.action.dt_s = a.number_or("dt", 0.1, 1e-4, 10.0);
    c.action.space = a.choice("space", ActionSpaceKind::kEeDeltaPose,
                              {{"ee_delta_pose", ActionSpaceKind::kEeDeltaPose},
                               {"ee_absolute_pose", ActionSpaceKind::kEeAbsolutePose},
                               {"joint_position", ActionSpaceKind::kJointPosition},
                               {"joint_velocity", ActionSpaceKind::kJointVelocity}});
    c.action.scale = a.floats_or("scale", static_cast<size_t>(c.action.dim), 1.0f, true);
    c.action.offset = a.floats_or("offset", static_cast<size_t>(c.action.dim), 0.0f, false);
    a.finish();
  }
  {
    Obj t = top.child("trunk", true);
    c.trunk.d_model = t.integer("d_model", 1, 1 << 16);
    c.trunk.layers = t.integer("layers", 0, 256);
    c.trunk.heads = t.integer("heads", 1, 256);
    if (c.trunk.d_model % c.trunk.heads != 0) {
      t.fail_key("heads", "a divisor of d_model " + std::to_string(c.trunk.d_model), j["trunk"]["heads"]);
    }
    c.trunk.mlp_hidden = t.integer_or("mlp_hidden", 4 * c.trunk.d_model, 1, 1 << 18);
    c.trunk.activation = t.choice("activation", engine::Activation::kGeluTanh,
                                  {{"gelu_tanh", engine::Activation::kGeluTanh}, {"gelu", engine::Activation::kGeluExact}});
    c.trunk.eps = t.number_or("eps", 1e-5, 1e-12, 1e-1);
    c.trunk.mask = t.choice("mask", TrunkMask::kBlockCausal,
                            {{"block_causal", TrunkMask::kBlockCausal},
                             {"full", TrunkMask::kFull},
                             {"token_causal", TrunkMask::kTokenCausal}});
    const int64_t seq = c.obs.frames * c.obs.trunk_tokens_per_frame();
    c.trunk.max_positions = t.integer_or("max_positions", seq, 1, 1 << 20);
    if (c.trunk.max_positions < seq) {
      t.fail_key("max_positions", "at least frames x tokens per frame = " + std::to_string(seq),
                 j["trunk"]["max_positions"]);
    }
    c.trunk.final_norm = t.boolean_or("final_norm", true);
    c.trunk.output_dim = t.integer_or("output_dim", 0, 0, 1 << 16);
    t.finish();
  }
  {
    Obj h = top.child("head", true);
    const std::string type = h.string("type");
    if (type == "vqbet") {
      c.head = HeadKind::kVqBet;
      auto& v = c.vqbet;
      v.groups = h.integer("groups", 1, 64);
      v.codes = h.integer("codes", 1, 1 << 16);
      v.latent = h.integer("latent", 1, 1 << 16);
      v.act_scale = h.number_or("act_scale", 1.0, -1e6, 1e6);
      v.sequential_select = h.boolean_or("sequential_select", false);
      if (v.sequential_select && v.groups != 2) {
        h.fail_key("groups", "2 with sequential_select (as VQ-BeT)", j["head"]["groups"]);
      }
      v.bin_hidden = h.ints_or("bin_hidden", v.bin_hidden);
      v.bin1_hidden = h.ints_or("bin1_hidden", v.bin1_hidden);
      v.bin2_hidden = h.ints_or("bin2_hidden", v.bin2_hidden);
      v.offset_hidden = h.ints_or("offset_hidden", v.offset_hidden);
      v.decoder_hidden = h.ints_or("decoder_hidden", v.decoder_hidden);
    } else if (type == "diffusion") {
      c.head = HeadKind::kDiffusion;
      auto& d = c.diffusion;
      d.d_model = h.integer("d_model", 2, 1 << 16);
      if (d.d_model % 2 != 0) h.fail_key("d_model", "an even number (sinusoidal time embedding)", j["head"]["d_model"]);
      d.layers = h.integer("layers", 1, 256);
      d.heads = h.integer("heads", 1, 256);
      if (d.d_model % d.heads != 0) {
        h.fail_key("heads", "a divisor of d_model " + std::to_string(d.d_model), j["head"]["heads"]);
      }
      d.mlp_hidden = h.integer_or("mlp_hidden", 4 * d.d_model, 1, 1 << 18);
      d.horizon = h.integer("horizon", 1, 1024);
      d.action_start = h.integer_or("action_start", c.obs.frames - 1, 0, 1024);
      if (d.action_start + c.action.chunk > d.horizon) {
        h.fail_key("horizon", "at least action_start " + std::to_string(d.action_start) + " + action.chunk " +
                                  std::to_string(c.action.chunk),
                   j["head"]["horizon"]);
      }
      d.causal_attn = h.boolean_or("causal_attn", true);
      d.cond_mlp = h.choice("cond_encoder", true, {{"mlp", true}, {"none", false}});
      d.cond_obs_emb = h.boolean_or("cond_obs_emb", c.trunk.out_dim() != d.d_model);
      if (!d.cond_obs_emb && c.trunk.out_dim() != d.d_model) {
        h.fail_key("cond_obs_emb", "true when the trunk's output width " + std::to_string(c.trunk.out_dim()) +
                                       " differs from d_model " + std::to_string(d.d_model),
                   j["head"]["cond_obs_emb"]);
      }
      d.train_steps = h.integer_or("train_steps", 100, 1, 100000);
      const std::string beta = "squaredcos_cap_v2", eps = "epsilon";
      if (h.string("beta_schedule", &beta) != beta) h.fail_key("beta_schedule", "\"squaredcos_cap_v2\"", j["head"]["beta_schedule"]);
      if (h.string("prediction", &eps) != eps) h.fail_key("prediction", "\"epsilon\"", j["head"]["prediction"]);
      d.clip_sample = h.boolean_or("clip_sample", true);
      d.scheduler = h.choice("scheduler", SchedulerKind::kDdim, {{"ddim", SchedulerKind::kDdim}, {"ddpm", SchedulerKind::kDdpm}});
      d.inference_steps = h.integer_or("inference_steps", d.scheduler == SchedulerKind::kDdpm ? d.train_steps : 10, 1,
                                       d.train_steps);
      d.eps = h.number_or("eps", 1e-5, 1e-12, 1e-1);
    } else {
      h.fail_key("type", "\"vqbet\" or \"diffusion\"", j["head"]["type"]);
    }
    h.finish();
  }
  top.finish();
  return c;
}

PolicyConfig PolicyConfig::load(const std::string& dir) {
  const std::string path = dir + "/config.json";
  std::ifstream f(path);
  if (!f) throw Error(path + ": cannot open (a policy checkpoint folder holds config.json and model.safetensors)");
  std::stringstream ss;
  ss << f.rdbuf();
  return parse(ss.str(), path);
}

std::string PolicyConfig::to_json() const {
  json j;
  j["format"] = "patch_policy";
  j["format_version"] = 1;
  j["policy_id"] = policy_id;
  if (random_weights) j["pp_random_weights"] = true;
  char fp[32];
  std::snprintf(fp, sizeof fp, "0x%016" PRIx64, encoder_fingerprint);
  j["encoder"] = {{"id", encoder_id}, {"fingerprint", fp}};
  j["observation"] = {{"frames", obs.frames},     {"views", obs.views},         {"tokens", to_string(obs.tokens)},
                      {"grid_h", obs.grid_h},     {"grid_w", obs.grid_w},       {"token_dim", obs.token_dim},
                      {"goal", to_string(obs.goal)}, {"goal_dim", obs.goal_dim}, {"proprio_dim", obs.proprio_dim}};
  if (obs.compress.kind == CompressKind::kAvgPool) {
    j["observation"]["compress"] = {{"type", "avg_pool"}, {"grid_h", obs.compress.out_h}, {"grid_w", obs.compress.out_w}};
  } else if (obs.compress.kind == CompressKind::kConv) {
    j["observation"]["compress"] = {{"type", "conv"},
                                    {"kernel", obs.compress.kernel},
                                    {"stride", obs.compress.stride},
                                    {"channels", obs.compress.channels},
                                    {"activation", obs.compress.gelu ? "gelu" : "none"}};
  }
  j["action"] = {{"dim", action.dim},   {"chunk", action.chunk},   {"dt", action.dt_s},
                 {"space", to_string(action.space)}, {"scale", action.scale}, {"offset", action.offset}};
  j["trunk"] = {{"d_model", trunk.d_model},
                {"layers", trunk.layers},
                {"heads", trunk.heads},
                {"mlp_hidden", trunk.mlp_hidden},
                {"activation", trunk.activation == engine::Activation::kGeluExact ? "gelu" : "gelu_tanh"},
                {"eps", trunk.eps},
                {"mask", to_string(trunk.mask)},
                {"max_positions", trunk.max_positions},
                {"final_norm", trunk.final_norm},
                {"output_dim", trunk.output_dim}};
  if (head == HeadKind::kVqBet) {
    const auto& v = vqbet;
    j["head"] = {{"type", "vqbet"},           {"groups", v.groups},         {"codes", v.codes},
                 {"latent", v.latent},        {"act_scale", v.act_scale},   {"sequential_select", v.sequential_select},
                 {"bin_hidden", v.bin_hidden}, {"bin1_hidden", v.bin1_hidden}, {"bin2_hidden", v.bin2_hidden},
                 {"offset_hidden", v.offset_hidden}, {"decoder_hidden", v.decoder_hidden}};
  } else {
    const auto& d = diffusion;
    j["head"] = {{"type", "diffusion"},
                 {"d_model", d.d_model},
                 {"layers", d.layers},
                 {"heads", d.heads},
                 {"mlp_hidden", d.mlp_hidden},
                 {"horizon", d.horizon},
                 {"action_start", d.action_start},
                 {"causal_attn", d.causal_attn},
                 {"cond_encoder", d.cond_mlp ? "mlp" : "none"},
                 {"cond_obs_emb", d.cond_obs_emb},
                 {"train_steps", d.train_steps},
                 {"beta_schedule", "squaredcos_cap_v2"},
                 {"prediction", "epsilon"},
                 {"clip_sample", d.clip_sample},
                 {"scheduler", to_string(d.scheduler)},
                 {"inference_steps", d.inference_steps},
                 {"eps", d.eps}};
  }
  return j.dump(2) + "\n";
}

namespace {
void linear_keys(std::vector<std::pair<std::string, engine::Shape>>& out, const std::string& name, int64_t in,
                 int64_t outw, bool bias = true) {
  out.push_back({name + ".weight", {outw, in}});
  if (bias) out.push_back({name + ".bias", {outw}});
}
void norm_keys(std::vector<std::pair<std::string, engine::Shape>>& out, const std::string& name, int64_t d) {
  out.push_back({name + ".weight", {d}});
  out.push_back({name + ".bias", {d}});
}
void mlp_keys(std::vector<std::pair<std::string, engine::Shape>>& out, const std::string& name, int64_t in,
              const std::vector<int64_t>& hidden, int64_t outw) {
  int64_t prev = in;
  size_t i = 0;
  for (; i < hidden.size(); ++i) {
    linear_keys(out, name + "." + std::to_string(i), prev, hidden[i]);
    prev = hidden[i];
  }
  linear_keys(out, name + "." + std::to_string(i), prev, outw);
}
}  // namespace

std::vector<std::pair<std::string, engine::Shape>> PolicyConfig::tensors() const {
  std::vector<std::pair<std::string, engine::Shape>> t;
  const int64_t E = trunk.d_model;
  if (obs.compress.kind == CompressKind::kConv) {
    const int64_t k = obs.compress.kernel;
    t.push_back({std::string(keys::kCompressConv) + ".weight", {obs.compress.channels, obs.token_dim, k, k}});
    t.push_back({std::string(keys::kCompressConv) + ".bias", {obs.compress.channels}});
  }
  linear_keys(t, keys::kTrunkInput, obs.input_dim(), E);
  t.push_back({keys::kTrunkPos, {trunk.max_positions, E}});
  for (int64_t l = 0; l < trunk.layers; ++l) {
    const std::string p = keys::trunk_block(l);
    norm_keys(t, p + keys::kLn1, E);
    linear_keys(t, p + keys::kAttnQkv, E, 3 * E);
    linear_keys(t, p + keys::kAttnProj, E, E);
    norm_keys(t, p + keys::kLn2, E);
    linear_keys(t, p + keys::kMlpFc, E, trunk.mlp_hidden);
    linear_keys(t, p + keys::kMlpProj, trunk.mlp_hidden, E);
  }
  if (trunk.final_norm) norm_keys(t, keys::kTrunkLnF, E);
  if (trunk.output_dim > 0) linear_keys(t, keys::kTrunkLmHead, E, trunk.output_dim, false);
  const int64_t R = trunk.out_dim();
  if (head == HeadKind::kVqBet) {
    const auto& v = vqbet;
    if (v.sequential_select) {
      mlp_keys(t, keys::kBin1, R, v.bin1_hidden, v.codes);
      mlp_keys(t, keys::kBin2, R + v.codes, v.bin2_hidden, v.codes);
    } else {
      mlp_keys(t, keys::kBin, R, v.bin_hidden, v.groups * v.codes);
    }
    mlp_keys(t, keys::kOffset, R, v.offset_hidden, v.groups * v.codes * action.chunk * action.dim);
    t.push_back({keys::kCodebooks, {v.groups, v.codes, v.latent}});
    mlp_keys(t, keys::kDecoder, v.latent, v.decoder_hidden, action.chunk * action.dim);
  } else {
    const auto& d = diffusion;
    const int64_t D = d.d_model;
    linear_keys(t, keys::kInputEmb, action.dim, D);
    t.push_back({keys::kPosEmb, {d.horizon, D}});
    t.push_back({keys::kTimePosEmb, {D}});
    if (d.cond_obs_emb) linear_keys(t, keys::kCondObsEmb, R, D);
    if (d.cond_mlp) {
      linear_keys(t, keys::kCondEncoder0, D, 4 * D);
      linear_keys(t, keys::kCondEncoder1, 4 * D, D);
    }
    for (int64_t l = 0; l < d.layers; ++l) {
      const std::string p = keys::denoiser_layer(l);
      norm_keys(t, p + keys::kNorm1, D);
      linear_keys(t, p + keys::kSelfQkv, D, 3 * D);
      linear_keys(t, p + keys::kSelfOut, D, D);
      norm_keys(t, p + keys::kNorm2, D);
      linear_keys(t, p + keys::kCrossQ, D, D);
      linear_keys(t, p + keys::kCrossKv, D, 2 * D);
      linear_keys(t, p + keys::kCrossOut, D, D);
      norm_keys(t, p + keys::kNorm3, D);
      linear_keys(t, p + keys::kFf1, D, d.mlp_hidden);
      linear_keys(t, p + keys::kFf2, d.mlp_hidden, D);
    }
    norm_keys(t, keys::kHeadLnF, D);
    linear_keys(t, keys::kHeadOut, D, action.dim);
  }
  return t;
}

namespace {
PolicyConfig paper_base(const std::string& id, int64_t frames, int64_t views, int64_t d, int64_t layers, int64_t heads) {
  PolicyConfig c;
  c.policy_id = id;
  c.encoder_id = "dinov2-small";
  c.random_weights = true;
  c.obs.frames = frames;
  c.obs.views = views;
  c.obs.grid_h = c.obs.grid_w = 16;
  c.obs.token_dim = 384;
  c.trunk.d_model = d;
  c.trunk.layers = layers;
  c.trunk.heads = heads;
  c.trunk.mlp_hidden = 4 * d;
  c.trunk.max_positions = frames * c.obs.tokens_per_frame();
  return c;
}
}  // namespace

PolicyConfig vqbet_real_robot_config() {
  PolicyConfig c = paper_base("vqbet-real-robot", 2, 2, 384, 8, 8);
  c.obs.proprio_dim = 8;
  c.action = {7, 10, 0.1, ActionSpaceKind::kEeDeltaPose, std::vector<float>(7, 1.0f), std::vector<float>(7, 0.0f)};
  c.vqbet.groups = 2;
  c.vqbet.codes = 16;
  c.vqbet.latent = 512;
  return c;
}

PolicyConfig vqbet_pusht_config() {
  PolicyConfig c = paper_base("vqbet-pusht", 5, 1, 512, 8, 8);
  c.action = {2, 5, 0.1, ActionSpaceKind::kEeDeltaPose, std::vector<float>(2, 1.0f), std::vector<float>(2, 0.0f)};
  return c;
}

PolicyConfig diffusion_pusht_config() {
  PolicyConfig c = paper_base("diffusion-pusht", 2, 1, 256, 8, 4);
  c.action = {2, 8, 0.1, ActionSpaceKind::kEeDeltaPose, std::vector<float>(2, 1.0f), std::vector<float>(2, 0.0f)};
  c.head = HeadKind::kDiffusion;
  auto& d = c.diffusion;
  d.d_model = 256;
  d.layers = 8;
  d.heads = 4;
  d.mlp_hidden = 1024;
  d.horizon = 16;
  d.action_start = 1;
  d.cond_obs_emb = false;
  d.cond_mlp = true;
  d.scheduler = SchedulerKind::kDdim;
  d.inference_steps = 10;
  return c;
}

}  // namespace pp::models
