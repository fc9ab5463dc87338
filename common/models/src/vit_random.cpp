#include <filesystem>
#include <fstream>
#include <random>
#include <sstream>

#include "pp/engine/safetensors.hpp"
#include "pp/models/vit.hpp"
#include "pp/util/error.hpp"
#include "vit_keys.hpp"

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
  // The key table the loader checks (vit_keys.hpp), in the folder's order.
  for (const auto& spec : detail::vit_tensor_table(c)) {
    Tensor t(spec.shape);
    using Init = detail::VitTensor::Init;
    for (int64_t i = 0; i < t.size(); ++i) {
      t.data()[i] = spec.init == Init::kNormal       ? normal(rng)
                    : spec.init == Init::kOnes       ? 1.0f
                    : spec.init == Init::kLayerScale ? 0.1f
                                                     : 0.0f;
    }
    ts.emplace_back(spec.name, std::move(t));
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
