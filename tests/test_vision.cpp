// Preprocessing: HF processor semantics (sizes, crop, rescale, normalise),
// channel order, preprocessor_config.json parsing and its errors.

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <random>
#include <string>
#include <vector>

#include "alloc_counter.hpp"
#include "pp/engine/cuda_backend.hpp"
#include "pp/engine/cuda_image.hpp"
#include "pp/engine/interpolate.hpp"
#include "pp/vision/device_preprocess.hpp"
#include "pp/vision/preprocess.hpp"
#include "support_core.hpp"

namespace {

using pp::vision::ChannelOrder;
using pp::vision::PreprocessConfig;
using pp::vision::Preprocessor;

TEST(Preprocess, ShortestEdgeThenCenterCropSizes) {
  PreprocessConfig c = PreprocessConfig::dinov2_default();
  EXPECT_EQ(c.resized_size(480, 640), std::make_pair(int64_t{256}, int64_t{341}));
  EXPECT_EQ(c.resized_size(640, 480), std::make_pair(int64_t{341}, int64_t{256}));
  EXPECT_EQ(c.output_size(480, 640), std::make_pair(int64_t{224}, int64_t{224}));
}

TEST(Preprocess, ConstantImageNormalisesExactlyAndChannelOrderIsHonoured) {
  Preprocessor p(PreprocessConfig::dinov2_default());
  const int64_t h = 300, w = 400;
  std::vector<uint8_t> rgb(static_cast<size_t>(h * w * 3));
  for (int64_t i = 0; i < h * w; ++i) {
    rgb[3 * i] = 200;
    rgb[3 * i + 1] = 100;
    rgb[3 * i + 2] = 10;
  }
  std::vector<float> out(3 * 224 * 224);
  p.run(rgb.data(), h, w, ChannelOrder::kRGB, out.data());
  // A constant image stays constant through the (normalised) bicubic filter.
  EXPECT_NEAR(out[0], (200 / 255.0 - 0.485) / 0.229, 1e-5);
  EXPECT_NEAR(out[224 * 224 + 5], (100 / 255.0 - 0.456) / 0.224, 1e-5);
  EXPECT_NEAR(out[2 * 224 * 224 + 224 * 100 + 7], (10 / 255.0 - 0.406) / 0.225, 1e-5);
  // The same bytes read as BGR swap the first and last planes.
  std::vector<float> bgr(out.size());
  p.run(rgb.data(), h, w, ChannelOrder::kBGR, bgr.data());
  EXPECT_NEAR(bgr[0], (10 / 255.0 - 0.485) / 0.229, 1e-5);
  EXPECT_NEAR(bgr[2 * 224 * 224], (200 / 255.0 - 0.406) / 0.225, 1e-5);
}

TEST(Preprocess, ResizedPixelsAreRoundedLikePil) {
  PreprocessConfig c;
  c.resize = PreprocessConfig::Resize::kFixed;
  c.resize_h = 2;
  c.resize_w = 2;
  c.center_crop = false;
  c.normalize = false;
  c.rescale = 1.0;
  Preprocessor p(c);
  // A 4x4 checkerboard of 0/255 averages to ~127.5 per 2x2 block: rounded.
  std::vector<uint8_t> img(4 * 4 * 3);
  for (int y = 0; y < 4; ++y)
    for (int x = 0; x < 4; ++x)
      for (int k = 0; k < 3; ++k) img[(y * 4 + x) * 3 + k] = ((x + y) % 2) ? 255 : 0;
  std::vector<float> out(3 * 2 * 2);
  p.run(img.data(), 4, 4, ChannelOrder::kRGB, out.data());
  for (float v : out) EXPECT_EQ(v, std::nearbyint(v)) << "resized values are whole 8-bit levels";
}

TEST(Preprocess, HfConfigParsingAndErrors) {
  auto dir = pp::test::temp_dir();
  std::ofstream(dir + "/p.json") << R"({"do_resize": true, "size": {"height": 224, "width": 224}, "resample": 3,
    "do_center_crop": false, "do_rescale": true, "rescale_factor": 0.00392156862745098,
    "do_normalize": true, "image_mean": [0.5, 0.5, 0.5], "image_std": [0.5, 0.5, 0.5]})";
  PreprocessConfig c = PreprocessConfig::from_hf(dir + "/p.json");
  EXPECT_EQ(c.resize, PreprocessConfig::Resize::kFixed);
  EXPECT_EQ(c.resize_h, 224);
  EXPECT_FALSE(c.center_crop);
  EXPECT_DOUBLE_EQ(c.mean[1], 0.5);
  EXPECT_FALSE(c.bilinear);
  std::ofstream(dir + "/bilinear.json") << R"({"size": {"shortest_edge": 256}, "resample": 2})";
  EXPECT_TRUE(PreprocessConfig::from_hf(dir + "/bilinear.json").bilinear);
  std::ofstream(dir + "/bad.json") << R"({"size": {"shortest_edge": 256}, "resample": 0})";
  try {
    PreprocessConfig::from_hf(dir + "/bad.json");
    FAIL();
  } catch (const pp::Error& e) {
    EXPECT_NE(std::string(e.what()).find("key 'resample': expected 3 (PIL bicubic) or 2 (PIL bilinear), got 0"),
              std::string::npos)
        << e.what();
  }
  std::ofstream(dir + "/std.json") << R"({"image_std": [0.5, 0.5]})";
  EXPECT_THROW(PreprocessConfig::from_hf(dir + "/std.json"), pp::Error);
  Preprocessor p(PreprocessConfig::dinov2_default());
  std::vector<uint8_t> tiny(3 * 3 * 3);
  std::vector<float> out(3 * 224 * 224);
  EXPECT_THROW(p.run(tiny.data(), 0, 3, ChannelOrder::kRGB, out.data()), pp::Error);
  std::filesystem::remove_all(dir);
}

}  // namespace

// ---------------------------------------------------------------- preprocessing on the GPU
// The tap tables exported from the resampler (engine::resample_taps), cut to
// the crop (vision::PreprocessTables), and the two-pass / round / normalise
// code the CUDA kernels run (engine::resize_normalize_host, the same
// per-pixel source) against Preprocessor::run; then DevicePreprocessor on a
// GPU against both (CudaPreprocess.*, skipped without one).

namespace {

using pp::engine::ResampleSpec;
using pp::engine::ResampleTables;
using pp::engine::ResampleTaps;
using pp::vision::DevicePreprocessor;
using pp::vision::PreprocessTables;
using Resize = PreprocessConfig::Resize;

// Gradients, hard-edged patches and noise: smooth areas, overshoot at the
// edges (clamping) and every byte value.
std::vector<uint8_t> test_image(int64_t h, int64_t w, uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_int_distribution<int> noise(-40, 40);
  std::vector<uint8_t> img(static_cast<size_t>(h * w * 3));
  for (int64_t y = 0; y < h; ++y) {
    for (int64_t x = 0; x < w; ++x) {
      for (int64_t k = 0; k < 3; ++k) {
        int v = static_cast<int>((x * 255 / w + y * 128 / h + k * 60 + seed) % 256);
        if ((x / 37 + y / 23) % 5 == 0) v = (v * 7) % 2 == 0 ? 0 : 255;
        v = std::clamp(v + noise(rng), 0, 255);
        img[static_cast<size_t>((y * w + x) * 3 + k)] = static_cast<uint8_t>(v);
      }
    }
  }
  return img;
}

struct ParityCase {
  std::string name;
  PreprocessConfig cfg;
  int64_t h, w;
  ChannelOrder order;
};

std::vector<ParityCase> parity_cases() {
  std::vector<ParityCase> cases;
  const std::pair<int64_t, int64_t> camera[] = {{480, 640}, {720, 1280}, {500, 300}, {300, 500}};
  auto add_camera_sizes = [&](const std::string& name, const PreprocessConfig& c) {
    for (auto [h, w] : camera) {
      cases.push_back({name + ", " + std::to_string(w) + "x" + std::to_string(h), c, h, w, ChannelOrder::kRGB});
    }
  };
  const PreprocessConfig dinov2 = PreprocessConfig::dinov2_default();
  add_camera_sizes("dinov2 (shortest edge 256 bicubic AA, crop 224)", dinov2);
  add_camera_sizes("siglip2 (224x224 bilinear)", PreprocessConfig::defaults_for("siglip"));
  add_camera_sizes("dinov3 (224x224 bilinear, unrounded)", PreprocessConfig::defaults_for("dinov3_vit"));
  const PreprocessConfig vjepa2 = PreprocessConfig::defaults_for("vjepa2");
  add_camera_sizes("vjepa2 (shortest edge 292 bilinear, crop 256)", vjepa2);
  PreprocessConfig plain = dinov2;
  plain.antialias = false;
  add_camera_sizes("plain bicubic (shortest edge 256, crop 224)", plain);
  PreprocessConfig crop_only = dinov2;
  crop_only.resize = Resize::kNone;
  add_camera_sizes("no resize, crop 224", crop_only);
  PreprocessConfig odd_crop = dinov2;
  odd_crop.crop_h = 223;
  odd_crop.crop_w = 225;
  add_camera_sizes("dinov2, odd crop 223x225", odd_crop);

  cases.push_back({"dinov2, BGR, 640x480", dinov2, 480, 640, ChannelOrder::kBGR});
  cases.push_back({"plain bicubic, BGR, 1280x720", plain, 720, 1280, ChannelOrder::kBGR});
  cases.push_back({"vjepa2, BGR, 300x500", vjepa2, 500, 300, ChannelOrder::kBGR});
  cases.push_back({"no resize, BGR, 640x480", crop_only, 480, 640, ChannelOrder::kBGR});

  PreprocessConfig up = dinov2;  // upscaling to a fixed 224x224, no crop
  up.resize = Resize::kFixed;
  up.center_crop = false;
  cases.push_back({"upscale bicubic AA, 150x100 -> 224x224", up, 100, 150, ChannelOrder::kRGB});
  PreprocessConfig up_plain = up;
  up_plain.antialias = false;
  cases.push_back({"upscale plain bicubic, 150x100 -> 224x224", up_plain, 100, 150, ChannelOrder::kRGB});
  PreprocessConfig up_bilinear = up;
  up_bilinear.bilinear = true;
  cases.push_back({"upscale bilinear, 90x120 -> 224x224", up_bilinear, 120, 90, ChannelOrder::kRGB});
  cases.push_back({"dinov2, upscale 200x180 -> 284x256, crop 224", dinov2, 180, 200, ChannelOrder::kRGB});

  PreprocessConfig width_only = dinov2;  // 480x640 -> 480x320: only the width changes
  width_only.resize = Resize::kFixed;
  width_only.resize_h = 480;
  width_only.resize_w = 320;
  cases.push_back({"only the width resized, bicubic AA, 640x480 -> 320x480, crop 224", width_only, 480, 640,
                   ChannelOrder::kRGB});
  PreprocessConfig width_only_plain = width_only;
  width_only_plain.antialias = false;
  cases.push_back({"only the width resized, plain bicubic", width_only_plain, 480, 640, ChannelOrder::kRGB});
  PreprocessConfig height_only = width_only;  // 480x640 -> 240x640
  height_only.resize_h = 240;
  height_only.resize_w = 640;
  height_only.bilinear = true;
  cases.push_back({"only the height resized, bilinear, 640x480 -> 640x240, crop 224", height_only, 480, 640,
                   ChannelOrder::kRGB});
  PreprocessConfig height_only_plain = height_only;
  height_only_plain.bilinear = false;
  height_only_plain.antialias = false;
  cases.push_back({"only the height resized, plain bicubic", height_only_plain, 480, 640, ChannelOrder::kBGR});
  return cases;
}

// `got` against Preprocessor::run's `want` ([3, oh, ow] per image). Unrounded:
// within 1e-4 (relative above 1). Rounded to 8-bit levels: no pixel more than
// one level (rescale / std of its channel) off, and at most 0.1% of them off
// at all (rounding ties the float differences can flip).
void expect_matches_cpu(const PreprocessConfig& cfg, bool rounded, const float* got, const float* want, int64_t oh,
                        int64_t ow, const std::string& what) {
  const int64_t plane = oh * ow;
  int64_t off = 0, beyond = 0;
  double worst = 0.0;
  int64_t worst_at = -1;
  for (int c = 0; c < 3; ++c) {
    const double level = cfg.rescale / (cfg.normalize ? cfg.std[c] : 1.0);
    for (int64_t i = 0; i < plane; ++i) {
      const double g = got[c * plane + i], e = want[c * plane + i];
      const double d = std::fabs(g - e), tol = 1e-4 * std::max(1.0, std::fabs(e));
      if (!(d <= worst)) {  // NaN counts as the worst
        worst = std::isnan(d) ? 1e30 : d;
        worst_at = c * plane + i;
      }
      if (d > tol || std::isnan(d)) ++off;
      if (rounded ? !(d <= level + tol) : !(d <= tol)) ++beyond;
    }
  }
  EXPECT_EQ(beyond, 0) << what << (rounded ? " (rounded)" : " (unrounded)") << ": worst |diff| " << worst
                       << " at element " << worst_at;
  if (rounded) {
    EXPECT_LE(off, std::max<int64_t>(1, 3 * plane / 1000))
        << what << ": " << off << " of " << 3 * plane << " values differ (more than rounding ties)";
  }
}

PreprocessConfig unrounded(PreprocessConfig c) {
  c.round_to_uint8 = false;
  return c;
}

// The taps applied as the kernels do (horizontal pass, then vertical), on
// float planes [in_h, in_w].
std::vector<float> apply_taps(const std::vector<float>& src, const ResampleTables& t) {
  const ResampleTaps &H = t.horizontal, &V = t.vertical;
  std::vector<float> tmp(static_cast<size_t>(V.in * H.out)), out(static_cast<size_t>(V.out * H.out));
  for (int64_t r = 0; r < V.in; ++r) {
    for (int64_t x = 0; x < H.out; ++x) {
      float acc = 0.0f;
      for (int32_t j = 0; j < H.count[static_cast<size_t>(x)]; ++j) {
        acc += src[static_cast<size_t>(r * H.in + H.start[static_cast<size_t>(x)] + j)] *
               H.weights[static_cast<size_t>(x * H.max_taps + j)];
      }
      tmp[static_cast<size_t>(r * H.out + x)] = acc;
    }
  }
  for (int64_t y = 0; y < V.out; ++y) {
    for (int64_t x = 0; x < H.out; ++x) {
      float acc = 0.0f;
      for (int32_t j = 0; j < V.count[static_cast<size_t>(y)]; ++j) {
        acc += tmp[static_cast<size_t>((V.start[static_cast<size_t>(y)] + j) * H.out + x)] *
               V.weights[static_cast<size_t>(y * V.max_taps + j)];
      }
      out[static_cast<size_t>(y * H.out + x)] = acc;
    }
  }
  return out;
}

void expect_valid_taps(const ResampleTaps& t, const std::string& what) {
  ASSERT_EQ(t.start.size(), static_cast<size_t>(t.out)) << what;
  ASSERT_EQ(t.count.size(), static_cast<size_t>(t.out)) << what;
  ASSERT_EQ(t.weights.size(), static_cast<size_t>(t.out * t.max_taps)) << what;
  for (int64_t i = 0; i < t.out; ++i) {
    const int64_t s = t.start[static_cast<size_t>(i)], n = t.count[static_cast<size_t>(i)];
    ASSERT_TRUE(s >= 0 && n >= 1 && n <= t.max_taps && s + n <= t.in)
        << what << ": window " << i << " [" << s << ", " << s + n << ") of " << t.in;
    for (int64_t j = n; j < t.max_taps; ++j) ASSERT_EQ(t.weights[static_cast<size_t>(i * t.max_taps + j)], 0.0f);
  }
}

bool is_identity(const ResampleTaps& t) {
  if (t.in != t.out || t.max_taps != 1) return false;
  for (int64_t i = 0; i < t.out; ++i) {
    if (t.start[static_cast<size_t>(i)] != i || t.count[static_cast<size_t>(i)] != 1 ||
        t.weights[static_cast<size_t>(i)] != 1.0f)
      return false;
  }
  return true;
}

TEST(PreprocessTaps, ExportedTablesReproduceTheBicubicResampler) {
  struct C {
    const char* name;
    int64_t in_h, in_w;
    ResampleSpec spec;
    bool exact;  // antialiased: the very same float operations
  };
  auto bilinear = [](ResampleSpec s) {
    s.bilinear = true;
    return s;
  };
  const C cases[] = {
      {"AA bicubic down 480x640 -> 256x341", 480, 640, pp::engine::resample_to_size(256, 341, true), true},
      {"AA bicubic up 100x150 -> 224x224", 100, 150, pp::engine::resample_to_size(224, 224, true), true},
      {"bilinear down 720x1280 -> 224x224", 720, 1280, bilinear(pp::engine::resample_to_size(224, 224, true)), true},
      {"bilinear up 90x120 -> 224x224", 90, 120, bilinear(pp::engine::resample_to_size(224, 224, true)), true},
      {"AA bicubic width only 480x640 -> 480x320", 480, 640, pp::engine::resample_to_size(480, 320, true), true},
      {"AA by factor, sizes kept 20x30 x1.02", 20, 30, pp::engine::resample_by_factor(20, 30, 1.02, 1.02, true), true},
      {"plain down 480x640 -> 256x341", 480, 640, pp::engine::resample_to_size(256, 341, false), false},
      {"plain up 100x150 -> 224x224", 100, 150, pp::engine::resample_to_size(224, 224, false), false},
      {"plain tiny 3x2 -> 7x5", 3, 2, pp::engine::resample_to_size(7, 5, false), false},
      {"plain width only 480x640 -> 480x320", 480, 640, pp::engine::resample_to_size(480, 320, false), false},
      // Height kept but its scale is 1/1.04: the plain path filters it anyway.
      {"plain by factor 20x30 x(1.04, 2)", 20, 30, pp::engine::resample_by_factor(20, 30, 1.04, 2.0, false), false},
      {"plain by factor, sizes kept 20x30 x1.02 (copy)", 20, 30,
       pp::engine::resample_by_factor(20, 30, 1.02, 1.02, false), true},
  };
  std::mt19937 rng(7);
  std::uniform_real_distribution<float> u(0.0f, 255.0f);
  for (const C& c : cases) {
    std::vector<float> src(static_cast<size_t>(c.in_h * c.in_w));
    for (float& v : src) v = u(rng);
    pp::engine::BicubicResampler r(c.in_h, c.in_w, c.spec, 1);
    std::vector<float> want(static_cast<size_t>(c.spec.out_h * c.spec.out_w));
    r.run(src.data(), 1, want.data());
    const ResampleTables t = pp::engine::resample_taps(c.in_h, c.in_w, c.spec);
    expect_valid_taps(t.horizontal, std::string(c.name) + " horizontal");
    expect_valid_taps(t.vertical, std::string(c.name) + " vertical");
    EXPECT_EQ(t.horizontal.in, c.in_w);
    EXPECT_EQ(t.vertical.in, c.in_h);
    const std::vector<float> got = apply_taps(src, t);
    ASSERT_EQ(got.size(), want.size()) << c.name;
    double worst = 0;
    for (size_t i = 0; i < got.size(); ++i) worst = std::max(worst, std::fabs(double{got[i]} - want[i]));
    if (c.exact) {
      EXPECT_EQ(worst, 0.0) << c.name << ": the antialiased tables are the resampler's, in its order";
    } else {
      EXPECT_LE(worst, 255 * 1e-5) << c.name;
    }
  }
  // Kept axes give identity taps where the resampler copies them.
  EXPECT_TRUE(is_identity(pp::engine::resample_taps(480, 640, pp::engine::resample_to_size(480, 320, true)).vertical));
  EXPECT_TRUE(is_identity(pp::engine::resample_taps(480, 640, pp::engine::resample_to_size(480, 320, false)).vertical));
  const auto kept = pp::engine::resample_taps(20, 30, pp::engine::resample_by_factor(20, 30, 1.02, 1.02, false));
  EXPECT_TRUE(is_identity(kept.vertical) && is_identity(kept.horizontal));
  EXPECT_FALSE(
      is_identity(pp::engine::resample_taps(20, 30, pp::engine::resample_by_factor(20, 30, 1.04, 2.0, false)).vertical));
  // Plain taps merge the clamped border taps: the first output of a 2x
  // upscale reads input 0 (three taps clamped onto it) and input 1.
  const auto up = pp::engine::resample_taps(4, 4, pp::engine::resample_to_size(8, 8, false)).horizontal;
  EXPECT_EQ(up.start[0], 0);
  EXPECT_EQ(up.count[0], 2);
  EXPECT_NEAR(up.weights[0] + up.weights[1], 1.0f, 1e-6);
  EXPECT_THROW(pp::engine::resample_taps(0, 4, pp::engine::resample_to_size(8, 8, false)), pp::Error);
}

TEST(PreprocessTaps, HostReferenceOfTheKernelsReproducesPreprocessor) {
  uint32_t seed = 1;
  for (const ParityCase& pc : parity_cases()) {
    const std::vector<uint8_t> img = test_image(pc.h, pc.w, seed++);
    for (bool rounded : {false, true}) {
      if (rounded && !pc.cfg.round_to_uint8) continue;
      const PreprocessConfig cfg = rounded ? pc.cfg : unrounded(pc.cfg);
      const auto [oh, ow] = cfg.output_size(pc.h, pc.w);
      std::vector<float> want(static_cast<size_t>(3 * oh * ow)), got(want.size(), -1e9f);
      Preprocessor(cfg).run(img.data(), pc.h, pc.w, pc.order, want.data());
      const PreprocessTables t = PreprocessTables::build(cfg, pc.h, pc.w);
      ASSERT_EQ(t.out_h, oh);
      ASSERT_EQ(t.out_w, ow);
      ASSERT_LE(t.row0 + t.rows, pc.h);
      t.run_on_host(img.data(), 1, pc.order, got.data());
      expect_matches_cpu(cfg, rounded, got.data(), want.data(), oh, ow, pc.name);
    }
  }
}

TEST(PreprocessTaps, TablesOnlyReadWhatTheCropNeeds) {
  // 640x480 -> 341x256 -> crop 224: the rows pass reads only the source rows
  // of the crop's 224 output rows, the columns are the crop's.
  const PreprocessTables t = PreprocessTables::build(PreprocessConfig::dinov2_default(), 480, 640);
  EXPECT_EQ(t.cols.out, 224);
  EXPECT_EQ(t.row_taps.out, 224);
  EXPECT_GT(t.row0, 0);
  EXPECT_LT(t.rows, 480);
  EXPECT_TRUE(t.round_to_uint8);
  // Crop only: identity taps and no rounding (the CPU path does not round unresized pixels).
  PreprocessConfig crop = PreprocessConfig::dinov2_default();
  crop.resize = Resize::kNone;
  const PreprocessTables c = PreprocessTables::build(crop, 480, 640);
  EXPECT_FALSE(c.round_to_uint8);
  EXPECT_EQ(c.row0, (480 - 224) / 2);
  EXPECT_EQ(c.rows, 224);
  EXPECT_EQ(c.cols.start[0], (640 - 224) / 2);
  EXPECT_EQ(c.cols.max_taps, 1);
}

TEST(PreprocessTaps, BadInputsFailLikePreprocessor) {
  auto message = [](auto&& f) {
    try {
      f();
    } catch (const pp::Error& e) {
      return std::string(e.what());
    }
    return std::string("(no error)");
  };
  PreprocessConfig crop = PreprocessConfig::dinov2_default();
  crop.resize = Resize::kNone;
  std::vector<uint8_t> small(100 * 100 * 3);
  std::vector<float> out(3 * 224 * 224);
  const std::pair<int64_t, int64_t> bad_sizes[] = {{0, 3}, {100, 100}};
  for (const auto& size : bad_sizes) {
    const int64_t h = size.first, w = size.second;
    const std::string cpu = message([&] { Preprocessor(crop).run(small.data(), h, w, ChannelOrder::kRGB, out.data()); });
    const std::string tables = message([&] { (void)PreprocessTables::build(crop, h, w); });
    EXPECT_NE(cpu.find("preprocess: "), std::string::npos) << cpu;
    EXPECT_EQ(tables, cpu);
  }
  const PreprocessTables t = PreprocessTables::build(PreprocessConfig::dinov2_default(), 300, 400);
  std::vector<float> tmp(1);
  const std::string none = message([&] {
    pp::engine::resize_normalize_host(t.host_plan(ChannelOrder::kRGB), small.data(), 0, tmp.data(), out.data());
  });
  EXPECT_NE(none.find("resize_normalize_host: expected at least one image, got 0"), std::string::npos) << none;
  pp::engine::ResizePlan bad = t.host_plan(ChannelOrder::kRGB);
  bad.row0 = 200;
  const std::string rows = message([&] { pp::engine::check_resize_plan(bad, 1, "plan"); });
  EXPECT_NE(rows.find("plan: source rows"), std::string::npos) << rows;
}

// ------------------------------------------------ on a GPU (skipped without one)

class CudaPreprocess : public ::testing::Test {
 protected:
  void SetUp() override {
    std::string why;
    if (!pp::engine::cuda_available(&why)) GTEST_SKIP() << "no GPU: " << why;
    be_ = pp::engine::make_cuda_backend(0);
  }

  // DevicePreprocessor on `n` images into device memory, downloaded.
  std::vector<float> run_device(DevicePreprocessor& dp, const std::vector<const uint8_t*>& images, int64_t h, int64_t w,
                                ChannelOrder order) {
    const auto [oh, ow] = dp.config().output_size(h, w);
    const int64_t n = static_cast<int64_t>(images.size()), size = n * 3 * oh * ow;
    pp::engine::Buffer dst = be_->allocate(size);
    dp.run(images.data(), n, h, w, order, dst.data());
    std::vector<float> out(static_cast<size_t>(size));
    be_->download(out.data(), dst.data(), size);
    return out;
  }

  std::unique_ptr<pp::engine::CudaBackend> be_;
};

TEST_F(CudaPreprocess, MatchesPreprocessorAndTheHostReference) {
  uint32_t seed = 100;
  for (const ParityCase& pc : parity_cases()) {
    const std::vector<uint8_t> img = test_image(pc.h, pc.w, seed++);
    for (bool rounded : {false, true}) {
      if (rounded && !pc.cfg.round_to_uint8) continue;
      const PreprocessConfig cfg = rounded ? pc.cfg : unrounded(pc.cfg);
      const auto [oh, ow] = cfg.output_size(pc.h, pc.w);
      std::vector<float> want(static_cast<size_t>(3 * oh * ow)), host(want.size());
      Preprocessor(cfg).run(img.data(), pc.h, pc.w, pc.order, want.data());
      PreprocessTables::build(cfg, pc.h, pc.w).run_on_host(img.data(), 1, pc.order, host.data());
      DevicePreprocessor dp(cfg, *be_);
      const std::vector<float> got = run_device(dp, {img.data()}, pc.h, pc.w, pc.order);
      expect_matches_cpu(cfg, rounded, got.data(), want.data(), oh, ow, pc.name);
      // Same per-pixel code, no FMA on either side: bit for bit.
      int64_t differ = 0;
      for (size_t i = 0; i < got.size(); ++i) differ += got[i] != host[i];
      EXPECT_EQ(differ, 0) << pc.name << (rounded ? " (rounded)" : " (unrounded)")
                           << ": values that differ from resize_normalize_host";
    }
  }
}

TEST_F(CudaPreprocess, BatchOfThreeWritesEachImageAtItsOffsetAndNothingElse) {
  struct B {
    const char* name;
    PreprocessConfig cfg;
    int64_t h, w;
  };
  PreprocessConfig plain = PreprocessConfig::dinov2_default();
  plain.antialias = false;
  const B cases[] = {{"dinov2 640x480", PreprocessConfig::dinov2_default(), 480, 640},
                     {"plain bicubic 1280x720", plain, 720, 1280},
                     {"vjepa2 300x500", PreprocessConfig::defaults_for("vjepa2"), 500, 300}};
  for (const B& b : cases) {
    const auto [oh, ow] = b.cfg.output_size(b.h, b.w);
    const int64_t per = 3 * oh * ow;
    std::vector<std::vector<uint8_t>> imgs;
    for (uint32_t s = 0; s < 3; ++s) imgs.push_back(test_image(b.h, b.w, 200 + s));
    const std::vector<const uint8_t*> ptrs = {imgs[0].data(), imgs[1].data(), imgs[2].data()};
    // A fourth image's worth of sentinels after the batch must survive.
    pp::engine::Buffer dst = be_->allocate(4 * per);
    const std::vector<float> sentinel(static_cast<size_t>(4 * per), -1234.5f);
    be_->upload(dst.data(), sentinel.data(), 4 * per);
    DevicePreprocessor dp(b.cfg, *be_);
    dp.run(ptrs.data(), 3, b.h, b.w, ChannelOrder::kBGR, dst.data());
    std::vector<float> got(static_cast<size_t>(4 * per));
    be_->download(got.data(), dst.data(), 4 * per);
    Preprocessor cpu(b.cfg);
    for (int64_t i = 0; i < 3; ++i) {
      std::vector<float> want(static_cast<size_t>(per));
      cpu.run(imgs[static_cast<size_t>(i)].data(), b.h, b.w, ChannelOrder::kBGR, want.data());
      expect_matches_cpu(b.cfg, b.cfg.round_to_uint8, got.data() + i * per, want.data(), oh, ow,
                         std::string(b.name) + ", image " + std::to_string(i) + " of 3");
    }
    EXPECT_TRUE(std::all_of(got.begin() + 3 * per, got.end(), [](float v) { return v == -1234.5f; }))
        << b.name << ": wrote past the batch";
  }
}

TEST_F(CudaPreprocess, RepeatedRunsAllocateNothingAndRepeatExactly) {
  DevicePreprocessor dp(PreprocessConfig::dinov2_default(), *be_);
  const std::vector<uint8_t> a = test_image(480, 640, 300), b = test_image(480, 640, 301);
  const std::vector<uint8_t> big = test_image(720, 1280, 302);
  const std::vector<const uint8_t*> two = {a.data(), b.data()}, one = {b.data()}, wide = {big.data()};
  const int64_t per = 3 * 224 * 224;
  pp::engine::Buffer dst = be_->allocate(2 * per);
  std::vector<float> first(static_cast<size_t>(2 * per)), again(first.size());
  // Warm-up: both sizes, the larger batch.
  dp.run(two.data(), 2, 480, 640, ChannelOrder::kRGB, dst.data());
  dp.run(wide.data(), 1, 720, 1280, ChannelOrder::kRGB, dst.data());
  dp.run(two.data(), 2, 480, 640, ChannelOrder::kRGB, dst.data());
  be_->download(first.data(), dst.data(), 2 * per);
  const int64_t allocations = dp.allocations();
  pp::test::AllocCounter::start();
  for (int i = 0; i < 10; ++i) {
    dp.run(one.data(), 1, 480, 640, ChannelOrder::kBGR, dst.data());
    dp.run(wide.data(), 1, 720, 1280, ChannelOrder::kRGB, dst.data());
    dp.run(two.data(), 2, 480, 640, ChannelOrder::kRGB, dst.data());
  }
  be_->synchronize();
  const uint64_t heap = pp::test::AllocCounter::stop();
  EXPECT_EQ(dp.allocations(), allocations) << "buffers allocated after warm-up";
  EXPECT_EQ(heap, 0u) << "heap allocations in 30 runs after warm-up";
  be_->download(again.data(), dst.data(), 2 * per);
  EXPECT_TRUE(first == again) << "the same input gave different outputs";
  // And the result is still the CPU's.
  std::vector<float> want(static_cast<size_t>(per));
  Preprocessor(PreprocessConfig::dinov2_default()).run(b.data(), 480, 640, ChannelOrder::kRGB, want.data());
  expect_matches_cpu(PreprocessConfig::dinov2_default(), true, again.data() + per, want.data(), 224, 224,
                     "second image after repeated runs");
}

TEST_F(CudaPreprocess, BadInputsFailLikePreprocessor) {
  PreprocessConfig crop = PreprocessConfig::dinov2_default();
  crop.resize = Resize::kNone;
  DevicePreprocessor dp(crop, *be_);
  pp::engine::Buffer dst = be_->allocate(3 * 224 * 224);
  std::vector<uint8_t> small(100 * 100 * 3);
  const uint8_t* p = small.data();
  auto message = [&](int64_t n, const uint8_t* const* images, int64_t h, int64_t w) {
    try {
      dp.run(images, n, h, w, ChannelOrder::kRGB, dst.data());
    } catch (const pp::Error& e) {
      return std::string(e.what());
    }
    return std::string("(no error)");
  };
  EXPECT_NE(message(0, &p, 100, 100).find("expected at least one image, got 0"), std::string::npos);
  const uint8_t* null_image = nullptr;
  EXPECT_NE(message(1, &null_image, 100, 100).find("image 0 is null"), std::string::npos);
  EXPECT_NE(message(1, &p, 0, 100).find("preprocess: empty image 0x100"), std::string::npos);
  EXPECT_NE(message(1, &p, 100, 100).find("resizes to 100x100, smaller than the crop 224x224"), std::string::npos);
}

}  // namespace
