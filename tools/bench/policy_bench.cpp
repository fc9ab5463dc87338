// pp_bench_policy: policy inference latency on the CPU backend, for the
// paper's configurations (random weights in their exact shapes).
//
//   pp_bench_policy [--iters 10] [--warmup 2] [--threads 1,2] [--backend cpu|cuda] [--precision fp32|bf16|...]
//                   [--configs vqbet-real-robot,vqbet-pusht,dp-pusht-ddim10,dp-pusht-ddpm100]
//                   [--keep DIR]   (writes the checkpoints there, for tools/torch_policy_baseline.py)
//                   [--graphs 0|1]
//
// Prints median and p90 latency of one inference (trunk + head, all
// denoising steps for diffusion), the FLOPs as executed (masked attention
// blocks and unneeded last-layer rows skipped), the FLOPs of the dense
// computation, and GFLOPS = executed FLOPs / median time. With --backend
// cuda the time is host to host (features in, actions out) on one stream.
// --graphs 1 (default): the device regions run as recorded CUDA graphs
// (Policy::set_graphs; no effect on the CPU), 0 eagerly; the "graphs"
// column says how many were used (0: eager).

#include <unistd.h>

#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "../common/list_arg.hpp"
#include "pp/engine/backend.hpp"
#include "pp/engine/graph_cache.hpp"
#include "pp/models/policy.hpp"
#include "pp/util/args.hpp"
#include "pp/util/error.hpp"
#include "pp/util/time.hpp"

namespace {

struct Case {
  std::string name;
  pp::models::PolicyConfig cfg;
  pp::models::SampleOptions opt;
};

std::vector<Case> all_cases() {
  std::vector<Case> c;
  pp::models::SampleOptions argmax;
  argmax.argmax = true;
  c.push_back({"vqbet-real-robot", pp::models::vqbet_real_robot_config(), argmax});
  c.push_back({"vqbet-pusht", pp::models::vqbet_pusht_config(), argmax});
  pp::models::SampleOptions ddim;
  ddim.steps = 10;
  ddim.scheduler = static_cast<int>(pp::models::SchedulerKind::kDdim);
  c.push_back({"dp-pusht-ddim10", pp::models::diffusion_pusht_config(), ddim});
  pp::models::SampleOptions ddpm;
  ddpm.steps = 100;
  ddpm.scheduler = static_cast<int>(pp::models::SchedulerKind::kDdpm);
  c.push_back({"dp-pusht-ddpm100", pp::models::diffusion_pusht_config(), ddpm});
  return c;
}

}  // namespace

int main(int argc, char** argv) {
  try {
    pp::Args args(argc, argv, {"iters", "warmup", "threads", "configs", "keep", "backend", "precision", "device", "graphs"}, {});
    const std::string kind = args.get("backend", "cpu"), precision = args.get("precision", "fp32");
    const int iters = static_cast<int>(args.get_int("iters", 10));
    const int warmup = static_cast<int>(args.get_int("warmup", 2));
    const auto wanted = pp::tools::split_list(args.get("configs", "vqbet-real-robot,vqbet-pusht,dp-pusht-ddim10,dp-pusht-ddpm100"));
    const auto threads = pp::tools::split_list(kind == "cuda" ? "1" : args.get("threads", "1,2"));
    const long long graphs = args.get_int("graphs", 1);
    if (graphs != 0 && graphs != 1) throw pp::ConfigError("--graphs: expected 0 or 1, got " + std::to_string(graphs));
    std::printf("backend %s, %s products, graphs %s\n", kind.c_str(), precision.c_str(), graphs != 0 ? "on" : "off");
    const std::string root = args.has("keep") ? args.get("keep")
                                              : std::filesystem::temp_directory_path().string() + "/pp-bench-policy-" +
                                                    std::to_string(getpid());
    std::printf("%-18s %7s %6s %10s %10s %9s %9s %8s %6s\n", "config", "tokens", "thr", "median ms", "p90 ms",
                "GFLOP", "dense", "GFLOPS", "graphs");
    for (const auto& name : wanted) {
      const auto cases = all_cases();
      auto it = std::find_if(cases.begin(), cases.end(), [&](const Case& c) { return c.name == name; });
      if (it == cases.end()) throw pp::ConfigError("--configs: unknown config '" + name + "'");
      const Case& c = *it;
      // DDIM and DDPM share the diffusion checkpoint.
      const std::string dir = root + "/" + (c.cfg.head == pp::models::HeadKind::kDiffusion ? "dp-pusht" : c.name);
      if (!std::filesystem::exists(dir + "/model.safetensors")) pp::models::write_random_policy(dir, c.cfg, 11);
      for (const auto& t : threads) {
        auto backend = pp::engine::make_backend(kind, static_cast<int>(args.get_int("device", 0)), std::stoi(t),
                                                precision, "--");
        pp::models::Policy policy(dir, *backend, 1);
        policy.set_graphs(graphs != 0);
        const auto& pc = policy.config();
        const int64_t P = pc.obs.tokens_per_frame(), T = pc.obs.frames;
        std::vector<float> feats(static_cast<size_t>(T * P * pc.obs.token_dim)), prop(static_cast<size_t>(T * 8));
        std::mt19937 rng(3);
        std::normal_distribution<float> nd(0.0f, 1.0f);
        for (auto& v : feats) v = nd(rng);
        for (auto& v : prop) v = nd(rng);
        pp::models::PolicyInput in;
        in.features = feats.data();
        in.frames = T;
        in.proprio = pc.obs.proprio_dim > 0 ? prop.data() : nullptr;
        for (int i = 0; i < warmup; ++i) policy.run(in, c.opt);
        std::vector<double> ms;
        for (int i = 0; i < iters; ++i) {
          const int64_t t0 = pp::mono_ns();
          policy.run(in, c.opt);
          ms.push_back(static_cast<double>(pp::mono_ns() - t0) / 1e6);
        }
        std::sort(ms.begin(), ms.end());
        const double med = ms[ms.size() / 2], p90 = ms[std::min(ms.size() - 1, ms.size() * 9 / 10)];
        const double gf = policy.last_run_flops() / 1e9, dense = policy.dense_flops(c.opt) / 1e9;
        std::printf("%-18s %7lld %6s %10.3f %10.3f %9.2f %9.2f %8.0f %6lld\n", c.name.c_str(),
                    static_cast<long long>(T * P), t.c_str(), med, p90, gf, dense, gf / (med / 1e3),
                    static_cast<long long>(policy.graphs().graphs()));
        if (!backend->kernel_info().empty()) std::printf("  (products: %s)\n", backend->kernel_info().c_str());
        if (graphs != 0 && !policy.graphs().active() && policy.graphs().reason() != "the backend has no graphs") {
          std::printf("  (graphs not used: %s)\n", policy.graphs().reason().c_str());
        }
        std::fflush(stdout);
      }
    }
    if (!args.has("keep")) std::filesystem::remove_all(root);
    return 0;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "pp_bench_policy: %s\n", e.what());
    return 2;
  }
}
