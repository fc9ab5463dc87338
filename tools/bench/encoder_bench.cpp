// pp_bench_encoder: DINOv2-family forward latency on the CPU backend.
//
//   pp_bench_encoder [--iters 20] [--warmup 3] [--models vits,vitl]
//
// ViT-S/14 at 224 (random weights in dinov2-small's exact shapes) at batch
// 1 and 2 with 1 and 2 threads, and ViT-L/14 with WebSSL's shapes (SwiGLU)
// at batch 1. Prints median and p90 per configuration and the achieved
// GFLOPS (2 * MACs of the GEMMs and attention / median time).

#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <random>
#include <unistd.h>
#include <string>
#include <vector>

#include "pp/engine/backend.hpp"
#include "pp/models/dinov2.hpp"
#include "pp/util/args.hpp"
#include "pp/util/error.hpp"
#include "pp/util/time.hpp"

namespace {

double vit_gflop(const pp::models::Dinov2Config& c, int64_t batch, int64_t tokens) {
  const double D = static_cast<double>(c.hidden), T = static_cast<double>(tokens), H = static_cast<double>(c.mlp_hidden);
  const double patches = T - 1 - static_cast<double>(c.registers);
  const double mlp = c.swiglu ? (D * 2 * H + H * D) : (D * H + H * D);
  const double per_layer = T * (3 * D * D + D * D + mlp) + 2 * T * T * D;  // MACs
  const double embed = patches * D * 3 * static_cast<double>(c.patch * c.patch);
  return 2.0 * static_cast<double>(batch) * (per_layer * static_cast<double>(c.layers) + embed) / 1e9;
}

}  // namespace

int main(int argc, char** argv) {
  try {
    pp::Args args(argc, argv, {"iters", "warmup", "models"}, {});
    const int iters = static_cast<int>(args.get_int("iters", 20));
    const int warmup = static_cast<int>(args.get_int("warmup", 3));
    const std::string models = args.get("models", "vits,vitl");
    const std::string tmp = std::filesystem::temp_directory_path() / ("pp-bench-encoder-" + std::to_string(getpid()));
    struct Case {
      std::string name;
      pp::models::Dinov2Config cfg;
      int64_t batch;
      int threads;
    };
    std::vector<Case> cases;
    if (models.find("vits") != std::string::npos) {
      for (int64_t b : {1, 2})
        for (int t : {1, 2}) cases.push_back({"ViT-S/14 (dinov2-small)", pp::models::dinov2_small_config(), b, t});
    }
    if (models.find("vitl") != std::string::npos) {
      for (int t : {1, 2}) cases.push_back({"ViT-L/14 (WebSSL, SwiGLU)", pp::models::webssl_large_config(), 1, t});
    }
    std::printf("%-26s %5s %7s %10s %10s %8s\n", "model @224", "batch", "threads", "median ms", "p90 ms", "GFLOPS");
    for (const auto& c : cases) {
      const std::string dir = tmp + "/" + (c.cfg.hidden == 384 ? "vits" : "vitl");
      if (!std::filesystem::exists(dir + "/model.safetensors")) pp::models::write_random_dinov2(dir, c.cfg, 7);
      auto backend = pp::engine::make_cpu_backend(c.threads);
      pp::models::Dinov2Options opt;
      opt.max_batch = c.batch;
      pp::models::Dinov2 model(dir, opt, *backend);
      std::vector<float> px(static_cast<size_t>(c.batch * 3 * 224 * 224));
      std::mt19937 rng(1);
      std::normal_distribution<float> nd(0.0f, 1.0f);
      for (auto& v : px) v = nd(rng);
      for (int i = 0; i < warmup; ++i) model.forward(px.data(), c.batch, 224, 224);
      std::vector<double> ms;
      for (int i = 0; i < iters; ++i) {
        const int64_t t0 = pp::mono_ns();
        model.forward(px.data(), c.batch, 224, 224);
        ms.push_back(static_cast<double>(pp::mono_ns() - t0) / 1e6);
      }
      std::sort(ms.begin(), ms.end());
      const double med = ms[ms.size() / 2], p90 = ms[std::min(ms.size() - 1, ms.size() * 9 / 10)];
      const int64_t tokens = 1 + c.cfg.registers + 16 * 16;
      std::printf("%-26s %5lld %7d %10.1f %10.1f %8.0f\n", c.name.c_str(), static_cast<long long>(c.batch), c.threads,
                  med, p90, vit_gflop(model.config(), c.batch, tokens) / (med / 1e3));
      std::fflush(stdout);
    }
    std::filesystem::remove_all(tmp);
    return 0;
  } catch (const pp::Error& e) {
    std::fprintf(stderr, "pp_bench_encoder: %s\n", e.what());
    return 2;
  }
}
