#include <filesystem>
#include <fstream>
#include <random>
#include <sstream>

#include "pp/engine/safetensors.hpp"
#include "pp/models/vit.hpp"
#include "pp/util/error.hpp"

namespace pp::models {

using engine::Tensor;

VitConfig dinov2_small_config() {
  VitConfig c;
  c.model_type = "dinov2";
  c.hidden = 384;
  c.layers = 12;
  c.heads = 6;
  c.patch = 14;
  c.image_size = 518;
  c.mlp_hidden = 1536;
  return c;
}

VitConfig webssl_large_config() {
  VitConfig c;
  c.model_type = "dinov2";
  c.hidden = 1024;
  c.layers = 24;
  c.heads = 16;
  c.patch = 14;
  c.image_size = 224;
  c.gated = true;
  c.mlp_act = engine::Activation::kSilu;
  c.mlp_hidden = 2736;
  return c;
}

VitConfig dinov3_small_plus_config() {
  VitConfig c;
  c.model_type = "dinov3_vit";
  c.family = VitFamily::kDinov3;
  c.hidden = 384;
  c.layers = 12;
  c.heads = 6;
  c.patch = 16;
  c.image_size = 224;
  c.registers = 4;
  c.mlp_hidden = 1536;
  c.gated = true;
  c.mlp_act = engine::Activation::kSilu;
  c.eps = 1e-5;
  c.k_bias = false;
  return c;
}

VitConfig siglip2_base_config() {
  VitConfig c;
  c.model_type = "siglip";
  c.family = VitFamily::kSiglip;
  c.hidden = 768;
  c.layers = 12;
  c.heads = 12;
  c.patch = 16;
  c.image_size = 224;
  c.mlp_hidden = 3072;
  c.mlp_act = engine::Activation::kGeluTanh;
  c.cls = false;
  c.layerscale = false;
  return c;
}

VitConfig vjepa2_large_config() {
  VitConfig c;
  c.model_type = "vjepa2";
  c.family = VitFamily::kVjepa2;
  c.hidden = 1024;
  c.layers = 24;
  c.heads = 16;
  c.patch = 16;
  c.image_size = 256;
  c.tubelet = 2;
  c.frames_per_clip = 64;
  c.mlp_hidden = 4096;
  c.cls = false;
  c.layerscale = false;
  return c;
}

namespace {

std::string config_json(const VitConfig& c) {
  std::ostringstream f;
  const int64_t D = c.hidden;
  const char* t = c.q_bias ? "true" : "false";
  switch (c.family) {
    case VitFamily::kDinov2: {
      const double mlp_ratio = c.gated ? 4.0 : static_cast<double>(c.mlp_hidden) / static_cast<double>(D);
      f << "{\n  \"architectures\": [\"" << (c.registers > 0 ? "Dinov2WithRegistersModel" : "Dinov2Model") << "\"],\n"
        << "  \"model_type\": \"" << (c.registers > 0 ? "dinov2_with_registers" : "dinov2") << "\",\n"
        << "  \"hidden_size\": " << D << ",\n  \"num_hidden_layers\": " << c.layers
        << ",\n  \"num_attention_heads\": " << c.heads << ",\n  \"mlp_ratio\": " << mlp_ratio
        << ",\n  \"patch_size\": " << c.patch << ",\n  \"image_size\": " << c.image_size
        << ",\n  \"num_channels\": " << c.channels << ",\n  \"layer_norm_eps\": " << c.eps
        << ",\n  \"hidden_act\": \"gelu\",\n  \"qkv_bias\": " << t
        << ",\n  \"layerscale_value\": 1.0,\n  \"use_swiglu_ffn\": " << (c.gated ? "true" : "false")
        << (c.registers > 0 ? ",\n  \"num_register_tokens\": " + std::to_string(c.registers) : std::string());
      break;
    }
    case VitFamily::kDinov3:
      f << "{\n  \"architectures\": [\"DINOv3ViTModel\"],\n  \"model_type\": \"dinov3_vit\",\n"
        << "  \"hidden_size\": " << D << ",\n  \"intermediate_size\": " << c.mlp_hidden
        << ",\n  \"num_hidden_layers\": " << c.layers << ",\n  \"num_attention_heads\": " << c.heads
        << ",\n  \"patch_size\": " << c.patch << ",\n  \"image_size\": " << c.image_size
        << ",\n  \"num_channels\": " << c.channels << ",\n  \"layer_norm_eps\": " << c.eps
        << ",\n  \"hidden_act\": \"" << engine::to_string(c.mlp_act) << "\",\n  \"rope_theta\": " << c.rope_theta
        << ",\n  \"num_register_tokens\": " << c.registers << ",\n  \"use_gated_mlp\": " << (c.gated ? "true" : "false")
        << ",\n  \"query_bias\": " << (c.q_bias ? "true" : "false") << ",\n  \"key_bias\": "
        << (c.k_bias ? "true" : "false") << ",\n  \"value_bias\": " << (c.v_bias ? "true" : "false")
        << ",\n  \"proj_bias\": " << (c.o_bias ? "true" : "false") << ",\n  \"mlp_bias\": "
        << (c.mlp_bias ? "true" : "false") << ",\n  \"layerscale_value\": 1.0";
      break;
    case VitFamily::kSiglip:
      f << "{\n  \"architectures\": [\"SiglipModel\"],\n  \"model_type\": \"siglip\",\n  \"vision_config\": {\n"
        << "    \"model_type\": \"siglip_vision_model\",\n    \"hidden_size\": " << D
        << ",\n    \"intermediate_size\": " << c.mlp_hidden << ",\n    \"num_hidden_layers\": " << c.layers
        << ",\n    \"num_attention_heads\": " << c.heads << ",\n    \"patch_size\": " << c.patch
        << ",\n    \"image_size\": " << c.image_size << ",\n    \"num_channels\": " << c.channels
        << ",\n    \"layer_norm_eps\": " << c.eps << ",\n    \"hidden_act\": \"" << engine::to_string(c.mlp_act)
        << "\",\n    \"vision_use_head\": false\n  }";
      break;
    case VitFamily::kVjepa2:
      f << "{\n  \"architectures\": [\"VJEPA2Model\"],\n  \"model_type\": \"vjepa2\",\n"
        << "  \"hidden_size\": " << D << ",\n  \"num_hidden_layers\": " << c.layers
        << ",\n  \"num_attention_heads\": " << c.heads
        << ",\n  \"mlp_ratio\": " << static_cast<double>(c.mlp_hidden) / static_cast<double>(D)
        << ",\n  \"patch_size\": " << c.patch << ",\n  \"crop_size\": " << c.image_size
        << ",\n  \"tubelet_size\": " << c.tubelet << ",\n  \"frames_per_clip\": " << c.frames_per_clip
        << ",\n  \"in_chans\": " << c.channels << ",\n  \"layer_norm_eps\": " << c.eps
        << ",\n  \"hidden_act\": \"" << engine::to_string(c.mlp_act) << "\",\n  \"qkv_bias\": " << t;
      break;
  }
  f << ",\n  \"pp_random_weights\": true\n}\n";
  return f.str();
}

}  // namespace

void write_random_encoder(const std::string& dir, const VitConfig& c, uint64_t seed) {
  std::filesystem::create_directories(dir);
  std::mt19937_64 rng(seed);
  std::normal_distribution<float> normal(0.0f, 0.02f);
  std::vector<std::pair<std::string, Tensor>> ts;
  auto add = [&](const std::string& name, engine::Shape shape, float fill = NAN) {
    Tensor t(std::move(shape));
    for (int64_t i = 0; i < t.size(); ++i) t.data()[i] = std::isnan(fill) ? normal(rng) : fill;
    ts.emplace_back(name, std::move(t));
  };
  auto linear = [&](const std::string& name, int64_t out, int64_t in, bool bias) {
    add(name + ".weight", {out, in});
    if (bias) add(name + ".bias", {out});
  };
  auto norm = [&](const std::string& name, int64_t D) {
    add(name + ".weight", {D}, 1.0f);
    add(name + ".bias", {D}, 0.0f);
  };
  const int64_t D = c.hidden, G = c.image_size / c.patch, H = c.mlp_hidden, C = c.channels, p = c.patch;
  switch (c.family) {
    case VitFamily::kDinov2:
      add("embeddings.cls_token", {1, 1, D});
      add("embeddings.mask_token", {1, D});
      add("embeddings.position_embeddings", {1, 1 + G * G, D});
      add("embeddings.patch_embeddings.projection.weight", {D, C, p, p});
      add("embeddings.patch_embeddings.projection.bias", {D});
      if (c.registers > 0) add("embeddings.register_tokens", {1, c.registers, D});
      for (int64_t i = 0; i < c.layers; ++i) {
        const std::string l = "encoder.layer." + std::to_string(i) + ".";
        norm(l + "norm1", D);
        for (const char* k : {"query", "key", "value"}) linear(l + "attention.attention." + k, D, D, c.q_bias);
        linear(l + "attention.output.dense", D, D, true);
        add(l + "layer_scale1.lambda1", {D}, 0.1f);
        norm(l + "norm2", D);
        if (c.gated) {
          linear(l + "mlp.weights_in", 2 * H, D, true);
          linear(l + "mlp.weights_out", D, H, true);
        } else {
          linear(l + "mlp.fc1", H, D, true);
          linear(l + "mlp.fc2", D, H, true);
        }
        add(l + "layer_scale2.lambda1", {D}, 0.1f);
      }
      norm("layernorm", D);
      break;
    case VitFamily::kDinov3:
      add("embeddings.cls_token", {1, 1, D});
      add("embeddings.mask_token", {1, 1, D});
      if (c.registers > 0) add("embeddings.register_tokens", {1, c.registers, D});
      add("embeddings.patch_embeddings.weight", {D, C, p, p});
      add("embeddings.patch_embeddings.bias", {D});
      for (int64_t i = 0; i < c.layers; ++i) {
        const std::string l = "layer." + std::to_string(i) + ".";
        norm(l + "norm1", D);
        linear(l + "attention.q_proj", D, D, c.q_bias);
        linear(l + "attention.k_proj", D, D, c.k_bias);
        linear(l + "attention.v_proj", D, D, c.v_bias);
        linear(l + "attention.o_proj", D, D, c.o_bias);
        add(l + "layer_scale1.lambda1", {D}, 0.1f);
        norm(l + "norm2", D);
        if (c.gated) linear(l + "mlp.gate_proj", H, D, c.mlp_bias);
        linear(l + "mlp.up_proj", H, D, c.mlp_bias);
        linear(l + "mlp.down_proj", D, H, c.mlp_bias);
        add(l + "layer_scale2.lambda1", {D}, 0.1f);
      }
      norm("norm", D);
      break;
    case VitFamily::kSiglip:
      add("vision_model.embeddings.patch_embedding.weight", {D, C, p, p});
      add("vision_model.embeddings.patch_embedding.bias", {D});
      add("vision_model.embeddings.position_embedding.weight", {G * G, D});
      for (int64_t i = 0; i < c.layers; ++i) {
        const std::string l = "vision_model.encoder.layers." + std::to_string(i) + ".";
        norm(l + "layer_norm1", D);
        for (const char* k : {"q_proj", "k_proj", "v_proj", "out_proj"}) linear(l + "self_attn." + k, D, D, true);
        norm(l + "layer_norm2", D);
        linear(l + "mlp.fc1", H, D, true);
        linear(l + "mlp.fc2", D, H, true);
      }
      norm("vision_model.post_layernorm", D);
      break;
    case VitFamily::kVjepa2:
      add("encoder.embeddings.patch_embeddings.proj.weight", {D, C, c.tubelet, p, p});
      add("encoder.embeddings.patch_embeddings.proj.bias", {D});
      for (int64_t i = 0; i < c.layers; ++i) {
        const std::string l = "encoder.layer." + std::to_string(i) + ".";
        norm(l + "norm1", D);
        for (const char* k : {"query", "key", "value"}) linear(l + "attention." + k, D, D, c.q_bias);
        linear(l + "attention.proj", D, D, true);
        norm(l + "norm2", D);
        linear(l + "mlp.fc1", H, D, true);
        linear(l + "mlp.fc2", D, H, true);
      }
      norm("encoder.layernorm", D);
      break;
  }
  std::vector<std::pair<std::string, const Tensor*>> refs;
  for (const auto& [n, t] : ts) refs.emplace_back(n, &t);
  engine::write_safetensors(dir + "/model.safetensors", refs, {{"format", "pt"}, {"pp_random_weights", "true"}});

  std::ofstream f(dir + "/config.json");
  if (!f) throw Error(dir + "/config.json: cannot write");
  f << config_json(c);
  if (!f) throw Error(dir + "/config.json: write failed");
}

}  // namespace pp::models
