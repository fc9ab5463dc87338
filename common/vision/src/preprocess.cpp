#include "pp/vision/preprocess.hpp"

#include <algorithm>
#include <cmath>
#include <filesystem>

#include "preprocess_detail.hpp"
#include "pp/engine/json_config.hpp"
#include "pp/util/checksum.hpp"
#include "pp/util/error.hpp"

namespace pp::vision {

PreprocessConfig PreprocessConfig::dinov2_default() { return PreprocessConfig{}; }

PreprocessConfig PreprocessConfig::defaults_for(const std::string& model_type, int64_t image_size) {
  PreprocessConfig c;
  if (model_type == "dinov2" || model_type == "dinov2_with_registers") return c;
  const int64_t s = image_size > 0 ? image_size : 224;
  c.bilinear = true;
  c.antialias = true;
  if (model_type == "dinov3_vit" || model_type == "DINOv3ViT" || model_type == "siglip" ||
      model_type == "siglip_vision_model") {
    c.resize = Resize::kFixed;
    c.resize_h = c.resize_w = s;
    c.center_crop = false;
    c.crop_h = c.crop_w = s;
    if (model_type != "dinov3_vit" && model_type != "DINOv3ViT") {
      // SigLIP 2's shipped processor (bilinear, 0.5/0.5); SiglipImageProcessor's
      // class default, which SigLIP 1 files state, is bicubic.
      for (int k = 0; k < 3; ++k) c.mean[k] = c.std[k] = 0.5;
    } else {
      c.round_to_uint8 = false;  // DINOv3ViTImageProcessorFast rescales before resizing
    }
    return c;
  }
  if (model_type == "vjepa2") {
    // VJEPA2VideoProcessor: crop 256, shortest edge int(256 * 256 / 224) = 292.
    const int64_t crop = image_size > 0 ? image_size : 256;
    c.resize = Resize::kShortestEdge;
    c.shortest_edge = crop * 256 / 224;
    c.center_crop = true;
    c.crop_h = c.crop_w = crop;
    return c;
  }
  throw Error("preprocessing defaults: unknown model_type \"" + model_type +
              "\" (expected dinov2, dinov2_with_registers, dinov3_vit, siglip, siglip_vision_model or vjepa2)");
}

PreprocessConfig PreprocessConfig::from_hf(const std::string& path) {
  engine::JsonConfig j(path);
  PreprocessConfig c;
  c.resize = j.get_bool("do_resize", true) ? PreprocessConfig::Resize::kShortestEdge : PreprocessConfig::Resize::kNone;
  if (c.resize != PreprocessConfig::Resize::kNone) {
    if (j.has("size/shortest_edge")) {
      c.shortest_edge = j.get_int("size/shortest_edge");
    } else if (j.has("size") && !j.has("size/height")) {
      c.shortest_edge = j.get_int("size");  // older processors: an integer = shortest edge
    } else if (j.has("size/height") && j.has("size/width")) {
      c.resize = PreprocessConfig::Resize::kFixed;
      c.resize_h = j.get_int("size/height");
      c.resize_w = j.get_int("size/width");
    } else if (j.has("size")) {
      throw Error(path + ": key 'size': expected {\"shortest_edge\": N} or {\"height\": H, \"width\": W}");
    }
    const int64_t resample = j.get_int("resample", 3);
    if (resample != 3 && resample != 2) {
      throw Error(path + ": key 'resample': expected 3 (PIL bicubic) or 2 (PIL bilinear), got " +
                  std::to_string(resample));
    }
    c.bilinear = resample == 2;
  }
  // DINOv3's fast processor rescales (to float) before resizing: no 8-bit
  // rounding of the resized image.
  if (j.get_string("image_processor_type", "") == "DINOv3ViTImageProcessorFast") c.round_to_uint8 = false;
  // VJEPA2VideoProcessor crops by default and derives its resize from the
  // crop (shortest edge int(crop * 256 / 224)) whatever `size` says.
  const bool vjepa2 = j.get_string("video_processor_type", j.get_string("processor_class", "")) == "VJEPA2VideoProcessor";
  c.center_crop = j.get_bool("do_center_crop", vjepa2);
  if (c.center_crop) {
    if (j.has("crop_size/height") || j.has("crop_size/width")) {
      c.crop_h = j.get_int("crop_size/height");
      c.crop_w = j.get_int("crop_size/width");
    } else {
      // Older processors give one integer: a square crop (HF get_size_dict).
      c.crop_h = c.crop_w = j.get_int("crop_size", vjepa2 ? 256 : 224);
    }
  }
  if (vjepa2 && c.center_crop && c.resize != Resize::kNone) {
    c.resize = Resize::kShortestEdge;
    c.shortest_edge = c.crop_h * 256 / 224;
  }
  c.rescale = j.get_bool("do_rescale", true) ? j.get_double("rescale_factor", 1.0 / 255.0) : 1.0;
  c.normalize = j.get_bool("do_normalize", true);
  if (c.normalize) {
    auto mean = j.get_doubles("image_mean", {0.485, 0.456, 0.406});
    auto sd = j.get_doubles("image_std", {0.229, 0.224, 0.225});
    if (mean.size() != 3 || sd.size() != 3) {
      throw Error(path + ": keys 'image_mean'/'image_std': expected 3 values each, got " + std::to_string(mean.size()) +
                  " and " + std::to_string(sd.size()));
    }
    for (int k = 0; k < 3; ++k) {
      if (sd[static_cast<size_t>(k)] <= 0) throw Error(path + ": key 'image_std': expected values > 0");
      c.mean[k] = mean[static_cast<size_t>(k)];
      c.std[k] = sd[static_cast<size_t>(k)];
    }
  }
  return c;
}

PreprocessConfig PreprocessConfig::for_model(const std::string& model_dir) {
  for (const char* name : {"/preprocessor_config.json", "/video_preprocessor_config.json"}) {
    const std::string path = model_dir + name;
    if (std::filesystem::exists(path)) return from_hf(path);
  }
  engine::JsonConfig j(model_dir + "/config.json");
  const std::string mt = j.get_string("model_type");
  int64_t size = 0;  // DINOv2's 518 is its position grid, not its input: keep 224
  if (mt == "dinov3_vit" || mt == "DINOv3ViT") size = j.get_int("image_size", 224);
  if (mt == "siglip") size = j.get_int("vision_config/image_size", 224);
  if (mt == "siglip_vision_model") size = j.get_int("image_size", 224);
  if (mt == "vjepa2") size = j.get_int("crop_size", 256);
  return defaults_for(mt, size);
}

std::pair<int64_t, int64_t> PreprocessConfig::resized_size(int64_t h, int64_t w) const {
  switch (resize) {
    case Resize::kNone: return {h, w};
    case Resize::kFixed: return {resize_h, resize_w};
    case Resize::kShortestEdge: {
      // HF get_resize_output_image_size(default_to_square=False): the short
      // side becomes `shortest_edge`, the long side int(size * long / short).
      const bool h_short = h <= w;
      const int64_t s = h_short ? h : w, l = h_short ? w : h;
      const int64_t new_l = static_cast<int64_t>(static_cast<double>(shortest_edge) * static_cast<double>(l) /
                                                 static_cast<double>(s));
      return h_short ? std::make_pair(shortest_edge, new_l) : std::make_pair(new_l, shortest_edge);
    }
  }
  return {h, w};
}

std::pair<int64_t, int64_t> PreprocessConfig::output_size(int64_t h, int64_t w) const {
  auto r = resized_size(h, w);
  return center_crop ? std::make_pair(crop_h, crop_w) : r;
}

Preprocessor::Preprocessor(PreprocessConfig config) : config_(config) {}
Preprocessor::~Preprocessor() = default;

uint64_t Preprocessor::fingerprint() const noexcept {
  const PreprocessConfig& c = config_;
  const double v[] = {static_cast<double>(c.resize), static_cast<double>(c.shortest_edge),
                      static_cast<double>(c.resize_h), static_cast<double>(c.resize_w), c.antialias ? 1.0 : 0.0,
                      c.center_crop ? 1.0 : 0.0, static_cast<double>(c.crop_h), static_cast<double>(c.crop_w),
                      c.round_to_uint8 ? 1.0 : 0.0, c.rescale, c.normalize ? 1.0 : 0.0, c.mean[0], c.mean[1],
                      c.mean[2], c.std[0], c.std[1], c.std[2]};
  const uint64_t h = hash64(v, sizeof(v), 0x70726570);
  // Bicubic configs keep the fingerprints they had before bilinear existed.
  return c.bilinear ? hash64("bilinear", 8, h) : h;
}

void Preprocessor::run(const uint8_t* image, int64_t h, int64_t w, ChannelOrder order, float* dst) {
  detail::check_input(config_, h, w);
  const auto [rh, rw] = config_.resized_size(h, w);
  const auto [oh, ow] = config_.output_size(h, w);
  // HWC bytes -> RGB float planes (0..255).
  if (planes_.size() < static_cast<size_t>(3 * h * w)) planes_.resize(static_cast<size_t>(3 * h * w));
  const int r_src = order == ChannelOrder::kRGB ? 0 : 2, b_src = 2 - r_src;
  float* P = planes_.data();
  for (int64_t i = 0; i < h * w; ++i) {
    P[i] = image[3 * i + r_src];
    P[h * w + i] = image[3 * i + 1];
    P[2 * h * w + i] = image[3 * i + b_src];
  }
  const float* src = P;
  if (rh != h || rw != w) {
    auto key = std::make_pair(h, w);
    auto it = resamplers_.find(key);
    if (it == resamplers_.end()) {
      it = resamplers_.emplace(key, engine::BicubicResampler(h, w, detail::resample_spec(config_, rh, rw), 3)).first;
    }
    if (resized_.size() < static_cast<size_t>(3 * rh * rw)) resized_.resize(static_cast<size_t>(3 * rh * rw));
    it->second.run(P, 3, resized_.data());
    src = resized_.data();
  }
  // HF center_crop: top = (h - crop) // 2, left = (w - crop) // 2.
  const int64_t top = (rh - oh) / 2, left = (rw - ow) / 2;
  for (int c = 0; c < 3; ++c) {
    float scale = 1.0f, shift = 0.0f;
    detail::channel_affine(config_, c, &scale, &shift);
    for (int64_t y = 0; y < oh; ++y) {
      const float* row = src + (c * rh + top + y) * rw + left;
      float* out = dst + (c * oh + y) * ow;
      for (int64_t x = 0; x < ow; ++x) {
        float v = row[x];
        if (config_.round_to_uint8 && src != P) v = std::min(255.0f, std::max(0.0f, std::nearbyint(v)));
        out[x] = v * scale - shift;
      }
    }
  }
}

}  // namespace pp::vision
