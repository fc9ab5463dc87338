// Parity of the DINOv3, SigLIP and V-JEPA 2 encoders against the PyTorch
// reference (tools/encoders_reference, written from the HF definitions;
// fixtures from tools/make_encoder_goldens.py in tests/data/encoders), their
// preprocessing configs, and their load errors.

#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>

#include "pp/engine/backend.hpp"
#include "pp/engine/cuda_backend.hpp"
#include "pp/engine/safetensors.hpp"
#include "pp/models/vit.hpp"
#include "pp/vision/preprocess.hpp"
#include "support_core.hpp"

namespace {

using pp::engine::SafeTensorsFile;
using pp::engine::Tensor;
using pp::test::error_of;
namespace fs = std::filesystem;

std::string fixture(const std::string& name) { return pp::test::source_dir() + "/tests/data/encoders/" + name; }

double max_abs_diff(const float* a, const float* b, int64_t n) {
  double m = 0.0;
  for (int64_t i = 0; i < n; ++i) m = std::max(m, static_cast<double>(std::fabs(a[i] - b[i])));
  return m;
}

// Runs `io` of fixture `name` and compares every output it holds.
void run_case(const std::string& name, const std::string& io_name, pp::models::RopeGrid grid, int threads = 2,
              pp::engine::Backend* on = nullptr, double tol = 1e-4) {
  const std::string dir = fixture(name);
  SafeTensorsFile io(dir + "/" + io_name);
  Tensor px = io.read("pixel_values");
  pp::models::VitOptions opt;
  opt.max_batch = px.dim(0);
  opt.image_h = px.dim(2);
  opt.image_w = px.dim(3);
  opt.rope_grid = grid;
  auto cpu = on == nullptr ? pp::engine::make_cpu_backend(threads) : nullptr;
  pp::models::VisionEncoder model(dir, opt, on != nullptr ? *on : *cpu);
  auto out = model.forward(px.data(), px.dim(0), px.dim(2), px.dim(3));
  const std::string what = name + "/" + io_name + " on " + (on != nullptr ? on->name() : "cpu");
  EXPECT_EQ(std::to_string(out.grid_h), io.metadata().at("grid_h")) << what;
  EXPECT_EQ(std::to_string(out.grid_w), io.metadata().at("grid_w")) << what;
  Tensor last = io.read("last_hidden_state");
  ASSERT_EQ(last.size(), out.batch * out.tokens * out.dim) << what;
  EXPECT_LT(max_abs_diff(out.last_hidden, last.data(), last.size()), tol) << what << " last_hidden_state";
  Tensor patches = io.read("patch_tokens");
  ASSERT_EQ(patches.size(), out.batch * out.patches * out.dim) << what;
  EXPECT_LT(max_abs_diff(out.patch_tokens, patches.data(), patches.size()), tol) << what << " patch tokens";
  if (io.has("cls_token")) {
    ASSERT_NE(out.cls, nullptr) << what;
    Tensor cls = io.read("cls_token");
    EXPECT_LT(max_abs_diff(out.cls, cls.data(), cls.size()), tol) << what << " cls";
  } else {
    EXPECT_EQ(out.cls, nullptr) << what << ": a family without CLS reports none";
  }
  if (io.has("register_tokens") && io.read("register_tokens").size() > 0) {
    ASSERT_NE(out.register_tokens, nullptr) << what;
    Tensor reg = io.read("register_tokens");
    EXPECT_LT(max_abs_diff(out.register_tokens, reg.data(), reg.size()), tol) << what << " registers";
  }
  if (io.has("pooled")) {
    Tensor pooled = io.read("pooled");
    EXPECT_LT(max_abs_diff(out.pooled, pooled.data(), pooled.size()), tol) << what << " pooled";
  }
}

TEST(Dinov3Golden, GatedMlpRegistersNonSquareGrid) {
  run_case("dinov3_gated", "io.safetensors", pp::models::RopeGrid::kActual);
  run_case("dinov3_gated", "io.safetensors", pp::models::RopeGrid::kActual, 1);
}
TEST(Dinov3Golden, PlainMlpNoRegistersBatchOfTwo) {
  run_case("dinov3_plain", "io.safetensors", pp::models::RopeGrid::kActual);
}
TEST(SiglipGolden, TrainedGrid) { run_case("siglip", "io.safetensors", pp::models::RopeGrid::kActual); }
TEST(SiglipGolden, InterpolatedPositionEmbedding) {
  run_case("siglip", "io_interp.safetensors", pp::models::RopeGrid::kActual);
}
TEST(Vjepa2Golden, TrainedGridBothModesAgree) {
  run_case("vjepa2", "io.safetensors", pp::models::RopeGrid::kActual);
  run_case("vjepa2", "io.safetensors", pp::models::RopeGrid::kConfig);
}
TEST(Vjepa2Golden, OtherGridActualPositions) {
  run_case("vjepa2", "io_actual.safetensors", pp::models::RopeGrid::kActual);
}
TEST(Vjepa2Golden, OtherGridHfConfigPositions) {
  run_case("vjepa2", "io_config.safetensors", pp::models::RopeGrid::kConfig);
}

// The same fixtures on the CUDA backend (the DINOv2 goldens: test_engine.cpp; skipped
// without a GPU): fp32 products within 1e-4 like the CPU; bf16 products
// (float32 attention, norms and accumulation) within 5e-2 absolute on these
// unit-scale outputs (layer-normed tokens).
void run_all_on(pp::engine::Backend& be, double tol) {
  run_case("dinov3_gated", "io.safetensors", pp::models::RopeGrid::kActual, 1, &be, tol);
  run_case("dinov3_plain", "io.safetensors", pp::models::RopeGrid::kActual, 1, &be, tol);
  run_case("siglip", "io.safetensors", pp::models::RopeGrid::kActual, 1, &be, tol);
  run_case("siglip", "io_interp.safetensors", pp::models::RopeGrid::kActual, 1, &be, tol);
  run_case("vjepa2", "io_actual.safetensors", pp::models::RopeGrid::kActual, 1, &be, tol);
  run_case("vjepa2", "io_config.safetensors", pp::models::RopeGrid::kConfig, 1, &be, tol);
}
TEST(CudaEncoders, Fp32MatchesTheReferences) {
  std::string why;
  if (!pp::engine::cuda_available(&why)) GTEST_SKIP() << "no GPU: " << why;
  auto be = pp::engine::make_cuda_backend(0, pp::engine::GemmPrecision::kFp32);
  run_all_on(*be, 1e-4);
}
TEST(CudaEncoders, Bf16WithinTolerance) {
  std::string why;
  if (!pp::engine::cuda_available(&why)) GTEST_SKIP() << "no GPU: " << why;
  auto be = pp::engine::make_cuda_backend(0, pp::engine::GemmPrecision::kBf16);
  run_all_on(*be, 5e-2);
}

// The same fixtures on the CPU backend at precision bf16 (oneDNN products,
// float32 elsewhere; skipped where the CPU has no native bf16), within the
// CUDA bf16 tolerance: 5e-2 absolute on these layer-normed outputs
// (measured on the development VM: at most 0.020 over every family and
// output; the DINOv2 goldens of test_engine.cpp 0.019).
TEST(CpuBf16Encoders, EveryFamilyWithinTolerance) {
  std::string why;
  if (!pp::engine::cpu_bf16_supported(&why)) GTEST_SKIP() << "no native bf16 here: " << why;
  auto be = pp::engine::make_cpu_backend(2, pp::engine::GemmPrecision::kBf16);
  run_all_on(*be, 5e-2);
}

TEST(Encoders, ConfigsAndFingerprints) {
  auto backend = pp::engine::make_cpu_backend(1);
  struct Want {
    const char* name;
    pp::models::VitFamily family;
    int64_t prefix;
    bool cls;
  };
  std::vector<uint64_t> fps;
  for (const Want& w : {Want{"dinov3_gated", pp::models::VitFamily::kDinov3, 5, true},
                        Want{"dinov3_plain", pp::models::VitFamily::kDinov3, 1, true},
                        Want{"siglip", pp::models::VitFamily::kSiglip, 0, false},
                        Want{"vjepa2", pp::models::VitFamily::kVjepa2, 0, false}}) {
    const auto c = pp::models::VitConfig::load(fixture(w.name));
    EXPECT_EQ(c.family, w.family) << w.name;
    EXPECT_EQ(c.prefix_tokens(), w.prefix) << w.name;
    EXPECT_EQ(c.cls, w.cls) << w.name;
    pp::models::VitOptions o;
    o.image_h = o.image_w = 64;
    fps.push_back(pp::models::VisionEncoder(fixture(w.name), o, *backend).fingerprint());
  }
  const auto d3 = pp::models::VitConfig::load(fixture("dinov3_gated"));
  EXPECT_TRUE(d3.gated);
  EXPECT_FALSE(d3.k_bias);
  EXPECT_TRUE(d3.q_bias);
  EXPECT_EQ(d3.mlp_act, pp::engine::Activation::kSilu);
  const auto sg = pp::models::VitConfig::load(fixture("siglip"));
  EXPECT_EQ(sg.mlp_act, pp::engine::Activation::kGeluTanh);
  EXPECT_EQ(sg.image_size, 64);
  // V-JEPA 2's position mode is part of its identity.
  pp::models::VitOptions o;
  o.image_h = o.image_w = 64;
  o.rope_grid = pp::models::RopeGrid::kConfig;
  fps.push_back(pp::models::VisionEncoder(fixture("vjepa2"), o, *backend).fingerprint());
  for (size_t i = 0; i < fps.size(); ++i)
    for (size_t j = i + 1; j < fps.size(); ++j) EXPECT_NE(fps[i], fps[j]) << i << " vs " << j;
}

TEST(Encoders, PreprocessingOfEachFamily) {
  using pp::vision::PreprocessConfig;
  // The fixtures carry the real checkpoints' processor files (sizes scaled).
  PreprocessConfig d3 = PreprocessConfig::for_model(fixture("dinov3_gated"));
  EXPECT_TRUE(d3.bilinear);
  EXPECT_EQ(d3.resize, PreprocessConfig::Resize::kFixed);
  EXPECT_FALSE(d3.center_crop);
  EXPECT_FALSE(d3.round_to_uint8) << "DINOv3's fast processor rescales before resizing: no 8-bit rounding";
  EXPECT_DOUBLE_EQ(d3.mean[0], 0.485);
  PreprocessConfig sg = PreprocessConfig::for_model(fixture("siglip"));
  EXPECT_TRUE(sg.bilinear);
  EXPECT_DOUBLE_EQ(sg.mean[0], 0.5);
  EXPECT_DOUBLE_EQ(sg.std[2], 0.5);
  EXPECT_EQ(sg.output_size(480, 640), std::make_pair(int64_t{64}, int64_t{64}));
  PreprocessConfig vj = PreprocessConfig::for_model(fixture("vjepa2"));
  EXPECT_TRUE(vj.bilinear);
  EXPECT_TRUE(vj.center_crop);
  // Family defaults for folders without a processor file.
  auto dir = pp::test::temp_dir();
  for (const char* f : {"config.json", "model.safetensors"}) fs::copy_file(fixture("vjepa2") + "/" + f, dir + "/" + f);
  PreprocessConfig vd = PreprocessConfig::for_model(dir);
  EXPECT_EQ(vd.shortest_edge, 64 * 256 / 224);
  EXPECT_EQ(vd.crop_h, 64);
  EXPECT_TRUE(vd.bilinear);
  // VJEPA2VideoProcessor derives its resize from the crop, whatever `size` says.
  std::ofstream(dir + "/video_preprocessor_config.json")
      << R"({"video_processor_type": "VJEPA2VideoProcessor", "size": {"shortest_edge": 500},
            "crop_size": {"height": 64, "width": 64}, "resample": 2})";
  PreprocessConfig vv = PreprocessConfig::for_model(dir);
  EXPECT_TRUE(vv.center_crop) << "the class crops by default";
  EXPECT_EQ(vv.shortest_edge, 73);
  fs::remove(dir + "/video_preprocessor_config.json");
  // The older DINOv3 model_type spelling.
  std::ofstream(dir + "/config.json") << R"({"model_type": "DINOv3ViT", "image_size": 224})";
  EXPECT_FALSE(PreprocessConfig::for_model(dir).round_to_uint8);
  PreprocessConfig s2 = PreprocessConfig::defaults_for("siglip");
  EXPECT_EQ(s2.output_size(480, 640), std::make_pair(int64_t{224}, int64_t{224}));
  std::string e = error_of([] { PreprocessConfig::defaults_for("vit"); });
  EXPECT_NE(e.find("unknown model_type \"vit\""), std::string::npos) << e;
  fs::remove_all(dir);
}

TEST(Encoders, LoadErrorsNameTheFileAndKey) {
  auto backend = pp::engine::make_cpu_backend(1);
  auto dir = pp::test::temp_dir();
  auto write = [&](const std::string& sub, const std::string& json) {
    fs::create_directories(dir + "/" + sub);
    std::ofstream(dir + "/" + sub + "/config.json") << json;
    return dir + "/" + sub;
  };
  // SigLIP 2 NaFlex is a different input layout: refused by name.
  std::string e = error_of([&] { pp::models::VitConfig::load(write("naflex", R"({"model_type": "siglip2"})")); });
  EXPECT_NE(e.find("NaFlex"), std::string::npos) << e;
  // A SiglipModel config without its vision tower.
  e = error_of([&] { pp::models::VitConfig::load(write("novision", R"({"model_type": "siglip"})")); });
  EXPECT_NE(e.find("key 'vision_config': missing"), std::string::npos) << e;
  // The gated MLP is silu-gated.
  e = error_of([&] {
    pp::models::VitConfig::load(write("gelu_gate", R"({"model_type": "dinov3_vit", "use_gated_mlp": true,
                                                     "hidden_act": "gelu"})"));
  });
  EXPECT_NE(e.find("gated MLP is implemented with \"silu\", got \"gelu\""), std::string::npos) << e;
  e = error_of([&] {
    pp::models::VitConfig::load(write("badact", R"({"model_type": "vjepa2", "hidden_act": "quick_gelu"})"));
  });
  EXPECT_NE(e.find("key 'hidden_act': expected"), std::string::npos) << e;
  EXPECT_NE(e.find("got \"quick_gelu\""), std::string::npos) << e;
  // SigLIP has only the size-based position resampling.
  pp::models::VitOptions off;
  off.image_h = off.image_w = 64;
  off.interpolation = pp::models::PosEmbedInterpolation::kOffset;
  e = error_of([&] { pp::models::VisionEncoder m(fixture("siglip"), off, *backend); });
  EXPECT_NE(e.find("offset interpolation is DINOv2's"), std::string::npos) << e;
  // Missing weights are listed by their HF names (here: a V-JEPA 2 config
  // over DINOv3 weights).
  const std::string mixed = dir + "/mixed";
  fs::create_directories(mixed);
  fs::copy_file(fixture("vjepa2") + "/config.json", mixed + "/config.json");
  fs::copy_file(fixture("dinov3_gated") + "/model.safetensors", mixed + "/model.safetensors");
  pp::models::VitOptions o;
  o.image_h = o.image_w = 64;
  e = error_of([&] { pp::models::VisionEncoder m(mixed, o, *backend); });
  EXPECT_NE(e.find("expected vjepa2 weights are missing"), std::string::npos) << e;
  EXPECT_NE(e.find("encoder.embeddings.patch_embeddings.proj.weight"), std::string::npos) << e;
  fs::remove_all(dir);
}

// The presets write folders that load back as the same architecture.
TEST(Encoders, RandomFoldersOfEveryFamilyLoad) {
  auto backend = pp::engine::make_cpu_backend(1);
  auto dir = pp::test::temp_dir();
  for (auto c : {pp::models::dinov3_small_plus_config(), pp::models::siglip2_base_config(),
                 pp::models::vjepa2_large_config()}) {
    c.layers = 1;  // keep it quick: one block is the whole key layout
    const std::string d = dir + "/" + c.model_type;
    pp::models::write_random_encoder(d, c, 3);
    const auto back = pp::models::VitConfig::load(d);
    EXPECT_EQ(back.family, c.family);
    EXPECT_EQ(back.hidden, c.hidden);
    EXPECT_EQ(back.mlp_hidden, c.mlp_hidden);
    EXPECT_EQ(back.registers, c.registers);
    EXPECT_EQ(back.gated, c.gated);
    pp::models::VitOptions o;
    std::vector<float> px(3 * 224 * 224, 0.1f);
    pp::models::VisionEncoder m(d, o, *backend);
    auto out = m.forward(px.data(), 1, 224, 224);
    EXPECT_EQ(out.grid_h, 14) << c.model_type;
    EXPECT_EQ(out.patches, 196) << c.model_type;
    for (int64_t i = 0; i < out.patches * out.dim; ++i) ASSERT_TRUE(std::isfinite(out.patch_tokens[i]));
  }
  fs::remove_all(dir);
}

// The flops a forward counts are those of the blocks it ran: patch
// embedding, then per layer the fused QKV, attention (2 products over every
// key), the output projection and the MLP (SwiGLU: a [2H, D] projection).
TEST(Encoders, CountsTheFlopsItExecutes) {
  auto backend = pp::engine::make_cpu_backend(1);
  auto dir = pp::test::temp_dir();
  for (auto c : {pp::models::dinov2_small_config(), pp::models::dinov3_small_plus_config()}) {
    c.layers = 2;
    const std::string d = dir + "/" + c.model_type;
    pp::models::write_random_encoder(d, c, 5);
    pp::models::VitOptions o;
    o.max_batch = 2;
    pp::models::VisionEncoder m(d, o, *backend);
    const int64_t B = 2, side = 4 * c.patch;
    std::vector<float> px(static_cast<size_t>(B * 3 * side * side), 0.1f);
    const auto out = m.forward(px.data(), B, side, side);
    const double D = static_cast<double>(c.hidden), H = static_cast<double>(c.mlp_hidden);
    const double T = static_cast<double>(out.tokens), N = static_cast<double>(out.patches);
    const double mlp = c.gated ? 3 * D * H : 2 * D * H;
    const double per_layer = T * (3 * D * D + D * D + mlp) + 2 * T * T * D;
    const double expected =
        2.0 * static_cast<double>(B) * (N * D * 3 * static_cast<double>(c.patch * c.patch) + c.layers * per_layer);
    EXPECT_NEAR(m.last_run_flops(), expected, expected * 1e-12) << c.model_type;
    m.forward(px.data(), B, side, side);
    EXPECT_NEAR(m.last_run_flops(), expected, expected * 1e-12) << c.model_type << ", second forward";
  }
  fs::remove_all(dir);
}

}  // namespace
