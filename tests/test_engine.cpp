// Engine and DINOv2 parity against ../shared/golden (official DINOv2 code,
// PyTorch 1.13, float32) and PyTorch's bicubic interpolate; bad weight files.

#include <gtest/gtest.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <random>
#include <regex>

#include "pp/engine/backend.hpp"
#include "pp/engine/cuda_backend.hpp"
#include "pp/engine/interpolate.hpp"
#include "pp/engine/safetensors.hpp"
#include "pp/models/vit.hpp"
#include "device_emulation.hpp"
#include "support_core.hpp"

namespace {

using pp::test::error_of;
namespace fs = std::filesystem;
using pp::engine::SafeTensorsFile;
using pp::engine::Tensor;

std::string golden_dir() {
  const char* env = std::getenv("PP_SHARED_DIR");
  std::string base = env && env[0] ? env : pp::test::source_dir() + "/../shared";
  return base + "/golden";
}

double max_abs_diff(const float* a, const float* b, int64_t n) {
  double m = 0.0;
  for (int64_t i = 0; i < n; ++i) m = std::max(m, static_cast<double>(std::fabs(a[i] - b[i])));
  return m;
}

void run_golden_case(const std::string& name, pp::engine::Backend* on = nullptr, double tol = 1e-4) {
  const std::string dir = golden_dir() + "/" + name;
  ASSERT_TRUE(fs::exists(dir + "/io.safetensors")) << "golden case missing: " << dir;
  SafeTensorsFile io(dir + "/io.safetensors");
  Tensor pixels = io.read("pixel_values");
  const auto& meta = io.metadata();
  pp::models::VitOptions opt;
  ASSERT_TRUE(meta.count("pos_embed_interpolation"));
  const std::string interp = meta.at("pos_embed_interpolation");
  if (interp == "size") {
    opt.interpolation = pp::models::PosEmbedInterpolation::kSize;
  } else {
    ASSERT_EQ(interp, "offset0.1_scale_factor");
    opt.interpolation = pp::models::PosEmbedInterpolation::kOffset;
  }
  opt.antialias = meta.at("antialias") == "True" ? 1 : 0;
  opt.max_batch = pixels.dim(0);
  opt.image_h = pixels.dim(2);
  opt.image_w = pixels.dim(3);
  auto cpu = on == nullptr ? pp::engine::make_cpu_backend(2) : nullptr;
  pp::models::VisionEncoder model(dir, opt, on != nullptr ? *on : *cpu);
  auto out = model.forward(pixels.data(), pixels.dim(0), pixels.dim(2), pixels.dim(3));

  Tensor patches = io.read("patch_tokens");
  Tensor cls = io.read("cls_token");
  ASSERT_EQ(patches.size(), out.batch * out.patches * out.dim);
  EXPECT_LT(max_abs_diff(out.patch_tokens, patches.data(), patches.size()), tol) << name << " patch tokens";
  EXPECT_LT(max_abs_diff(out.cls, cls.data(), cls.size()), tol) << name << " cls";
  if (io.has("register_tokens")) {
    Tensor reg = io.read("register_tokens");
    ASSERT_NE(out.register_tokens, nullptr);
    EXPECT_LT(max_abs_diff(out.register_tokens, reg.data(), reg.size()), tol) << name << " registers";
  }
  if (out.prenorm != nullptr) {  // host-memory backends only
    Tensor pre = io.read("prenorm_tokens");
    EXPECT_LT(max_abs_diff(out.prenorm, pre.data(), pre.size()), tol) << name << " prenorm";
  }
  // Average pooling is the mean of the (normed) patch tokens.
  for (int64_t d = 0; d < 3; ++d) {
    double s = 0;
    for (int64_t t = 0; t < out.patches; ++t) s += patches.data()[t * out.dim + d];
    EXPECT_NEAR(out.pooled[d], s / static_cast<double>(out.patches), tol);
  }
}

TEST(Dinov2Golden, HubInterpolation) { run_golden_case("dinov2_tiny_hubinterp"); }
TEST(Dinov2Golden, SizeInterpolation) { run_golden_case("dinov2_tiny_sizeinterp"); }
TEST(Dinov2Golden, RegistersAntialias) { run_golden_case("dinov2_tiny_reg4"); }
TEST(Dinov2Golden, SwiGluBatchOfTwo) { run_golden_case("dinov2_tiny_swiglu"); }
// The same on the CUDA backend (skipped without a GPU): fp32 products within
// 1e-4; bf16 products within 5e-2.
TEST(CudaEncoders, Dinov2GoldensFp32AndBf16) {
  std::string why;
  if (!pp::engine::cuda_available(&why)) GTEST_SKIP() << "no GPU: " << why;
  for (auto prec : {pp::engine::GemmPrecision::kFp32, pp::engine::GemmPrecision::kBf16}) {
    auto be = pp::engine::make_cuda_backend(0, prec);
    const double tol = prec == pp::engine::GemmPrecision::kFp32 ? 1e-4 : 5e-2;
    for (const char* c : {"dinov2_tiny_hubinterp", "dinov2_tiny_sizeinterp", "dinov2_tiny_reg4", "dinov2_tiny_swiglu"})
      run_golden_case(c, be.get(), tol);
  }
}

// The CPU backend at precision bf16 (oneDNN; skipped, saying why, where the
// CPU has no native bf16). Products: max |bf16 - fp32| <= 2e-2 x max(1,
// max |fp32|), as the CUDA bf16 products (8 significant bits per operand,
// float32 accumulation). Encoders: 5e-2 absolute on the layer-normed tokens.
TEST(CpuBf16, Dinov2GoldensWithinTolerance) {
  std::string why;
  if (!pp::engine::cpu_bf16_supported(&why)) GTEST_SKIP() << "no native bf16 here: " << why;
  for (int threads : {1, 2}) {
    auto be = pp::engine::make_cpu_backend(threads, pp::engine::GemmPrecision::kBf16);
    for (const char* c : {"dinov2_tiny_hubinterp", "dinov2_tiny_sizeinterp", "dinov2_tiny_reg4", "dinov2_tiny_swiglu"})
      run_golden_case(c, be.get(), 5e-2);
    EXPECT_FALSE(be->kernel_info().empty());
  }
}

TEST(Interpolate, MatchesPyTorchBicubicOnEveryGoldenCase) {
  SafeTensorsFile f(golden_dir() + "/interp/bicubic.safetensors");
  Tensor src = f.read("src");
  const int64_t C = src.dim(1), ih = src.dim(2), iw = src.dim(3);
  int cases = 0;
  static const std::regex size_re(R"(\{'size': \((\d+), (\d+)\), 'antialias': (True|False)\})");
  static const std::regex factor_re(R"(\{'scale_factor': \(([0-9.eE+-]+), ([0-9.eE+-]+)\), 'antialias': (True|False)\})");
  for (const auto& [name, kwargs] : f.metadata()) {
    std::smatch m;
    pp::engine::ResampleSpec spec;
    if (std::regex_match(kwargs, m, size_re)) {
      spec = pp::engine::resample_to_size(std::stoll(m[1]), std::stoll(m[2]), m[3] == "True");
    } else if (std::regex_match(kwargs, m, factor_re)) {
      spec = pp::engine::resample_by_factor(ih, iw, std::stod(m[1]), std::stod(m[2]), m[3] == "True");
    } else {
      FAIL() << "unparsed interpolation kwargs for " << name << ": " << kwargs;
    }
    Tensor expected = f.read(name);
    ASSERT_EQ(spec.out_h, expected.dim(2)) << name;
    ASSERT_EQ(spec.out_w, expected.dim(3)) << name;
    Tensor got({1, C, spec.out_h, spec.out_w});
    pp::engine::bicubic_resample(src.data(), C, ih, iw, spec, got.data());
    EXPECT_LT(max_abs_diff(got.data(), expected.data(), got.size()), 1e-5) << name << " " << kwargs;
    ++cases;
  }
  EXPECT_GE(cases, 8);
}

// PIL's BILINEAR (DINOv3, SigLIP and V-JEPA 2 preprocessing) as PyTorch's
// antialiased bilinear computes it (tools/make_bilinear_golden.py).
TEST(Interpolate, MatchesPyTorchAntialiasedBilinear) {
  SafeTensorsFile f(std::string(PP_TEST_SOURCE_DIR) + "/tests/data/resample/bilinear.safetensors");
  Tensor src = f.read("src");
  const int64_t C = src.dim(1), ih = src.dim(2), iw = src.dim(3);
  static const std::regex size_re(R"(\{'size': \((\d+), (\d+)\), 'antialias': True\})");
  int cases = 0;
  for (const auto& [name, kwargs] : f.metadata()) {
    std::smatch m;
    ASSERT_TRUE(std::regex_match(kwargs, m, size_re)) << name << ": " << kwargs;
    auto spec = pp::engine::resample_to_size(std::stoll(m[1]), std::stoll(m[2]), true);
    spec.bilinear = true;
    Tensor expected = f.read(name);
    Tensor got({1, C, spec.out_h, spec.out_w});
    pp::engine::bicubic_resample(src.data(), C, ih, iw, spec, got.data());
    // Values 0..255: 1e-3 is float32 rounding of sums of a few dozen taps.
    EXPECT_LT(max_abs_diff(got.data(), expected.data(), got.size()), 1e-3) << name << " " << kwargs;
    ++cases;
  }
  EXPECT_EQ(cases, 6);
  auto plain = pp::engine::resample_to_size(8, 8, false);
  plain.bilinear = true;
  std::string e = error_of([&] { pp::engine::BicubicResampler r(16, 16, plain, 1); });
  EXPECT_NE(e.find("bilinear filter is only implemented antialiased"), std::string::npos) << e;
}

// ------------------------------------------------------------ bad input

std::string write_bytes(const std::string& dir, const std::string& name, const std::string& bytes) {
  std::string path = dir + "/" + name;
  std::ofstream(path, std::ios::binary) << bytes;
  return path;
}

std::string header(const std::string& json, const std::string& data) {
  uint64_t n = json.size();
  return std::string(reinterpret_cast<const char*>(&n), 8) + json + data;
}

TEST(SafeTensors, BadFilesGiveClearErrors) {
  auto dir = pp::test::temp_dir();
  EXPECT_NE(error_of([&] { SafeTensorsFile f(dir + "/none.safetensors"); }).find("cannot open"), std::string::npos);
  auto p = write_bytes(dir, "short.safetensors", "abc");
  EXPECT_NE(error_of([&] { SafeTensorsFile f(p); }).find("truncated"), std::string::npos);
  p = write_bytes(dir, "len.safetensors", header("{}", "").substr(0, 8) + "{");
  EXPECT_NE(error_of([&] { SafeTensorsFile f(p); }).find("header length 2 exceeds the file"), std::string::npos);
  p = write_bytes(dir, "json.safetensors", header("{nope", ""));
  EXPECT_NE(error_of([&] { SafeTensorsFile f(p); }).find("header: invalid JSON"), std::string::npos);
  p = write_bytes(dir, "off.safetensors", header(R"({"w":{"dtype":"F32","shape":[2,2],"data_offsets":[0,16]}})",
                                                  std::string(8, '\0')));
  std::string e = error_of([&] { SafeTensorsFile f(p); });
  EXPECT_NE(e.find("tensor 'w'"), std::string::npos) << e;
  EXPECT_NE(e.find("outside the data section of 8 bytes"), std::string::npos) << e;
  p = write_bytes(dir, "size.safetensors", header(R"({"w":{"dtype":"F32","shape":[3],"data_offsets":[0,8]}})",
                                                   std::string(8, '\0')));
  e = error_of([&] { SafeTensorsFile f(p); });
  EXPECT_NE(e.find("8 bytes stored, expected 12 for shape [3] of F32"), std::string::npos) << e;
  p = write_bytes(dir, "dtype.safetensors", header(R"({"w":{"dtype":"F8","shape":[1],"data_offsets":[0,1]}})",
                                                    std::string(1, '\0')));
  EXPECT_NE(error_of([&] { SafeTensorsFile f(p); }).find("unknown dtype \"F8\""), std::string::npos);
  // F16 and BF16 are converted to float32.
  const uint16_t f16[2] = {0x3c00, 0xc000};  // 1, -2
  const uint16_t bf16[2] = {0x3f80, 0x4040};  // 1, 3
  p = write_bytes(dir, "half.safetensors",
                  header(R"({"a":{"dtype":"F16","shape":[2],"data_offsets":[0,4]},"b":{"dtype":"BF16","shape":[2],"data_offsets":[4,8]}})",
                         std::string(reinterpret_cast<const char*>(f16), 4) + std::string(reinterpret_cast<const char*>(bf16), 4)));
  SafeTensorsFile half(p);
  Tensor a = half.read("a"), b = half.read("b");
  EXPECT_EQ(a.data()[0], 1.0f);
  EXPECT_EQ(a.data()[1], -2.0f);
  EXPECT_EQ(b.data()[1], 3.0f);
  e = error_of([&] { half.read("a", {3}); });
  EXPECT_NE(e.find("expected shape [3], got [2]"), std::string::npos) << e;
  fs::remove_all(dir);
}

TEST(Dinov2Load, MissingKeysWrongShapesAndConfigErrors) {
  auto dir = pp::test::temp_dir();
  const std::string src = golden_dir() + "/dinov2_tiny_sizeinterp";
  auto backend = pp::engine::make_cpu_backend(1);
  // A model folder whose weights lack a layer: the error lists the missing keys.
  {
    SafeTensorsFile full(src + "/model.safetensors");
    std::vector<Tensor> keep;
    std::vector<std::pair<std::string, const Tensor*>> some;
    for (const auto& n : full.names()) {
      if (n.find("encoder.layer.1.mlp") != std::string::npos) continue;
      keep.push_back(full.read(n));
    }
    size_t i = 0;
    for (const auto& n : full.names()) {
      if (n.find("encoder.layer.1.mlp") != std::string::npos) continue;
      some.emplace_back(n, &keep[i++]);
    }
    fs::create_directories(dir + "/m");
    fs::copy_file(src + "/config.json", dir + "/m/config.json");
    pp::engine::write_safetensors(dir + "/m/model.safetensors", some);
    std::string e = error_of([&] { pp::models::VisionEncoder m(dir + "/m", {}, *backend); });
    EXPECT_NE(e.find("4 of"), std::string::npos) << e;
    EXPECT_NE(e.find("encoder.layer.1.mlp.fc1.weight"), std::string::npos) << e;
  }
  // Unsupported model_type.
  fs::create_directories(dir + "/t");
  std::ofstream(dir + "/t/config.json") << R"({"model_type": "vit", "hidden_size": 8})";
  std::string e = error_of([&] { pp::models::VisionEncoder m(dir + "/t", {}, *backend); });
  EXPECT_NE(e.find("key 'model_type': expected one of \"dinov2\", \"dinov2_with_registers\", \"dinov3_vit\", \"siglip\", \"siglip_vision_model\", \"vjepa2\", got \"vit\""), std::string::npos)
      << e;
  // Missing folder contents.
  fs::create_directories(dir + "/empty");
  e = error_of([&] { pp::models::VisionEncoder m(dir + "/empty", {}, *backend); });
  EXPECT_NE(e.find("config.json: cannot open"), std::string::npos) << e;
  // Wrong input shapes at run time.
  pp::models::VitOptions opt;
  pp::models::VisionEncoder ok(src, opt, *backend);
  std::vector<float> px(3 * 224 * 224);
  EXPECT_NE(error_of([&] { ok.forward(px.data(), 1, 225, 224); }).find("not a positive multiple of the patch size 14"),
            std::string::npos);
  EXPECT_NE(error_of([&] { ok.forward(px.data(), 2, 224, 224); }).find("batch 2 outside 1..1"), std::string::npos);
  fs::remove_all(dir);
}

TEST(Backend, BlockCausalMaskLetsTokensSeeTheirFrameAndEarlierOnes) {
  auto backend = pp::engine::make_cpu_backend(1);
  const int64_t T = 6, hd = 2;  // 3 frames of 2 tokens
  backend->reserve_attention(1, 1, T);
  std::vector<float> q(T * hd, 0.0f), k(T * hd, 0.0f), v(T * hd), out(T * hd);
  for (int64_t t = 0; t < T; ++t) v[t * hd] = static_cast<float>(t);  // value = token index
  pp::engine::AttentionMask mask;
  mask.kind = pp::engine::AttentionMask::Kind::kBlockCausal;
  mask.frame_tokens = 2;
  pp::engine::AttentionParams ap;
  ap.mask = mask;
  backend->attention(pp::engine::ConstMatrixView(q.data(), T, hd), pp::engine::ConstMatrixView(k.data(), T, hd),
                     pp::engine::ConstMatrixView(v.data(), T, hd), ap, pp::engine::MatrixView(out.data(), T, hd));
  // Equal scores: the output is the mean of the visible values.
  EXPECT_FLOAT_EQ(out[0 * hd], 0.5f);  // frame 0 sees tokens 0,1
  EXPECT_FLOAT_EQ(out[1 * hd], 0.5f);
  EXPECT_FLOAT_EQ(out[2 * hd], 1.5f);  // frame 1 sees 0..3
  EXPECT_FLOAT_EQ(out[5 * hd], 2.5f);  // frame 2 sees all
}

}  // namespace

namespace {
#ifdef PP_TEST_PP_ENCODE  // the tool is not built in the engine-only GPU test build
// pp_encode end to end on a golden case: its output file matches the golden outputs.
TEST(PpEncode, WritesTokensThatMatchTheGoldenCase) {
  auto dir = pp::test::temp_dir();
  const std::string g = golden_dir() + "/dinov2_tiny_reg4";
  std::string out;
  const std::string cmd = std::string(PP_TEST_PP_ENCODE) + " --model " + g + " --pos-embed-interp size --pixels " + g +
                          "/io.safetensors --out " + dir + "/out.safetensors --threads 1";
  ASSERT_EQ(pp::test::run_command(cmd, &out), 0) << out;
  SafeTensorsFile res(dir + "/out.safetensors"), io(g + "/io.safetensors");
  for (const char* name : {"patch_tokens", "cls_token", "register_tokens"}) {
    Tensor a = res.read(name), b = io.read(name);
    ASSERT_EQ(a.shape(), b.shape()) << name;
    EXPECT_LT(max_abs_diff(a.data(), b.data(), a.size()), 1e-4) << name;
  }
  EXPECT_EQ(res.metadata().at("antialias"), "True");
  out.clear();
  EXPECT_EQ(pp::test::run_command(std::string(PP_TEST_PP_ENCODE) + " --model " + g + " --pos-embed-interp cubic --pixels " +
                                      g + "/io.safetensors --out " + dir + "/x.safetensors",
                                  &out),
            2);
  EXPECT_NE(out.find("expected size or offset, got 'cubic'"), std::string::npos) << out;
  fs::remove_all(dir);
}
#endif
}  // namespace

#include "alloc_counter.hpp"
#include "pp/vision/preprocess.hpp"

namespace {
// The per-frame path allocates nothing after warm-up: preprocessing two
// camera images and a batched forward pass, on 2 threads and on 1 (every
// thread of the process counted, OpenBLAS and the OpenMP runtime included).
void expect_no_allocations(int threads) {
  auto backend = pp::engine::make_cpu_backend(threads);
  pp::models::VitOptions opt;
  opt.max_batch = 2;
  pp::models::VisionEncoder model(golden_dir() + "/dinov2_tiny_reg4", opt, *backend);
  pp::vision::Preprocessor pre(pp::vision::PreprocessConfig::dinov2_default());
  std::vector<uint8_t> image(480 * 640 * 3, 77);
  std::vector<float> pixels(2 * 3 * 224 * 224);
  auto frame = [&] {
    pre.run(image.data(), 480, 640, pp::vision::ChannelOrder::kBGR, pixels.data());
    pre.run(image.data(), 480, 640, pp::vision::ChannelOrder::kBGR, pixels.data() + 3 * 224 * 224);
    return model.forward(pixels.data(), 2, 224, 224).patch_tokens[0];
  };
  for (int i = 0; i < 3; ++i) frame();  // warm-up: thread pools, BLAS buffers, resampler tables
  pp::test::AllocCounter::start();
  float sink = 0;
  for (int i = 0; i < 20; ++i) sink += frame();
  const uint64_t allocations = pp::test::AllocCounter::stop();
  EXPECT_EQ(allocations, 0u) << "heap allocations in 20 frames after warm-up, " << threads << " thread(s)";
  EXPECT_TRUE(std::isfinite(sink));
}

// At precision bf16 the products run on oneDNN 2.6, whose execute() builds
// its argument map on the heap (a few nodes per product, no buffer): the
// per-frame count is not zero but fixed, the same in every frame.
TEST(Allocation, Bf16FramesAllocateTheSameSmallCountEveryFrame) {
  std::string why;
  if (!pp::engine::cpu_bf16_supported(&why)) GTEST_SKIP() << "no native bf16 here: " << why;
  for (int threads : {1, 2}) {
    auto backend = pp::engine::make_cpu_backend(threads, pp::engine::GemmPrecision::kBf16);
    pp::models::VitOptions opt;
    opt.max_batch = 2;
    pp::models::VisionEncoder model(golden_dir() + "/dinov2_tiny_reg4", opt, *backend);
    std::vector<float> pixels(2 * 3 * 224 * 224, 0.25f);
    for (int i = 0; i < 3; ++i) model.forward(pixels.data(), 2, 224, 224);
    uint64_t counts[2];
    for (uint64_t& c : counts) {
      pp::test::AllocCounter::start();
      for (int i = 0; i < 10; ++i) model.forward(pixels.data(), 2, 224, 224);
      c = pp::test::AllocCounter::stop();
    }
    EXPECT_EQ(counts[0], counts[1]) << threads << " thread(s)";
    std::printf("[ bf16 ] %d thread(s): %llu heap allocations per frame (oneDNN's argument maps)\n", threads,
                static_cast<unsigned long long>(counts[0] / 10));
  }
}

TEST(Allocation, PerFramePathAllocatesNothingAfterWarmUp) {
  expect_no_allocations(2);
  expect_no_allocations(1);
  // The counter does count.
  pp::test::AllocCounter::start();
  std::vector<int> v(100);
  const uint64_t n = pp::test::AllocCounter::stop();
  EXPECT_GE(n + static_cast<uint64_t>(v[0]), 1u);
}
}  // namespace

namespace {
// Weights sharded as HF does (model.safetensors.index.json + shards) load and
// compute the same as the single file.
TEST(Dinov2Load, ShardedWeightsMatchTheSingleFile) {
  auto dir = pp::test::temp_dir();
  const std::string src = golden_dir() + "/dinov2_tiny_sizeinterp";
  SafeTensorsFile full(src + "/model.safetensors");
  std::vector<Tensor> keep;
  for (const auto& n : full.names()) keep.push_back(full.read(n));
  std::vector<std::pair<std::string, const Tensor*>> a, b;
  std::string index = "{\"metadata\": {}, \"weight_map\": {";
  size_t i = 0;
  for (const auto& n : full.names()) {
    const bool first = n.find("encoder.layer.1.") == std::string::npos;
    (first ? a : b).emplace_back(n, &keep[i++]);
    index += std::string(i > 1 ? "," : "") + "\"" + n + "\": \"model-0000" + (first ? "1" : "2") + "-of-00002.safetensors\"";
  }
  index += "}}";
  fs::create_directories(dir + "/m");
  fs::copy_file(src + "/config.json", dir + "/m/config.json");
  pp::engine::write_safetensors(dir + "/m/model-00001-of-00002.safetensors", a);
  pp::engine::write_safetensors(dir + "/m/model-00002-of-00002.safetensors", b);
  std::ofstream(dir + "/m/model.safetensors.index.json") << index;
  auto backend = pp::engine::make_cpu_backend(1);
  SafeTensorsFile io(src + "/io.safetensors");
  Tensor px = io.read("pixel_values");
  pp::models::VisionEncoder sharded(dir + "/m", {}, *backend);
  auto o = sharded.forward(px.data(), 1, 224, 224);
  Tensor expected = io.read("patch_tokens");
  EXPECT_LT(max_abs_diff(o.patch_tokens, expected.data(), expected.size()), 1e-4);
  // A shard named in the index but missing is a clear error.
  fs::remove(dir + "/m/model-00002-of-00002.safetensors");
  std::string e = error_of([&] { pp::models::VisionEncoder m(dir + "/m", {}, *backend); });
  EXPECT_NE(e.find("shard 'model-00002-of-00002.safetensors'"), std::string::npos) << e;
  fs::remove_all(dir);
}

// Non-square inputs: the position embedding is resampled to (rows, cols) in
// both variants, and the variants differ.
TEST(Dinov2Golden, NonSquareInputBothInterpolations) {
  const std::string src = golden_dir() + "/dinov2_tiny_hubinterp";
  auto backend = pp::engine::make_cpu_backend(1);
  std::vector<float> px(3 * 168 * 252);
  for (size_t i = 0; i < px.size(); ++i) px[i] = static_cast<float>(std::sin(0.01 * static_cast<double>(i)));
  std::vector<float> first;
  for (auto interp : {pp::models::PosEmbedInterpolation::kSize, pp::models::PosEmbedInterpolation::kOffset}) {
    pp::models::VitOptions opt;
    opt.interpolation = interp;
    opt.image_h = 168;
    opt.image_w = 252;
    pp::models::VisionEncoder m(src, opt, *backend);
    auto o = m.forward(px.data(), 1, 168, 252);
    EXPECT_EQ(o.grid_h, 12);
    EXPECT_EQ(o.grid_w, 18);
    EXPECT_EQ(o.patches, 12 * 18);
    for (int64_t k = 0; k < o.patches * o.dim; ++k) ASSERT_TRUE(std::isfinite(o.patch_tokens[k]));
    if (first.empty()) {
      first.assign(o.patch_tokens, o.patch_tokens + o.patches * o.dim);
    } else {
      EXPECT_GT(max_abs_diff(first.data(), o.patch_tokens, o.patches * o.dim), 1e-4) << "size and offset should differ";
    }
  }
}
}  // namespace

// The seam's checked layer (Backend's public operators): the same
// preconditions, with the same messages, on every backend; a backend's do_*
// never sees operands that disagree.
TEST(BackendSeam, EveryBackendRejectsOperandsThatDisagreeWithOneMessage) {
  using pp::engine::ConstMatrixView;
  using pp::engine::MatrixView;
  std::vector<std::unique_ptr<pp::engine::Backend>> backends;
  backends.push_back(pp::engine::make_cpu_backend(1));
  backends.push_back(std::make_unique<pp::test::DeviceLikeBackend>(1));
  for (auto& bp : backends) {
    auto& be = *bp;
    SCOPED_TRACE(be.name());
    std::vector<float> a(64, 1.0f), w(64, 0.5f), y(64, 0.0f);
    // x [2, 4] against a weight [3, 4]: fine; the same x with rows and
    // columns swapped ([4, 2]) is refused, naming the operand and both widths.
    be.linear(ConstMatrixView(a.data(), 2, 4), ConstMatrixView(w.data(), 3, 4), nullptr, MatrixView(y.data(), 2, 3));
    EXPECT_FLOAT_EQ(y[0], 2.0f);
    std::string e = error_of([&] {
      be.linear(ConstMatrixView(a.data(), 4, 2), ConstMatrixView(w.data(), 3, 4), nullptr, MatrixView(y.data(), 4, 3));
    });
    EXPECT_NE(e.find("backend linear: x.cols (the weight's input width w.cols): expected 4, got 2"), std::string::npos)
        << e;
    e = error_of([&] {
      be.linear(ConstMatrixView(a.data(), 2, 4), ConstMatrixView(w.data(), 3, 4), nullptr, MatrixView(y.data(), 2, 2));
    });
    EXPECT_NE(e.find("y.cols (the weight's output width w.rows): expected 3, got 2"), std::string::npos) << e;
    // A stride shorter than the row.
    e = error_of([&] {
      be.linear(ConstMatrixView(a.data(), 2, 4, 3), ConstMatrixView(w.data(), 3, 4), nullptr,
                MatrixView(y.data(), 2, 3));
    });
    EXPECT_NE(e.find("x: row stride 3 is less than its 4 columns"), std::string::npos) << e;
    // A divisor of 0 (the CPU backend used to divide by it).
    e = error_of([&] { be.add_rows(MatrixView(y.data(), 4, 4), ConstMatrixView(a.data(), 1, 4), {0, 1}); });
    EXPECT_NE(e.find("backend add_rows: rows.div and rows.mod must be positive, got div 0, mod 1"), std::string::npos)
        << e;
    // A broadcast that would read past its operand: 4 rows of one per 2
    // (div 2, mod 4) read rows 0 and 1 of y.
    e = error_of([&] { be.add_rows(MatrixView(y.data(), 4, 4), ConstMatrixView(a.data(), 1, 4), {2, 4}); });
    EXPECT_NE(e.find("reads 2"), std::string::npos) << e;
    e = error_of([&] {
      be.layernorm(ConstMatrixView(a.data(), 2, 4), {nullptr, w.data(), 1e-6f}, MatrixView(y.data(), 2, 4));
    });
    EXPECT_NE(e.find("backend layernorm: norm.gamma is null"), std::string::npos) << e;
    e = error_of([&] { be.swiglu(ConstMatrixView(a.data(), 2, 6), MatrixView(y.data(), 2, 4)); });
    EXPECT_NE(e.find("x.cols (2 x y.cols: the gate and the value side by side): expected 8, got 6"), std::string::npos)
        << e;
    pp::engine::AttentionParams ap;
    ap.heads = 3;
    e = error_of([&] {
      be.attention(ConstMatrixView(a.data(), 2, 4), ConstMatrixView(a.data(), 2, 4), ConstMatrixView(a.data(), 2, 4), ap,
                   MatrixView(y.data(), 2, 4));
    });
    EXPECT_NE(e.find("q.cols 4 is not a multiple of heads 3"), std::string::npos) << e;
    ap.heads = 1;
    ap.mask.kind = pp::engine::AttentionMask::Kind::kExplicit;
    e = error_of([&] {
      be.attention(ConstMatrixView(a.data(), 2, 4), ConstMatrixView(a.data(), 2, 4), ConstMatrixView(a.data(), 2, 4), ap,
                   MatrixView(y.data(), 2, 4));
    });
    EXPECT_NE(e.find("explicit mask without mask.allowed"), std::string::npos) << e;
    pp::engine::RopeParams rp;
    rp.rot_dims = 3;
    rp.cos = rp.sin = a.data();
    e = error_of([&] { be.rope(MatrixView(y.data(), 2, 4), rp); });
    EXPECT_NE(e.find("rot_dims must be even and in [0, head_dim 4], got 3"), std::string::npos) << e;
    e = error_of([&] {
      be.patch_embed({a.data(), 1, 1, 4, 4}, 2, ConstMatrixView(w.data(), 3, 5), nullptr, y.data(),
                     MatrixView(y.data(), 4, 3));
    });
    EXPECT_NE(e.find("weight.cols (channels x patch x patch): expected 4, got 5"), std::string::npos) << e;
    e = error_of([&] { be.copy(nullptr, a.data(), 4); });
    EXPECT_NE(e.find("backend copy: dst is null"), std::string::npos) << e;
    // An empty output is no work and no error, even with no data behind it.
    EXPECT_NO_THROW(be.linear(ConstMatrixView(nullptr, 0, 4), ConstMatrixView(w.data(), 3, 4), nullptr,
                              MatrixView(nullptr, 0, 3)));
  }
}

TEST(BackendSeam, ByteBuffersHoldMasksOfAnySize) {
  auto be = pp::engine::make_cpu_backend(1);
  for (int64_t n : {int64_t{1}, int64_t{5}, int64_t{4097}}) {
    pp::engine::ByteBuffer b = be->allocate_bytes(n);
    ASSERT_NE(b.data(), nullptr);
    EXPECT_EQ(b.size(), n);
    std::vector<uint8_t> src(static_cast<size_t>(n), 7);
    be->upload_bytes(b.data(), src.data(), src.size());
    EXPECT_EQ(b.data()[n - 1], 7);
  }
}

namespace bf16_test {
using pp::engine::Activation;
using pp::engine::ConstMatrixView;
using pp::engine::MatrixView;

using pp::test::uniform;

// y = act(x W^T + b) on `be` with W (and b) in its memory, x and y views of
// row stride K + xpad and N + ypad; returns y (the padding must stay 7).
std::vector<float> product(pp::engine::Backend& be, int64_t M, int64_t K, int64_t N, int64_t xpad, int64_t ypad,
                           bool bias, Activation act, uint32_t seed) {
  const auto x = uniform(M * (K + xpad), seed), w = uniform(N * K, seed + 1, -0.2f, 0.2f), b = uniform(N, seed + 2);
  pp::engine::Buffer dw = be.allocate(N * K), db = be.allocate(N);
  be.upload(dw.data(), w.data(), N * K);
  be.upload(db.data(), b.data(), N);
  std::vector<float> y(static_cast<size_t>(M * (N + ypad)), 7.0f);
  be.linear(ConstMatrixView(x.data(), M, K, K + xpad), ConstMatrixView(dw.data(), N, K), bias ? db.data() : nullptr,
            MatrixView(y.data(), M, N, N + ypad), act);
  return y;
}
}  // namespace bf16_test

TEST(CpuBf16, ProductsWithinToleranceOfFp32WithStridesBiasAndEveryActivation) {
  using namespace bf16_test;
  std::string why;
  if (!pp::engine::cpu_bf16_supported(&why)) GTEST_SKIP() << "no native bf16 here: " << why;
  struct C {
    int64_t M, K, N, xpad, ypad;
  };
  for (int threads : {1, 2}) {
    auto ref = pp::engine::make_cpu_backend(threads);
    auto be = pp::engine::make_cpu_backend(threads, pp::engine::GemmPrecision::kBf16);
    EXPECT_EQ(be->precision(), pp::engine::GemmPrecision::kBf16);
    EXPECT_TRUE(be->converts_weights());
    uint32_t seed = 100;
    double worst = 0.0;
    for (const C c : {C{257, 384, 1152, 0, 0}, C{1, 384, 384, 0, 0}, C{600, 64, 96, 3, 5}, C{7, 13, 5, 2, 1}}) {
      for (Activation a : {Activation::kNone, Activation::kGeluExact, Activation::kGeluTanh, Activation::kRelu,
                           Activation::kSilu, Activation::kMish}) {
        for (bool bias : {true, false}) {
          seed += 10;
          const auto want = product(*ref, c.M, c.K, c.N, c.xpad, c.ypad, bias, a, seed);
          const auto got = product(*be, c.M, c.K, c.N, c.xpad, c.ypad, bias, a, seed);
          double scale = 1.0, err = 0.0;
          bool pad_kept = true;
          for (int64_t i = 0; i < c.M; ++i) {
            for (int64_t j = 0; j < c.N + c.ypad; ++j) {
              const size_t at = static_cast<size_t>(i * (c.N + c.ypad) + j);
              if (j >= c.N) {
                pad_kept = pad_kept && got[at] == 7.0f;
                continue;
              }
              scale = std::max(scale, static_cast<double>(std::fabs(want[at])));
              err = std::max(err, static_cast<double>(std::fabs(want[at] - got[at])));
            }
          }
          const std::string what = "M " + std::to_string(c.M) + " K " + std::to_string(c.K) + " N " +
                                   std::to_string(c.N) + " " + pp::engine::to_string(a) + (bias ? " bias" : "") +
                                   " threads " + std::to_string(threads);
          EXPECT_LE(err, 2e-2 * scale) << what;
          worst = std::max(worst, err / scale);
          EXPECT_GT(err, 0.0) << what << ": identical to fp32, so not computed in bf16";
          EXPECT_TRUE(pad_kept) << what << ": wrote past the view's columns";
        }
      }
      // oneDNN's brgemm kernels serve the ViT shapes (the first case).
      if (c.M == 257) {
        EXPECT_NE(be->kernel_info().find("brg"), std::string::npos) << be->kernel_info();
      }
    }
    std::printf("[ bf16 ] %d thread(s): worst max |bf16 - fp32| / max(1, max |fp32|) = %.2e (kernel of the last: %s)\n",
                threads, worst, be->kernel_info().c_str());
  }
}

// Attention at bf16 (its two products on oneDNN, softmax in float32) against
// the float32 backend: every mask kind, a batch of sequences, q/k/v read in
// place from a fused [tokens, 3 x width] projection, queries fewer than keys
// (a query offset), 1 and 2 threads. (Below 64 queries per sequence the
// backend stays in float32: rounding the keys would cost more than it saves.) Within 2e-2 of these unit-scale outputs
// (the test prints the worst it measured).
TEST(CpuBf16, AttentionWithinToleranceOfFp32ForEveryMask) {
  using namespace bf16_test;
  using Kind = pp::engine::AttentionMask::Kind;
  std::string why;
  if (!pp::engine::cpu_bf16_supported(&why)) GTEST_SKIP() << "no native bf16 here: " << why;
  const int64_t B = 2, T = 96, H = 3, hd = 16, D = H * hd;  // bf16 from 64 queries per sequence
  const auto qkv = uniform(B * T * 3 * D, 77, -2.0f, 2.0f);
  std::vector<uint8_t> allowed(static_cast<size_t>(T * T));
  for (int64_t i = 0; i < T; ++i)
    for (int64_t j = 0; j < T; ++j) allowed[static_cast<size_t>(i * T + j)] = (i + 2 * j) % 3 != 0 || j == 0;
  double worst = 0.0;
  for (int threads : {1, 2}) {
    auto ref = pp::engine::make_cpu_backend(threads);
    auto be = pp::engine::make_cpu_backend(threads, pp::engine::GemmPrecision::kBf16);
    ref->reserve_attention(B, H, T);
    be->reserve_attention(B, H, T);
    for (Kind kind : {Kind::kNone, Kind::kBlockCausal, Kind::kTokenCausal, Kind::kExplicit}) {
      for (int64_t tq : {T, int64_t{64}}) {  // all queries, or the last 64 (offset T - 64)
        if (kind == Kind::kExplicit && tq != T) continue;
        pp::engine::AttentionParams p;
        p.batch = B;
        p.heads = H;
        p.scale = 0.25f;
        p.mask.kind = kind;
        p.mask.frame_tokens = 24;
        p.mask.query_offset = T - tq;
        p.mask.allowed = allowed.data();
        // Queries: the last tq tokens of each sequence, gathered (their rows are not evenly strided otherwise).
        std::vector<float> q(static_cast<size_t>(B * tq * D));
        for (int64_t b = 0; b < B; ++b)
          for (int64_t t = 0; t < tq; ++t)
            for (int64_t d = 0; d < D; ++d)
              q[static_cast<size_t>((b * tq + t) * D + d)] = qkv[static_cast<size_t>((b * T + T - tq + t) * 3 * D + d)];
        std::vector<float> want(static_cast<size_t>(B * tq * D)), got(want.size());
        for (auto* run : {&want, &got}) {
          auto& backend = run == &want ? *ref : *be;
          backend.attention(ConstMatrixView(q.data(), B * tq, D), ConstMatrixView(qkv.data() + D, B * T, D, 3 * D),
                            ConstMatrixView(qkv.data() + 2 * D, B * T, D, 3 * D), p,
                            MatrixView(run->data(), B * tq, D));
        }
        double err = 0.0;
        for (size_t i = 0; i < want.size(); ++i) err = std::max(err, static_cast<double>(std::fabs(want[i] - got[i])));
        EXPECT_LE(err, 2e-2) << "mask " << static_cast<int>(kind) << " queries " << tq << " threads " << threads;
        EXPECT_GT(err, 1e-4) << "as close as float32 rounding: not computed in bf16";
        worst = std::max(worst, err);
      }
    }
  }
  std::printf("[ bf16 ] attention: worst max |bf16 - fp32| = %.2e\n", worst);
}

TEST(CpuBf16, WeightsOutsideBackendMemoryAreMultipliedInFp32AndFreedOnesArePackedAnew) {
  using namespace bf16_test;
  std::string why;
  if (!pp::engine::cpu_bf16_supported(&why)) GTEST_SKIP() << "no native bf16 here: " << why;
  auto ref = pp::engine::make_cpu_backend(1);
  auto be = pp::engine::make_cpu_backend(1, pp::engine::GemmPrecision::kBf16);
  const int64_t M = 33, K = 64, N = 48;
  const auto x = uniform(M * K, 1), w1 = uniform(N * K, 2), w2 = uniform(N * K, 3);
  std::vector<float> want(M * N), got(M * N);
  // A host array the backend did not allocate: float32, bit for bit.
  ref->linear(ConstMatrixView(x.data(), M, K), ConstMatrixView(w1.data(), N, K), nullptr, MatrixView(want.data(), M, N));
  be->linear(ConstMatrixView(x.data(), M, K), ConstMatrixView(w1.data(), N, K), nullptr, MatrixView(got.data(), M, N));
  EXPECT_EQ(want, got);
  // A weight freed and another allocated (the allocator tends to hand the
  // same address out again): the new values are used, never a stale copy.
  const float* first = nullptr;
  for (const auto* w : {&w1, &w2}) {
    pp::engine::Buffer dw = be->allocate(N * K);
    if (first == nullptr) first = dw.data();
    be->upload(dw.data(), w->data(), N * K);
    be->linear(ConstMatrixView(x.data(), M, K), ConstMatrixView(dw.data(), N, K), nullptr, MatrixView(got.data(), M, N));
    ref->linear(ConstMatrixView(x.data(), M, K), ConstMatrixView(w->data(), N, K), nullptr, MatrixView(want.data(), M, N));
    double err = 0.0;
    for (size_t i = 0; i < want.size(); ++i) err = std::max(err, static_cast<double>(std::fabs(want[i] - got[i])));
    EXPECT_LE(err, 2e-2 * 8.0) << (w == &w1 ? "first weight" : "second weight, same address: ") << (dw.data() == first);
    EXPECT_GT(err, 0.0);
  }
  // Precisions the CPU has not, named.
  const std::string e = error_of([] { pp::engine::make_cpu_backend(1, pp::engine::GemmPrecision::kTf32); });
  EXPECT_NE(e.find("precision \"tf32\" is not a cpu precision (fp32 or bf16)"), std::string::npos) << e;
  const std::string c = error_of([] { pp::engine::make_backend("cpu", 0, 1, "fp16", "encoder."); });
  EXPECT_NE(c.find("encoder.precision: the cpu backend computes in \"fp32\" or \"bf16\", got \"fp16\""),
            std::string::npos)
      << c;
  EXPECT_NO_THROW(pp::engine::make_backend("cpu", 0, 1, "bf16", "encoder."));
}

TEST(BackendSeam, HalfBuffersAreTwoBytesPerValueOnEveryBackend) {
  std::vector<std::unique_ptr<pp::engine::Backend>> backends;
  backends.push_back(pp::engine::make_cpu_backend(1));
  backends.push_back(std::make_unique<pp::test::DeviceLikeBackend>(1));
  for (auto& be : backends) {
    for (int64_t n : {int64_t{1}, int64_t{5}, int64_t{4097}}) {
      pp::engine::HalfBuffer h = be->allocate_fp16(n);
      pp::engine::Bf16Buffer b = be->allocate_bf16(n);
      ASSERT_NE(h.data(), nullptr) << be->name();
      ASSERT_NE(b.data(), nullptr) << be->name();
      EXPECT_EQ(h.size(), n);
      EXPECT_EQ(b.size(), n);
      std::vector<pp::engine::Bf16> src(static_cast<size_t>(n), pp::engine::to_bf16(-2.5f));
      be->upload_bytes(b.data(), src.data(), src.size() * sizeof(pp::engine::Bf16));
      EXPECT_EQ(pp::engine::to_float(b.data()[n - 1]), -2.5f) << be->name();
    }
    EXPECT_THROW(be->allocate_bf16(-1), pp::Error);
  }
}

// The host conversions against their definition: every 16-bit pattern
// converts to float and back unchanged, and every float converts to the
// nearer of the two representable neighbours (ties to the even one).
TEST(BackendSeam, HalfConversionsRoundToNearestEven) {
  using pp::engine::Bf16;
  using pp::engine::Fp16;
  for (uint32_t bits = 0; bits <= 0xffffu; ++bits) {
    const Fp16 h{static_cast<uint16_t>(bits)};
    const Bf16 b{static_cast<uint16_t>(bits)};
    const float fh = pp::engine::to_float(h), fb = pp::engine::to_float(b);
    if (std::isnan(fh)) {
      EXPECT_TRUE(std::isnan(pp::engine::to_float(pp::engine::to_fp16(fh)))) << bits;
    } else {
      ASSERT_EQ(pp::engine::to_fp16(fh).bits, bits) << fh;
    }
    if (std::isnan(fb)) {
      EXPECT_TRUE(std::isnan(pp::engine::to_float(pp::engine::to_bf16(fb)))) << bits;
    } else {
      ASSERT_EQ(pp::engine::to_bf16(fb).bits, bits) << fb;
    }
  }
  // Known values: ties, the largest half, overflow, subnormals.
  const auto f16 = [](float x) { return pp::engine::to_float(pp::engine::to_fp16(x)); };
  const auto bf = [](float x) { return pp::engine::to_float(pp::engine::to_bf16(x)); };
  EXPECT_EQ(f16(1.0f + std::ldexp(1.0f, -11)), 1.0f);                           // tie -> even
  EXPECT_EQ(f16(1.0f + 3 * std::ldexp(1.0f, -11)), 1.0f + std::ldexp(1.0f, -9));  // tie -> even
  EXPECT_EQ(f16(65504.0f), 65504.0f);
  EXPECT_EQ(f16(65519.0f), 65504.0f);
  EXPECT_TRUE(std::isinf(f16(65520.0f)));
  EXPECT_EQ(f16(std::ldexp(1.0f, -24)), std::ldexp(1.0f, -24));
  EXPECT_EQ(f16(std::ldexp(1.0f, -25)), 0.0f);                        // tie -> zero
  EXPECT_EQ(f16(1.5f * std::ldexp(1.0f, -25)), std::ldexp(1.0f, -24));
  EXPECT_EQ(f16(-3 * std::ldexp(1.0f, -24)), -3 * std::ldexp(1.0f, -24));
  EXPECT_EQ(bf(1.0f + std::ldexp(1.0f, -8)), 1.0f);
  EXPECT_EQ(bf(1.0f + 3 * std::ldexp(1.0f, -8)), 1.0f + std::ldexp(1.0f, -6));
  EXPECT_TRUE(std::isinf(bf(3.4028235e38f)));
  EXPECT_TRUE(std::isinf(bf(INFINITY)) && bf(-INFINITY) < 0);
  // Random floats of every magnitude: the result is a nearest neighbour.
  uint32_t state = 12345u;
  for (int i = 0; i < 200000; ++i) {
    state = state * 1664525u + 1013904223u;
    const float x = pp::engine::bits_float(state & 0xbfffffffu);  // |x| < 2: exponents up to 0
    const float y = std::ldexp(x, static_cast<int>(state % 40u) - 26);
    for (int kind = 0; kind < 2; ++kind) {
      const float r = kind == 0 ? f16(y) : bf(y);
      if (std::isinf(r)) continue;
      // Its neighbours in magnitude (bits +- 1; NaN past the ends): y is no
      // further from r than half the gap to the one on y's side.
      const float next = kind == 0 ? pp::engine::to_float(Fp16{static_cast<uint16_t>(pp::engine::to_fp16(r).bits + 1)})
                                   : pp::engine::to_float(Bf16{static_cast<uint16_t>(pp::engine::to_bf16(r).bits + 1)});
      const float prev = kind == 0 ? pp::engine::to_float(Fp16{static_cast<uint16_t>(pp::engine::to_fp16(r).bits - 1)})
                                   : pp::engine::to_float(Bf16{static_cast<uint16_t>(pp::engine::to_bf16(r).bits - 1)});
      const double err = std::fabs(static_cast<double>(y) - r);
      const float side = std::fabs(y) > std::fabs(r) ? next : prev;
      if (!std::isnan(side) && !std::isinf(side)) {
        EXPECT_LE(err, std::fabs(static_cast<double>(side) - r) / 2) << y;
      }
    }
  }
}
