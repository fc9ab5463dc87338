#include "pp/models/dinov2.hpp"

#include <cmath>
#include <cstring>

#include "pp/engine/interpolate.hpp"
#include "pp/engine/json_config.hpp"
#include "pp/engine/safetensors.hpp"
#include "pp/util/checksum.hpp"
#include "pp/util/error.hpp"

namespace pp::models {

using engine::Activation;
using engine::Shape;
using engine::Tensor;

Dinov2Config Dinov2Config::load(const std::string& model_dir) {
  engine::JsonConfig j(model_dir + "/config.json");
  Dinov2Config c;
  c.model_type = j.get_string("model_type");
  if (c.model_type != "dinov2" && c.model_type != "dinov2_with_registers") {
    throw Error(j.path() + ": key 'model_type': expected \"dinov2\" or \"dinov2_with_registers\", got \"" +
                c.model_type + "\"");
  }
  c.hidden = j.get_int("hidden_size");
  c.layers = j.get_int("num_hidden_layers");
  c.heads = j.get_int("num_attention_heads");
  c.patch = j.get_int("patch_size");
  c.image_size = j.get_int("image_size");
  c.channels = j.get_int("num_channels", 3);
  c.eps = j.get_double("layer_norm_eps", 1e-6);
  c.qkv_bias = j.get_bool("qkv_bias", true);
  c.swiglu = j.get_bool("use_swiglu_ffn", false);
  c.registers = c.model_type == "dinov2_with_registers" ? j.get_int("num_register_tokens", 4) : 0;
  c.layerscale = j.get_double("layerscale_value", 1.0) != 0.0;
  const double mlp_ratio = j.get_double("mlp_ratio", 4.0);
  const std::string act = j.get_string("hidden_act", "gelu");
  if (!c.swiglu && act != "gelu") {
    throw Error(j.path() + ": key 'hidden_act': expected \"gelu\" (exact), got \"" + act + "\"");
  }
  auto positive = [&](const char* key, int64_t v) {
    if (v <= 0) throw Error(j.path() + ": key '" + key + "': expected > 0, got " + std::to_string(v));
  };
  positive("hidden_size", c.hidden);
  positive("num_hidden_layers", c.layers);
  positive("num_attention_heads", c.heads);
  positive("patch_size", c.patch);
  positive("image_size", c.image_size);
  if (c.hidden % c.heads != 0) {
    throw Error(j.path() + ": hidden_size " + std::to_string(c.hidden) + " is not a multiple of num_attention_heads " +
                std::to_string(c.heads));
  }
  const int64_t hidden = static_cast<int64_t>(static_cast<double>(c.hidden) * mlp_ratio);
  // HF Dinov2SwiGLUFFN: int(hidden * 2 / 3) rounded up to a multiple of 8.
  c.mlp_hidden = c.swiglu ? (static_cast<int64_t>(static_cast<double>(hidden) * 2.0 / 3.0) + 7) / 8 * 8 : hidden;
  return c;
}

struct Dinov2::Layer {
  Tensor n1_g, n1_b, qkv_w, qkv_b, o_w, o_b, ls1, n2_g, n2_b, fc1_w, fc1_b, fc2_w, fc2_b, ls2;
};

Dinov2::Dinov2(const std::string& model_dir, const Dinov2Options& options, engine::Backend& backend)
    : config_(Dinov2Config::load(model_dir)), options_(options), backend_(backend) {
  const auto& c = config_;
  const int64_t D = c.hidden, p = c.patch, G = c.image_size / c.patch;
  antialias_ = options.antialias < 0 ? c.registers > 0 : options.antialias != 0;
  if (options.max_batch < 1) throw Error("Dinov2: max_batch must be >= 1, got " + std::to_string(options.max_batch));
  if (options.image_h % p != 0 || options.image_w % p != 0 || options.image_h <= 0 || options.image_w <= 0) {
    throw Error("Dinov2: image size " + std::to_string(options.image_h) + "x" + std::to_string(options.image_w) +
                " is not a positive multiple of the patch size " + std::to_string(p));
  }

  engine::WeightStore w(model_dir);
  // Collect every missing key first, so one error lists them all.
  std::vector<std::string> expected = {"embeddings.cls_token", "embeddings.position_embeddings",
                                       "embeddings.patch_embeddings.projection.weight",
                                       "embeddings.patch_embeddings.projection.bias", "layernorm.weight",
                                       "layernorm.bias"};
  if (c.registers > 0) expected.push_back("embeddings.register_tokens");
  for (int64_t i = 0; i < c.layers; ++i) {
    const std::string pre = "encoder.layer." + std::to_string(i) + ".";
    for (const char* k : {"norm1.weight", "norm1.bias", "attention.attention.query.weight",
                          "attention.attention.key.weight", "attention.attention.value.weight",
                          "attention.output.dense.weight", "attention.output.dense.bias", "norm2.weight",
                          "norm2.bias"}) {
      expected.push_back(pre + k);
    }
    if (c.qkv_bias) {
      for (const char* k : {"attention.attention.query.bias", "attention.attention.key.bias",
                            "attention.attention.value.bias"})
        expected.push_back(pre + k);
    }
    if (c.layerscale) {
      expected.push_back(pre + "layer_scale1.lambda1");
      expected.push_back(pre + "layer_scale2.lambda1");
    }
    if (c.swiglu) {
      for (const char* k : {"mlp.weights_in.weight", "mlp.weights_in.bias", "mlp.weights_out.weight",
                            "mlp.weights_out.bias"})
        expected.push_back(pre + k);
    } else {
      for (const char* k : {"mlp.fc1.weight", "mlp.fc1.bias", "mlp.fc2.weight", "mlp.fc2.bias"}) expected.push_back(pre + k);
    }
  }
  std::string missing;
  size_t n_missing = 0;
  for (const auto& k : expected) {
    if (!w.has(k)) {
      if (n_missing < 12) missing += "\n  " + k;
      ++n_missing;
    }
  }
  if (n_missing) {
    throw Error(model_dir + ": " + std::to_string(n_missing) + " of " + std::to_string(expected.size()) +
                " expected " + c.model_type + " weights are missing:" + missing +
                (n_missing > 12 ? "\n  ..." : ""));
  }

  Tensor pw = w.read("embeddings.patch_embeddings.projection.weight", {D, c.channels, p, p});
  pw.reshape({D, c.channels * p * p});
  patch_w_ = std::move(pw);
  patch_b_ = w.read("embeddings.patch_embeddings.projection.bias", {D});
  cls_ = w.read("embeddings.cls_token", {1, 1, D});
  pos_ = w.read("embeddings.position_embeddings", {1, 1 + G * G, D});
  if (c.registers > 0) registers_ = w.read("embeddings.register_tokens", {1, c.registers, D});
  final_g_ = w.read("layernorm.weight", {D});
  final_b_ = w.read("layernorm.bias", {D});
  const int64_t H = c.mlp_hidden;
  for (int64_t i = 0; i < c.layers; ++i) {
    const std::string pre = "encoder.layer." + std::to_string(i) + ".";
    Layer L;
    L.n1_g = w.read(pre + "norm1.weight", {D});
    L.n1_b = w.read(pre + "norm1.bias", {D});
    // q, k and v fused into one [3D, D] projection: one GEMM instead of three.
    L.qkv_w = Tensor({3 * D, D});
    L.qkv_b = Tensor({3 * D});
    const char* names[3] = {"query", "key", "value"};
    for (int k = 0; k < 3; ++k) {
      Tensor wk = w.read(pre + "attention.attention." + names[k] + ".weight", {D, D});
      std::memcpy(L.qkv_w.data() + k * D * D, wk.data(), static_cast<size_t>(D * D) * 4);
      if (c.qkv_bias) {
        Tensor bk = w.read(pre + "attention.attention." + names[k] + ".bias", {D});
        std::memcpy(L.qkv_b.data() + k * D, bk.data(), static_cast<size_t>(D) * 4);
      }
    }
    L.o_w = w.read(pre + "attention.output.dense.weight", {D, D});
    L.o_b = w.read(pre + "attention.output.dense.bias", {D});
    L.n2_g = w.read(pre + "norm2.weight", {D});
    L.n2_b = w.read(pre + "norm2.bias", {D});
    if (c.layerscale) {
      L.ls1 = w.read(pre + "layer_scale1.lambda1", {D});
      L.ls2 = w.read(pre + "layer_scale2.lambda1", {D});
    }
    if (c.swiglu) {
      L.fc1_w = w.read(pre + "mlp.weights_in.weight", {2 * H, D});
      L.fc1_b = w.read(pre + "mlp.weights_in.bias", {2 * H});
      L.fc2_w = w.read(pre + "mlp.weights_out.weight", {D, H});
      L.fc2_b = w.read(pre + "mlp.weights_out.bias", {D});
    } else {
      L.fc1_w = w.read(pre + "mlp.fc1.weight", {H, D});
      L.fc1_b = w.read(pre + "mlp.fc1.bias", {H});
      L.fc2_w = w.read(pre + "mlp.fc2.weight", {D, H});
      L.fc2_b = w.read(pre + "mlp.fc2.bias", {D});
    }
    layers_.push_back(std::move(L));
  }

  const uint64_t settings[3] = {static_cast<uint64_t>(options.interpolation), antialias_ ? 1u : 0u,
                                static_cast<uint64_t>(c.registers)};
  fingerprint_ = hash64(settings, sizeof(settings), w.content_hash());

  // Worst-case buffers.
  const int64_t B = options.max_batch;
  const int64_t N = (options.image_h / p) * (options.image_w / p);
  max_tokens_ = 1 + c.registers + N;
  const int64_t M = B * max_tokens_;
  x_ = Tensor({M, D});
  h_ = Tensor({M, D});
  qkv_ = Tensor({M, 3 * D});
  attn_ = Tensor({M, D});
  mlp_ = Tensor({M, c.swiglu ? 2 * H : H});
  if (c.swiglu) gate_ = Tensor({M, H});
  im2col_ = Tensor({B * N, c.channels * p * p});
  out_ = Tensor({M, D});
  patches_out_ = Tensor({B, N, D});
  cls_out_ = Tensor({B, D});
  if (c.registers > 0) reg_out_ = Tensor({B, c.registers, D});
  pooled_out_ = Tensor({B, D});
  backend_.reserve_attention(B, c.heads, max_tokens_);
  position_embedding(options.image_h / p, options.image_w / p);
}

Dinov2::~Dinov2() = default;

const float* Dinov2::position_embedding(int64_t gh, int64_t gw) {
  auto key = std::make_pair(gh, gw);
  auto it = pos_cache_.find(key);
  if (it != pos_cache_.end()) return it->second.data();
  const int64_t D = config_.hidden, G = config_.image_size / config_.patch;
  Tensor out({gh * gw, D});
  const float* patch_pos = pos_.data() + D;  // skip the CLS position
  if (gh == G && gw == G) {
    // Both HF and the hub code return the trained embedding unchanged here.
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
      throw Error("Dinov2: position embedding resampled to " + std::to_string(spec.out_h) + "x" +
                  std::to_string(spec.out_w) + ", expected " + std::to_string(rows) + "x" + std::to_string(cols));
    }
    std::vector<float> res(static_cast<size_t>(D * rows * cols));
    engine::bicubic_resample(planes.data(), D, G, G, spec, res.data());
    for (int64_t t = 0; t < rows * cols; ++t) {
      for (int64_t d = 0; d < D; ++d) out.data()[t * D + d] = res[static_cast<size_t>(d * rows * cols + t)];
    }
  }
  return pos_cache_.emplace(key, std::move(out)).first->second.data();
}

Dinov2::Output Dinov2::forward(const float* pixels, int64_t B, int64_t h, int64_t w) {
  const auto& c = config_;
  const int64_t D = c.hidden, p = c.patch, R = c.registers;
  if (B < 1 || B > options_.max_batch) {
    throw Error("Dinov2::forward: batch " + std::to_string(B) + " outside 1.." + std::to_string(options_.max_batch));
  }
  if (h <= 0 || w <= 0 || h % p != 0 || w % p != 0) {
    throw Error("Dinov2::forward: image " + std::to_string(h) + "x" + std::to_string(w) +
                " is not a positive multiple of the patch size " + std::to_string(p));
  }
  const int64_t gh = h / p, gw = w / p, N = gh * gw, T = 1 + R + N;
  if (T > max_tokens_) {
    throw Error("Dinov2::forward: image " + std::to_string(h) + "x" + std::to_string(w) + " needs " +
                std::to_string(T) + " tokens, buffers hold " + std::to_string(max_tokens_) +
                " (raise image_h/image_w in the encoder options)");
  }
  const float* pos = position_embedding(gh, gw);
  const int64_t M = B * T;

  // Embeddings: [CLS + pos0, registers, patches + pos].
  backend_.patch_embed(pixels, B, c.channels, h, w, p, patch_w_.data(), patch_b_.data(), D, im2col_.data(),
                       attn_.data());
  float* x = x_.data();
  for (int64_t b = 0; b < B; ++b) {
    float* row = x + b * T * D;
    for (int64_t d = 0; d < D; ++d) row[d] = cls_.data()[d] + pos_.data()[d];
    if (R > 0) std::memcpy(row + D, registers_.data(), static_cast<size_t>(R * D) * 4);
    const float* patches = attn_.data() + b * N * D;
    float* dst = row + (1 + R) * D;
    for (int64_t t = 0; t < N * D; ++t) dst[t] = patches[t] + pos[t];
  }

  const int64_t hd = D / c.heads;
  const float scale = 1.0f / std::sqrt(static_cast<float>(hd));
  const int64_t H = c.mlp_hidden;
  // Each block: x += ls1 * Attn(LN1 x); x += ls2 * MLP(LN2 x). The residual
  // add and the following norm (LN2, the next block's LN1, the final norm)
  // are one fused pass.
  const float eps = static_cast<float>(c.eps);
  backend_.layernorm(x, M, D, D, layers_[0].n1_g.data(), layers_[0].n1_b.data(), eps, h_.data(), D);
  for (size_t li = 0; li < layers_.size(); ++li) {
    const Layer& L = layers_[li];
    backend_.linear(h_.data(), M, D, D, L.qkv_w.data(), L.qkv_b.data(), 3 * D, qkv_.data(), 3 * D);
    const float* q = qkv_.data();
    backend_.attention(q, 3 * D, q + D, 3 * D, q + 2 * D, 3 * D, B, T, T, c.heads, hd, scale, engine::AttentionMask{},
                       attn_.data(), D);
    backend_.linear(attn_.data(), M, D, D, L.o_w.data(), L.o_b.data(), D, h_.data(), D);
    backend_.add_scaled_layernorm(x, M, D, D, h_.data(), D, c.layerscale ? L.ls1.data() : nullptr, L.n2_g.data(),
                                  L.n2_b.data(), eps, h_.data(), D);
    if (c.swiglu) {
      backend_.linear(h_.data(), M, D, D, L.fc1_w.data(), L.fc1_b.data(), 2 * H, mlp_.data(), 2 * H);
      backend_.swiglu(mlp_.data(), M, H, 2 * H, gate_.data(), H);
      backend_.linear(gate_.data(), M, H, H, L.fc2_w.data(), L.fc2_b.data(), D, h_.data(), D);
    } else {
      backend_.linear(h_.data(), M, D, D, L.fc1_w.data(), L.fc1_b.data(), H, mlp_.data(), H, Activation::kGeluExact);
      backend_.linear(mlp_.data(), M, H, H, L.fc2_w.data(), L.fc2_b.data(), D, h_.data(), D);
    }
    const bool last = li + 1 == layers_.size();
    const Tensor& g = last ? final_g_ : layers_[li + 1].n1_g;
    const Tensor& bb = last ? final_b_ : layers_[li + 1].n1_b;
    backend_.add_scaled_layernorm(x, M, D, D, h_.data(), D, c.layerscale ? L.ls2.data() : nullptr, g.data(), bb.data(),
                                  eps, last ? out_.data() : h_.data(), D);
  }

  Output o;
  o.batch = B;
  o.patches = N;
  o.dim = D;
  o.registers = R;
  o.grid_h = gh;
  o.grid_w = gw;
  for (int64_t b = 0; b < B; ++b) {
    const float* seq = out_.data() + b * T * D;
    std::memcpy(cls_out_.data() + b * D, seq, static_cast<size_t>(D) * 4);
    if (R > 0) std::memcpy(reg_out_.data() + b * R * D, seq + D, static_cast<size_t>(R * D) * 4);
    float* pt = patches_out_.data() + b * N * D;
    std::memcpy(pt, seq + (1 + R) * D, static_cast<size_t>(N * D) * 4);
    float* pooled = pooled_out_.data() + b * D;
    for (int64_t d = 0; d < D; ++d) pooled[d] = 0.0f;
    for (int64_t t = 0; t < N; ++t) {
      for (int64_t d = 0; d < D; ++d) pooled[d] += pt[t * D + d];
    }
    for (int64_t d = 0; d < D; ++d) pooled[d] /= static_cast<float>(N);
  }
  o.patch_tokens = patches_out_.data();
  o.cls = cls_out_.data();
  o.register_tokens = R > 0 ? reg_out_.data() : nullptr;
  o.pooled = pooled_out_.data();
  o.prenorm = x_.data();
  return o;
}

}  // namespace pp::models
