// The policy engine against the PyTorch reference (tests/data/policy, written
// by tools/make_policy_goldens.py), its checkpoint validation, sampling and
// allocation discipline, and the pp_policy_run CLI.

#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <set>
#include <sstream>

#include "alloc_counter.hpp"
#include "pp/engine/backend.hpp"
#include "pp/engine/cuda_backend.hpp"
#include "pp/engine/safetensors.hpp"
#include "pp/models/policy.hpp"
#include "policy_fixtures.hpp"
#include "support_core.hpp"

namespace fs = std::filesystem;
using pp::engine::SafeTensorsFile;
using pp::engine::Tensor;
using pp::models::Policy;
using pp::models::PolicyConfig;
using pp::models::PolicyInput;
using pp::models::SampleOptions;

namespace {

using pp::test::policy_data;
using pp::test::read_policy_io;
using Io = pp::test::PolicyIo;

PolicyInput input_of(const Io& io) {
  PolicyInput in;
  in.features = io.features.data();
  in.frames = io.frames;
  in.goal = io.goal.empty() ? nullptr : io.goal.data();
  in.proprio = io.proprio.empty() ? nullptr : io.proprio.data();
  in.noise = io.noise.empty() ? nullptr : io.noise.data();
  in.codes = io.codes.empty() ? nullptr : io.codes.data();
  return in;
}

float max_abs_diff(const float* a, const float* b, int64_t n) {
  float m = 0;
  for (int64_t i = 0; i < n; ++i) m = std::max(m, std::fabs(a[i] - b[i]));
  return m;
}

// The checkpoint's outputs on `be` against the reference's (tol absolute).
// `inject_codes`: VQ-BeT gets the reference's codes, so reduced-precision
// logits cannot flip a near tie and the rest of the computation is compared.
void expect_parity_on(const char* name, pp::engine::Backend& be, float tol, bool inject_codes = false) {
  const std::string dir = policy_data(name);
  Policy policy(dir, be);
  const Io io = read_policy_io(dir);
  SampleOptions opt;
  opt.argmax = true;
  PolicyInput in = input_of(io);
  if (inject_codes && !io.expected_codes.empty()) in.codes = io.expected_codes.data();
  const auto out = policy.run(in, opt);
  ASSERT_EQ(out.chunk * out.dim, io.expected_actions.size());
  EXPECT_LT(max_abs_diff(out.actions, io.expected_actions.data(), io.expected_actions.size()), tol)
      << name << " on " << be.name();
  if (!io.expected_codes.empty() && io.codes.empty()) {
    for (size_t g = 0; g < io.expected_codes.size(); ++g) EXPECT_EQ(out.codes[g], io.expected_codes[g]) << name << " " << g;
  }
}

void expect_parity(const char* name) {
  const std::string dir = policy_data(name);
  for (int threads : {1, 2}) {
    auto be = pp::engine::make_cpu_backend(threads);
    Policy policy(dir, *be);
    const Io io = read_policy_io(dir);
    SampleOptions opt;
    opt.argmax = true;
    const auto out = policy.run(input_of(io), opt);
    ASSERT_EQ(out.chunk * out.dim, io.expected_actions.size());
    EXPECT_LT(max_abs_diff(out.actions, io.expected_actions.data(), io.expected_actions.size()), 1e-4f)
        << name << " threads " << threads;
    if (!io.expected_codes.empty()) {
      ASSERT_NE(out.codes, nullptr);
      EXPECT_LT(max_abs_diff(out.code_logits, io.expected_logits.data(), io.expected_logits.size()), 1e-4f);
      for (size_t g = 0; g < io.expected_codes.size(); ++g) EXPECT_EQ(out.codes[g], io.expected_codes[g]) << g;
    }
    EXPECT_GT(policy.last_run_flops(), 0.0);
    EXPECT_LE(policy.last_run_flops(), policy.dense_flops(opt) * 1.0001);
  }
}

// Block-causal, full and token-causal masks; both heads; image and vector
// goals; multi-view; proprio; the P = 1 global baseline; DDIM and DDPM.
TEST(PolicyParity, VqBetBlockCausalMultiViewProprio) { expect_parity("vqbet_block_causal"); }
TEST(PolicyParity, VqBetFullMaskImageGoalSequentialSelect) { expect_parity("vqbet_full_image_goal"); }
TEST(PolicyParity, VqBetTokenCausalVectorGoalExactGelu) { expect_parity("vqbet_token_causal_vector_goal"); }
TEST(PolicyParity, VqBetGlobalTokenP1WithLmHead) { expect_parity("vqbet_global_p1"); }
TEST(PolicyParity, DiffusionDdim10BlockCausal) { expect_parity("diffusion_ddim"); }
TEST(PolicyParity, DiffusionDdpm100NoConditionMlp) { expect_parity("diffusion_ddpm"); }
// Feature compression (the paper's study): average pooling to k x k (with
// the image goal pooled alike; unequal adaptive bins) and a learned conv.
TEST(PolicyParity, AvgPoolCompressionImageGoal) { expect_parity("vqbet_avg_pool"); }
TEST(PolicyParity, ConvCompressorWithGelu) { expect_parity("vqbet_conv_compress"); }
TEST(PolicyParity, ConvCompressorToAnotherWidthWithImageGoal) { expect_parity("vqbet_conv_image_goal"); }
TEST(PolicyParity, AvgPoolUnequalBinsDiffusion) { expect_parity("diffusion_avg_pool"); }

// Every fixture on the CUDA backend (skipped without a GPU): fp32 products
// within 1e-4 like the CPU, codes chosen on the device's logits; bf16
// products with the reference's codes within the per-head tolerances of the
// CPU's bf16 (bf16_tolerance: VQ-BeT 5e-2, Diffusion 1e-1 of actions of
// order 1).
// bf16 products against the reference, per head: VQ-BeT 5e-2; Diffusion
// Policy 1e-1, as its sampler feeds each step's rounding into the next
// (CpuBf16Policy below has the figures measured on the CPU).
float bf16_tolerance(const char* fixture) { return std::string(fixture).rfind("diffusion", 0) == 0 ? 1e-1f : 5e-2f; }

const char* const kAllPolicyFixtures[] = {"vqbet_block_causal", "vqbet_full_image_goal", "vqbet_token_causal_vector_goal",
                                          "vqbet_global_p1", "diffusion_ddim", "diffusion_ddpm", "vqbet_avg_pool",
                                          "vqbet_conv_compress", "vqbet_conv_image_goal", "diffusion_avg_pool"};
TEST(CudaPolicy, Fp32MatchesTheReference) {
  std::string why;
  if (!pp::engine::cuda_available(&why)) GTEST_SKIP() << "no GPU: " << why;
  auto be = pp::engine::make_cuda_backend(0, pp::engine::GemmPrecision::kFp32);
  for (const char* name : kAllPolicyFixtures) expect_parity_on(name, *be, 1e-4f);
}
TEST(CudaPolicy, Bf16WithinTolerance) {
  std::string why;
  if (!pp::engine::cuda_available(&why)) GTEST_SKIP() << "no GPU: " << why;
  auto be = pp::engine::make_cuda_backend(0, pp::engine::GemmPrecision::kBf16);
  for (const char* name : kAllPolicyFixtures) expect_parity_on(name, *be, bf16_tolerance(name), true);
}

// Every fixture on the CPU backend at precision bf16 (skipped where the CPU
// has no native bf16), with the reference's VQ-BeT codes injected. Per head
// (max |action - reference| measured on the development VM, AVX-512 BF16):
// VQ-BeT within 5e-2, the CUDA bf16 tolerance (measured 0.008-0.020);
// Diffusion Policy within 1e-1: its sampler feeds each step's rounding into
// the next (DDIM-10 measured 0.055, DDPM-100 0.006, pooled DDIM 0.022).
TEST(CpuBf16Policy, EveryFixtureWithinItsHeadsToleranceWithTheReferenceCodes) {
  std::string why;
  if (!pp::engine::cpu_bf16_supported(&why)) GTEST_SKIP() << "no native bf16 here: " << why;
  for (int threads : {1, 2}) {
    auto be = pp::engine::make_cpu_backend(threads, pp::engine::GemmPrecision::kBf16);
    for (const char* name : kAllPolicyFixtures) expect_parity_on(name, *be, bf16_tolerance(name), true);
  }
}

// A copy of a golden checkpoint whose config.json text is edited.
std::string edited(const std::string& name, const std::string& from, const std::string& to) {
  const std::string dst = pp::test::temp_dir() + "/ckpt";
  fs::create_directories(dst);
  fs::copy_file(policy_data(name) + "/model.safetensors", dst + "/model.safetensors");
  std::ifstream in(policy_data(name) + "/config.json");
  std::stringstream ss;
  ss << in.rdbuf();
  std::string text = ss.str();
  const size_t at = text.find(from);
  EXPECT_NE(at, std::string::npos) << from;
  if (at != std::string::npos) text.replace(at, from.size(), to);
  std::ofstream(dst + "/config.json") << text;
  return dst;
}

std::string load_error(const std::string& dir) {
  auto be = pp::engine::make_cpu_backend(1);
  return pp::test::error_of([&] { Policy p(dir, *be); });
}

TEST(PolicyCheckpoint, ConfigErrorsNameFileKeyExpectedAndActual) {
  std::string e = load_error(edited("vqbet_block_causal", "\"layers\": 2", "\"layer\": 2"));
  EXPECT_NE(e.find("config.json"), std::string::npos) << e;
  EXPECT_NE(e.find("trunk.layers"), std::string::npos) << e;  // the missing key

  e = load_error(edited("vqbet_block_causal", "\"mask\": \"block_causal\"", "\"mask\": \"block-causal\""));
  EXPECT_NE(e.find("trunk.mask"), std::string::npos) << e;
  EXPECT_NE(e.find("block_causal | full | token_causal"), std::string::npos) << e;
  EXPECT_NE(e.find("\"block-causal\""), std::string::npos) << e;

  e = load_error(edited("vqbet_block_causal", "\"final_norm\"", "\"final_nrom\""));
  EXPECT_NE(e.find("unknown key 'trunk.final_nrom'"), std::string::npos) << e;
  EXPECT_NE(e.find("did you mean 'trunk.final_norm'"), std::string::npos) << e;

  e = load_error(edited("vqbet_block_causal", "\"type\": \"vqbet\"", "\"type\": \"act\""));
  EXPECT_NE(e.find("head.type"), std::string::npos) << e;
  EXPECT_NE(e.find("\"vqbet\" or \"diffusion\""), std::string::npos) << e;

  e = load_error(edited("vqbet_block_causal", "\"heads\": 4", "\"heads\": 5"));
  EXPECT_NE(e.find("a divisor of d_model 32"), std::string::npos) << e;

  e = load_error(edited("vqbet_block_causal", "{", "{,"));
  EXPECT_NE(e.find("invalid JSON"), std::string::npos) << e;

  // Compression: a bad type, a pool larger than the grid, a typo, a conv
  // whose weights are of another width.
  e = load_error(edited("vqbet_avg_pool", "\"type\": \"avg_pool\"", "\"type\": \"max_pool\""));
  EXPECT_NE(e.find("observation.compress.type"), std::string::npos) << e;
  EXPECT_NE(e.find("none | avg_pool | conv"), std::string::npos) << e;
  e = load_error(edited("vqbet_avg_pool", "\"grid_h\": 2", "\"grid_h\": 9"));
  EXPECT_NE(e.find("observation.compress.grid_h"), std::string::npos) << e;
  e = load_error(edited("vqbet_conv_compress", "\"stride\"", "\"strides\""));
  EXPECT_NE(e.find("did you mean 'observation.compress.stride'"), std::string::npos) << e;
  e = load_error(edited("vqbet_conv_compress", "\"channels\": 12", "\"channels\": 10"));
  EXPECT_NE(e.find("trunk.compress.conv.weight"), std::string::npos) << e;
}

TEST(PolicyCheckpoint, WeightErrorsNameTensorAndShapes) {
  // A config asking for another width than the weights hold.
  std::string e = load_error(edited("vqbet_block_causal", "\"mlp_hidden\": 128", "\"mlp_hidden\": 64"));
  EXPECT_NE(e.find("trunk.blocks.0.mlp.c_fc.weight"), std::string::npos) << e;
  EXPECT_NE(e.find("[64, 32]"), std::string::npos) << e;
  EXPECT_NE(e.find("[128, 32]"), std::string::npos) << e;

  // A missing tensor, a NaN weight, a truncated file.
  const std::string dir = pp::test::temp_dir() + "/w";
  fs::create_directories(dir);
  fs::copy_file(policy_data("vqbet_block_causal") + "/config.json", dir + "/config.json");
  SafeTensorsFile src(policy_data("vqbet_block_causal") + "/model.safetensors");
  std::vector<Tensor> keep;
  std::vector<std::pair<std::string, const Tensor*>> all, missing;
  for (const auto& n : src.names()) keep.push_back(src.read(n));
  for (size_t i = 0; i < keep.size(); ++i) {
    all.emplace_back(src.names()[i], &keep[i]);
    if (src.names()[i] != "head.codebooks") missing.emplace_back(src.names()[i], &keep[i]);
  }
  pp::engine::write_safetensors(dir + "/model.safetensors", missing);
  e = load_error(dir);
  EXPECT_NE(e.find("head.codebooks"), std::string::npos) << e;

  for (size_t i = 0; i < keep.size(); ++i) {
    if (src.names()[i] == "trunk.pos_embed") keep[i].data()[5] = std::nanf("");
  }
  pp::engine::write_safetensors(dir + "/model.safetensors", all);
  e = load_error(dir);
  EXPECT_NE(e.find("trunk.pos_embed"), std::string::npos) << e;
  EXPECT_NE(e.find("not finite"), std::string::npos) << e;

  fs::resize_file(dir + "/model.safetensors", fs::file_size(dir + "/model.safetensors") / 2);
  e = load_error(dir);
  EXPECT_NE(e.find("model.safetensors"), std::string::npos) << e;

  e = load_error(pp::test::temp_dir() + "/nothing-here");
  EXPECT_NE(e.find("config.json: cannot open"), std::string::npos) << e;
}

TEST(PolicyInputs, BadInputsAreRefusedWithReasons) {
  auto be = pp::engine::make_cpu_backend(1);
  {
    Policy p(policy_data("vqbet_full_image_goal"), *be);
    Io io = read_policy_io(policy_data("vqbet_full_image_goal"));
    PolicyInput in = input_of(io);
    in.goal = nullptr;
    EXPECT_NE(pp::test::error_of([&] { p.run(in); }).find("no goal given"), std::string::npos);
    in = input_of(io);
    in.frames = 4;  // window is 3
    EXPECT_NE(pp::test::error_of([&] { p.run(in); }).find("expected 1..3 frames, got 4"), std::string::npos);
    in = input_of(io);
    io.features.data()[7] = std::numeric_limits<float>::infinity();
    EXPECT_NE(pp::test::error_of([&] { p.run(in); }).find("features: element 7 is not finite"), std::string::npos);
    io.features.data()[7] = 0;
    std::vector<int64_t> bad{0, 99};
    in.codes = bad.data();
    EXPECT_NE(pp::test::error_of([&] { p.run(in); }).find("codes[1]: expected 0..7, got 99"), std::string::npos);
  }
  {
    Policy p(policy_data("vqbet_block_causal"), *be);
    Io io = read_policy_io(policy_data("vqbet_block_causal"));
    PolicyInput in = input_of(io);
    in.proprio = nullptr;
    EXPECT_NE(pp::test::error_of([&] { p.run(in); }).find("needs proprio"), std::string::npos);
  }
  {
    Policy p(policy_data("diffusion_ddim"), *be);
    Io io = read_policy_io(policy_data("diffusion_ddim"));
    SampleOptions opt;
    opt.steps = 1000;
    EXPECT_NE(pp::test::error_of([&] { p.run(input_of(io), opt); }).find("diffusion steps: expected 1..100"),
              std::string::npos);
  }
}

TEST(PolicySampling, SeededSamplingIsReproducibleAndFollowsTemperature) {
  auto be = pp::engine::make_cpu_backend(1);
  Policy p(policy_data("vqbet_block_causal"), *be, 7);
  Io io = read_policy_io(policy_data("vqbet_block_causal"));
  PolicyInput in = input_of(io);
  std::vector<std::vector<int64_t>> first;
  for (int i = 0; i < 20; ++i) {
    auto o = p.run(in);
    first.push_back({o.codes[0], o.codes[1]});
  }
  p.reseed(7);
  std::set<int64_t> seen;
  for (int i = 0; i < 20; ++i) {
    auto o = p.run(in);
    EXPECT_EQ(o.codes[0], first[static_cast<size_t>(i)][0]);
    EXPECT_EQ(o.codes[1], first[static_cast<size_t>(i)][1]);
    seen.insert(o.codes[0]);
  }
  EXPECT_GT(seen.size(), 1u) << "temperature 1 sampling always chose the same code";
  // A very low temperature is argmax.
  SampleOptions cold;
  cold.temperature = 1e-4;
  for (int i = 0; i < 5; ++i) {
    auto o = p.run(in, cold);
    EXPECT_EQ(o.codes[0], io.expected_codes[0]);
    EXPECT_EQ(o.codes[1], io.expected_codes[1]);
  }
  // Diffusion with generated noise: reproducible per seed, different across seeds.
  Policy d(policy_data("diffusion_ddim"), *be, 3);
  Io dio = read_policy_io(policy_data("diffusion_ddim"));
  PolicyInput din = input_of(dio);
  din.noise = nullptr;
  auto a = d.run(din);
  std::vector<float> first_actions(a.actions, a.actions + a.chunk * a.dim);
  d.reseed(3);
  a = d.run(din);
  EXPECT_EQ(max_abs_diff(a.actions, first_actions.data(), a.chunk * a.dim), 0.0f);
  d.reseed(4);
  a = d.run(din);
  EXPECT_GT(max_abs_diff(a.actions, first_actions.data(), a.chunk * a.dim), 1e-3f);
}

TEST(PolicyAllocation, RunAllocatesNothingAfterWarmUp) {
  for (const char* name : {"vqbet_block_causal", "diffusion_ddpm"}) {
    for (int threads : {1, 2}) {
      auto be = pp::engine::make_cpu_backend(threads);
      Policy p(policy_data(name), *be);
      Io io = read_policy_io(policy_data(name));
      PolicyInput in = input_of(io);
      in.noise = nullptr;  // generated noise, sampled codes: the service's path
      in.codes = nullptr;
      p.run(in);
      p.run(in);
      pp::test::AllocCounter::start();
      for (int i = 0; i < 3; ++i) p.run(in);
      EXPECT_EQ(pp::test::AllocCounter::stop(), 0u) << name << " threads " << threads;
    }
  }
}

TEST(PolicyRandom, WrittenRandomCheckpointLoadsAndRoundTripsItsConfig) {
  PolicyConfig c = pp::models::vqbet_real_robot_config();
  c.trunk.layers = 1;  // small and fast; the shapes of the paper's config otherwise
  const std::string dir = pp::test::temp_dir() + "/rr";
  pp::models::write_random_policy(dir, c, 1);
  auto be = pp::engine::make_cpu_backend(2);
  Policy p(dir, *be);
  EXPECT_TRUE(p.config().random_weights);
  EXPECT_EQ(p.config().to_json(), PolicyConfig::parse(p.config().to_json(), "x").to_json());
  EXPECT_EQ(p.config().obs.tokens_per_frame(), 512);
  std::vector<float> f(static_cast<size_t>(2 * 512 * 384), 0.1f), prop(16, 0.0f);
  PolicyInput in;
  in.features = f.data();
  in.frames = 2;
  in.proprio = prop.data();
  auto o = p.run(in);
  EXPECT_EQ(o.chunk, 10);
  EXPECT_EQ(o.dim, 7);
  for (int64_t i = 0; i < o.chunk * o.dim; ++i) EXPECT_TRUE(std::isfinite(o.actions[i]));
  EXPECT_NE(p.fingerprint(), 0u);
}

#ifdef PP_TEST_POLICY_RUN  // the tool is not built in the engine-only GPU test build
TEST(PolicyRunCli, WritesActionsLogitsAndCodes) {
  const std::string dir = policy_data("vqbet_global_p1");
  const std::string out = pp::test::temp_dir() + "/out.safetensors";
  std::string log;
  ASSERT_EQ(pp::test::run_command(std::string(PP_TEST_POLICY_RUN) + " --checkpoint " + dir + " --in " + dir +
                                      "/io.safetensors --out " + out + " --argmax",
                                  &log),
            0)
      << log;
  SafeTensorsFile f(out);
  Io io = read_policy_io(dir);
  Tensor a = f.read("actions", io.expected_actions.shape());
  EXPECT_LT(max_abs_diff(a.data(), io.expected_actions.data(), a.size()), 1e-4f);
  EXPECT_EQ(f.info("codes").dtype, pp::engine::DType::kI64);
  EXPECT_EQ(f.read_int("codes"), io.expected_codes);
  // Wrong feature shape: exit 2 and the expected shape.
  const std::string bad = pp::test::temp_dir() + "/bad.safetensors";
  Tensor wrong({2, 3, 16});
  pp::engine::write_safetensors(bad, {{"features", &wrong}});
  EXPECT_EQ(pp::test::run_command(std::string(PP_TEST_POLICY_RUN) + " --checkpoint " + dir + " --in " + bad +
                                      " --out " + out,
                                  &log),
            2);
  EXPECT_NE(log.find("expected shape [1..5, 1, 16], got [2, 3, 16]"), std::string::npos) << log;
}
#endif

}  // namespace

namespace {
// The usual Diffusion Policy shape: a horizon longer than the memory
// (2 observation steps x 1 global token + the time token).
TEST(PolicyRandom, DiffusionHorizonLongerThanTheMemoryRuns) {
  PolicyConfig c = pp::models::diffusion_pusht_config();
  c.obs.tokens = pp::models::ObsTokens::kCls;
  c.obs.grid_h = c.obs.grid_w = 1;
  c.trunk.layers = 1;
  c.trunk.max_positions = 2;
  c.diffusion.layers = 2;
  const std::string dir = pp::test::temp_dir() + "/dp";
  pp::models::write_random_policy(dir, c, 2);
  auto be = pp::engine::make_cpu_backend(1);
  Policy p(dir, *be, 1);
  std::vector<float> f(2 * 384, 0.5f);
  PolicyInput in;
  in.features = f.data();
  in.frames = 2;
  for (int kind : {0, 1}) {
    SampleOptions o;
    o.scheduler = kind;
    o.steps = 10;
    auto out = p.run(in, o);
    EXPECT_EQ(out.chunk, 8);
    for (int64_t i = 0; i < out.chunk * out.dim; ++i) EXPECT_TRUE(std::isfinite(out.actions[i]));
  }
}
}  // namespace
