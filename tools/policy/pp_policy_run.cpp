// pp_policy_run: one policy inference from a safetensors file, for parity
// checks against the PyTorch reference and the official implementations.
//
//   pp_policy_run --checkpoint DIR --in IN.safetensors --out OUT.safetensors
//                 [--seed N] [--argmax] [--temperature T] [--steps N]
//                 [--scheduler ddpm|ddim] [--threads N]
//
// IN holds `features` [T, P, D] (T <= the checkpoint's frames; a short window
// is padded by repeating the first frame), plus `goal` ([P, D] image or [G]
// vector) and `proprio` [T, proprio_dim] when the checkpoint needs them,
// and optionally `codes` [groups] (VQ-BeT: use these codes) or `noise`
// [1 + steps, horizon, action_dim] (Diffusion: initial sample, then one draw
// per step). OUT gets `actions` [chunk, action_dim] for the newest frame, and
// for VQ-BeT `code_logits` [groups, codes] (F32) and `codes` [groups] (I64).

#include <cstdio>
#include <string>
#include <vector>

#include "pp/engine/backend.hpp"
#include "pp/engine/safetensors.hpp"
#include "pp/models/policy.hpp"
#include "pp/util/args.hpp"
#include "pp/util/error.hpp"

namespace {

using pp::engine::Shape;
using pp::engine::to_string;

pp::engine::Tensor read_shaped(const pp::engine::SafeTensorsFile& f, const std::string& name, const Shape& expected,
                               const std::string& what) {
  const Shape& got = f.info(name).shape;
  if (got != expected) {
    throw pp::Error(f.path() + ": tensor " + name + ": expected shape " + to_string(expected) + " (" + what +
                    "), got " + to_string(got));
  }
  return f.read(name);
}

}  // namespace

int main(int argc, char** argv) {
  try {
    pp::Args args(argc, argv, {"checkpoint", "in", "out", "seed", "temperature", "steps", "scheduler", "threads"},
                  {"argmax", "help"});
    if (args.has("help") || !args.has("checkpoint") || !args.has("in") || !args.has("out")) {
      std::printf(
          "usage: pp_policy_run --checkpoint DIR --in IN.safetensors --out OUT.safetensors [--seed N] [--argmax]\n"
          "                     [--temperature T] [--steps N] [--scheduler ddpm|ddim] [--threads N]\n");
      return args.has("help") ? 0 : 2;
    }
    auto backend = pp::engine::make_cpu_backend(static_cast<int>(args.get_int("threads", 0)));
    pp::models::Policy policy(args.get("checkpoint"), *backend, static_cast<uint64_t>(args.get_int("seed", 0)));
    const auto& c = policy.config();
    pp::engine::SafeTensorsFile in(args.get("in"));
    if (!in.has("features")) throw pp::Error(in.path() + ": missing tensor 'features' [T, P, D]");
    const Shape fs = in.info("features").shape;
    const int64_t P = c.obs.tokens_per_frame();
    if (fs.size() != 3 || fs[1] != P || fs[2] != c.obs.token_dim || fs[0] < 1 || fs[0] > c.obs.frames) {
      throw pp::Error(in.path() + ": tensor features: expected shape [1.." + std::to_string(c.obs.frames) + ", " +
                      std::to_string(P) + ", " + std::to_string(c.obs.token_dim) + "], got " + to_string(fs));
    }
    const int64_t T = fs[0];
    pp::engine::Tensor features = in.read("features"), goal, proprio, noise;
    pp::models::PolicyInput pin;
    pin.features = features.data();
    pin.frames = T;
    if (c.obs.goal == pp::models::GoalKind::kImage) {
      if (!in.has("goal")) throw pp::Error(in.path() + ": missing tensor 'goal' (image goal features [P, D])");
      goal = read_shaped(in, "goal", {P, c.obs.token_dim}, "image goal features");
      pin.goal = goal.data();
    } else if (c.obs.goal == pp::models::GoalKind::kVector) {
      if (!in.has("goal")) throw pp::Error(in.path() + ": missing tensor 'goal' (vector goal [goal_dim])");
      goal = read_shaped(in, "goal", {c.obs.goal_dim}, "vector goal");
      pin.goal = goal.data();
    }
    if (c.obs.proprio_dim > 0) {
      if (!in.has("proprio")) throw pp::Error(in.path() + ": missing tensor 'proprio' [T, proprio_dim]");
      proprio = read_shaped(in, "proprio", {T, c.obs.proprio_dim}, "proprioception per frame");
      pin.proprio = proprio.data();
    }
    pp::models::SampleOptions opt;
    opt.argmax = args.has("argmax");
    opt.temperature = args.get_double("temperature", 1.0);
    opt.steps = args.get_int("steps", 0);
    if (args.has("scheduler")) {
      const std::string s = args.get("scheduler");
      if (s != "ddpm" && s != "ddim") throw pp::ConfigError("--scheduler: expected ddpm or ddim, got " + s);
      opt.scheduler = static_cast<int>(s == "ddpm" ? pp::models::SchedulerKind::kDdpm : pp::models::SchedulerKind::kDdim);
    }
    std::vector<int64_t> codes;
    if (c.head == pp::models::HeadKind::kVqBet && in.has("codes")) {
      Shape cs;
      codes = in.read_int("codes", &cs);
      if (cs != Shape{c.vqbet.groups}) {
        throw pp::Error(in.path() + ": tensor codes: expected shape [" + std::to_string(c.vqbet.groups) + "], got " +
                        to_string(cs));
      }
      pin.codes = codes.data();
    }
    if (c.head == pp::models::HeadKind::kDiffusion && in.has("noise")) {
      const int64_t steps = opt.steps > 0 ? opt.steps : c.diffusion.inference_steps;
      noise = read_shaped(in, "noise", {1 + steps, c.diffusion.horizon, c.action.dim},
                          "initial sample, then one draw per denoising step");
      pin.noise = noise.data();
    }
    const pp::models::PolicyOutput out = policy.run(pin, opt);
    std::vector<pp::engine::RawTensor> w;
    w.push_back({"actions", pp::engine::DType::kF32, {out.chunk, out.dim}, out.actions});
    if (out.codes != nullptr) {
      w.push_back({"code_logits", pp::engine::DType::kF32, {out.groups, out.codes_per_group}, out.code_logits});
      w.push_back({"codes", pp::engine::DType::kI64, {out.groups}, out.codes});
    }
    pp::engine::write_safetensors(args.get("out"), w,
                                  {{"policy_id", c.policy_id}, {"checkpoint", args.get("checkpoint")}});
    return 0;
  } catch (const pp::Error& e) {
    std::fprintf(stderr, "pp_policy_run: %s\n", e.what());
    return 2;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "pp_policy_run: unexpected error: %s\n", e.what());
    return 3;
  }
}
