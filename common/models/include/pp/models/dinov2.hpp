#pragma once
/// @file
/// The DINOv2 family as Hugging Face ships it: `Dinov2Model` (DINOv2
/// ViT-S/B/L/g; WebSSL, which is Dinov2Model with a SwiGLU FFN) and
/// `Dinov2WithRegistersModel`, loaded from a model folder (config.json +
/// model.safetensors or a sharded index). One model definition over the
/// engine's Backend seam.
///
/// Memory: everything (weights, position embeddings for the configured
/// input, activations for max_batch) is allocated in the constructor;
/// forward() allocates nothing unless asked for an input grid it has not
/// seen, whose position embedding it then computes once and keeps.
/// Thread-safety: one forward() at a time per object.

#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "pp/engine/backend.hpp"
#include "pp/engine/tensor.hpp"

namespace pp::models {

/// How the 37x37 trained position grid is resampled to the input's grid.
enum class PosEmbedInterpolation {
  kSize,    ///< current HF: interpolate(size=(h, w)), bicubic
  kOffset,  ///< original torch-hub models: interpolate(scale_factor=((rows+0.1)/M, (cols+0.1)/M)), bicubic
};

struct Dinov2Config {
  std::string model_type;  ///< "dinov2" or "dinov2_with_registers"
  int64_t hidden = 0, layers = 0, heads = 0, patch = 0, image_size = 0, channels = 3;
  int64_t registers = 0;
  int64_t mlp_hidden = 0;  ///< fc1 width, or the SwiGLU hidden width
  double eps = 1e-6;
  bool swiglu = false;
  bool qkv_bias = true;
  bool layerscale = true;
  /// Reads `<dir>/config.json`; throws pp::Error naming the file and key on
  /// missing or bad values and on an unsupported model_type or hidden_act.
  static Dinov2Config load(const std::string& model_dir);
};

struct Dinov2Options {
  PosEmbedInterpolation interpolation = PosEmbedInterpolation::kSize;
  /// -1: the model family's default (on for registers models, as HF), 0 off, 1 on.
  int antialias = -1;
  int64_t max_batch = 1;
  /// Input size the buffers and the position embedding are prepared for.
  int64_t image_h = 224, image_w = 224;
};

class Dinov2 {
 public:
  /// Loads and validates the weights (every expected key with its shape;
  /// errors list what is missing) and prepares everything for `options`.
  Dinov2(const std::string& model_dir, const Dinov2Options& options, engine::Backend& backend);
  ~Dinov2();

  struct Output {
    int64_t batch = 0, patches = 0, dim = 0, registers = 0, grid_h = 0, grid_w = 0;
    const float* patch_tokens = nullptr;     ///< [batch, patches, dim] after the final layernorm
    const float* cls = nullptr;              ///< [batch, dim]
    const float* register_tokens = nullptr;  ///< [batch, registers, dim], null without registers
    const float* pooled = nullptr;           ///< [batch, dim]: mean of the patch tokens
    const float* prenorm = nullptr;          ///< [batch, 1+registers+patches, dim] before the final norm
  };

  /// pixels: [batch, 3, h, w], already normalised; h and w multiples of the
  /// patch size, batch <= max_batch, h*w <= image_h*image_w. Throws pp::Error
  /// on other shapes. The pointers stay valid until the next forward().
  Output forward(const float* pixels, int64_t batch, int64_t h, int64_t w);

  const Dinov2Config& config() const noexcept { return config_; }
  const Dinov2Options& options() const noexcept { return options_; }
  bool antialias() const noexcept { return antialias_; }
  /// Hash of the weights and of the interpolation settings.
  uint64_t fingerprint() const noexcept { return fingerprint_; }

 private:
  struct Layer;
  const float* position_embedding(int64_t gh, int64_t gw);

  Dinov2Config config_;
  Dinov2Options options_;
  engine::Backend& backend_;
  bool antialias_ = false;
  uint64_t fingerprint_ = 0;
  int64_t max_tokens_ = 0;

  engine::Tensor patch_w_, patch_b_, cls_, registers_, pos_, final_g_, final_b_;
  std::vector<Layer> layers_;
  std::map<std::pair<int64_t, int64_t>, engine::Tensor> pos_cache_;
  // activations, sized for max_batch x max_tokens
  engine::Tensor x_, h_, qkv_, attn_, mlp_, gate_, im2col_, out_, patches_out_, cls_out_, reg_out_, pooled_out_;
};

}  // namespace pp::models

namespace pp::models {

/// Writes a Hugging Face model folder (config.json + model.safetensors) with
/// the exact key names and shapes of `config` and random weights (normal,
/// std 0.02; layer norms at 1/0; LayerScale 1e-1), for demos, benchmarks and
/// tests. config.json says so: "pp_random_weights": true.
void write_random_dinov2(const std::string& dir, const Dinov2Config& config, uint64_t seed);

/// dinov2-small (ViT-S/14, 37x37 position grid) and WebSSL ViT-L/14 at 224
/// (SwiGLU, 16x16 grid) shapes.
Dinov2Config dinov2_small_config();
Dinov2Config webssl_large_config();

}  // namespace pp::models
