// The whole system on loopback: camera-encoder, policy-trunk and
// franka-bridge as real processes (tiny golden encoder, a matching random
// policy, SimFranka), started by the launcher; the robot moves, holds when
// the encoder is killed, resumes when it is restarted, and holds when the
// encoder is hot-swapped to one no policy is registered for.

#include <gtest/gtest.h>
#include <signal.h>

#include <cstdlib>
#include <climits>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <unistd.h>

#include "demo_models.hpp"
#include "deployment.pb.h"
#include "launcher.hpp"
#include "monitor.hpp"
#include "pp/config/config.hpp"
#include "pp/msgs/sample.hpp"
#include "pp/msgs/types.hpp"
#include "support.hpp"

namespace {

std::string golden(const std::string& name) {
  const char* env = std::getenv("PP_SHARED_DIR");
  return std::string(env && env[0] ? env : pp::test::source_dir() + "/../shared") + "/golden/" + name;
}

// The pipeline delivers the policy's chunks and the bridge judges them:
// executed, or refused by the IK. The demo policy's random weights push the
// arm in a steady direction; once it stands at a corner of the default
// workspace box that lies beyond the arm's reach, every chunk's targets are
// clamped there and refused by the IK until the policy turns, which can take
// longer than a test waits. So "the pipeline resumed" counts both.
struct Progress {
  pp::launch::Monitor& m;
  uint64_t executed0, judged0;
  explicit Progress(pp::launch::Monitor& mon) : m(mon), executed0(mon.executed_chunks()), judged0(judged()) {}
  uint64_t judged() const { return m.counter("franka_bridge", "chunks_accepted") + m.counter("franka_bridge", "chunks_rejected_ik"); }
  bool at_least(uint64_t n) const { return m.executed_chunks() >= executed0 + n || judged() >= judged0 + n; }
};

std::string join_args(const std::vector<std::string>& v) {
  std::string s;
  for (const auto& a : v) s += "'" + a + "' ";
  return s;
}

TEST(Demo, LoopbackDemoRunsThePipelineEndToEnd) {
  auto opts = pp::test::isolated();
  const std::string dir = pp::test::temp_dir();
  std::vector<std::string> argv = {PP_TEST_DEMO, "--duration-s", "8", "--encoder-model", golden("dinov2_tiny_reg4"),
                                   "--run-dir", dir, "--rate-hz", "10"};
  for (auto& a : pp::test::dds_args(opts)) argv.push_back(a);
  std::string out;
  ASSERT_EQ(pp::test::run_command(join_args(argv), &out), 0) << out;
  EXPECT_NE(out.find("RANDOM WEIGHTS"), std::string::npos) << out;
  EXPECT_NE(out.find("robot TRAJECTORY"), std::string::npos) << out;
  EXPECT_NE(out.find("capture -> executing on the robot"), std::string::npos) << out;
  EXPECT_NE(out.find("chunks_accepted="), std::string::npos) << out;
  EXPECT_TRUE(std::filesystem::exists(dir + "/loopback.deploy.pbtxt"));
}

TEST(Demo, WorldModeRunsTheExpertInTheSimulatedCellAndPrintsSuccess) {
  auto opts = pp::test::isolated();
  const std::string dir = pp::test::temp_dir();
  std::vector<std::string> argv = {PP_TEST_DEMO, "--world", "push_cube", "--episodes", "2", "--seed", "10",
                                   "--run-dir", dir, "--video", dir + "/rollout.mp4"};
  for (auto& a : pp::test::dds_args(opts)) argv.push_back(a);
  std::string out;
  ASSERT_EQ(pp::test::run_command(join_args(argv), &out), 0) << out;
  EXPECT_NE(out.find("seed 10"), std::string::npos) << out;
  EXPECT_NE(out.find("seed 11"), std::string::npos) << out;
  EXPECT_NE(out.find("success: 2/2 episodes of push_cube"), std::string::npos) << out;
  EXPECT_GT(std::filesystem::file_size(dir + "/rollout.mp4"), 10000u);
}

TEST(Demo, WorldModeRunsCameraEncoderAndPolicyOnTheRenderedViews) {
  auto opts = pp::test::isolated();
  const std::string dir = pp::test::temp_dir();
  // 1 simulated second: 10 observations, each rendered (front, wrist),
  // encoded and answered with a chunk the bridge decided on.
  std::vector<std::string> argv = {PP_TEST_DEMO, "--world", "stack", "--producer", "policy", "--episodes", "1",
                                   "--episode-s", "1", "--encoder-model", golden("dinov2_tiny_reg4"), "--run-dir", dir};
  for (auto& a : pp::test::dds_args(opts)) argv.push_back(a);
  std::string out;
  ASSERT_EQ(pp::test::run_command(join_args(argv), &out), 0) << out;
  EXPECT_NE(out.find("RANDOM WEIGHTS"), std::string::npos) << out;
  EXPECT_NE(out.find("failure  1.0 s: timeout after 1 s"), std::string::npos)
      << "every observation was answered, so the episode ran to its limit:\n" << out;
  EXPECT_NE(out.find("success: 0/1 episodes of stack"), std::string::npos) << out;
}

struct Pipeline {
  std::string dir;
  pp::config::Deployment dep;
  std::unique_ptr<pp::launch::Launcher> launcher;
  std::unique_ptr<pp::dds::Participant> participant;
  std::unique_ptr<pp::launch::Monitor> monitor;

  explicit Pipeline(const pp::dds::ParticipantOptions& o, bool second_policy = false) : dir(pp::test::temp_dir()) {
    pp::launch::LoopbackOptions lo;
    lo.encoder_dir = golden("dinov2_tiny_reg4");
    lo.policy_dir = pp::launch::write_demo_policy(dir, lo.encoder_dir, 1, 320, 240);
    if (second_policy) {  // a policy registered for the swiglu encoder too: a compatible swap
      const std::string enc2 = golden("dinov2_tiny_swiglu");
      lo.more_policies.push_back({enc2, pp::launch::write_demo_policy(dir, enc2, 1, 320, 240, 3, "vqbet-swiglu")});
    }
    lo.rate_hz = 10;
    lo.domain_id = o.domain_id;
    lo.partition = o.partition;
    lo.cyclone_config = o.cyclone_config;
    lo.chunk_deadline_ms = 600;
    lo.chunk_lease_ms = 1000;
    const std::string file = pp::launch::write_loopback_deployment(dir, lo);
    pp::config::load(file, {}, dep);
    launcher = std::make_unique<pp::launch::Launcher>(dep, file, "localhost", dir, pp::launch::built_binaries());
    participant = std::make_unique<pp::dds::Participant>(launcher->dds_options("test"));
    monitor = std::make_unique<pp::launch::Monitor>(*participant);
    launcher->start();
  }
  // Polls until `done` or the timeout; false on timeout.
  bool until(const std::function<bool()>& done, double seconds) {
    const int64_t end = pp::mono_ns() + static_cast<int64_t>(seconds * 1e9);
    while (!done()) {
      if (pp::mono_ns() > end) return false;
      monitor->poll(50 * pp::kNsPerMs);
    }
    return true;
  }
  std::string where() const { return " (logs in " + dir + ")"; }
};

TEST(Pipeline, KilledEncoderMakesTheBridgeHoldAndARestartResumes) {
  Pipeline p(pp::test::isolated());
  auto& m = *p.monitor;
  ASSERT_TRUE(p.until([&] { return m.executed_chunks() >= 5 && m.robot_mode() == pp_msg_CONTROL_MODE_TRAJECTORY; }, 40))
      << "pipeline did not reach TRAJECTORY" << p.where();
  p.launcher->signal("camera_encoder", SIGKILL);
  const int64_t killed = pp::mono_ns();
  // Features stop -> no chunks -> the last chunk runs out (0.9 s) or the
  // 600 ms deadline fires: hold.
  ASSERT_TRUE(p.until([&] { return m.robot_mode() == pp_msg_CONTROL_MODE_HOLD; }, 5)) << p.where();
  const double held_after = static_cast<double>(pp::mono_ns() - killed) / 1e9;
  EXPECT_LT(held_after, 3.0);
  const Progress resumed(m);
  p.launcher->restart("camera_encoder");
  ASSERT_TRUE(p.until([&] { return resumed.at_least(3); }, 40))
      << "did not resume after the encoder restarted" << p.where();
  std::printf("hold %.2f s after kill -9 of the encoder; resumed after restart\n", held_after);
  const auto codes = p.launcher->stop();
  for (const auto& [name, code] : codes) EXPECT_EQ(code, 0) << name << p.where();
  EXPECT_EQ(m.counter("franka_bridge", "safety_violations"), 0u);
}

TEST(Pipeline, HotSwapToAnUnregisteredEncoderHoldsAndSwappingBackResumes) {
  auto opts = pp::test::isolated();
  Pipeline p(opts);
  auto& m = *p.monitor;
  ASSERT_TRUE(p.until([&] { return m.executed_chunks() >= 3; }, 40)) << p.where();
  std::string out;
  // dinov2_tiny_swiglu: no policy is registered for it.
  ASSERT_EQ(pp::test::ppctl(opts, "encoder swap --target camera_encoder --model " +
                                      golden("dinov2_tiny_swiglu") + " --timeout-s 60",
                                  &out),
            0)
      << out;
  ASSERT_TRUE(p.until([&] { return m.encoder_id() == "dinov2_tiny_swiglu"; }, 10)) << p.where();
  ASSERT_TRUE(p.until([&] { return m.robot_mode() == pp_msg_CONTROL_MODE_HOLD; }, 5)) << p.where();
  ASSERT_TRUE(p.until([&] { return m.counter("policy_trunk", "features_refused_encoder") > 0; }, 5)) << p.where();
  const uint64_t chunks = m.chunks();
  p.until([] { return false; }, 1.0);
  EXPECT_EQ(m.chunks(), chunks) << "chunks computed from an unregistered encoder";
  // Back to the registered encoder: chunks and motion resume.
  ASSERT_EQ(pp::test::ppctl(opts, "encoder swap --target camera_encoder --model " +
                                      golden("dinov2_tiny_reg4") + " --timeout-s 60",
                                  &out),
            0)
      << out;
  const Progress resumed(m);
  ASSERT_TRUE(p.until([&] { return resumed.at_least(3); }, 30)) << p.where();
  const auto codes = p.launcher->stop();
  for (const auto& [name, code] : codes) EXPECT_EQ(code, 0) << name << p.where();
}

TEST(Pipeline, KilledPolicyMakesTheBridgeHoldAndARestartResumes) {
  Pipeline p(pp::test::isolated());
  auto& m = *p.monitor;
  ASSERT_TRUE(p.until([&] { return m.executed_chunks() >= 5 && m.robot_mode() == pp_msg_CONTROL_MODE_TRAJECTORY; }, 40))
      << p.where();
  p.launcher->signal("policy_trunk", SIGKILL);
  const int64_t killed = pp::mono_ns();
  ASSERT_TRUE(p.until([&] { return m.robot_mode() == pp_msg_CONTROL_MODE_HOLD; }, 5)) << p.where();
  const double held_after = static_cast<double>(pp::mono_ns() - killed) / 1e9;
  EXPECT_LT(held_after, 3.0);
  // The restarted policy counts its chunks from 1 again: accepted as a new producer.
  const Progress resumed(m);
  p.launcher->restart("policy_trunk");
  ASSERT_TRUE(p.until([&] { return resumed.at_least(3); }, 40)) << "did not resume" << p.where();
  std::printf("hold %.2f s after kill -9 of the policy; resumed after restart\n", held_after);
  const auto codes = p.launcher->stop();
  for (const auto& [name, code] : codes) EXPECT_EQ(code, 0) << name << p.where();
}

TEST(Pipeline, HotSwapToARegisteredEncoderSwitchesThePolicyWithoutARestart) {
  auto opts = pp::test::isolated();
  Pipeline p(opts, true);
  auto& m = *p.monitor;
  ASSERT_TRUE(p.until([&] { return m.executed_chunks() >= 3; }, 40)) << p.where();
  std::string out;
  const int64_t t0 = pp::mono_ns();
  ASSERT_EQ(pp::test::ppctl(opts, "encoder swap --target camera_encoder --model " +
                                      golden("dinov2_tiny_swiglu") + " --timeout-s 60",
                                  &out),
            0)
      << out;
  ASSERT_TRUE(p.until([&] { return m.encoder_id() == "dinov2_tiny_swiglu"; }, 10)) << p.where();
  const Progress resumed(m);
  ASSERT_TRUE(p.until([&] { return resumed.at_least(3); }, 20)) << p.where();
  // Counters arrive with the next status sample (periodic): wait for it.
  EXPECT_TRUE(p.until([&] { return m.counter("policy_trunk", "policy_switches") >= 2u; }, 10))
      << "policy_switches " << m.counter("policy_trunk", "policy_switches") << p.where();
  EXPECT_EQ(m.counter("policy_trunk", "features_refused_encoder"), 0u);
  std::printf("compatible swap: chunks of the new policy executing %.2f s after the command\n",
              static_cast<double>(pp::mono_ns() - t0) / 1e9);
  const auto codes = p.launcher->stop();
  for (const auto& [name, code] : codes) EXPECT_EQ(code, 0) << name << p.where();
}

// A rogue publisher on the pipeline's topics: NaN, wrong shapes, stale and
// future stamps, a second producer, floods. Nothing crashes, everything is
// counted, the robot never violates a limit, the real pipeline keeps going.
TEST(Pipeline, RoguePublisherIsCountedAndChangesNothing) {
  auto opts = pp::test::isolated();
  Pipeline p(opts);
  auto& m = *p.monitor;
  ASSERT_TRUE(p.until([&] { return m.executed_chunks() >= 3; }, 40)) << p.where();
  pp::dds::Participant rogue(p.launcher->dds_options("rogue"));
  pp::dds::QosSpec cq = pp::dds::profile("chunks");
  cq.deadline_ns = 500 * pp::kNsPerMs;
  cq.lease_ns = 1000 * pp::kNsPerMs;
  pp::dds::EndpointOptions raw;
  raw.check_samples = false;  // the rogue sends what our writers would refuse
  pp::dds::Writer<pp_msg_ActionChunk> chunks(rogue, cq, raw);
  pp::dds::Writer<pp_msg_PatchFeatures> features(rogue, pp::dds::profile("features"), raw);
  ASSERT_TRUE(chunks.wait_for_readers(2, 10 * pp::kNsPerS));  // bridge + monitor
  ASSERT_TRUE(features.wait_for_readers(2, 10 * pp::kNsPerS));  // trunk + monitor
  std::vector<float> payload(70, 0.001f);
  std::vector<uint8_t> fbytes(256 * 96 * 4, 0);
  const int64_t now = pp::wall_ns();
  for (int i = 0; i < 600; ++i) {
    pp_msg_ActionChunk c{};
    pp::msgs::set_header(c.header, "rogue", static_cast<uint64_t>(i + 1), now);
    pp::msgs::set_string(c.cell_id, "cell0");
    pp::msgs::set_string(c.policy_id, "vqbet-demo");
    c.epoch = 1000;
    c.source_capture_ns = i % 3 == 0 ? now - 60'000'000'000 : (i % 3 == 1 ? INT64_MIN + 1 : now);
    c.t0_ns = i % 5 == 0 ? INT64_MAX - 1 : now;
    c.dt_ns = 100'000'000;
    c.horizon = 10;
    c.action_dim = i % 2 == 0 ? 7 : 9;
    c.action_space = pp_msg_ACTION_SPACE_EE_DELTA_POSE;
    payload[static_cast<size_t>(i % 70)] = i % 4 == 0 ? std::nanf("") : 1e30f;
    pp::msgs::borrow(c.payload, payload.data(), 70);
    chunks.write(c);
    pp_msg_PatchFeatures f{};
    pp::msgs::set_header(f.header, "rogue_encoder", static_cast<uint64_t>(i + 1), now);
    pp::msgs::set_string(f.cell_id, "cell0");
    f.frame_seq = static_cast<uint64_t>(i + 1);
    int64_t cap = now;
    pp::msgs::borrow(f.capture_ns, &cap, 1);
    f.encode_start_ns = f.encode_end_ns = now;
    pp::msgs::set_string(f.encoder_id, "dinov2_tiny_reg4");
    f.num_views = 1;
    f.grid_h = f.grid_w = 16;
    f.token_dim = static_cast<uint16_t>(i % 2 == 0 ? 96 : 95);  // registered shape, or not
    f.dtype = pp_msg_TENSOR_DTYPE_F32;
    const size_t n = 256u * f.token_dim * 4;
    if (i % 7 == 0) {
      const float bad = std::nanf("");
      std::memcpy(fbytes.data(), &bad, 4);
    } else {
      std::memset(fbytes.data(), 0, 4);
    }
    pp::msgs::borrow(f.payload, fbytes.data(), n);
    features.write(f);
  }
  p.until([] { return false; }, 2.0);
  // The policy's chunks still reach the bridge and are judged on their own merits.
  const Progress resumed(m);
  ASSERT_TRUE(p.until([&] { return resumed.at_least(3); }, 20)) << "the pipeline stopped" << p.where();
  EXPECT_TRUE(p.launcher->exited().empty()) << "a service died" << p.where();
  EXPECT_GT(m.counter("franka_bridge", "chunks_rejected_order") + m.counter("franka_bridge", "chunks_rejected_invalid_on_wire"), 0u);
  EXPECT_GT(m.counter("policy_trunk", "features_other_producer") + m.counter("policy_trunk", "features_refused_shape") +
                m.counter("policy_trunk", "features_invalid"),
            0u);
  EXPECT_EQ(m.counter("franka_bridge", "safety_violations"), 0u);
  EXPECT_EQ(m.counter("franka_bridge", "robot_faults"), 0u);
  const auto codes = p.launcher->stop();
  for (const auto& [name, code] : codes) EXPECT_EQ(code, 0) << name << p.where();
}

// Three "hosts" as Linux network namespaces on one bridge (GPU host:
// encoder + policy; real-time box: bridge; camera host: the test's
// monitor, in the root namespace), Cyclone with unicast peers: the robot
// moves across hosts, holds when the real-time box's link goes down and
// resumes when it comes back. Needs root (CI runs as root); says so and
// skips otherwise.
TEST(MultiHost, NamespacesLinkDownHoldsLinkUpResumes) {
  const std::string ip = std::filesystem::exists("/usr/sbin/ip") ? "/usr/sbin/ip" : "ip";
  std::string out;
  if (geteuid() != 0) GTEST_SKIP() << "needs root to create network namespaces (CI runs as root)";
  const std::string tag = std::to_string(getpid() % 100000);
  const std::string ns_gpu = "ppg" + tag, ns_rt = "ppr" + tag, br = "ppb" + tag;
  const int subnet = static_cast<int>(getpid() % 200) + 20;
  const std::string net = "10.77." + std::to_string(subnet) + ".";
  auto sh = [&](const std::string& cmd) { return pp::test::run_command(cmd, &out); };
  if (sh(ip + " netns add " + ns_gpu) != 0) GTEST_SKIP() << "cannot create network namespaces here: " << out;
  struct Cleanup {
    std::function<void()> fn;
    ~Cleanup() { fn(); }
  } cleanup{[&] {
    std::string o;
    pp::test::run_command(ip + " netns del " + ns_gpu + "; " + ip + " netns del " + ns_rt + "; " + ip + " link del " +
                              br + "; " + ip + " link del " + ns_gpu + "v; " + ip + " link del " + ns_rt + "v",
                          &o);
  }};
  ASSERT_EQ(sh(ip + " netns add " + ns_rt), 0) << out;
  ASSERT_EQ(sh(ip + " link add " + br + " type bridge && " + ip + " addr add " + net + "254/24 dev " + br + " && " + ip +
               " link set " + br + " up"),
            0)
      << out;
  int host = 1;
  for (const std::string& ns : {ns_gpu, ns_rt}) {
    const std::string v = ns + "v", vp = ns + "p", addr = net + std::to_string(host++);
    ASSERT_EQ(sh(ip + " link add " + v + " type veth peer name " + vp + " && " + ip + " link set " + vp + " netns " + ns +
                 " && " + ip + " link set " + v + " master " + br + " up && " + ip + " netns exec " + ns + " " + ip +
                 " addr add " + addr + "/24 dev " + vp + " && " + ip + " netns exec " + ns + " " + ip + " link set " + vp +
                 " up && " + ip + " netns exec " + ns + " " + ip + " link set lo up"),
              0)
        << out;
  }
  const std::string dir = pp::test::temp_dir();
  auto cyclone = [&](const std::string& name, const std::string& iface) {
    const std::string path = dir + "/" + name + ".xml";
    std::ofstream(path) << "<CycloneDDS xmlns=\"https://cdds.io/config\"><Domain id=\"any\"><General><Interfaces>"
                        << "<NetworkInterface name=\"" << iface << "\"/></Interfaces><AllowMulticast>false</AllowMulticast>"
                        << "<MaxMessageSize>65500B</MaxMessageSize></General><Discovery><ParticipantIndex>auto"
                        << "</ParticipantIndex><MaxAutoParticipantIndex>30</MaxAutoParticipantIndex><Peers>"
                        << "<Peer address=\"" << net << "1\"/><Peer address=\"" << net << "2\"/><Peer address=\"" << net
                        << "254\"/></Peers><LeaseDuration>2s</LeaseDuration></Discovery><Internal>"
                        << "<SocketReceiveBufferSize min=\"default\" max=\"16MB\"/></Internal></Domain></CycloneDDS>\n";
    return path;
  };
  const std::string x_gpu = cyclone("gpu", ns_gpu + "p"), x_rt = cyclone("rt", ns_rt + "p"), x_root = cyclone("root", br);
  pp::launch::LoopbackOptions lo;
  lo.encoder_dir = golden("dinov2_tiny_reg4");
  lo.policy_dir = pp::launch::write_demo_policy(dir, lo.encoder_dir, 1, 320, 240);
  lo.rate_hz = 10;
  lo.domain_id = pp::test::isolated().domain_id;
  lo.partition = "multihost-" + tag;
  lo.chunk_deadline_ms = 600;
  lo.chunk_lease_ms = 1000;
  const std::string file = pp::launch::write_loopback_deployment(dir, lo);
  pp::config::Deployment dep;
  pp::config::load(file, {}, dep);
  for (auto& s : *dep.mutable_services()) {
    const bool rt = s.kind() == pp::config::DeployedService::FRANKA_BRIDGE;
    s.set_host(rt ? "rt-box" : "gpu-host");
    s.clear_prefix();
    for (const std::string& w : {ip, std::string("netns"), std::string("exec"), rt ? ns_rt : ns_gpu}) s.add_prefix(w);
    s.add_set("dds.cyclone_config=" + (rt ? x_rt : x_gpu));
  }
  dep.set_cyclone_config(x_root);
  pp::launch::Launcher gpu(dep, file, "gpu-host", dir + "/gpu", pp::launch::built_binaries());
  pp::launch::Launcher rt(dep, file, "rt-box", dir + "/rt", pp::launch::built_binaries());
  pp::dds::Participant part(gpu.dds_options("monitor"));
  pp::launch::Monitor m(part);
  rt.start();
  gpu.start();
  auto until = [&](const std::function<bool()>& done, double s) {
    const int64_t end = pp::mono_ns() + static_cast<int64_t>(s * 1e9);
    while (!done()) {
      if (pp::mono_ns() > end) return false;
      m.poll(50 * pp::kNsPerMs);
    }
    return true;
  };
  ASSERT_TRUE(until([&] { return m.executed_chunks() >= 3 && m.robot_mode() == pp_msg_CONTROL_MODE_TRAJECTORY; }, 60))
      << "no chunks executed across the namespaces (logs in " << dir << ")";
  // The clock check across the hosts (namespaces share this machine's clock:
  // the offsets are the delivery latencies, well below 5 ms).
  {
    const std::string clock = std::string(PP_TEST_PPCTL) + " --domain " + std::to_string(lo.domain_id) + " --partition " +
                              lo.partition + " --cyclone " + x_root + " clock --window-s 2 --max-offset-ms 5";
    ASSERT_EQ(sh(clock), 0) << out;
    EXPECT_NE(out.find("franka_bridge"), std::string::npos) << out;
    EXPECT_NE(out.find("camera_encoder"), std::string::npos) << out;
    std::printf("%s", out.c_str());
  }
  const uint64_t holds = m.counter("franka_bridge", "deadline_missed") + m.counter("franka_bridge", "trajectory_ends");
  // The real-time box's link goes down: no chunks reach it; it must hold.
  ASSERT_EQ(sh(ip + " link set " + ns_rt + "v down"), 0) << out;
  until([] { return false; }, 3.0);
  ASSERT_EQ(sh(ip + " link set " + ns_rt + "v up"), 0) << out;
  const Progress resumed(m);
  ASSERT_TRUE(until([&] { return resumed.at_least(3); }, 40)) << "no resume after link up (logs " << dir << ")";
  EXPECT_GT(m.counter("franka_bridge", "deadline_missed") + m.counter("franka_bridge", "trajectory_ends"), holds)
      << "the bridge did not hold while its link was down";
  EXPECT_EQ(m.counter("franka_bridge", "safety_violations"), 0u);
  for (auto* l : {&gpu, &rt}) {
    for (const auto& [name, code] : l->stop()) EXPECT_EQ(code, 0) << name << " (logs in " << dir << ")";
  }
}

}  // namespace
