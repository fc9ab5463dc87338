// The policy-trunk: its frame window on its own, and the service as a real
// process over DDS on loopback: chunks from published features (checked
// against the same policy run in the test), refusal of an unregistered
// encoder and of a wrong shape, recovery, config errors.

#include <gtest/gtest.h>
#include <signal.h>

#include <climits>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <map>

#include "pp/dds/waitset.hpp"
#include "pp/engine/backend.hpp"
#include "pp/engine/cuda_backend.hpp"
#include "pp/models/policy.hpp"
#include "pp/msgs/sample.hpp"
#include "pp/msgs/types.hpp"
#include "pp/policy_trunk/admission.hpp"
#include "pp/policy_trunk/window.hpp"
#include "pp/util/process.hpp"
#include "support.hpp"

using pp::policy_trunk::FrameVerdict;
using pp::policy_trunk::FrameWindow;

namespace {

// The admission rules in their order, without DDS: each verdict, and how the
// active policy and its producer change.
TEST(FeatureAdmission, RulesInOrderActivePolicyAndOneProducerPerCell) {
  using pp::policy_trunk::Admission;
  using pp::policy_trunk::FeatureAdmission;
  using pp::policy_trunk::FeatureFacts;
  const int64_t s = 1'000'000'000;
  FeatureAdmission a({s, 300'000'000, 2 * s});  // 1 s ahead, 300 ms old, 2 s producer gap
  auto facts = [&](int slot, const char* source, int64_t capture, int64_t now) {
    FeatureFacts f;
    f.this_cell = true;
    f.slot = slot;
    f.source_id = source;
    f.oldest_capture_ns = capture;
    f.now_ns = now;
    return f;
  };
  FeatureFacts f = facts(0, "enc_a", 100 * s, 100 * s);
  f.this_cell = false;
  EXPECT_EQ(a.decide(f).verdict, Admission::kOtherCell);
  EXPECT_EQ(a.decide(facts(0, "enc_a", 102 * s, 100 * s)).verdict, Admission::kFuture);  // 2 s ahead
  EXPECT_EQ(a.decide(facts(-1, "enc_a", 100 * s, 100 * s)).verdict, Admission::kUnknownEncoder);
  f = facts(0, "enc_a", 100 * s, 100 * s);
  f.shape_fits = false;
  EXPECT_EQ(a.decide(f).verdict, Admission::kShape);
  EXPECT_EQ(a.active(), -1);  // nothing refused activates a policy
  EXPECT_EQ(a.decide(facts(0, "enc_a", 99 * s, 100 * s)).verdict, Admission::kStale);
  EXPECT_EQ(a.active(), -1);

  // The first admitted sample activates its policy (a switch) and its producer.
  auto r = a.decide(facts(0, "enc_a", 100 * s, 100 * s));
  EXPECT_EQ(r.verdict, Admission::kAdmit);
  EXPECT_TRUE(r.switched);
  EXPECT_EQ(a.active(), 0);
  EXPECT_EQ(a.active_source(), "enc_a");
  a.accepted("enc_a", 100 * s, true);
  r = a.decide(facts(0, "enc_a", 100 * s + 1, 100 * s + 1));
  EXPECT_EQ(r.verdict, Admission::kAdmit);
  EXPECT_FALSE(r.switched);
  a.accepted("enc_a", 100 * s + 1, false);

  // A second producer of the same encoder is refused while the first is active,
  // and served once the first has been quiet for the producer gap.
  EXPECT_EQ(a.decide(facts(0, "enc_b", 101 * s, 101 * s)).verdict, Admission::kOtherProducer);
  r = a.decide(facts(0, "enc_b", 103 * s, 103 * s));
  EXPECT_EQ(r.verdict, Admission::kAdmit);
  a.accepted("enc_b", 103 * s, true);  // its first frame starts an episode: it is the cell's producer now
  EXPECT_EQ(a.active_source(), "enc_b");

  // Features of another registered encoder switch the policy; proprioception is waited for.
  f = facts(1, "enc_b", 103 * s, 103 * s);
  f.needs_proprio = true;
  r = a.decide(f);
  EXPECT_EQ(r.verdict, Admission::kWaitingState);
  EXPECT_TRUE(r.switched);
  EXPECT_EQ(a.active(), 1);
  f.state_fresh = true;
  EXPECT_EQ(a.decide(f).verdict, Admission::kAdmit);

  // An image goal is routed, not admitted, and changes nothing.
  f = facts(1, "goal_cam", 103 * s, 103 * s);
  f.this_cell = false;
  f.goal_cell = true;
  EXPECT_EQ(a.decide(f).verdict, Admission::kGoal);
  EXPECT_EQ(a.active(), 1);

  // The served stream switching to an unregistered encoder deactivates the
  // policy; another producer's unregistered features do not.
  r = a.decide(facts(-1, "someone_else", 103 * s, 103 * s));
  EXPECT_FALSE(r.deactivated);
  EXPECT_EQ(a.active(), 1);
  r = a.decide(facts(-1, "enc_b", 103 * s, 103 * s));
  EXPECT_TRUE(r.deactivated);
  EXPECT_EQ(a.active(), -1);

  // Stamps at the ends of int64 do not overflow the bounds.
  EXPECT_EQ(a.decide(facts(0, "enc_b", INT64_MAX, INT64_MAX)).verdict, Admission::kAdmit);
  EXPECT_EQ(a.decide(facts(0, "enc_b", INT64_MIN, INT64_MIN)).verdict, Admission::kAdmit);
  EXPECT_STREQ(pp::policy_trunk::to_string(Admission::kOtherProducer), "other producer");
}

TEST(FrameWindow, AppendsPadsAndDetectsGapsDuplicatesReordersAndEpisodes) {
  const int64_t ms = 1'000'000, gap = 500 * ms;
  FrameWindow w(3, 2, 1);
  EXPECT_EQ(w.push("a", 5, 100 * ms, gap), FrameVerdict::kNewEpisode);
  w.slot()[0] = 5;
  EXPECT_EQ(w.count(), 1);
  EXPECT_EQ(w.features()[0], 5);
  EXPECT_EQ(w.push("a", 6, 133 * ms, gap), FrameVerdict::kAppended);
  w.slot()[0] = 6;
  EXPECT_EQ(w.push("a", 6, 133 * ms, gap), FrameVerdict::kDuplicate);
  EXPECT_EQ(w.push("a", 4, 90 * ms, gap), FrameVerdict::kOutOfOrder);
  EXPECT_EQ(w.count(), 2);
  EXPECT_EQ(w.push("a", 9, 230 * ms, gap), FrameVerdict::kGap);
  EXPECT_EQ(w.missed(), 2u);
  w.slot()[0] = 9;
  EXPECT_EQ(w.count(), 3);
  EXPECT_EQ(w.push("a", 10, 260 * ms, gap), FrameVerdict::kAppended);
  w.slot()[0] = 10;
  EXPECT_EQ(w.count(), 3);  // full: the oldest (5) dropped out
  EXPECT_EQ(w.features()[0], 6);
  EXPECT_EQ(w.features()[2], 9);
  EXPECT_EQ(w.features()[4], 10);
  // The producer restarted (counts from 1 again), or another producer.
  EXPECT_EQ(w.push("a", 1, 300 * ms, gap), FrameVerdict::kNewEpisode);
  EXPECT_EQ(w.count(), 1);
  EXPECT_EQ(w.push("b", 2, 310 * ms, gap), FrameVerdict::kNewEpisode);
  // A capture gap longer than the episode gap.
  EXPECT_EQ(w.push("b", 3, 900 * ms, gap), FrameVerdict::kNewEpisode);
  EXPECT_EQ(w.push("b", 4, 930 * ms, gap), FrameVerdict::kAppended);
  EXPECT_EQ(w.count(), 2);
  w.reset();
  EXPECT_EQ(w.push("b", 5, 960 * ms, gap), FrameVerdict::kNewEpisode);
}

pp::models::PolicyConfig small_config() {
  pp::models::PolicyConfig c;
  c.policy_id = "test-policy";
  c.encoder_id = "enc-a";
  c.encoder_fingerprint = 0xabc;
  c.obs.frames = 2;
  c.obs.views = 2;
  c.obs.grid_h = c.obs.grid_w = 2;
  c.obs.token_dim = 16;
  c.obs.proprio_dim = 8;
  c.action.dim = 7;
  c.action.chunk = 4;
  c.action.dt_s = 0.1;
  c.action.scale.assign(7, 1.0f);
  c.action.offset.assign(7, 0.0f);
  c.trunk.d_model = 32;
  c.trunk.layers = 2;
  c.trunk.heads = 4;
  c.trunk.mlp_hidden = 64;
  c.trunk.max_positions = 16;
  c.vqbet.groups = 2;
  c.vqbet.codes = 8;
  c.vqbet.latent = 16;
  c.vqbet.bin_hidden = {32};
  c.vqbet.offset_hidden = {32};
  c.vqbet.decoder_hidden = {16};
  return c;
}

std::string write_service_config(const std::string& dir, const pp::dds::ParticipantOptions& o,
                                  const std::string& extra) {
  const std::string path = dir + "/policy_trunk.pbtxt";
  std::ofstream(path) << "identity { service_id: \"policy_test\" cell_id: \"cell3\" }\n"
                      << "dds { domain_id: " << o.domain_id << " partition: \"" << o.partition
                      << "\" cyclone_config: \"" << o.cyclone_config << "\"\n"
                      // Deep enough that a descheduled service still sees every frame the
                      // tests count (keep-last 1 would overwrite them under load).
                      << "  qos { profile: \"features\" depth: 64 } }\n"
                      << "log { level: \"warn\" }\nargmax: true\nstatus_period_s: 0.2\n"
                      << "max_feature_age_ms: 5000\nmax_state_age_ms: 5000\n"
                      << extra;
  return path;
}

// Deterministic feature values of frame `seq`.
std::vector<float> frame_values(uint64_t seq, size_t n) {
  std::vector<float> v(n);
  for (size_t i = 0; i < n; ++i) v[i] = std::sin(0.37f * static_cast<float>(i) + 0.9f * static_cast<float>(seq));
  return v;
}

struct Status {
  std::map<std::string, uint64_t> counters;
  std::string message;
  int state = -1;
};

TEST(PolicyTrunk, PublishesChunksFromFeaturesAndRefusesMismatchedEncodersAndShapes) {
  auto opts = pp::test::isolated();
  const std::string dir = pp::test::temp_dir();
  pp::models::write_random_policy(dir + "/ckpt", small_config(), 5);
  const std::string cfg =
      write_service_config(dir, opts, "policies { encoder_id: \"enc-a\" checkpoint_dir: \"" + dir + "/ckpt\" }\n");

  pp::dds::Participant part(opts);
  pp::dds::QosSpec deep_features = pp::dds::profile("features");
  deep_features.depth = 64;
  pp::dds::Writer<pp_msg_PatchFeatures> features(part, deep_features);
  pp::dds::Writer<pp_msg_RobotState> state(part);
  pp::dds::QosSpec deep = pp::dds::profile("chunks");
  deep.depth = 256;
  pp::dds::Reader<pp_msg_ActionChunk> chunks(part, deep);
  pp::dds::Reader<pp_msg_ServiceStatus> status(part);
  pp::dds::WaitSet ws(part);
  std::vector<pp_msg_ActionChunk> got;
  std::vector<std::vector<float>> payloads;
  ws.on_data(chunks, [&] {
    chunks.take_each([&](const pp_msg_ActionChunk& c, const dds_sample_info_t&) {
      got.push_back(c);
      payloads.emplace_back(c.payload._buffer, c.payload._buffer + c.payload._length);
    });
  });
  Status st;
  ws.on_data(status, [&] {
    status.take_each([&](const pp_msg_ServiceStatus& s, const dds_sample_info_t&) {
      if (std::string(s.service_kind) != "policy_trunk") return;
      for (uint32_t i = 0; i < s.counters._length; ++i) st.counters[s.counters._buffer[i].name] = s.counters._buffer[i].value;
      st.message = s.message;
      st.state = s.state;
    });
  });

  pp::ChildProcess svc({PP_TEST_POLICY_TRUNK, "--config", cfg}, dir + "/log.txt");
  ASSERT_TRUE(features.wait_for_readers(1, 30 * pp::kNsPerS)) << "service did not start; see " << dir << "/log.txt";
  ASSERT_TRUE(chunks.events().matched_writers > 0 || pp::test::dispatch_until(ws, [&] {
    return chunks.events().matched_writers > 0;
  }, 10 * pp::kNsPerS));

  pp_msg_RobotState rs{};
  for (int j = 0; j < 7; ++j) rs.q_rad[j] = 0.1 * j;
  rs.gripper_width_m = 0.04;
  for (int k = 0; k < 16; ++k) rs.O_T_EE[k] = (k % 5 == 0) ? 1.0 : 0.0;
  pp::msgs::set_string(rs.cell_id, "cell3");
  std::map<uint64_t, int64_t> capture_of;
  uint64_t fseq = 0;
  // await: wait (bounded) for each frame's chunk before the next frame. The
  // service infers once on the newest of a backlog, so a descheduled service
  // would otherwise legitimately answer fewer frames than were sent.
  auto publish = [&](const char* encoder, uint64_t fp, int grid, int count, bool await = false) {
    for (int i = 0; i < count; ++i) {
      const size_t chunks_before = got.size();
      pp::msgs::set_header(rs.header, "test", fseq + 1, pp::wall_ns());
      ASSERT_EQ(state.write(rs), pp::dds::Status::kOk);
      ++fseq;
      const size_t n = static_cast<size_t>(2 * grid * grid * 16);
      std::vector<float> v = frame_values(fseq, n);
      std::vector<int64_t> cap(2, pp::wall_ns());
      capture_of[fseq] = cap[0];
      pp_msg_PatchFeatures s{};
      pp::msgs::set_header(s.header, "fake_encoder", fseq, cap[0]);
      pp::msgs::set_string(s.cell_id, "cell3");
      s.frame_seq = fseq;
      pp::msgs::borrow(s.capture_ns, cap.data(), 2);
      s.encode_start_ns = s.encode_end_ns = cap[0];
      pp::msgs::set_string(s.encoder_id, encoder);
      s.encoder_fingerprint = fp;
      s.num_views = 2;
      s.grid_h = s.grid_w = static_cast<uint16_t>(grid);
      s.token_dim = 16;
      s.dtype = pp_msg_TENSOR_DTYPE_F32;
      pp::msgs::borrow(s.payload, reinterpret_cast<uint8_t*>(v.data()), n * 4);
      ASSERT_EQ(features.write(s), pp::dds::Status::kOk);
      if (await) {
        pp::test::dispatch_until(ws, [&] { return got.size() > chunks_before; }, 5 * pp::kNsPerS);
      } else {
        ws.dispatch(20 * pp::kNsPerMs);
      }
    }
  };

  // A: the registered encoder -> one chunk per frame.
  publish("enc-a", 0xabc, 2, 12, true);
  ASSERT_TRUE(pp::test::dispatch_until(ws, [&] { return got.size() >= 10; }, 15 * pp::kNsPerS))
      << got.size() << " chunks; log " << dir << "/log.txt";
  const pp_msg_ActionChunk last = got.back();
  EXPECT_EQ(std::string(last.policy_id), "test-policy");
  EXPECT_EQ(std::string(last.cell_id), "cell3");
  EXPECT_EQ(last.horizon, 4u);
  EXPECT_EQ(last.action_dim, 7u);
  EXPECT_EQ(last.dt_ns, 100'000'000);
  EXPECT_EQ(last.action_space, pp_msg_ACTION_SPACE_EE_DELTA_POSE);
  EXPECT_EQ(last.encoder_fingerprint, 0xabcu);
  ASSERT_TRUE(capture_of.count(last.source_features_seq));
  EXPECT_EQ(last.source_capture_ns, capture_of[last.source_features_seq]);
  EXPECT_EQ(last.t0_ns, last.source_capture_ns);  // t_k = capture + k dt
  EXPECT_LE(last.inference_start_ns, last.inference_end_ns);
  for (size_t i = 1; i < got.size(); ++i) {
    EXPECT_GT(got[i].header.seq, got[i - 1].header.seq);
    EXPECT_EQ(got[i].epoch, got[0].epoch);  // one episode
  }
  // The chunk is what the policy computes on the window (frames seq-1, seq).
  {
    auto be = pp::engine::make_cpu_backend(1);
    pp::models::Policy local(dir + "/ckpt", *be);
    const uint64_t s1 = last.source_features_seq;
    std::vector<float> win = frame_values(s1 - 1, 128), f2 = frame_values(s1, 128);
    win.insert(win.end(), f2.begin(), f2.end());
    std::vector<float> prop;
    for (int f = 0; f < 2; ++f) {
      for (int j = 0; j < 7; ++j) prop.push_back(static_cast<float>(0.1 * j));
      prop.push_back(0.04f);
    }
    pp::models::PolicyInput in;
    in.features = win.data();
    in.frames = 2;
    in.proprio = prop.data();
    pp::models::SampleOptions o;
    o.argmax = true;
    auto out = local.run(in, o);
    ASSERT_EQ(payloads.back().size(), 28u);
    for (size_t i = 0; i < 28; ++i) EXPECT_NEAR(payloads.back()[i], out.actions[i], 1e-5f) << i;
  }

  // B: an encoder no policy is registered for -> nothing published, reason on status.
  const size_t before = got.size();
  publish("enc-b", 0x999, 2, 8);
  ASSERT_TRUE(pp::test::dispatch_until(ws, [&] { return st.counters["features_refused_encoder"] >= 8; },
                                       10 * pp::kNsPerS));
  pp::test::dispatch_until(ws, [] { return false; }, 500 * pp::kNsPerMs);
  EXPECT_EQ(got.size(), before) << "chunks published for an unregistered encoder";
  ASSERT_TRUE(pp::test::dispatch_until(
      ws, [&] { return st.message.find("no registered policy") != std::string::npos; }, 5 * pp::kNsPerS))
      << st.message;
  EXPECT_NE(st.message.find("enc-b"), std::string::npos) << st.message;
  EXPECT_EQ(st.state, pp_msg_SERVICE_STATE_DEGRADED);

  // C: the right encoder with the wrong fingerprint, and the wrong shape.
  publish("enc-a", 0xdef, 2, 3);
  publish("enc-a", 0xabc, 3, 5);
  ASSERT_TRUE(pp::test::dispatch_until(ws, [&] { return st.counters["features_refused_shape"] >= 5; },
                                       10 * pp::kNsPerS));
  pp::test::dispatch_until(ws, [&] { return st.message.find("grid_h") != std::string::npos; }, 3 * pp::kNsPerS);
  EXPECT_NE(st.message.find("grid_h: expected 2, got 3"), std::string::npos) << st.message;
  EXPECT_GE(st.counters["features_refused_encoder"], 11u);
  EXPECT_EQ(got.size(), before);

  // D: back to the registered encoder -> chunks again, in a new epoch.
  publish("enc-a", 0xabc, 2, 6, true);
  ASSERT_TRUE(pp::test::dispatch_until(ws, [&] { return got.size() >= before + 4; }, 10 * pp::kNsPerS));
  EXPECT_GT(got.back().epoch, last.epoch);

  svc.signal(SIGTERM);
  ASSERT_TRUE(svc.wait_for(10000));
  EXPECT_EQ(svc.exit_code(), 0);
}

TEST(PolicyTrunk, ConfigAndCheckpointErrorsStopTheServiceWithReasons) {
  auto opts = pp::test::isolated();
  const std::string dir = pp::test::temp_dir();
  pp::models::write_random_policy(dir + "/ckpt", small_config(), 5);
  std::string log;
  // Registered for another encoder than the checkpoint was trained on.
  std::string cfg =
      write_service_config(dir, opts, "policies { encoder_id: \"enc-z\" checkpoint_dir: \"" + dir + "/ckpt\" }\n");
  EXPECT_EQ(pp::test::run_command(std::string(PP_TEST_POLICY_TRUNK) + " --config " + cfg, &log), 2);
  EXPECT_NE(log.find("trained on encoder \"enc-a\""), std::string::npos) << log;
  // A checkpoint folder that is not one.
  cfg = write_service_config(dir, opts, "policies { encoder_id: \"enc-a\" checkpoint_dir: \"" + dir + "\" }\n");
  EXPECT_EQ(pp::test::run_command(std::string(PP_TEST_POLICY_TRUNK) + " --config " + cfg, &log), 2);
  EXPECT_NE(log.find("config.json: cannot open"), std::string::npos) << log;
  // A typo in the service config.
  cfg = write_service_config(dir, opts, "policies { encoder_id: \"enc-a\" checkpoint_dir: \"" + dir +
                                            "/ckpt\" }\ninfer_evry: 2\n");
  EXPECT_EQ(pp::test::run_command(std::string(PP_TEST_POLICY_TRUNK) + " --config " + cfg, &log), 2);
  EXPECT_NE(log.find("infer_evry"), std::string::npos) << log;
  EXPECT_NE(log.find("infer_every"), std::string::npos) << log;
  // Backends: an unknown one, and CUDA where it is not usable.
  cfg = write_service_config(dir, opts, "policies { encoder_id: \"enc-a\" checkpoint_dir: \"" + dir +
                                            "/ckpt\" }\nbackend: \"tpu\"\n");
  EXPECT_EQ(pp::test::run_command(std::string(PP_TEST_POLICY_TRUNK) + " --config " + cfg, &log), 2);
  EXPECT_NE(log.find("backend: expected \"cpu\" or \"cuda\", got \"tpu\""), std::string::npos) << log;
  if (!pp::engine::cuda_available()) {
    cfg = write_service_config(dir, opts, "policies { encoder_id: \"enc-a\" checkpoint_dir: \"" + dir +
                                              "/ckpt\" }\nbackend: \"cuda\"\n");
    EXPECT_EQ(pp::test::run_command(std::string(PP_TEST_POLICY_TRUNK) + " --config " + cfg, &log), 2);
    EXPECT_NE(log.find("backend: \"cuda\" (device 0) asked for, but CUDA is not usable here"), std::string::npos) << log;
  }
}

}  // namespace
