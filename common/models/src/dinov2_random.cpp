#include <filesystem>
#include <fstream>
#include <random>

#include "pp/engine/safetensors.hpp"
#include "pp/models/dinov2.hpp"
#include "pp/util/error.hpp"

namespace pp::models {

using engine::Tensor;

Dinov2Config dinov2_small_config() {
  Dinov2Config c;
  c.model_type = "dinov2";
  c.hidden = 384;
  c.layers = 12;
  c.heads = 6;
  c.patch = 14;
  c.image_size = 518;
  c.mlp_hidden = 1536;
  return c;
}

Dinov2Config webssl_large_config() {
  Dinov2Config c;
  c.model_type = "dinov2";
  c.hidden = 1024;
  c.layers = 24;
  c.heads = 16;
  c.patch = 14;
  c.image_size = 224;
  c.swiglu = true;
  c.mlp_hidden = 2736;
  return c;
}

void write_random_dinov2(const std::string& dir, const Dinov2Config& c, uint64_t seed) {
  std::filesystem::create_directories(dir);
  std::mt19937_64 rng(seed);
  std::normal_distribution<float> normal(0.0f, 0.02f);
  std::vector<std::pair<std::string, Tensor>> ts;
  auto add = [&](const std::string& name, engine::Shape shape, float fill = NAN) {
    Tensor t(std::move(shape));
    for (int64_t i = 0; i < t.size(); ++i) t.data()[i] = std::isnan(fill) ? normal(rng) : fill;
    ts.emplace_back(name, std::move(t));
  };
  const int64_t D = c.hidden, G = c.image_size / c.patch, H = c.mlp_hidden;
  add("embeddings.cls_token", {1, 1, D});
  add("embeddings.mask_token", {1, D});
  add("embeddings.position_embeddings", {1, 1 + G * G, D});
  add("embeddings.patch_embeddings.projection.weight", {D, c.channels, c.patch, c.patch});
  add("embeddings.patch_embeddings.projection.bias", {D});
  if (c.registers > 0) add("embeddings.register_tokens", {1, c.registers, D});
  for (int64_t i = 0; i < c.layers; ++i) {
    const std::string p = "encoder.layer." + std::to_string(i) + ".";
    add(p + "norm1.weight", {D}, 1.0f);
    add(p + "norm1.bias", {D}, 0.0f);
    for (const char* k : {"query", "key", "value"}) {
      add(p + "attention.attention." + k + ".weight", {D, D});
      add(p + "attention.attention." + k + ".bias", {D});
    }
    add(p + "attention.output.dense.weight", {D, D});
    add(p + "attention.output.dense.bias", {D});
    add(p + "layer_scale1.lambda1", {D}, 0.1f);
    add(p + "norm2.weight", {D}, 1.0f);
    add(p + "norm2.bias", {D}, 0.0f);
    if (c.swiglu) {
      add(p + "mlp.weights_in.weight", {2 * H, D});
      add(p + "mlp.weights_in.bias", {2 * H});
      add(p + "mlp.weights_out.weight", {D, H});
      add(p + "mlp.weights_out.bias", {D});
    } else {
      add(p + "mlp.fc1.weight", {H, D});
      add(p + "mlp.fc1.bias", {H});
      add(p + "mlp.fc2.weight", {D, H});
      add(p + "mlp.fc2.bias", {D});
    }
    add(p + "layer_scale2.lambda1", {D}, 0.1f);
  }
  add("layernorm.weight", {D}, 1.0f);
  add("layernorm.bias", {D}, 0.0f);
  std::vector<std::pair<std::string, const Tensor*>> refs;
  for (const auto& [n, t] : ts) refs.emplace_back(n, &t);
  engine::write_safetensors(dir + "/model.safetensors", refs, {{"format", "pt"}, {"pp_random_weights", "true"}});

  std::ofstream f(dir + "/config.json");
  if (!f) throw Error(dir + "/config.json: cannot write");
  const double mlp_ratio = c.swiglu ? 4.0 : static_cast<double>(H) / static_cast<double>(D);
  f << "{\n  \"architectures\": [\"" << (c.registers > 0 ? "Dinov2WithRegistersModel" : "Dinov2Model") << "\"],\n"
    << "  \"model_type\": \"" << c.model_type << "\",\n  \"hidden_size\": " << D
    << ",\n  \"num_hidden_layers\": " << c.layers << ",\n  \"num_attention_heads\": " << c.heads
    << ",\n  \"mlp_ratio\": " << mlp_ratio << ",\n  \"patch_size\": " << c.patch
    << ",\n  \"image_size\": " << c.image_size << ",\n  \"num_channels\": " << c.channels
    << ",\n  \"layer_norm_eps\": " << c.eps << ",\n  \"hidden_act\": \"gelu\",\n  \"qkv_bias\": true"
    << ",\n  \"layerscale_value\": 1.0,\n  \"use_swiglu_ffn\": " << (c.swiglu ? "true" : "false")
    << (c.registers > 0 ? ",\n  \"num_register_tokens\": " + std::to_string(c.registers) : std::string())
    << ",\n  \"pp_random_weights\": true\n}\n";
}

}  // namespace pp::models
