// pp_bench_encoder: encoder forward latency on the CPU backend.
//
//   pp_bench_encoder [--iters 20] [--warmup 3] [--models vits,vitl,dinov3,siglip,vjepa2] [--threads 1,2]
//                    [--batches 1,2,4,9] [--backend cpu|cuda] [--precision fp32|tf32|fp16|bf16] [--device 0]
//                    [--graphs 0|1]
//
// Random weights in the exact shapes of the paper's five encoders, at 224:
// ViT-S/14 (dinov2-small) at batch 1 and 2, WebSSL ViT-L/14 (SwiGLU),
// DINOv3 ViT-S/16+, SigLIP 2 base/16 and V-JEPA 2 ViT-L/16 at batch 1
// (--batches: those sizes for every model), each with every thread count.
// The CPU takes precision fp32 or bf16. Prints the output shape, median,
// p90 and median per image, and the achieved GFLOPS (the flops the model counts as executed: patch
// embedding, GEMMs and attention; / median).
// With --backend cuda the time is host to host: pixels uploaded, tokens
// downloaded (the camera-encoder's path), on one stream, after warm-up.
// --graphs 1 (default) runs the forward pass as one recorded CUDA graph per
// input shape (VitOptions::graphs; no effect on the CPU), 0 eagerly; the
// "graphs" column says how many were used (0: eager).

#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <random>
#include <unistd.h>
#include <string>
#include <vector>

#include "pp/engine/backend.hpp"
#include "pp/engine/graph_cache.hpp"
#include "pp/models/vit.hpp"
#include "pp/util/args.hpp"
#include "pp/util/error.hpp"
#include "pp/util/time.hpp"

int main(int argc, char** argv) {
  try {
    pp::Args args(argc, argv, {"iters", "warmup", "models", "threads", "batches", "backend", "precision", "device", "graphs"}, {});
    const std::string backend_kind = args.get("backend", "cpu");
    const std::string precision = args.get("precision", "fp32");
    const int iters = static_cast<int>(args.get_int("iters", 20));
    const int warmup = static_cast<int>(args.get_int("warmup", 3));
    const std::string models = "," + args.get("models", "vits,vitl,dinov3,siglip,vjepa2") + ",";
    const long long graphs = args.get_int("graphs", 1);
    if (graphs != 0 && graphs != 1) throw pp::ConfigError("--graphs: expected 0 or 1, got " + std::to_string(graphs));
    std::vector<int> threads;
    {
      const std::string t = backend_kind == "cuda" ? "1" : args.get("threads", "1,2");
      size_t pos = 0;
      while (pos <= t.size()) {
        const size_t comma = std::min(t.find(',', pos), t.size());
        threads.push_back(std::stoi(t.substr(pos, comma - pos)));
        pos = comma + 1;
      }
    }
    const std::string tmp = std::filesystem::temp_directory_path() / ("pp-bench-encoder-" + std::to_string(getpid()));
    struct Case {
      std::string key, name;
      pp::models::VitConfig cfg;
      int64_t batch;
      int threads;
    };
    struct Model {
      const char* key;
      const char* name;
      pp::models::VitConfig cfg;
      std::vector<int64_t> batches;
    };
    const Model all[] = {
        {"vits", "DINOv2 ViT-S/14", pp::models::dinov2_small_config(), {1, 2}},
        {"vitl", "WebSSL ViT-L/14 (SwiGLU)", pp::models::webssl_large_config(), {1}},
        {"dinov3", "DINOv3 ViT-S/16+", pp::models::dinov3_small_plus_config(), {1}},
        {"siglip", "SigLIP 2 B/16", pp::models::siglip2_base_config(), {1}},
        {"vjepa2", "V-JEPA 2 ViT-L/16", pp::models::vjepa2_large_config(), {1}},
    };
    // --batches 1,2,4,9: these batch sizes for every model (per-image time
    // against batch 1: a camera-encoder serving several views or cells).
    std::vector<int64_t> batches;
    if (args.has("batches")) {
      const std::string list = args.get("batches", "") + ",";
      for (size_t pos = 0, comma; (comma = list.find(',', pos)) != std::string::npos; pos = comma + 1) {
        if (comma > pos) batches.push_back(std::stoll(list.substr(pos, comma - pos)));
      }
      for (int64_t b : batches) {
        if (b < 1 || b > 64) throw pp::Error("--batches: expected sizes in [1, 64], got " + std::to_string(b));
      }
    }
    std::vector<Case> cases;
    for (const auto& m : all) {
      if (models.find(std::string(",") + m.key + ",") == std::string::npos) continue;
      for (int64_t b : batches.empty() ? m.batches : batches)
        for (int t : threads) cases.push_back({m.key, m.name, m.cfg, b, t});
    }
    if (cases.empty()) throw pp::Error("--models: none of vits, vitl, dinov3, siglip, vjepa2 given");
    std::printf("backend %s, %s products, graphs %s\n", backend_kind.c_str(), precision.c_str(),
                graphs != 0 ? "on" : "off");
    std::printf("%-26s %-12s %5s %7s %10s %10s %9s %8s %6s\n", "model @224", "output", "batch", "threads", "median ms",
                "p90 ms", "ms/image", "GFLOPS", "graphs");
    for (const auto& c : cases) {
      const std::string dir = tmp + "/" + c.key;
      if (!std::filesystem::exists(dir + "/model.safetensors")) pp::models::write_random_encoder(dir, c.cfg, 7);
      auto backend = pp::engine::make_backend(backend_kind, static_cast<int>(args.get_int("device", 0)), c.threads,
                                              precision, "--");
      pp::models::VitOptions opt;
      opt.max_batch = c.batch;
      opt.graphs = graphs != 0;
      pp::models::VisionEncoder model(dir, opt, *backend);
      std::vector<float> px(static_cast<size_t>(c.batch * 3 * 224 * 224));
      std::mt19937 rng(1);
      std::normal_distribution<float> nd(0.0f, 1.0f);
      for (auto& v : px) v = nd(rng);
      pp::models::VisionEncoder::Output o;
      for (int i = 0; i < warmup; ++i) o = model.forward(px.data(), c.batch, 224, 224);
      std::vector<double> ms;
      for (int i = 0; i < iters; ++i) {
        const int64_t t0 = pp::mono_ns();
        o = model.forward(px.data(), c.batch, 224, 224);
        ms.push_back(static_cast<double>(pp::mono_ns() - t0) / 1e6);
      }
      std::sort(ms.begin(), ms.end());
      const double med = ms[ms.size() / 2], p90 = ms[std::min(ms.size() - 1, ms.size() * 9 / 10)];
      const std::string shape = std::to_string(o.grid_h) + "x" + std::to_string(o.grid_w) + "x" + std::to_string(o.dim);
      std::printf("%-26s %-12s %5lld %7d %10.3f %10.3f %9.3f %8.0f %6lld\n", c.name.c_str(), shape.c_str(),
                  static_cast<long long>(c.batch), c.threads, med, p90, med / static_cast<double>(c.batch),
                  model.last_run_flops() / 1e9 / (med / 1e3),
                  static_cast<long long>(model.graphs().graphs()));
      if (!backend->kernel_info().empty()) std::printf("  (products: %s)\n", backend->kernel_info().c_str());
      if (graphs != 0 && !model.graphs().active() && model.graphs().reason() != "the backend has no graphs") {
        std::printf("  (graphs not used: %s)\n", model.graphs().reason().c_str());
      }
      std::fflush(stdout);
    }
    std::filesystem::remove_all(tmp);
    return 0;
  } catch (const pp::Error& e) {
    std::fprintf(stderr, "pp_bench_encoder: %s\n", e.what());
    return 2;
  }
}
