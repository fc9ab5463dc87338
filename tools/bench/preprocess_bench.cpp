// pp_bench_preprocess: preprocessing latency of camera frames to a ViT's input.
//
//   pp_bench_preprocess [--iters 200] [--warmup 10] [--sizes 640x480,1280x720] [--configs dinov2,siglip,vjepa2]
//                       [--views 1] [--backend cpu|cuda] [--device 0]
//
// Per config (dinov2: shortest edge 256 bicubic AA, crop 224; siglip: 224x224
// bilinear; vjepa2: shortest edge 292 bilinear, crop 256; plain: shortest edge
// 256 plain bicubic, crop 224) and frame size (W x H), `views` frames of
// random bytes per iteration:
//   cpu          Preprocessor::run per view into host memory (single thread);
//   cpu+upload   (--backend cuda) the same into page-locked memory, then the
//                upload into device memory: the camera-encoder's path with
//                encoder.preprocess_on_device false;
//   gpu          (--backend cuda) DevicePreprocessor::run into device memory
//                plus synchronize(): staging copy, upload, both kernels.
// Median and p90 in milliseconds, after warm-up.

#include <algorithm>
#include <cstdio>
#include <functional>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include "../common/list_arg.hpp"
#include "pp/engine/cuda_backend.hpp"
#include "pp/util/args.hpp"
#include "pp/util/error.hpp"
#include "pp/util/time.hpp"
#include "pp/vision/device_preprocess.hpp"
#include "pp/vision/preprocess.hpp"

namespace {

pp::vision::PreprocessConfig config_named(const std::string& name) {
  using pp::vision::PreprocessConfig;
  if (name == "dinov2") return PreprocessConfig::dinov2_default();
  if (name == "siglip") return PreprocessConfig::defaults_for("siglip");
  if (name == "vjepa2") return PreprocessConfig::defaults_for("vjepa2");
  if (name == "plain") {
    PreprocessConfig c = PreprocessConfig::dinov2_default();
    c.antialias = false;
    return c;
  }
  throw pp::Error("--configs: unknown config '" + name + "' (expected dinov2, siglip, vjepa2 or plain)");
}

struct Stats {
  double median, p90;
};

Stats time_ms(int warmup, int iters, const std::function<void()>& f) {
  for (int i = 0; i < warmup; ++i) f();
  std::vector<double> ms;
  for (int i = 0; i < iters; ++i) {
    const int64_t t0 = pp::mono_ns();
    f();
    ms.push_back(static_cast<double>(pp::mono_ns() - t0) / 1e6);
  }
  std::sort(ms.begin(), ms.end());
  return {ms[ms.size() / 2], ms[std::min(ms.size() - 1, ms.size() * 9 / 10)]};
}

}  // namespace

int main(int argc, char** argv) {
  try {
    pp::Args args(argc, argv, {"iters", "warmup", "sizes", "configs", "views", "backend", "device"}, {});
    const int iters = static_cast<int>(args.get_int("iters", 200));
    const int warmup = static_cast<int>(args.get_int("warmup", 10));
    const int64_t views = args.get_int("views", 1);
    const std::string backend = args.get("backend", "cpu");
    if (iters < 1 || warmup < 0 || views < 1) throw pp::Error("--iters and --views must be >= 1, --warmup >= 0");
    if (backend != "cpu" && backend != "cuda") throw pp::Error("--backend: expected cpu or cuda, got '" + backend + "'");
    std::unique_ptr<pp::engine::CudaBackend> be;
    if (backend == "cuda") be = pp::engine::make_cuda_backend(static_cast<int>(args.get_int("device", 0)));

    std::printf("preprocessing, %lld view(s) per iteration, %d iterations; times in ms (median / p90)\n",
                static_cast<long long>(views), iters);
    std::printf("%-8s %-10s %-9s %17s %17s %17s\n", "config", "frame", "output", "cpu", "cpu+upload", "gpu");
    for (const std::string& name : pp::tools::split_list(args.get("configs", "dinov2,siglip,vjepa2"))) {
      const pp::vision::PreprocessConfig cfg = config_named(name);
      for (const std::string& size : pp::tools::split_list(args.get("sizes", "640x480,1280x720"))) {
        const size_t x = size.find('x');
        if (x == std::string::npos) throw pp::Error("--sizes: expected WxH, got '" + size + "'");
        const int64_t w = std::stoll(size.substr(0, x)), h = std::stoll(size.substr(x + 1));
        const auto [oh, ow] = cfg.output_size(h, w);
        const int64_t per = 3 * oh * ow;
        std::mt19937 rng(1);
        std::vector<std::vector<uint8_t>> frames(static_cast<size_t>(views));
        std::vector<const uint8_t*> ptrs;
        for (auto& f : frames) {
          f.resize(static_cast<size_t>(h * w * 3));
          for (auto& b : f) b = static_cast<uint8_t>(rng());
          ptrs.push_back(f.data());
        }
        pp::vision::Preprocessor cpu(cfg);
        std::vector<float> host(static_cast<size_t>(views * per));
        const Stats c = time_ms(warmup, iters, [&] {
          for (int64_t v = 0; v < views; ++v) {
            cpu.run(ptrs[static_cast<size_t>(v)], h, w, pp::vision::ChannelOrder::kBGR, host.data() + v * per);
          }
        });
        char cu[32] = "-", gpu[32] = "-";
        if (be) {
          pp::engine::PinnedBuffer pinned(views * per);
          pp::engine::Buffer dst = be->allocate(views * per);
          const Stats u = time_ms(warmup, iters, [&] {
            for (int64_t v = 0; v < views; ++v) {
              cpu.run(ptrs[static_cast<size_t>(v)], h, w, pp::vision::ChannelOrder::kBGR, pinned.data() + v * per);
            }
            be->upload(dst.data(), pinned.data(), views * per);
            be->synchronize();  // the copy is done (and the pinned source free) before the next iteration
          });
          pp::vision::DevicePreprocessor dp(cfg, *be);
          const Stats g = time_ms(warmup, iters, [&] {
            dp.run(ptrs.data(), views, h, w, pp::vision::ChannelOrder::kBGR, dst.data());
            be->synchronize();
          });
          std::snprintf(cu, sizeof(cu), "%.3f / %.3f", u.median, u.p90);
          std::snprintf(gpu, sizeof(gpu), "%.3f / %.3f", g.median, g.p90);
        }
        char cs[32];
        std::snprintf(cs, sizeof(cs), "%.3f / %.3f", c.median, c.p90);
        const std::string out = std::to_string(ow) + "x" + std::to_string(oh);
        std::printf("%-8s %-10s %-9s %17s %17s %17s\n", name.c_str(), size.c_str(), out.c_str(), cs, cu, gpu);
        std::fflush(stdout);
      }
    }
    return 0;
  } catch (const pp::Error& e) {
    std::fprintf(stderr, "pp_bench_preprocess: %s\n", e.what());
    return 2;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "pp_bench_preprocess: %s\n", e.what());
    return 2;
  }
}
