#include "pp/models/vit.hpp"

#include <cmath>
#include <cstring>

#include "blocks.hpp"
#include "vit_keys.hpp"
#include "pp/engine/interpolate.hpp"
#include "pp/engine/json_config.hpp"
#include "pp/engine/safetensors.hpp"
#include "pp/util/checksum.hpp"
#include "pp/util/error.hpp"

namespace pp::models {

using engine::Activation;
using engine::Shape;
using engine::Tensor;

const char* to_string(VitFamily f) noexcept {
  switch (f) {
    case VitFamily::kDinov2: return "dinov2";
    case VitFamily::kDinov3: return "dinov3";
    case VitFamily::kSiglip: return "siglip";
    case VitFamily::kVjepa2: return "vjepa2";
  }
  return "?";
}

namespace {

// HF ACT2FN names we implement.
Activation parse_activation(const engine::JsonConfig& j, const std::string& key, const std::string& fallback) {
  const std::string a = j.get_string(key, fallback);
  Activation act = Activation::kNone;
  if (engine::parse_activation(a, act) && act != Activation::kNone && act != Activation::kMish) return act;
  throw Error(j.path() + ": key '" + key +
              "': expected \"gelu\", \"gelu_pytorch_tanh\", \"gelu_new\", \"silu\" or \"relu\", got \"" + a + "\"");
}

// Sizes of a model: positive, and small enough that products of a few of
// them (tensor shapes, byte counts) stay far from int64 overflow.
constexpr int64_t kMaxSize = int64_t{1} << 31;

void check_positive(const engine::JsonConfig& j, const std::string& key, int64_t v) {
  if (v <= 0 || v > kMaxSize)
    throw Error(j.path() + ": key '" + key + "': expected 1.." + std::to_string(kMaxSize) + ", got " + std::to_string(v));
}

// hidden * ratio (the MLP width from mlp_ratio) as a size; the ratio is
// any JSON number, so the product is checked before it becomes an integer
// (found by tests/fuzz: mlp_ratio 1e110 overflowed the conversion).
int64_t scaled_size(const engine::JsonConfig& j, const std::string& key, int64_t hidden, double ratio) {
  const double v = static_cast<double>(hidden) * ratio;
  if (!std::isfinite(v) || v < 1.0 || v > static_cast<double>(kMaxSize))
    throw Error(j.path() + ": key '" + key + "': " + std::to_string(hidden) + " x " + std::to_string(ratio) +
                " is not a size in 1.." + std::to_string(kMaxSize));
  return static_cast<int64_t>(v);
}

}  // namespace

// Longer than 80 lines: one branch per family reading its config.json
// fields in HF's names; splitting it would scatter one schema.
VitConfig VitConfig::load(const std::string& model_dir) {
  engine::JsonConfig j(model_dir + "/config.json");
  VitConfig c;
  c.model_type = j.get_string("model_type");
  const std::string& mt = c.model_type;
  std::string k;  // key prefix: SiglipModel nests the tower in vision_config
  if (mt == "dinov2" || mt == "dinov2_with_registers") {
    c.family = VitFamily::kDinov2;
    c.hidden = j.get_int("hidden_size");
    c.layers = j.get_int("num_hidden_layers");
    c.heads = j.get_int("num_attention_heads");
    c.patch = j.get_int("patch_size");
    c.image_size = j.get_int("image_size");
    c.channels = j.get_int("num_channels", 3);
    c.eps = j.get_double("layer_norm_eps", 1e-6);
    const bool qkv_bias = j.get_bool("qkv_bias", true);
    c.q_bias = c.k_bias = c.v_bias = qkv_bias;
    c.gated = j.get_bool("use_swiglu_ffn", false);
    c.registers = mt == "dinov2_with_registers" ? j.get_int("num_register_tokens", 4) : 0;
    c.layerscale = j.get_double("layerscale_value", 1.0) != 0.0;
    const double mlp_ratio = j.get_double("mlp_ratio", 4.0);
    c.mlp_act = c.gated ? Activation::kSilu : parse_activation(j, "hidden_act", "gelu");
    if (!c.gated && c.mlp_act != Activation::kGeluExact) {
      throw Error(j.path() + ": key 'hidden_act': expected \"gelu\" (exact), got \"" + j.get_string("hidden_act") +
                  "\"");
    }
    const int64_t hidden = scaled_size(j, "mlp_ratio", c.hidden, mlp_ratio);
    // HF Dinov2SwiGLUFFN: int(hidden * 2 / 3) rounded up to a multiple of 8.
    c.mlp_hidden = c.gated ? (static_cast<int64_t>(static_cast<double>(hidden) * 2.0 / 3.0) + 7) / 8 * 8 : hidden;
  } else if (mt == "dinov3_vit" || mt == "DINOv3ViT") {
    // Defaults: DINOv3ViTConfig.
    c.family = VitFamily::kDinov3;
    c.hidden = j.get_int("hidden_size", 384);
    c.mlp_hidden = j.get_int("intermediate_size", 1536);
    c.layers = j.get_int("num_hidden_layers", 12);
    c.heads = j.get_int("num_attention_heads", 6);
    c.patch = j.get_int("patch_size", 16);
    c.image_size = j.get_int("image_size", 224);
    c.channels = j.get_int("num_channels", 3);
    c.eps = j.get_double("layer_norm_eps", 1e-5);
    c.rope_theta = j.get_double("rope_theta", 100.0);
    c.registers = j.get_int("num_register_tokens", 0);
    c.q_bias = j.get_bool("query_bias", true);
    c.k_bias = j.get_bool("key_bias", false);
    c.v_bias = j.get_bool("value_bias", true);
    c.o_bias = j.get_bool("proj_bias", true);
    c.mlp_bias = j.get_bool("mlp_bias", true);
    c.layerscale = true;
    // The modeling file reads use_gated_mlp; early configs said use_swiglu_ffn.
    c.gated = j.get_bool("use_gated_mlp", j.get_bool("use_swiglu_ffn", false));
    c.mlp_act = parse_activation(j, "hidden_act", "gelu");
    if (c.rope_theta <= 0) {
      throw Error(j.path() + ": key 'rope_theta': expected > 0, got " + std::to_string(c.rope_theta));
    }
  } else if (mt == "siglip" || mt == "siglip_vision_model") {
    // Defaults: SiglipVisionConfig (checkpoints often store only what differs).
    c.family = VitFamily::kSiglip;
    if (mt == "siglip") k = "vision_config/";
    if (mt == "siglip" && !j.has("vision_config")) {
      throw Error(j.path() + ": key 'vision_config': missing (a SiglipModel config.json nests the vision tower there)");
    }
    c.hidden = j.get_int(k + "hidden_size", 768);
    c.mlp_hidden = j.get_int(k + "intermediate_size", 3072);
    c.layers = j.get_int(k + "num_hidden_layers", 12);
    c.heads = j.get_int(k + "num_attention_heads", 12);
    c.patch = j.get_int(k + "patch_size", 16);
    c.image_size = j.get_int(k + "image_size", 224);
    c.channels = j.get_int(k + "num_channels", 3);
    c.eps = j.get_double(k + "layer_norm_eps", 1e-6);
    c.mlp_act = parse_activation(j, k + "hidden_act", "gelu_pytorch_tanh");
    c.cls = false;
    c.layerscale = false;
  } else if (mt == "vjepa2") {
    // Defaults: VJEPA2Config.
    c.family = VitFamily::kVjepa2;
    c.hidden = j.get_int("hidden_size", 1024);
    c.layers = j.get_int("num_hidden_layers", 24);
    c.heads = j.get_int("num_attention_heads", 16);
    c.patch = j.get_int("patch_size", 16);
    c.image_size = j.get_int("crop_size", 256);
    c.tubelet = j.get_int("tubelet_size", 2);
    c.frames_per_clip = j.get_int("frames_per_clip", 64);
    c.channels = j.get_int("in_chans", 3);
    c.eps = j.get_double("layer_norm_eps", 1e-6);
    const bool qkv_bias = j.get_bool("qkv_bias", true);
    c.q_bias = c.k_bias = c.v_bias = qkv_bias;
    c.mlp_act = parse_activation(j, "hidden_act", "gelu");
    c.mlp_hidden = scaled_size(j, "mlp_ratio", c.hidden, j.get_double("mlp_ratio", 4.0));
    c.cls = false;
    c.layerscale = false;
    check_positive(j, "tubelet_size", c.tubelet);
    check_positive(j, "frames_per_clip", c.frames_per_clip);
  } else if (mt == "siglip2" || mt == "siglip2_vision_model") {
    throw Error(j.path() + ": key 'model_type': \"" + mt +
                "\" is SigLIP 2 NaFlex (variable resolution, patches as a sequence), which is not supported; use a "
                "fixed-resolution SigLIP 2 checkpoint (model_type \"siglip\", e.g. google/siglip2-base-patch16-224)");
  } else {
    throw Error(j.path() + ": key 'model_type': expected one of \"dinov2\", \"dinov2_with_registers\", \"dinov3_vit\", "
                           "\"siglip\", \"siglip_vision_model\", \"vjepa2\", got \"" +
                mt + "\"");
  }
  check_positive(j, k + "hidden_size", c.hidden);
  check_positive(j, k + "num_hidden_layers", c.layers);
  check_positive(j, k + "num_attention_heads", c.heads);
  check_positive(j, k + "patch_size", c.patch);
  check_positive(j, c.family == VitFamily::kVjepa2 ? "crop_size" : k + "image_size", c.image_size);
  check_positive(j,
                 c.family == VitFamily::kDinov2 || c.family == VitFamily::kVjepa2 ? "mlp_ratio" : k + "intermediate_size",
                 c.mlp_hidden);
  if (c.registers < 0) {
    throw Error(j.path() + ": key 'num_register_tokens': expected >= 0, got " + std::to_string(c.registers));
  }
  if (!(c.eps > 0.0) || !std::isfinite(c.eps)) {  // a negative epsilon turns layer norm into NaN
    throw Error(j.path() + ": key '" + k + "layer_norm_eps': expected a finite number > 0, got " + std::to_string(c.eps));
  }
  if (c.hidden % c.heads != 0) {
    throw Error(j.path() + ": hidden_size " + std::to_string(c.hidden) + " is not a multiple of num_attention_heads " +
                std::to_string(c.heads));
  }
  const int64_t hd = c.hidden / c.heads;
  if (c.family == VitFamily::kDinov3 && hd % 4 != 0) {
    throw Error(j.path() + ": DINOv3's 2D RoPE needs a head dimension divisible by 4, got " + std::to_string(hd));
  }
  if (c.gated && c.mlp_act != Activation::kSilu) {
    throw Error(j.path() + ": key 'hidden_act': the gated MLP is implemented with \"silu\", got \"" +
                j.get_string(k + "hidden_act", "gelu") + "\"");
  }
  return c;
}

struct VisionEncoder::Layer {
  Tensor n1_g, n1_b, qkv_w, qkv_b, o_w, o_b, ls1, n2_g, n2_b, fc1_w, fc1_b, fc2_w, fc2_b, ls2;  // host copies
  struct {  // in backend memory; null where absent (no bias, no LayerScale)
    const float *n1_g, *n1_b, *qkv_w, *qkv_b, *o_w, *o_b, *ls1, *n2_g, *n2_b, *fc1_w, *fc1_b, *fc2_w, *fc2_b, *ls2;
  } d;
  detail::PreNormBlock pre;  // the same weights as a shared block (blocks.hpp)
};

const float* VisionEncoder::place(Tensor& t) { return detail::place_weight(backend_, memory_, t); }

float* VisionEncoder::activation(int64_t n) {
  if (backend_.host_memory()) {
    host_activations_.emplace_back(Shape{n});
    return host_activations_.back().data();
  }
  memory_.push_back(backend_.allocate(n));
  return memory_.back().data();
}

namespace {

// The key names of one family.
struct Keys {
  std::string patch_w, patch_b, cls, registers, pos, final_g, final_b;
  std::string layer;  // prefix of layer i: layer + i + "."
  std::string norm1, norm2, q, k, v, o, ls1, ls2, fc1, fc2, gate, up;
};

Keys keys_of(const VitConfig& c) {
  Keys k;
  switch (c.family) {
    case VitFamily::kDinov2:
      k = {"embeddings.patch_embeddings.projection.weight", "embeddings.patch_embeddings.projection.bias",
           "embeddings.cls_token", "embeddings.register_tokens", "embeddings.position_embeddings",
           "layernorm.weight", "layernorm.bias", "encoder.layer.", "norm1", "norm2", "attention.attention.query",
           "attention.attention.key", "attention.attention.value", "attention.output.dense", "layer_scale1.lambda1",
           "layer_scale2.lambda1", "mlp.fc1", "mlp.fc2", "", ""};
      if (c.gated) {
        k.fc1 = "mlp.weights_in";  // [gate; up] fused, chunked in halves
        k.fc2 = "mlp.weights_out";
      }
      break;
    case VitFamily::kDinov3:
      k = {"embeddings.patch_embeddings.weight", "embeddings.patch_embeddings.bias", "embeddings.cls_token",
           "embeddings.register_tokens", "", "norm.weight", "norm.bias", "layer.", "norm1", "norm2",
           "attention.q_proj", "attention.k_proj", "attention.v_proj", "attention.o_proj", "layer_scale1.lambda1",
           "layer_scale2.lambda1", "mlp.up_proj", "mlp.down_proj", "mlp.gate_proj", "mlp.up_proj"};
      break;
    case VitFamily::kSiglip:
      k = {"vision_model.embeddings.patch_embedding.weight", "vision_model.embeddings.patch_embedding.bias", "", "",
           "vision_model.embeddings.position_embedding.weight", "vision_model.post_layernorm.weight",
           "vision_model.post_layernorm.bias", "vision_model.encoder.layers.", "layer_norm1", "layer_norm2",
           "self_attn.q_proj", "self_attn.k_proj", "self_attn.v_proj", "self_attn.out_proj", "", "", "mlp.fc1",
           "mlp.fc2", "", ""};
      break;
    case VitFamily::kVjepa2:
      k = {"encoder.embeddings.patch_embeddings.proj.weight", "encoder.embeddings.patch_embeddings.proj.bias", "", "",
           "", "encoder.layernorm.weight", "encoder.layernorm.bias", "encoder.layer.", "norm1", "norm2",
           "attention.query", "attention.key", "attention.value", "attention.proj", "", "", "mlp.fc1", "mlp.fc2", "",
           ""};
      break;
  }
  return k;
}

}  // namespace

std::vector<detail::VitTensor> detail::vit_tensor_table(const VitConfig& c) {
  using Init = VitTensor::Init;
  const Keys K = keys_of(c);
  const int64_t D = c.hidden, G = c.image_size / c.patch, H = c.mlp_hidden, C = c.channels, p = c.patch;
  std::vector<VitTensor> t;
  auto add = [&](const std::string& name, engine::Shape shape, Init init = Init::kNormal, bool required = true) {
    t.push_back({name, std::move(shape), init, required});
  };
  auto linear = [&](const std::string& name, int64_t out, int64_t in, bool bias) {
    add(name + ".weight", {out, in});
    if (bias) add(name + ".bias", {out});
  };
  auto norm = [&](const std::string& name_w, const std::string& name_b) {
    add(name_w, {D}, Init::kOnes);
    add(name_b, {D}, Init::kZeros);
  };
  const engine::Shape patch_shape =
      c.family == VitFamily::kVjepa2 ? engine::Shape{D, C, c.tubelet, p, p} : engine::Shape{D, C, p, p};
  // Embeddings, in each family's order.
  switch (c.family) {
    case VitFamily::kDinov2:
      add(K.cls, {1, 1, D});
      add("embeddings.mask_token", {1, D}, Init::kNormal, false);
      add(K.pos, {1, 1 + G * G, D});
      add(K.patch_w, patch_shape);
      add(K.patch_b, {D});
      if (c.registers > 0) add(K.registers, {1, c.registers, D});
      break;
    case VitFamily::kDinov3:
      add(K.cls, {1, 1, D});
      add("embeddings.mask_token", {1, 1, D}, Init::kNormal, false);
      if (c.registers > 0) add(K.registers, {1, c.registers, D});
      add(K.patch_w, patch_shape);
      add(K.patch_b, {D});
      break;
    case VitFamily::kSiglip:
      add(K.patch_w, patch_shape);
      add(K.patch_b, {D});
      add(K.pos, {G * G, D});
      break;
    case VitFamily::kVjepa2:
      add(K.patch_w, patch_shape);
      add(K.patch_b, {D});
      break;
  }
  const bool dinov2_gated = c.family == VitFamily::kDinov2 && c.gated;
  for (int64_t i = 0; i < c.layers; ++i) {
    const std::string l = K.layer + std::to_string(i) + ".";
    norm(l + K.norm1 + ".weight", l + K.norm1 + ".bias");
    linear(l + K.q, D, D, c.q_bias);
    linear(l + K.k, D, D, c.k_bias);
    linear(l + K.v, D, D, c.v_bias);
    linear(l + K.o, D, D, c.o_bias);
    if (c.layerscale) add(l + K.ls1, {D}, Init::kLayerScale);
    norm(l + K.norm2 + ".weight", l + K.norm2 + ".bias");
    if (dinov2_gated) {
      linear(l + K.fc1, 2 * H, D, c.mlp_bias);  // [gate; up] fused
    } else if (c.gated) {
      linear(l + K.gate, H, D, c.mlp_bias);
      linear(l + K.up, H, D, c.mlp_bias);
    } else {
      linear(l + K.fc1, H, D, c.mlp_bias);
    }
    linear(l + K.fc2, D, H, c.mlp_bias);
    if (c.layerscale) add(l + K.ls2, {D}, Init::kLayerScale);
  }
  norm(K.final_g, K.final_b);
  return t;
}

// Layer i's weights: read, q/k/v (and a gated MLP's gate/up) fused, placed
// in backend memory, and described as a shared block.
VisionEncoder::Layer VisionEncoder::read_layer(engine::WeightStore& w, int64_t i) {
  const auto& c = config_;
  const Keys K = keys_of(c);
  const int64_t D = c.hidden, H = c.mlp_hidden;
  const bool dinov2_gated = c.family == VitFamily::kDinov2 && c.gated;
  const std::string pre = K.layer + std::to_string(i) + ".";
  Layer L;
  L.n1_g = w.read(pre + K.norm1 + ".weight", {D});
  L.n1_b = w.read(pre + K.norm1 + ".bias", {D});
  // q, k and v fused into one [3D, D] projection: one GEMM instead of
  // three; an absent bias is zero.
  L.qkv_w = Tensor({3 * D, D});
  L.qkv_b = Tensor({3 * D});
  const std::string* names[3] = {&K.q, &K.k, &K.v};
  const bool has_bias[3] = {c.q_bias, c.k_bias, c.v_bias};
  for (int j = 0; j < 3; ++j) {
    Tensor wk = w.read(pre + *names[j] + ".weight", {D, D});
    std::memcpy(L.qkv_w.data() + j * D * D, wk.data(), static_cast<size_t>(D * D) * 4);
    if (has_bias[j]) {
      Tensor bk = w.read(pre + *names[j] + ".bias", {D});
      std::memcpy(L.qkv_b.data() + j * D, bk.data(), static_cast<size_t>(D) * 4);
    } else {
      std::memset(L.qkv_b.data() + j * D, 0, static_cast<size_t>(D) * 4);
    }
  }
  L.o_w = w.read(pre + K.o + ".weight", {D, D});
  if (c.o_bias) L.o_b = w.read(pre + K.o + ".bias", {D});
  L.n2_g = w.read(pre + K.norm2 + ".weight", {D});
  L.n2_b = w.read(pre + K.norm2 + ".bias", {D});
  if (c.layerscale) {
    L.ls1 = w.read(pre + K.ls1, {D});
    L.ls2 = w.read(pre + K.ls2, {D});
  }
  if (dinov2_gated) {
    L.fc1_w = w.read(pre + K.fc1 + ".weight", {2 * H, D});
    L.fc1_b = w.read(pre + K.fc1 + ".bias", {2 * H});
  } else if (c.gated) {
    // [gate; up] fused, so one GEMM feeds the backend's swiglu (silu of
    // the first half times the second).
    L.fc1_w = Tensor({2 * H, D});
    L.fc1_b = Tensor({2 * H});
    const std::string* parts[2] = {&K.gate, &K.up};
    for (int j = 0; j < 2; ++j) {
      Tensor wk = w.read(pre + *parts[j] + ".weight", {H, D});
      std::memcpy(L.fc1_w.data() + j * H * D, wk.data(), static_cast<size_t>(H * D) * 4);
      if (c.mlp_bias) {
        Tensor bk = w.read(pre + *parts[j] + ".bias", {H});
        std::memcpy(L.fc1_b.data() + j * H, bk.data(), static_cast<size_t>(H) * 4);
      } else {
        std::memset(L.fc1_b.data() + j * H, 0, static_cast<size_t>(H) * 4);
      }
    }
  } else {
    L.fc1_w = w.read(pre + K.fc1 + ".weight", {H, D});
    if (c.mlp_bias) L.fc1_b = w.read(pre + K.fc1 + ".bias", {H});
  }
  L.fc2_w = w.read(pre + K.fc2 + ".weight", {D, H});
  if (c.mlp_bias) L.fc2_b = w.read(pre + K.fc2 + ".bias", {D});
  L.d = {place(L.n1_g), place(L.n1_b), place(L.qkv_w), place(L.qkv_b), place(L.o_w), place(L.o_b), place(L.ls1),
         place(L.n2_g), place(L.n2_b), place(L.fc1_w), place(L.fc1_b), place(L.fc2_w), place(L.fc2_b), place(L.ls2)};
  L.pre.qkv_w = engine::ConstMatrixView(L.d.qkv_w, 3 * D, D);
  L.pre.qkv_b = L.d.qkv_b;
  L.pre.o_w = engine::ConstMatrixView(L.d.o_w, D, D);
  L.pre.o_b = L.d.o_b;
  L.pre.ls1 = L.d.ls1;
  L.pre.fc1_w = engine::ConstMatrixView(L.d.fc1_w, c.gated ? 2 * H : H, D);
  L.pre.fc1_b = L.d.fc1_b;
  L.pre.fc2_w = engine::ConstMatrixView(L.d.fc2_w, D, H);
  L.pre.fc2_b = L.d.fc2_b;
  L.pre.ls2 = L.d.ls2;
  L.pre.gated = c.gated;
  L.pre.act = c.mlp_act;
  return L;
}

// Activations and outputs for the worst case (options_.max_batch images of
// options_.image_h x image_w), the attention scratch and the tables of that
// grid, once.
void VisionEncoder::allocate_buffers() {
  const auto& c = config_;
  const auto& options = options_;
  const int64_t D = c.hidden, p = c.patch, C = c.channels, H = c.mlp_hidden;
  const bool learned_pos = !keys_of(c).pos.empty();
  const int64_t B = options.max_batch;
  const int64_t N = (options.image_h / p) * (options.image_w / p);
  max_tokens_ = c.prefix_tokens() + N;
  const int64_t M = B * max_tokens_;
  x_ = activation(M * D);
  h_ = activation(M * D);
  qkv_ = activation(M * 3 * D);
  attn_ = activation(M * D);
  mlp_ = activation(M * (c.gated ? 2 * H : H));
  if (c.gated) gate_ = activation(M * H);
  im2col_ = activation(B * N * C * p * p);
  out_ = activation(M * D);
  pixels_ = activation(B * C * options.image_h * options.image_w);
  if (!backend_.host_memory()) out_host_ = Tensor({M, D});
  patches_out_ = Tensor({B, N, D});
  if (c.cls) cls_out_ = Tensor({B, D});
  if (c.registers > 0) reg_out_ = Tensor({B, c.registers, D});
  pooled_out_ = Tensor({B, D});
  backend_.reserve_attention(B, c.heads, max_tokens_);
  if (learned_pos) position_embedding(options.image_h / p, options.image_w / p);
  if (c.family == VitFamily::kDinov3 || c.family == VitFamily::kVjepa2) rope_tables(options.image_h / p, options.image_w / p);
}

VisionEncoder::VisionEncoder(const std::string& model_dir, const VitOptions& options, engine::Backend& backend)
    : config_(VitConfig::load(model_dir)), options_(options), backend_(backend) {
  const auto& c = config_;
  const int64_t D = c.hidden, p = c.patch, C = c.channels;
  antialias_ = options.antialias < 0 ? (c.family == VitFamily::kDinov2 && c.registers > 0) : options.antialias != 0;
  if (options.max_batch < 1) {
    throw Error("VisionEncoder: max_batch must be >= 1, got " + std::to_string(options.max_batch));
  }
  if (options.image_h % p != 0 || options.image_w % p != 0 || options.image_h <= 0 || options.image_w <= 0) {
    throw Error("VisionEncoder: image size " + std::to_string(options.image_h) + "x" + std::to_string(options.image_w) +
                " is not a positive multiple of the patch size " + std::to_string(p));
  }
  if (c.family == VitFamily::kSiglip && options.interpolation != PosEmbedInterpolation::kSize) {
    throw Error(model_dir + ": SigLIP resamples its position embedding to the grid size (HF interpolate_pos_encoding); "
                            "the offset interpolation is DINOv2's torch-hub mode");
  }
  const Keys K = keys_of(c);
  pos_grid_ = c.image_size / p;

  engine::WeightStore w(model_dir);
  // Collect every missing key first, so one error lists them all.
  std::vector<std::string> expected;
  for (const auto& t : detail::vit_tensor_table(c)) {
    if (t.required) expected.push_back(t.name);
  }
  std::string missing;
  size_t n_missing = 0;
  for (const auto& key : expected) {
    if (!w.has(key)) {
      if (n_missing < 12) missing += "\n  " + key;
      ++n_missing;
    }
  }
  if (n_missing) {
    throw Error(model_dir + ": " + std::to_string(n_missing) + " of " + std::to_string(expected.size()) +
                " expected " + c.model_type + " weights are missing:" + missing + (n_missing > 12 ? "\n  ..." : ""));
  }

  if (c.family == VitFamily::kVjepa2) {
    // Conv3d over a tubelet of one image repeated: the temporal taps see the
    // same pixels, so their sum is the equivalent Conv2d kernel.
    const int64_t t = c.tubelet;
    Tensor w3 = w.read(K.patch_w, {D, C, t, p, p});
    patch_w_ = Tensor({D, C * p * p});
    for (int64_t o = 0; o < D * C; ++o) {
      for (int64_t s = 0; s < p * p; ++s) {
        float acc = 0.0f;
        for (int64_t f = 0; f < t; ++f) acc += w3.data()[(o * t + f) * p * p + s];
        patch_w_.data()[o * p * p + s] = acc;
      }
    }
  } else {
    Tensor pw = w.read(K.patch_w, {D, C, p, p});
    pw.reshape({D, C * p * p});
    patch_w_ = std::move(pw);
  }
  patch_b_ = w.read(K.patch_b, {D});
  Tensor cls;
  if (c.cls) cls = w.read(K.cls, {1, 1, D});
  if (c.family == VitFamily::kDinov2) {
    pos_ = w.read(K.pos, {1, 1 + pos_grid_ * pos_grid_, D});
  } else if (c.family == VitFamily::kSiglip) {
    pos_ = w.read(K.pos, {pos_grid_ * pos_grid_, D});
  }
  Tensor registers;
  if (c.registers > 0) registers = w.read(K.registers, {1, c.registers, D});
  final_g_ = w.read(K.final_g, {D});
  final_b_ = w.read(K.final_b, {D});
  for (int64_t i = 0; i < c.layers; ++i) layers_.push_back(read_layer(w, i));
  // The prefix rows every sequence starts with: CLS (+ its position, DINOv2)
  // and the registers.
  const int64_t P = c.prefix_tokens();
  if (P > 0) {
    prefix_ = Tensor({P, D});
    if (c.cls) {
      const bool cls_pos = c.family == VitFamily::kDinov2;
      for (int64_t d = 0; d < D; ++d) prefix_.data()[d] = cls.data()[d] + (cls_pos ? pos_.data()[d] : 0.0f);
    }
    if (c.registers > 0) {
      std::memcpy(prefix_.data() + (c.cls ? D : 0), registers.data(), static_cast<size_t>(c.registers * D) * 4);
    }
  }
  d_patch_w_ = place(patch_w_);
  d_patch_b_ = place(patch_b_);
  d_prefix_ = place(prefix_);
  d_final_g_ = place(final_g_);
  d_final_b_ = place(final_b_);

  if (c.family == VitFamily::kDinov2) {
    // Unchanged from the DINOv2-only loader, so published fingerprints stay.
    const uint64_t settings[3] = {static_cast<uint64_t>(options.interpolation), antialias_ ? 1u : 0u,
                                  static_cast<uint64_t>(c.registers)};
    fingerprint_ = hash64(settings, sizeof(settings), w.content_hash());
  } else {
    // Only the settings that change the computation of this family.
    const bool resampled = c.family == VitFamily::kSiglip;
    const uint64_t settings[5] = {static_cast<uint64_t>(c.family) + 0x100,
                                  resampled ? static_cast<uint64_t>(options.interpolation) : 0u,
                                  resampled && antialias_ ? 1u : 0u, static_cast<uint64_t>(c.registers),
                                  c.family == VitFamily::kVjepa2 ? static_cast<uint64_t>(options.rope_grid) : 0u};
    fingerprint_ = hash64(settings, sizeof(settings), w.content_hash());
  }

  allocate_buffers();
  graphs_ = std::make_unique<engine::GraphCache>(backend_, options.graphs);
}

VisionEncoder::~VisionEncoder() = default;

const float* VisionEncoder::position_embedding(int64_t gh, int64_t gw) {
  auto key = std::make_pair(gh, gw);
  auto it = pos_cache_.find(key);
  if (it != pos_cache_.end()) return it->second.data;
  const int64_t D = config_.hidden, G = pos_grid_;
  Tensor out({gh * gw, D});
  // DINOv2 stores the CLS position first.
  const float* patch_pos = pos_.data() + (config_.family == VitFamily::kDinov2 ? D : 0);
  if (gh == G && gw == G) {
    // HF, the hub code and SigLIP return the trained embedding unchanged here.
    std::memcpy(out.data(), patch_pos, static_cast<size_t>(G * G * D) * 4);
  } else {
    // [G*G, D] -> D planes of [G, G] -> resample -> back to rows.
    std::vector<float> planes(static_cast<size_t>(D * G * G));
    for (int64_t t = 0; t < G * G; ++t) {
      for (int64_t d = 0; d < D; ++d) planes[static_cast<size_t>(d * G * G + t)] = patch_pos[t * D + d];
    }
    engine::ResampleSpec spec;
    const int64_t rows = gh, cols = gw;
    if (options_.interpolation == PosEmbedInterpolation::kSize) {
      spec = engine::resample_to_size(gh, gw, antialias_);
    } else {
      // The original hub code (dinov2/models/vision_transformer.py) unpacks
      // `B, nc, w, h = x.shape`, so its "w0" is the row count: scale_factor
      // = ((rows + 0.1) / M, (cols + 0.1) / M) for dims (2, 3).
      spec = engine::resample_by_factor(G, G, (static_cast<double>(gh) + 0.1) / static_cast<double>(G),
                                        (static_cast<double>(gw) + 0.1) / static_cast<double>(G), antialias_);
    }
    if (spec.out_h != rows || spec.out_w != cols) {
      throw Error("VisionEncoder: position embedding resampled to " + std::to_string(spec.out_h) + "x" +
                  std::to_string(spec.out_w) + ", expected " + std::to_string(rows) + "x" + std::to_string(cols));
    }
    std::vector<float> res(static_cast<size_t>(D * rows * cols));
    engine::bicubic_resample(planes.data(), D, G, G, spec, res.data());
    for (int64_t t = 0; t < rows * cols; ++t) {
      for (int64_t d = 0; d < D; ++d) out.data()[t * D + d] = res[static_cast<size_t>(d * rows * cols + t)];
    }
  }
  Table& t = pos_cache_[key];
  t.host = std::move(out);
  t.data = place(t.host);
  return t.data;
}

const VisionEncoder::Rope& VisionEncoder::rope_tables(int64_t gh, int64_t gw) {
  auto key = std::make_pair(gh, gw);
  auto it = rope_cache_.find(key);
  if (it != rope_cache_.end()) return it->second;
  const auto& c = config_;
  const int64_t hd = c.hidden / c.heads, N = gh * gw;
  Rope r;
  if (c.family == VitFamily::kDinov3) {
    // DINOv3ViTRopePositionEmbedding: patch centres ((i + 0.5) / gh,
    // (j + 0.5) / gw) mapped to [-1, 1]; inv_freq[k] = theta^(-4k / hd),
    // k < hd/4; angles 2 pi coord inv_freq laid out [y.., x..] and tiled
    // twice over the head (rotate_half pairs d with d + hd/2). float32, as
    // upstream computes them.
    r.dims = hd;
    r.cos = Tensor({N, hd});
    r.sin = Tensor({N, hd});
    const int64_t q = hd / 4;
    std::vector<float> inv(static_cast<size_t>(q));
    for (int64_t k = 0; k < q; ++k) {
      const float e = static_cast<float>(k) * (4.0f / static_cast<float>(hd));
      inv[static_cast<size_t>(k)] = 1.0f / std::pow(static_cast<float>(c.rope_theta), e);
    }
    const float two_pi = static_cast<float>(2.0 * M_PI);
    for (int64_t i = 0; i < gh; ++i) {
      for (int64_t jx = 0; jx < gw; ++jx) {
        const float cy = 2.0f * ((static_cast<float>(i) + 0.5f) / static_cast<float>(gh)) - 1.0f;
        const float cx = 2.0f * ((static_cast<float>(jx) + 0.5f) / static_cast<float>(gw)) - 1.0f;
        float* co = r.cos.data() + (i * gw + jx) * hd;
        float* si = r.sin.data() + (i * gw + jx) * hd;
        for (int64_t d = 0; d < hd; ++d) {
          const int64_t m = d % (hd / 2);
          const float a = two_pi * (m < q ? cy : cx) * inv[static_cast<size_t>(m % q)];
          co[d] = std::cos(a);
          si[d] = std::sin(a);
        }
      }
    }
  } else {
    // V-JEPA 2: the head splits into frame/row/col parts of
    // s = 2 * ((hd / 3) / 2) dims each (the rest is not rotated); in each
    // part omega_k = 10000^(-k / (s/2)), the tables repeat [f0..f_{s/2-1}]
    // twice while the rotation pairs neighbours (2i, 2i+1): the upstream
    // quirk, kept because the checkpoints were trained with it.
    const int64_t s = 2 * ((hd / 3) / 2), half = s / 2;
    r.dims = 3 * s;
    r.cos = Tensor({N, r.dims});
    r.sin = Tensor({N, r.dims});
    // Token t's (frame, row, col) on the grid the positions are taken from.
    const bool actual = options_.rope_grid == RopeGrid::kActual;
    const int64_t rows = actual ? gh : pos_grid_, cols = actual ? gw : pos_grid_;
    std::vector<float> omega(static_cast<size_t>(half));
    for (int64_t k = 0; k < half; ++k) {
      const float e = static_cast<float>(k) / (static_cast<float>(s) / 2.0f);
      omega[static_cast<size_t>(k)] = 1.0f / std::pow(10000.0f, e);
    }
    for (int64_t t = 0; t < N; ++t) {
      const int64_t frame = t / (rows * cols), in_frame = t % (rows * cols);
      const int64_t pos[3] = {frame, in_frame / cols, in_frame % cols};
      float* co = r.cos.data() + t * r.dims;
      float* si = r.sin.data() + t * r.dims;
      for (int part = 0; part < 3; ++part) {
        for (int64_t d = 0; d < s; ++d) {
          const float a = static_cast<float>(pos[part]) * omega[static_cast<size_t>(d % half)];
          co[part * s + d] = std::cos(a);
          si[part * s + d] = std::sin(a);
        }
      }
    }
  }
  Rope& placed = rope_cache_.emplace(key, std::move(r)).first->second;
  placed.dcos = place(placed.cos);
  placed.dsin = place(placed.sin);
  return placed;
}

VisionEncoder::Output VisionEncoder::forward(const float* pixels, int64_t B, int64_t h, int64_t w) {
  check_input(B, h, w);
  if (backend_.host_memory()) return run(pixels, B, h, w);
  backend_.upload(pixels_, pixels, B * config_.channels * h * w);
  return run(pixels_, B, h, w);
}

VisionEncoder::Output VisionEncoder::forward_input(int64_t B, int64_t h, int64_t w) {
  check_input(B, h, w);
  return run(pixels_, B, h, w);
}

void VisionEncoder::check_input(int64_t B, int64_t h, int64_t w) const {
  const auto& c = config_;
  const int64_t p = c.patch;
  if (B < 1 || B > options_.max_batch) {
    throw Error("VisionEncoder::forward: batch " + std::to_string(B) + " outside 1.." +
                std::to_string(options_.max_batch));
  }
  if (h <= 0 || w <= 0 || h % p != 0 || w % p != 0) {
    throw Error("VisionEncoder::forward: image " + std::to_string(h) + "x" + std::to_string(w) +
                " is not a positive multiple of the patch size " + std::to_string(p));
  }
  const int64_t T = c.prefix_tokens() + (h / p) * (w / p);
  if (T > max_tokens_) {
    throw Error("VisionEncoder::forward: image " + std::to_string(h) + "x" + std::to_string(w) + " needs " +
                std::to_string(T) + " tokens, buffers hold " + std::to_string(max_tokens_) +
                " (raise image_h/image_w in the encoder options)");
  }
}

// Patch embedding through the final norm, into out_: operators only (no
// host access), so that a graph can record it.
void VisionEncoder::enqueue_layers(const float* px, int64_t B, int64_t h, int64_t w, const float* pos,
                                   const Rope* rope) {
  const auto& c = config_;
  const int64_t D = c.hidden, p = c.patch, P = c.prefix_tokens();
  const int64_t gh = h / p, gw = w / p, N = gh * gw, T = P + N;
  const int64_t M = B * T;

  // Embeddings: [CLS (+ its position), registers, patches (+ positions)],
  // assembled with the seam's operators (backend memory).
  using engine::ConstMatrixView;
  using engine::MatrixView;
  backend_.patch_embed(engine::ImageBatch{px, B, c.channels, h, w}, p, ConstMatrixView(d_patch_w_, D, c.channels * p * p),
                       d_patch_b_, im2col_, MatrixView(attn_, B * N, D));
  const double patch_flops = 2.0 * static_cast<double>(B * N) * static_cast<double>(c.channels * p * p) *
                             static_cast<double>(D);
  float* x = x_;
  for (int64_t b = 0; b < B; ++b) {
    float* row = x + b * T * D;
    if (P > 0) backend_.copy(row, d_prefix_, P * D);
    backend_.copy(row + P * D, attn_ + b * N * D, N * D);
    if (pos != nullptr) backend_.add_rows(MatrixView(row + P * D, N, D), ConstMatrixView(pos, N, D), {1, N});
  }

  const int64_t hd = D / c.heads;
  const int64_t H = c.mlp_hidden;
  const float eps = static_cast<float>(c.eps);
  const MatrixView xm(x, M, D), hm(h_, M, D), qkv(qkv_, M, 3 * D), attn(attn_, M, D);
  engine::AttentionParams ap;
  ap.batch = B;
  ap.heads = c.heads;
  ap.scale = 1.0f / std::sqrt(static_cast<float>(hd));
  // Each block: x += ls1 * Attn(LN1 x); x += ls2 * MLP(LN2 x) (blocks.hpp).
  // The residual add and the following norm (LN2, the next block's LN1, the
  // final norm) are one fused pass; each sublayer writes its output over its
  // input norm (y = h).
  detail::OpCounter ops(backend_);
  const detail::BlockBuffers buf{hm, qkv, attn, hm, MatrixView(mlp_, M, c.gated ? 2 * H : H),
                                 c.gated ? MatrixView(gate_, M, H) : MatrixView()};
  engine::RopeParams rp;
  detail::SelfAttentionSpec spec;
  spec.params = ap;
  if (rope != nullptr) {
    // Queries and keys of the patch tokens (DINOv3) or of all tokens (V-JEPA 2).
    rp.batch = B;
    rp.first = P;
    rp.heads = c.heads;
    rp.cos = rope->dcos;
    rp.sin = rope->dsin;
    rp.rot_dims = rope->dims;
    rp.pairing = c.family == VitFamily::kDinov3 ? engine::RopePairing::kHalf : engine::RopePairing::kInterleaved;
    spec.rope = &rp;
  }
  backend_.layernorm(xm, engine::Norm{layers_[0].d.n1_g, layers_[0].d.n1_b, eps}, hm);
  for (size_t li = 0; li < layers_.size(); ++li) {
    const auto& L = layers_[li];
    detail::self_attention_sublayer(ops, L.pre, spec, xm, buf, engine::Norm{L.d.n2_g, L.d.n2_b, eps});
    const bool last = li + 1 == layers_.size();
    const engine::Norm next{last ? d_final_g_ : layers_[li + 1].d.n1_g, last ? d_final_b_ : layers_[li + 1].d.n1_b,
                            eps};
    detail::mlp_sublayer(ops, L.pre, xm, buf, &next, last ? MatrixView(out_, M, D) : hm);
  }
  last_flops_ += ops.flops + patch_flops;
}

VisionEncoder::Output VisionEncoder::run(const float* px, int64_t B, int64_t h, int64_t w) {
  const auto& c = config_;
  const int64_t D = c.hidden, p = c.patch, R = c.registers, P = c.prefix_tokens();
  const int64_t gh = h / p, gw = w / p, N = gh * gw, T = P + N;
  const float* pos = pos_.size() > 0 ? position_embedding(gh, gw) : nullptr;
  const Rope* rope =
      c.family == VitFamily::kDinov3 || c.family == VitFamily::kVjepa2 ? &rope_tables(gh, gw) : nullptr;
  const int64_t M = B * T;

  // Everything between the pixels and the download depends only on the
  // shape, the pixel buffer and the tables fixed per grid: one graph per key.
  struct Region {
    VisionEncoder* self;
    const float *px, *pos;
    const Rope* rope;
    int64_t B, h, w;
  } region{this, px, pos, rope, B, h, w};
  const uint64_t shape[4] = {reinterpret_cast<uintptr_t>(px), static_cast<uint64_t>(B), static_cast<uint64_t>(h),
                             static_cast<uint64_t>(w)};
  const Region* r = &region;  // captured alone: the std::function stores it without allocating
  const std::function<void()> ops = [r] { r->self->enqueue_layers(r->px, r->B, r->h, r->w, r->pos, r->rope); };
  // The flops enqueue_layers counts depend on the shape only, not the pixel buffer.
  last_flops_ = 0;
  detail::counted_region(*graphs_, hash64(shape, sizeof(shape)), ops, last_flops_, region_flops_,
                         hash64(shape + 1, sizeof(shape) - sizeof(shape[0])));

  const float* result = out_;
  if (!backend_.host_memory()) {
    backend_.download(out_host_.data(), out_, M * D);
    result = out_host_.data();
  }

  Output o;
  o.batch = B;
  o.tokens = T;
  o.patches = N;
  o.dim = D;
  o.registers = R;
  o.grid_h = gh;
  o.grid_w = gw;
  for (int64_t b = 0; b < B; ++b) {
    const float* seq = result + b * T * D;
    if (c.cls) std::memcpy(cls_out_.data() + b * D, seq, static_cast<size_t>(D) * 4);
    if (R > 0) std::memcpy(reg_out_.data() + b * R * D, seq + (c.cls ? D : 0), static_cast<size_t>(R * D) * 4);
    float* pt = patches_out_.data() + b * N * D;
    std::memcpy(pt, seq + P * D, static_cast<size_t>(N * D) * 4);
    float* pooled = pooled_out_.data() + b * D;
    for (int64_t d = 0; d < D; ++d) pooled[d] = 0.0f;
    for (int64_t t = 0; t < N; ++t) {
      for (int64_t d = 0; d < D; ++d) pooled[d] += pt[t * D + d];
    }
    for (int64_t d = 0; d < D; ++d) pooled[d] /= static_cast<float>(N);
  }
  o.last_hidden = result;
  o.patch_tokens = patches_out_.data();
  o.cls = c.cls ? cls_out_.data() : nullptr;
  o.register_tokens = R > 0 ? reg_out_.data() : nullptr;
  o.pooled = pooled_out_.data();
  o.prenorm = backend_.host_memory() ? x_ : nullptr;
  return o;
}

}  // namespace pp::models
