// Graphs: engine::GraphCache over Backend::record / replay, and the models'
// device regions run as graphs (VisionEncoder::run, the policy's trunk,
// heads and denoiser steps).
//
// Here (no GPU) on DeviceLikeBackend (device_emulation.hpp): the CPU
// backend with a device's memory discipline whose record() stores operator
// calls with their arguments by value, as a CUDA graph bakes them in. Every
// model runs several times on different inputs and must equal the plain CPU
// backend on the same inputs, with graphs on and off. The Cuda* tests do the
// same on the CUDA backend (graphs on against off) and skip without a GPU.

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <string>
#include <vector>

#include "alloc_counter.hpp"
#include "device_emulation.hpp"
#include "pp/engine/backend.hpp"
#include "pp/engine/cuda_backend.hpp"
#include "pp/engine/graph_cache.hpp"
#include "pp/engine/safetensors.hpp"
#include "pp/models/policy.hpp"
#include "pp/models/vit.hpp"
#include "policy_fixtures.hpp"
#include "support_core.hpp"

namespace {

namespace fs = std::filesystem;
using pp::engine::Activation;
using pp::engine::Backend;
using pp::engine::GraphCache;
using pp::engine::SafeTensorsFile;
using pp::engine::Tensor;
using pp::test::DeviceLikeBackend;
using pp::test::error_of;

double max_abs_diff(const float* a, const float* b, int64_t n) {
  double m = 0.0;
  for (int64_t i = 0; i < n; ++i) {
    const double d = std::fabs(static_cast<double>(a[i]) - static_cast<double>(b[i]));
    if (std::isnan(d)) return INFINITY;
    m = std::max(m, d);
  }
  return m;
}

// ------------------------------------------------------------------ GraphCache

// y[2, 3] = x[2, 4] W^T + b, then y += row r of `rows` for every row: a
// small region with a product and a broadcast.
struct TinyRegion {
  explicit TinyRegion(Backend& backend)
      : be(backend), x(be.allocate(8)), w(be.allocate(12)), b(be.allocate(3)), rows(be.allocate(6)), y(be.allocate(6)) {
    const float wh[12] = {1, 0, 0, 0, 0, 1, 0, 0, 0.5f, 0.5f, 0.5f, 0.5f};
    const float bh[3] = {0.25f, -1, 2};
    const float rh[6] = {10, 20, 30, 40, 50, 60};
    be.upload(w.data(), wh, 12);
    be.upload(b.data(), bh, 3);
    be.upload(rows.data(), rh, 6);
  }
  void ops() {
    be.linear(pp::engine::ConstMatrixView(x.data(), 2, 4), pp::engine::ConstMatrixView(w.data(), 3, 4), b.data(),
              pp::engine::MatrixView(y.data(), 2, 3), Activation::kNone);
    be.add_rows(pp::engine::MatrixView(y.data(), 2, 3), pp::engine::ConstMatrixView(rows.data(), 1, 3), {1, 1});
  }
  // The expected y for input xh.
  static std::vector<float> expected(const float* xh) {
    std::vector<float> out(6);
    for (int i = 0; i < 2; ++i) {
      const float* r = xh + i * 4;
      out[static_cast<size_t>(i * 3 + 0)] = r[0] + 0.25f + 10;
      out[static_cast<size_t>(i * 3 + 1)] = r[1] - 1 + 20;
      out[static_cast<size_t>(i * 3 + 2)] = 0.5f * (r[0] + r[1] + r[2] + r[3]) + 2 + 30;
    }
    return out;
  }
  std::vector<float> run(GraphCache& cache, uint64_t key, const float* xh, int* invoked) {
    be.upload(x.data(), xh, 8);
    cache.run(key, [&] {
      ++*invoked;
      ops();
    });
    std::vector<float> out(6);
    be.download(out.data(), y.data(), 6);
    return out;
  }
  Backend& be;
  pp::engine::Buffer x, w, b, rows, y;
};

std::vector<float> input(int i) {
  std::vector<float> v(8);
  for (int j = 0; j < 8; ++j) v[static_cast<size_t>(j)] = static_cast<float>(i * 10 + j) * 0.5f - 3;
  return v;
}

TEST(Graphs, CacheRunsEagerThenRecordsThenReplays) {
  DeviceLikeBackend be;
  TinyRegion t(be);
  GraphCache cache(be);
  EXPECT_TRUE(cache.active());
  int invoked = 0;
  for (int i = 0; i < 4; ++i) {
    const auto x = input(i);
    EXPECT_EQ(t.run(cache, 7, x.data(), &invoked), TinyRegion::expected(x.data())) << "call " << i;
    // 1st: eager; 2nd: recorded (enqueue called, nothing run) and replayed; then replays only.
    EXPECT_EQ(invoked, std::min(i + 1, 2)) << "call " << i;
    EXPECT_EQ(cache.eager_runs(), 1);
    EXPECT_EQ(cache.graphs(), i >= 1 ? 1 : 0);
    EXPECT_EQ(cache.replays(), std::max(i, 0));
  }
  EXPECT_EQ(be.recorded_ops(), 2);
  EXPECT_EQ(be.replayed_ops(), 2 * 3);
  EXPECT_EQ(be.eager_ops(), 2);
  // Another key is another graph, eager first.
  const auto x = input(9);
  EXPECT_EQ(t.run(cache, 8, x.data(), &invoked), TinyRegion::expected(x.data()));
  EXPECT_EQ(cache.eager_runs(), 2);
  EXPECT_EQ(cache.graphs(), 1);
  EXPECT_EQ(t.run(cache, 8, x.data(), &invoked), TinyRegion::expected(x.data()));
  EXPECT_EQ(cache.graphs(), 2);
  EXPECT_TRUE(cache.active());
  EXPECT_EQ(cache.reason(), "");
  cache.clear();
  EXPECT_EQ(cache.graphs(), 0);
  EXPECT_EQ(t.run(cache, 7, x.data(), &invoked), TinyRegion::expected(x.data()));
  EXPECT_EQ(cache.eager_runs(), 3) << "a cleared key starts again eagerly";
}

TEST(Graphs, BackendWithoutGraphsRunsEagerlyEveryTime) {
  auto cpu = pp::engine::make_cpu_backend(1);
  TinyRegion t(*cpu);
  GraphCache cache(*cpu);
  int invoked = 0;
  for (int i = 0; i < 4; ++i) {
    const auto x = input(i);
    EXPECT_EQ(t.run(cache, 1, x.data(), &invoked), TinyRegion::expected(x.data()));
  }
  EXPECT_EQ(invoked, 4);
  EXPECT_EQ(cache.eager_runs(), 4);
  EXPECT_EQ(cache.graphs(), 0);
  EXPECT_EQ(cache.replays(), 0);
  EXPECT_FALSE(cache.active());
  EXPECT_EQ(cache.reason(), "the backend has no graphs");
  EXPECT_EQ(cpu->record([] {}), nullptr);
  EXPECT_NE(error_of([&] {
              pp::test::DeviceLikeBackend other;
              auto g = other.record([] {});
              cpu->replay(*g);
            }).find("records none"),
            std::string::npos);
}

TEST(Graphs, DisabledCacheIsAlwaysEager) {
  DeviceLikeBackend be;
  TinyRegion t(be);
  GraphCache cache(be, false);
  int invoked = 0;
  for (int i = 0; i < 3; ++i) {
    const auto x = input(i);
    EXPECT_EQ(t.run(cache, 1, x.data(), &invoked), TinyRegion::expected(x.data()));
  }
  EXPECT_EQ(invoked, 3);
  EXPECT_EQ(cache.graphs(), 0);
  EXPECT_EQ(be.recorded_ops(), 0);
  EXPECT_FALSE(cache.active());
  EXPECT_EQ(cache.reason(), "disabled");
}

TEST(Graphs, CopyWhileRecordingIsRefusedAndTheCacheFallsBackToEager) {
  DeviceLikeBackend be;
  TinyRegion t(be);
  GraphCache cache(be);
  int invoked = 0;
  for (int i = 0; i < 4; ++i) {
    const auto x = input(i);
    // The upload belongs outside the region: inside it, recording fails.
    cache.run(3, [&] {
      ++invoked;
      be.upload(t.x.data(), x.data(), 8);
      t.ops();
    });
    std::vector<float> out(6);
    be.download(out.data(), t.y.data(), 6);
    EXPECT_EQ(out, TinyRegion::expected(x.data())) << "call " << i;
  }
  EXPECT_EQ(invoked, 5) << "eager, failed recording, then eager (three times)";
  EXPECT_EQ(cache.eager_runs(), 4);
  EXPECT_EQ(cache.graphs(), 0);
  EXPECT_EQ(cache.replays(), 0);
  EXPECT_FALSE(cache.active());
  EXPECT_NE(cache.reason().find("device-like upload: not allowed while recording"), std::string::npos)
      << cache.reason();
  EXPECT_FALSE(be.recording());
}

// What a recording bakes in: a host value that is not part of the key
// keeps its recorded value on replay (why the models key their regions by
// every such value), while buffer contents are read at replay time.
TEST(Graphs, RecordingBakesInHostValuesAndReadsBuffersAtReplay) {
  DeviceLikeBackend be;
  auto src = be.allocate(4), dst = be.allocate(1);
  const float v[4] = {1, 2, 3, 4};
  be.upload(src.data(), v, 4);
  int64_t offset = 1;
  auto g = be.record([&] { be.copy(dst.data(), src.data() + offset, 1); });
  float out = 0;
  be.download(&out, dst.data(), 1);
  EXPECT_TRUE(std::isnan(out)) << "record runs nothing (allocate fills with NaN)";
  offset = 3;
  be.replay(*g);
  be.download(&out, dst.data(), 1);
  EXPECT_EQ(out, 2.0f) << "the offset recorded, not the current one";
  const float w[4] = {5, 6, 7, 8};
  be.upload(src.data(), w, 4);
  be.replay(*g);
  be.download(&out, dst.data(), 1);
  EXPECT_EQ(out, 6.0f) << "the buffer's contents at replay";
  DeviceLikeBackend other;
  EXPECT_NE(error_of([&] { other.replay(*g); }).find("not recorded by this backend"), std::string::npos);
}

// ------------------------------------------------------------------ encoders

std::string golden_dir() {
  const char* env = std::getenv("PP_SHARED_DIR");
  std::string base = env && env[0] ? env : pp::test::source_dir() + "/../shared";
  return base + "/golden";
}
std::string encoder_fixture(const std::string& name) {
  return pp::test::source_dir() + "/tests/data/encoders/" + name;
}

struct EncoderCase {
  std::string dir, io;
  pp::models::RopeGrid grid = pp::models::RopeGrid::kActual;
};

std::vector<EncoderCase> encoder_cases() {
  using pp::models::RopeGrid;
  std::vector<EncoderCase> v = {
      {encoder_fixture("dinov3_gated"), "io.safetensors"},    {encoder_fixture("dinov3_plain"), "io.safetensors"},
      {encoder_fixture("siglip"), "io.safetensors"},          {encoder_fixture("siglip"), "io_interp.safetensors"},
      {encoder_fixture("vjepa2"), "io_actual.safetensors"},   {encoder_fixture("vjepa2"), "io_config.safetensors", RopeGrid::kConfig},
  };
  for (const char* g : {"dinov2_tiny_hubinterp", "dinov2_tiny_sizeinterp", "dinov2_tiny_reg4", "dinov2_tiny_swiglu"}) {
    v.push_back({golden_dir() + "/" + g, "io.safetensors"});
  }
  return v;
}

pp::models::VitOptions options_of(const EncoderCase& c, const SafeTensorsFile& io, const Tensor& px) {
  pp::models::VitOptions opt;
  opt.max_batch = px.dim(0);
  opt.image_h = px.dim(2);
  opt.image_w = px.dim(3);
  opt.rope_grid = c.grid;
  const auto& meta = io.metadata();
  if (meta.count("pos_embed_interpolation") != 0) {
    opt.interpolation = meta.at("pos_embed_interpolation") == "size" ? pp::models::PosEmbedInterpolation::kSize
                                                                     : pp::models::PosEmbedInterpolation::kOffset;
  }
  if (meta.count("antialias") != 0) opt.antialias = meta.at("antialias") == "True" ? 1 : 0;
  return opt;
}

// Input i: the fixture's pixels, changed per call; shape (B, h, w) takes the
// first h rows of each plane (h <= H), a second input shape.
std::vector<float> pixels(const Tensor& px, int i, int64_t h) {
  const int64_t B = px.dim(0), C = px.dim(1), H = px.dim(2), W = px.dim(3);
  std::vector<float> v(static_cast<size_t>(B * C * h * W));
  for (int64_t p = 0; p < B * C; ++p) {
    for (int64_t r = 0; r < h; ++r) {
      for (int64_t c = 0; c < W; ++c) {
        const int64_t j = (p * h + r) * W + c;
        v[static_cast<size_t>(j)] = px.data()[(p * H + r) * W + c] * (1.0f - 0.1f * static_cast<float>(i)) +
                                    0.05f * static_cast<float>(i) * std::sin(static_cast<float>(j));
      }
    }
  }
  return v;
}

// The encoder on `a` and on `b` (or the CPU backend) on the same inputs,
// calls alternating between the fixture's shape and one with a patch row
// less: every output equal within tol.
void compare_encoders(const EncoderCase& c, Backend& a, bool graphs_a, Backend& b, bool graphs_b, double tol,
                      int calls_per_shape) {
  ASSERT_TRUE(fs::exists(c.dir + "/" + c.io)) << "fixture missing: " << c.dir;
  SafeTensorsFile io(c.dir + "/" + c.io);
  Tensor px = io.read("pixel_values");
  auto opt = options_of(c, io, px);
  opt.graphs = graphs_a;
  pp::models::VisionEncoder ea(c.dir, opt, a);
  opt.graphs = graphs_b;
  pp::models::VisionEncoder eb(c.dir, opt, b);
  const int64_t B = px.dim(0), H = px.dim(2), W = px.dim(3), p = ea.config().patch;
  const std::string what = c.dir + "/" + c.io + " on " + a.name() + " vs " + b.name();
  std::vector<float> previous[2];  // per shape
  for (int i = 0; i < 2 * calls_per_shape; ++i) {
    const int64_t h = i % 2 == 0 ? H : H - p;
    const auto in = pixels(px, i, h);
    const auto oa = ea.forward(in.data(), B, h, W);
    const auto ob = eb.forward(in.data(), B, h, W);
    ASSERT_EQ(oa.tokens, ob.tokens);
    const int64_t n = oa.batch * oa.tokens * oa.dim;
    EXPECT_LE(max_abs_diff(oa.last_hidden, ob.last_hidden, n), tol) << what << " call " << i << " last_hidden";
    EXPECT_LE(max_abs_diff(oa.patch_tokens, ob.patch_tokens, oa.batch * oa.patches * oa.dim), tol) << what;
    EXPECT_LE(max_abs_diff(oa.pooled, ob.pooled, oa.batch * oa.dim), tol) << what << " call " << i << " pooled";
    if (oa.cls != nullptr) {
      EXPECT_LE(max_abs_diff(oa.cls, ob.cls, oa.batch * oa.dim), tol) << what << " cls";
    }
    // A new input gives a new output (no stale result of a replay).
    std::vector<float> now(oa.last_hidden, oa.last_hidden + n);
    if (!previous[i % 2].empty()) {
      EXPECT_GT(max_abs_diff(now.data(), previous[i % 2].data(), n), 1e-4) << what << " call " << i;
    }
    previous[i % 2] = std::move(now);
  }
  if (graphs_a) {
    const auto& g = ea.graphs();
    EXPECT_TRUE(g.active()) << what << ": " << g.reason();
    EXPECT_EQ(g.graphs(), 2) << what << ": one graph per input shape";
    EXPECT_EQ(g.eager_runs(), 2) << what;
    EXPECT_EQ(g.replays(), 2 * (calls_per_shape - 1)) << what;
  }
}

TEST(Graphs, EncodersOnADeviceLikeBackendMatchTheCpuWithGraphsOnAndOff) {
  auto cpu = pp::engine::make_cpu_backend(1);
  for (const auto& c : encoder_cases()) {
    DeviceLikeBackend on, off;
    compare_encoders(c, on, true, *cpu, true, 1e-5, 3);
    compare_encoders(c, off, false, *cpu, true, 1e-5, 2);
    EXPECT_EQ(off.recorded_ops(), 0);
    EXPECT_GT(on.replayed_ops(), 0);
  }
}

// Once a shape's graph is recorded, a forward pass issues no operator
// outside it: upload, one replay, download.
TEST(Graphs, EncoderForwardIsOneReplayOnceRecorded) {
  const EncoderCase c{encoder_fixture("dinov3_gated"), "io.safetensors"};
  SafeTensorsFile io(c.dir + "/" + c.io);
  Tensor px = io.read("pixel_values");
  DeviceLikeBackend be;
  pp::models::VisionEncoder enc(c.dir, options_of(c, io, px), be);
  const auto in = pixels(px, 1, px.dim(2));
  for (int i = 0; i < 2; ++i) enc.forward(in.data(), px.dim(0), px.dim(2), px.dim(3));
  const int64_t eager = be.eager_ops(), up = be.uploads(), down = be.downloads(), replayed = be.replayed_ops();
  pp::test::AllocCounter::start();
  enc.forward(in.data(), px.dim(0), px.dim(2), px.dim(3));
  const uint64_t allocations = pp::test::AllocCounter::stop();
  EXPECT_EQ(be.eager_ops(), eager);
  EXPECT_EQ(be.uploads(), up + 1);
  EXPECT_EQ(be.downloads(), down + 1);
  EXPECT_GT(be.replayed_ops(), replayed);
  EXPECT_EQ(allocations, 0u) << "a replayed forward allocates nothing";
  EXPECT_EQ(enc.graphs().replays(), 2);
}

// ------------------------------------------------------------------ policy


const char* const kPolicyFixtures[] = {"vqbet_block_causal", "vqbet_full_image_goal", "vqbet_token_causal_vector_goal",
                                       "vqbet_global_p1",    "diffusion_ddim",        "diffusion_ddpm",
                                       "vqbet_avg_pool",     "vqbet_conv_compress",   "vqbet_conv_image_goal",
                                       "diffusion_avg_pool"};

using pp::test::policy_data;
using pp::test::PolicyIo;
using pp::test::read_policy_io;

std::vector<float> varied(const Tensor& t, int i) {
  std::vector<float> v(static_cast<size_t>(t.size()));
  for (int64_t j = 0; j < t.size(); ++j) {
    v[static_cast<size_t>(j)] = t.data()[j] * (1.0f + 0.07f * static_cast<float>(i)) +
                                0.03f * static_cast<float>(i) * std::cos(static_cast<float>(j));
  }
  return v;
}

// Runs fixture `name` `calls` times with different inputs (features, goal,
// proprio, fewer frames, sampled / injected codes, generated / injected
// noise, another scheduler and step count) on every policy of `ps`, which
// must agree with ps[0] within tol, flops exactly.
void compare_policies(const char* name, std::vector<pp::models::Policy*> ps, double tol, int calls) {
  const PolicyIo io = read_policy_io(policy_data(name));
  const auto& cfg = ps[0]->config();
  const bool vq = cfg.head == pp::models::HeadKind::kVqBet;
  std::vector<float> previous;
  for (int i = 0; i < calls; ++i) {
    const auto feats = varied(io.features, i), goal = varied(io.goal, i), prop = varied(io.proprio, i),
               noise = varied(io.noise, i);
    pp::models::PolicyInput in;
    in.frames = i % 3 == 2 ? 1 : io.frames;  // an episode start: the first frame repeated
    in.features = feats.data();
    in.goal = io.goal.empty() ? nullptr : goal.data();
    in.proprio = io.proprio.empty() ? nullptr : prop.data();
    pp::models::SampleOptions opt;
    std::vector<int64_t> codes;
    if (vq) {
      opt.argmax = i % 2 == 0;
      if (i == 3) {
        for (int64_t g = 0; g < cfg.vqbet.groups; ++g) codes.push_back((i + 3 * g) % cfg.vqbet.codes);
        in.codes = codes.data();
      }
    } else if (i == 3) {
      // The other scheduler with fewer steps: other timesteps, so other graphs.
      opt.scheduler = static_cast<int>(cfg.diffusion.scheduler == pp::models::SchedulerKind::kDdim
                                           ? pp::models::SchedulerKind::kDdpm
                                           : pp::models::SchedulerKind::kDdim);
      opt.steps = 5;
    } else if (i % 2 == 1 && !io.noise.empty()) {
      in.noise = noise.data();
    }
    std::vector<std::vector<float>> actions;
    std::vector<double> flops;
    std::vector<std::vector<int64_t>> chosen;
    std::vector<std::vector<float>> logits;
    for (auto* p : ps) {
      const auto out = p->run(in, opt);
      actions.emplace_back(out.actions, out.actions + out.chunk * out.dim);
      flops.push_back(p->last_run_flops());
      if (vq) {
        chosen.emplace_back(out.codes, out.codes + out.groups);
        logits.emplace_back(out.code_logits, out.code_logits + out.groups * out.codes_per_group);
      }
    }
    for (size_t k = 1; k < ps.size(); ++k) {
      const std::string what = std::string(name) + " call " + std::to_string(i) + " policy " + std::to_string(k);
      EXPECT_LE(max_abs_diff(actions[k].data(), actions[0].data(), static_cast<int64_t>(actions[0].size())), tol)
          << what << " actions";
      EXPECT_EQ(flops[k], flops[0]) << what << " flops";
      if (vq) {
        EXPECT_EQ(chosen[k], chosen[0]) << what << " codes";
        EXPECT_LE(max_abs_diff(logits[k].data(), logits[0].data(), static_cast<int64_t>(logits[0].size())), tol)
            << what << " logits";
      }
    }
    // Different inputs gave different actions (no stale graph output).
    if (!previous.empty()) {
      EXPECT_GT(max_abs_diff(previous.data(), actions[0].data(), static_cast<int64_t>(previous.size())), 1e-6)
          << name << " call " << i;
    }
    previous = actions[0];
  }
}

TEST(Graphs, PolicyFixturesOnADeviceLikeBackendMatchTheCpuWithGraphsOnAndOff) {
  for (const char* name : kPolicyFixtures) {
    auto cpu = pp::engine::make_cpu_backend(1);
    DeviceLikeBackend on, off;
    pp::models::Policy pc(policy_data(name), *cpu, 7), pon(policy_data(name), on, 7), poff(policy_data(name), off, 7);
    poff.set_graphs(false);
    compare_policies(name, {&pc, &pon, &poff}, 1e-5, 6);
    const auto& g = pon.graphs();
    EXPECT_TRUE(g.active()) << name << ": " << g.reason();
    EXPECT_GT(g.graphs(), 0) << name;
    EXPECT_GT(g.replays(), 0) << name;
    EXPECT_GT(on.replayed_ops(), 0) << name;
    EXPECT_EQ(poff.graphs().graphs(), 0) << name;
    EXPECT_EQ(poff.graphs().reason(), "disabled") << name;
    EXPECT_EQ(off.recorded_ops(), 0) << name;
    EXPECT_EQ(pc.graphs().reason(), "the backend has no graphs") << name;
  }
}

// warm_up() records the graphs on a device backend (and restores the
// generator); afterwards run() replays them and allocates nothing, and the
// only operators it issues outside graphs are the VQ-BeT offset rows of the
// chosen codes (one product per group).
TEST(Graphs, PolicyWarmUpRecordsAndRunsReplayWithoutAllocating) {
  for (const char* name : {"vqbet_block_causal", "vqbet_full_image_goal", "diffusion_ddpm"}) {
    DeviceLikeBackend be;
    pp::models::Policy p(policy_data(name), be, 3);
    p.warm_up();
    EXPECT_GT(p.graphs().graphs(), 0) << name;
    const int64_t graphs_after_warm_up = p.graphs().graphs();
    const PolicyIo io = read_policy_io(policy_data(name));
    pp::models::PolicyInput in;
    in.features = io.features.data();
    in.frames = io.frames;
    in.goal = io.goal.empty() ? nullptr : io.goal.data();
    in.proprio = io.proprio.empty() ? nullptr : io.proprio.data();
    pp::models::SampleOptions opt;
    opt.argmax = true;
    p.run(in, opt);
    const int64_t eager = be.eager_ops(), replays = p.graphs().replays();
    pp::test::AllocCounter::start();
    for (int i = 0; i < 3; ++i) p.run(in, opt);
    EXPECT_EQ(pp::test::AllocCounter::stop(), 0u) << name;
    const bool vq = p.config().head == pp::models::HeadKind::kVqBet;
    // Eager per run: VQ-BeT's offset rows of the chosen codes (one product
    // per group); the diffusion sampler's update after each denoiser step.
    EXPECT_EQ(be.eager_ops() - eager, 3 * (vq ? p.config().vqbet.groups : p.config().diffusion.inference_steps)) << name;
    EXPECT_GT(p.graphs().replays(), replays) << name;
    EXPECT_EQ(p.graphs().graphs(), graphs_after_warm_up) << name << ": nothing recorded after warm-up";
  }
}

// ------------------------------------------------------------------ CUDA (skipped without a GPU)

#define PP_REQUIRE_GPU()                                                 \
  do {                                                                   \
    std::string why;                                                     \
    if (!pp::engine::cuda_available(&why)) GTEST_SKIP() << "no GPU: " << why; \
  } while (0)

// The tiny region on the GPU: eager, recorded, replayed with new inputs.
TEST(CudaGraphs, OperatorsReplayWithNewInputs) {
  PP_REQUIRE_GPU();
  auto be = pp::engine::make_cuda_backend(0, pp::engine::GemmPrecision::kFp32);
  TinyRegion t(*be);
  GraphCache cache(*be);
  int invoked = 0;
  for (int i = 0; i < 4; ++i) {
    const auto x = input(i);
    const auto y = t.run(cache, 1, x.data(), &invoked);
    const auto want = TinyRegion::expected(x.data());
    EXPECT_LE(max_abs_diff(y.data(), want.data(), 6), 1e-4) << "call " << i;
  }
  EXPECT_TRUE(cache.active()) << cache.reason();
  EXPECT_EQ(cache.graphs(), 1);
  EXPECT_EQ(cache.replays(), 3);
}

// Copies and first-use conversions cannot be recorded: record() says so,
// the stream leaves capture mode, and eager work goes on.
TEST(CudaGraphs, RecordingRefusesCopiesAndUnconvertedWeights) {
  PP_REQUIRE_GPU();
  {
    auto be = pp::engine::make_cuda_backend(0, pp::engine::GemmPrecision::kFp32);
    TinyRegion t(*be);
    const auto x = input(1);
    const std::string e = error_of([&] {
      be->record([&] {
        be->upload(t.x.data(), x.data(), 8);
        t.ops();
      });
    });
    EXPECT_NE(e.find("cuda upload: not allowed while recording"), std::string::npos) << e;
    int invoked = 0;
    GraphCache eager(*be, false);
    const auto y = t.run(eager, 1, x.data(), &invoked);
    const auto want = TinyRegion::expected(x.data());
    EXPECT_LE(max_abs_diff(y.data(), want.data(), 6), 1e-4) << "eager work after a failed recording";
  }
  {
    auto be = pp::engine::make_cuda_backend(0, pp::engine::GemmPrecision::kBf16);
    TinyRegion t(*be);
    const auto x = input(2);
    be->upload(t.x.data(), x.data(), 8);
    const std::string e = error_of([&] { be->record([&] { t.ops(); }); });
    EXPECT_NE(e.find("has no bf16 copy yet"), std::string::npos) << e;
    t.ops();  // eager: converts the weight
    auto g = be->record([&] { t.ops(); });
    ASSERT_NE(g, nullptr);
    be->replay(*g);
    std::vector<float> y(6);
    be->download(y.data(), t.y.data(), 6);
    const auto want = TinyRegion::expected(x.data());
    EXPECT_LE(max_abs_diff(y.data(), want.data(), 6), 0.25) << "bf16 products, outputs up to ~50";
    be->clear_weight_cache();
    EXPECT_NE(error_of([&] { be->replay(*g); }).find("clear_weight_cache"), std::string::npos);
  }
}

// The converted copy of a weight goes when the weight's buffer is freed
// (at the backend's next linear() / prepare_weight()), not at the end of the
// backend; memory that is not a DeviceBuffer stays cached.
TEST(CudaBackendCache, FreedWeightsLeaveTheReducedPrecisionCache) {
  PP_REQUIRE_GPU();
  auto be = pp::engine::make_cuda_backend(0, pp::engine::GemmPrecision::kFp16);
  auto keep = be->allocate(16 * 16);
  {
    auto gone = be->allocate(16 * 16);
    be->prepare_weight(gone.data(), 16, 16);
    be->prepare_weight(keep.data(), 16, 16);
    EXPECT_EQ(be->cached_weights(), 2u);
  }
  be->prepare_weight(keep.data(), 16, 16);  // a cache hit, which drops the freed one's copy
  EXPECT_EQ(be->cached_weights(), 1u);
  be->clear_weight_cache();
  EXPECT_EQ(be->cached_weights(), 0u);
}

TEST(CudaGraphs, EncoderGraphsOnEqualOff) {
  PP_REQUIRE_GPU();
  auto be = pp::engine::make_cuda_backend(0, pp::engine::GemmPrecision::kFp32);
  compare_encoders({encoder_fixture("dinov3_gated"), "io.safetensors"}, *be, true, *be, false, 1e-5, 3);
  compare_encoders({golden_dir() + "/dinov2_tiny_reg4", "io.safetensors"}, *be, true, *be, false, 1e-5, 3);
}

TEST(CudaGraphs, PolicyGraphsOnEqualOff) {
  PP_REQUIRE_GPU();
  for (const char* name : {"vqbet_full_image_goal", "vqbet_conv_image_goal", "diffusion_ddim", "diffusion_ddpm"}) {
    auto be = pp::engine::make_cuda_backend(0, pp::engine::GemmPrecision::kFp32);
    pp::models::Policy pon(policy_data(name), *be, 7), poff(policy_data(name), *be, 7);
    poff.set_graphs(false);
    compare_policies(name, {&poff, &pon}, 1e-5, 6);
    EXPECT_TRUE(pon.graphs().active()) << name << ": " << pon.graphs().reason();
    EXPECT_GT(pon.graphs().replays(), 0) << name;
  }
}

}  // namespace
