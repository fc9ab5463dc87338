#pragma once
/// @file
/// The frozen ViT encoders of the paper, as Hugging Face ships them, in one
/// model definition over the engine's Backend seam:
///
/// | family | HF class (model_type)                         | prefix tokens | positions                       |
/// |--------|-----------------------------------------------|---------------|---------------------------------|
/// | DINOv2 | Dinov2Model (dinov2), WebSSL; Dinov2WithRegistersModel (dinov2_with_registers) | CLS (+ registers) | learned 37x37, bicubic-resampled |
/// | DINOv3 | DINOv3ViTModel (dinov3_vit)                   | CLS + registers | 2D RoPE on patch tokens        |
/// | SigLIP | SiglipVisionModel / SiglipModel's vision tower (siglip, siglip_vision_model) | none | learned, bicubic-resampled |
/// | V-JEPA 2 | VJEPA2Model's encoder (vjepa2)              | none          | 3D RoPE on all tokens           |
///
/// The block is the same pre-norm transformer block in all of them (LN ->
/// attention -> [LayerScale] -> residual; LN -> MLP or gated MLP ->
/// [LayerScale] -> residual; final LN); they differ in key names, token
/// layout, position encoding, biases and activations. docs/ENCODERS.md has
/// the details and where each comes from; tools/encoders_reference is the
/// PyTorch reference the parity tests were made with.
///
/// Loaded from a model folder (config.json + model.safetensors or a sharded
/// index). Any backend: weights, tables and activations live in backend
/// memory (uploaded once at load on a device backend); inputs and outputs
/// are host memory. Memory: weights, position tables for the configured input and
/// activations for max_batch are allocated in the constructor; forward()
/// allocates nothing unless given an input grid it has not seen, whose
/// position embedding or rotary tables it then computes once and keeps.
/// Thread-safety: one forward() at a time per object.

#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <unordered_map>
#include <utility>
#include <vector>

#include "pp/engine/backend.hpp"
#include "pp/engine/graph_cache.hpp"
#include "pp/engine/tensor.hpp"

namespace pp::engine {
class WeightStore;
}

namespace pp::models {

enum class VitFamily { kDinov2, kDinov3, kSiglip, kVjepa2 };
const char* to_string(VitFamily f) noexcept;

/// How a learned position grid is resampled to the input's grid (DINOv2; SigLIP only kSize).
enum class PosEmbedInterpolation {
  kSize,    ///< current HF: interpolate(size=(h, w)), bicubic
  kOffset,  ///< original torch-hub models: interpolate(scale_factor=((rows+0.1)/M, (cols+0.1)/M)), bicubic
};

/// Which grid V-JEPA 2's rotary positions are computed on.
enum class RopeGrid {
  kActual,  ///< the input's grid (the original facebookresearch/vjepa2 code)
  kConfig,  ///< HF VJEPA2Model: crop_size / patch_size whatever the input (same at the trained size)
};

struct VitConfig {
  std::string model_type;  ///< as in config.json
  VitFamily family = VitFamily::kDinov2;
  int64_t hidden = 0, layers = 0, heads = 0, patch = 0, channels = 3;
  /// Trained input size: the position grid is image_size / patch (DINOv2,
  /// SigLIP), V-JEPA 2's crop_size, DINOv3's nominal size.
  int64_t image_size = 0;
  int64_t registers = 0;
  int64_t mlp_hidden = 0;  ///< fc1 width, or the gated MLP's hidden width
  int64_t tubelet = 1;     ///< V-JEPA 2: frames per tubelet (a single image is repeated)
  int64_t frames_per_clip = 1;  ///< V-JEPA 2: for the config grid's depth
  double eps = 1e-6;
  double rope_theta = 100.0;  ///< DINOv3
  bool cls = true;
  bool gated = false;  ///< down(silu(gate x) * up x) instead of fc2(act(fc1 x))
  engine::Activation mlp_act = engine::Activation::kGeluExact;
  bool q_bias = true, k_bias = true, v_bias = true, o_bias = true, mlp_bias = true;
  bool layerscale = true;

  int64_t prefix_tokens() const noexcept { return (cls ? 1 : 0) + registers; }
  /// Reads `<dir>/config.json` (SiglipModel: its vision_config); throws
  /// pp::Error naming the file and key on missing or bad values and on an
  /// unsupported model_type, activation or layout.
  static VitConfig load(const std::string& model_dir);
};

struct VitOptions {
  PosEmbedInterpolation interpolation = PosEmbedInterpolation::kSize;
  /// Position-embedding resampling: -1 the family's default (on for DINOv2
  /// registers models, as HF; off otherwise), 0 off, 1 on.
  int antialias = -1;
  RopeGrid rope_grid = RopeGrid::kActual;
  int64_t max_batch = 1;
  /// Input size the buffers and the position tables are prepared for.
  int64_t image_h = 224, image_w = 224;
  /// Run the device part of forward() (patch embedding through the final
  /// norm) as one recorded graph per input shape where the backend has
  /// graphs (CUDA; engine::GraphCache): eager the first time a shape is
  /// seen, recorded the second, replayed after. No effect on the CPU.
  bool graphs = true;
};

class VisionEncoder {
 public:
  /// Loads and validates the weights (every expected key with its shape;
  /// errors list what is missing) and prepares everything for `options`.
  /// Keys the encoder does not use (mask_token, SigLIP's pooling head and
  /// text tower, V-JEPA 2's predictor) are ignored.
  VisionEncoder(const std::string& model_dir, const VitOptions& options, engine::Backend& backend);
  ~VisionEncoder();

  struct Output {
    int64_t batch = 0, tokens = 0, patches = 0, dim = 0, registers = 0, grid_h = 0, grid_w = 0;
    const float* last_hidden = nullptr;      ///< [batch, tokens, dim]: every token after the final norm
    const float* patch_tokens = nullptr;     ///< [batch, patches, dim] after the final norm
    const float* cls = nullptr;              ///< [batch, dim]; null for families without CLS
    const float* register_tokens = nullptr;  ///< [batch, registers, dim]; null without registers
    const float* pooled = nullptr;           ///< [batch, dim]: mean of the patch tokens
    /// [batch, tokens, dim] before the final norm; host-memory backends only (else null)
    const float* prenorm = nullptr;
  };

  /// pixels: [batch, 3, h, w] in host memory, already normalised (V-JEPA 2:
  /// one image, repeated over the tubelet); h and w multiples of the patch
  /// size, batch <= max_batch, h*w <= image_h*image_w. Throws pp::Error on
  /// other shapes. Outputs are host memory (on a device backend they are
  /// downloaded once, at the end); the pointers stay valid until the next
  /// forward().
  Output forward(const float* pixels, int64_t batch, int64_t h, int64_t w);

  /// The model's input in backend memory (device memory on a device
  /// backend): room for [max_batch, 3, image_h, image_w] floats. Image b of
  /// a forward_input(batch, h, w) is read at b * 3 * h * w. For
  /// preprocessing that writes its output where the model reads it (on the
  /// GPU: no host round trip).
  float* input_buffer() noexcept { return pixels_; }
  /// forward() on the pixels already in input_buffer(); same shapes and
  /// outputs. On a device backend the caller's writes into it must be
  /// enqueued on the backend's stream (or finished) before the call.
  Output forward_input(int64_t batch, int64_t h, int64_t w);

  const VitConfig& config() const noexcept { return config_; }
  const VitOptions& options() const noexcept { return options_; }
  bool antialias() const noexcept { return antialias_; }
  /// Hash of the weights and of the position settings.
  uint64_t fingerprint() const noexcept { return fingerprint_; }
  /// The graphs of forward() (one per input shape): counts and, when not
  /// used, why (VitOptions::graphs off, a backend without graphs, a failed
  /// recording).
  const engine::GraphCache& graphs() const noexcept { return *graphs_; }
  /// Floating-point operations of the last forward() (multiply-add = 2):
  /// patch embedding, every linear layer and attention, as the shared
  /// blocks execute them (the same whether the forward ran or replayed).
  double last_run_flops() const noexcept { return last_flops_; }

 private:
  struct Layer;
  struct Rope {
    engine::Tensor cos, sin;  // host tables
    const float* dcos = nullptr;  // in backend memory
    const float* dsin = nullptr;
    int64_t dims = 0;
  };
  struct Table {
    engine::Tensor host;
    const float* data = nullptr;  // in backend memory
  };
  void check_input(int64_t batch, int64_t h, int64_t w) const;
  Output run(const float* backend_pixels, int64_t batch, int64_t h, int64_t w);
  /// The device operators of run(), patch embedding through the final norm.
  void enqueue_layers(const float* px, int64_t batch, int64_t h, int64_t w, const float* pos, const Rope* rope);
  const float* position_embedding(int64_t gh, int64_t gw);
  const Rope& rope_tables(int64_t gh, int64_t gw);
  /// `t` in backend memory: t itself on a host-memory backend, else an
  /// uploaded copy (and t is freed). Empty tensors give null.
  const float* place(engine::Tensor& t);
  /// Backend memory for n floats of activations.
  float* activation(int64_t n);
  Layer read_layer(engine::WeightStore& w, int64_t i);
  void allocate_buffers();

  VitConfig config_;
  VitOptions options_;
  engine::Backend& backend_;
  bool antialias_ = false;
  uint64_t fingerprint_ = 0;
  int64_t max_tokens_ = 0, pos_grid_ = 0;

  engine::Tensor patch_w_, patch_b_, prefix_, pos_, final_g_, final_b_;  // host copies
  const float *d_patch_w_ = nullptr, *d_patch_b_ = nullptr, *d_prefix_ = nullptr, *d_final_g_ = nullptr,
              *d_final_b_ = nullptr;
  std::vector<Layer> layers_;
  std::map<std::pair<int64_t, int64_t>, Table> pos_cache_;
  std::map<std::pair<int64_t, int64_t>, Rope> rope_cache_;
  std::vector<engine::Buffer> memory_;  // backend memory: weights, tables, activations
  std::vector<engine::Tensor> host_activations_;
  // activations in backend memory, sized for max_batch x max_tokens
  float *x_ = nullptr, *h_ = nullptr, *qkv_ = nullptr, *attn_ = nullptr, *mlp_ = nullptr, *gate_ = nullptr,
        *im2col_ = nullptr, *out_ = nullptr, *pixels_ = nullptr;
  // host outputs
  engine::Tensor out_host_, patches_out_, cls_out_, reg_out_, pooled_out_;
  std::unique_ptr<engine::GraphCache> graphs_;
  double last_flops_ = 0;
  std::unordered_map<uint64_t, double> region_flops_;  // per (batch, h, w)
};

/// Writes a Hugging Face model folder (config.json + model.safetensors) of
/// `config`'s family with its exact key names and shapes and random weights
/// (normal, std 0.02; layer norms at 1/0; LayerScale 1e-1), for demos,
/// benchmarks and tests. config.json says so: "pp_random_weights": true.
void write_random_encoder(const std::string& dir, const VitConfig& config, uint64_t seed);

/// The paper's encoders at their published shapes: dinov2-small (ViT-S/14,
/// 37x37 position grid), WebSSL ViT-L/14 at 224 (SwiGLU, 16x16 grid),
/// DINOv3 ViT-S/16+ (4 registers, gated MLP), SigLIP 2 base/16-224 and
/// V-JEPA 2 ViT-L/16 (crop 256).
VitConfig dinov2_small_config();
VitConfig webssl_large_config();
VitConfig dinov3_small_plus_config();
VitConfig siglip2_base_config();
VitConfig vjepa2_large_config();

}  // namespace pp::models
