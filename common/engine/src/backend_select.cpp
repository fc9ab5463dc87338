// make_backend: the backend a service config names.

#include "pp/engine/backend.hpp"
#include "pp/engine/cuda_backend.hpp"
#include "pp/util/error.hpp"

namespace pp::engine {

std::unique_ptr<Backend> make_backend(const std::string& kind, int device, int threads, const std::string& precision,
                                      const std::string& prefix) {
  if (kind == "cpu") {
    if (precision == "fp32") return make_cpu_backend(threads);
    if (precision == "bf16") {
      std::string why;
      if (!cpu_bf16_supported(&why)) {
        throw ConfigError(prefix + "precision: \"bf16\" asked for on the cpu backend, but " + why +
                          "; use \"fp32\" on this host");
      }
      return make_cpu_backend(threads, GemmPrecision::kBf16);
    }
    throw ConfigError(prefix + "precision: the cpu backend computes in \"fp32\" or \"bf16\", got \"" + precision +
                      "\"");
  }
  if (kind == "cuda") {
    const std::pair<const char*, GemmPrecision> kinds[] = {{"fp32", GemmPrecision::kFp32},
                                                            {"tf32", GemmPrecision::kTf32},
                                                            {"fp16", GemmPrecision::kFp16},
                                                            {"bf16", GemmPrecision::kBf16}};
    for (const auto& [name, prec] : kinds) {
      if (precision != name) continue;
      std::string why;
      if (!cuda_available(&why, device)) {
        throw ConfigError(prefix + "backend: \"cuda\" (" + prefix + "device " + std::to_string(device) +
                          ") asked for, but CUDA is not usable here: " + why);
      }
      return make_cuda_backend(device, prec);
    }
    throw ConfigError(prefix + "precision: expected fp32, tf32, fp16 or bf16, got \"" + precision + "\"");
  }
  throw ConfigError(prefix + "backend: expected \"cpu\" or \"cuda\", got \"" + kind + "\"");
}

}  // namespace pp::engine
