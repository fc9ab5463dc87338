// ppctl against a real publisher process, the demo end to end, and the
// small utilities (args, stats, rate limiter).

#include <gtest/gtest.h>
#include <poll.h>
#include <pty.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <functional>
#include <iterator>
#include <memory>
#include <thread>
#include <tuple>

#include "pp/log/log.hpp"
#include "pp/util/args.hpp"
#include "pp/util/process.hpp"
#include "pp/util/stats.hpp"
#include "support.hpp"

namespace {

std::string join(const std::vector<std::string>& v) {
  std::string s;
  for (const auto& a : v) s += (s.empty() ? "" : " ") + ("'" + a + "'");
  return s;
}

class Ppctl : public ::testing::Test {
 protected:
  void SetUp() override {
    opts_ = pp::test::isolated();
    auto argv = std::vector<std::string>{pp::test::peer_path(), "publish-loop", "--interval-ms", "20", "--duration-s",
                                         "60"};
    for (auto& a : pp::test::dds_args(opts_)) argv.push_back(a);
    peer_ = std::make_unique<pp::ChildProcess>(argv);
  }
  int ppctl(const std::vector<std::string>& args, std::string* out) {
    std::vector<std::string> all = {pp::test::ppctl_path()};
    for (auto& a : pp::test::dds_args(opts_)) all.push_back(a);
    for (auto& a : args) all.push_back(a);
    return pp::test::run_command(join(all), out);
  }
  pp::dds::ParticipantOptions opts_;
  std::unique_ptr<pp::ChildProcess> peer_;
};

TEST_F(Ppctl, ListShowsParticipantsTopicsAndTypes) {
  std::string out;
  ASSERT_EQ(ppctl({"list", "--wait-ms", "1500"}, &out), 0) << out;
  EXPECT_NE(out.find("name=test-peer-publish-loop"), std::string::npos) << out;
  EXPECT_NE(out.find("pp/patch_features"), std::string::npos) << out;
  EXPECT_NE(out.find("pp::msg::PatchFeatures"), std::string::npos) << out;
  EXPECT_NE(out.find("pp/robot_state"), std::string::npos) << out;
  EXPECT_EQ(out.find("TYPE MISMATCH"), std::string::npos) << out;
}

TEST_F(Ppctl, EchoPrintsDecodedSamples) {
  std::string out;
  ASSERT_EQ(ppctl({"echo", "pp/action_chunk", "--count", "3", "--timeout-s", "20"}, &out), 0) << out;
  EXPECT_NE(out.find("cell=k0"), std::string::npos) << out;
  EXPECT_NE(out.find("policy=vqbet-demo"), std::string::npos) << out;
  EXPECT_NE(out.find("16x8"), std::string::npos) << out;
  EXPECT_EQ(out.find("MALFORMED"), std::string::npos) << out;
}

TEST_F(Ppctl, EchoByTypeName) {
  std::string out;
  ASSERT_EQ(ppctl({"echo", "ServiceStatus", "--count", "1", "--timeout-s", "20"}, &out), 0) << out;
  EXPECT_NE(out.find("frames_in="), std::string::npos) << out;
}

TEST_F(Ppctl, HzReportsRateSizeAndAge) {
  std::string out;
  ASSERT_EQ(ppctl({"hz", "pp/patch_features", "--count", "3", "--timeout-s", "20"}, &out), 0) << out;
  // The peer publishes every 20 ms: ~50 Hz.
  EXPECT_NE(out.find(" Hz "), std::string::npos) << out;
  EXPECT_NE(out.find("KB/sample"), std::string::npos) << out;
  EXPECT_NE(out.find("age p50"), std::string::npos) << out;
}

TEST(PpctlErrors, UnknownTopicCommandAndFlag) {
  std::string out;
  EXPECT_EQ(pp::test::run_command(pp::test::ppctl_path() + " echo pp/nope", &out), 2);
  EXPECT_NE(out.find("unknown topic or type 'pp/nope'"), std::string::npos) << out;
  EXPECT_NE(out.find("pp/patch_features"), std::string::npos) << out;
  out.clear();
  EXPECT_EQ(pp::test::run_command(pp::test::ppctl_path() + " frobnicate", &out), 2);
  EXPECT_NE(out.find("unknown command 'frobnicate'"), std::string::npos) << out;
  out.clear();
  EXPECT_EQ(pp::test::run_command(pp::test::ppctl_path() + " --domian 3 list", &out), 2);
  EXPECT_NE(out.find("did you mean --domain"), std::string::npos) << out;
  out.clear();
  EXPECT_EQ(pp::test::run_command(pp::test::ppctl_path() + " --domain 999 list", &out), 2);
  EXPECT_NE(out.find("expected 0..232, got 999"), std::string::npos) << out;
}

TEST(PpctlErrors, ListFlagsMismatchedTypes) {
  auto opts = pp::test::isolated();
  auto argv = std::vector<std::string>{pp::test::peer_path(), "wrong-type", "--duration-s", "30"};
  for (auto& a : pp::test::dds_args(opts)) argv.push_back(a);
  pp::ChildProcess peer(argv);
  std::vector<std::string> all = {pp::test::ppctl_path()};
  for (auto& a : pp::test::dds_args(opts)) all.push_back(a);
  all.push_back("list");
  all.push_back("--wait-ms");
  all.push_back("1500");
  std::string out;
  ASSERT_EQ(pp::test::run_command(join(all), &out), 0) << out;
  EXPECT_NE(out.find("TYPE MISMATCH"), std::string::npos) << out;
  EXPECT_NE(out.find("expected type pp::msg::PatchFeatures, got pp::msg::RobotState"), std::string::npos) << out;
}


}  // namespace

namespace {

// A running loopback demo (tiny golden encoder, 10 Hz) on the test's own domain.
std::unique_ptr<pp::ChildProcess> start_demo(const pp::dds::ParticipantOptions& o, const std::string& dir, int seconds) {
  const char* env = std::getenv("PP_SHARED_DIR");
  const std::string model = std::string(env && env[0] ? env : pp::test::source_dir() + "/../shared") +
                            "/golden/dinov2_tiny_reg4";
  std::vector<std::string> argv = {PP_TEST_DEMO, "--duration-s", std::to_string(seconds), "--encoder-model", model,
                                   "--run-dir", dir, "--rate-hz", "10", "--quiet"};
  for (auto& a : pp::test::dds_args(o)) argv.push_back(a);
  std::filesystem::create_directories(dir);
  return std::make_unique<pp::ChildProcess>(argv, dir + "/demo.log");
}

// ppctl top in a pseudo-terminal. `until` is checked on the screen text so
// far; then `key` is typed. Returns the text and the exit code.
struct PtyRun {
  std::string text;
  int exit_code = -1;
  bool exited = false;
};
PtyRun ppctl_top_in_pty(const pp::dds::ParticipantOptions& o, const std::function<bool(const std::string&)>& until,
                        char key, int timeout_s) {
  std::vector<std::string> args = {pp::test::ppctl_path(), "top"};
  for (auto& a : pp::test::dds_args(o)) args.push_back(a);
  std::vector<char*> argv;
  for (auto& a : args) argv.push_back(a.data());
  argv.push_back(nullptr);
  winsize ws{};
  ws.ws_row = 60;
  ws.ws_col = 160;
  int master = -1;
  const pid_t pid = forkpty(&master, nullptr, nullptr, &ws);
  if (pid == 0) {
    execv(argv[0], argv.data());
    _exit(127);
  }
  PtyRun r;
  if (pid < 0) return r;
  const int64_t end = pp::mono_ns() + timeout_s * pp::kNsPerS;
  bool typed = false;
  int64_t typed_at = 0;
  while (pp::mono_ns() < end) {
    pollfd p{master, POLLIN, 0};
    if (poll(&p, 1, 100) > 0 && (p.revents & POLLIN)) {
      char buf[4096];
      const ssize_t n = read(master, buf, sizeof buf);
      if (n > 0) r.text.append(buf, static_cast<size_t>(n));
    }
    if (!typed && until(r.text)) {
      typed = write(master, &key, 1) == 1;
      typed_at = pp::mono_ns();
    }
    int status = 0;
    if (waitpid(pid, &status, WNOHANG) == pid) {
      r.exited = true;
      r.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
      break;
    }
    if (typed && pp::mono_ns() - typed_at > 5 * pp::kNsPerS) break;  // did not quit within 5 s of the key
  }
  if (!r.exited) {
    kill(pid, SIGKILL);
    waitpid(pid, nullptr, 0);
  }
  close(master);
  return r;
}

size_t count_of(const std::string& text, const std::string& what) {
  size_t n = 0;
  for (size_t p = text.find(what); p != std::string::npos; p = text.find(what, p + 1)) ++n;
  return n;
}

// ppctl top against a running demo, in a terminal: the screen names every
// service and the cell's stages, redraws each second, and q (then, in a
// second run, Ctrl-C) ends it with exit 0 and the terminal restored.
TEST(PpctlTop, ShowsEveryServiceInATerminalUpdatesAndQuitsOnQOrCtrlC) {
  {
    int m = -1, sl = -1;
    if (openpty(&m, &sl, nullptr, nullptr, nullptr) != 0) GTEST_SKIP() << "no pseudo-terminal on this machine (openpty)";
    close(m);
    close(sl);
  }
  auto opts = pp::test::isolated();
  const std::string dir = pp::test::temp_dir();
  auto demo = start_demo(opts, dir, 45);
  auto all_there = [](const std::string& t) {
    return t.find("refreshed") != std::string::npos && count_of(t, "refreshed") >= 3 &&
           t.rfind("camera_encoder ") != std::string::npos && t.rfind("policy_trunk ") != std::string::npos &&
           t.rfind("franka_bridge ") != std::string::npos && t.rfind("capture -> executing on the robot") != std::string::npos;
  };
  PtyRun q = ppctl_top_in_pty(opts, all_there, 'q', 40);
  ASSERT_TRUE(all_there(q.text)) << q.text.substr(q.text.size() > 4000 ? q.text.size() - 4000 : 0);
  EXPECT_TRUE(q.exited) << "ppctl top did not exit on q";
  EXPECT_EQ(q.exit_code, 0);
  EXPECT_NE(q.text.find("\x1b[?1049h"), std::string::npos);  // the alternate screen, and back
  EXPECT_NE(q.text.find("\x1b[?1049l"), std::string::npos);
  EXPECT_NE(q.text.find("screen 3"), std::string::npos);  // redrawn, not printed once
  EXPECT_NE(q.text.find("running"), std::string::npos);   // states as words
  EXPECT_NE(q.text.find("encoder dinov2_tiny_reg4"), std::string::npos);
  EXPECT_NE(q.text.find("watchdogs: chunk deadline missed"), std::string::npos);

  PtyRun c = ppctl_top_in_pty(opts, [](const std::string& t) { return t.find("screen 1") != std::string::npos; }, '\x03', 20);
  EXPECT_TRUE(c.exited) << "ppctl top did not exit on Ctrl-C";
  EXPECT_EQ(c.exit_code, 0);
  EXPECT_NE(c.text.find("\x1b[?1049l"), std::string::npos);
  demo->signal(SIGTERM);
  EXPECT_TRUE(demo->wait_for(30000));
  std::filesystem::remove_all(dir);
}

// ppctl latency writes the table as JSON, the samples as CSV and both PNGs;
// the demo's run folder holds the same report of its own run.
TEST(PpctlLatency, WritesTheReportOfARunningDemoAndTheDemoWritesItsOwn) {
  auto opts = pp::test::isolated();
  const std::string dir = pp::test::temp_dir();
  auto demo = start_demo(opts, dir + "/demo", 14);
  std::string out;
  ASSERT_EQ(pp::test::run_command(pp::test::ppctl_path() + " latency --seconds 6 --out " + dir + "/report --domain " +
                                      std::to_string(opts.domain_id) + " --partition '" + opts.partition + "' --cyclone " +
                                      opts.cyclone_config,
                                  &out),
            0)
      << out;
  std::ifstream js(dir + "/report/latency.json");
  const std::string json((std::istreambuf_iterator<char>(js)), std::istreambuf_iterator<char>());
  EXPECT_NE(json.find("\"capture_to_execution\": {\"count\": "), std::string::npos) << json;
  EXPECT_EQ(json.find("\"capture_to_execution\": {\"count\": 0,"), std::string::npos) << json;
  EXPECT_GT(std::filesystem::file_size(dir + "/report/timeline.csv"), 200u);
  EXPECT_GT(std::filesystem::file_size(dir + "/report/latency_hist.png"), 10000u);
  EXPECT_GT(std::filesystem::file_size(dir + "/report/latency_timeline.png"), 10000u);
  ASSERT_TRUE(demo->wait_for(40000));
  EXPECT_EQ(demo->exit_code(), 0);
  EXPECT_TRUE(std::filesystem::exists(dir + "/demo/latency/latency.json"));
  EXPECT_TRUE(std::filesystem::exists(dir + "/demo/latency/latency_hist.png"));
  std::ifstream log(dir + "/demo/demo.log");
  const std::string demo_out((std::istreambuf_iterator<char>(log)), std::istreambuf_iterator<char>());
  EXPECT_NE(demo_out.find("latency report: " + dir + "/demo/latency"), std::string::npos) << demo_out;
  std::filesystem::remove_all(dir);
}

}  // namespace

#ifdef PP_TEST_FASTDDS_LISTEN
namespace {

// A Fast DDS consumer configured by the shipped profile only (deploy/dds/fastdds_loopback.xml).
std::string fastdds_listen(const pp::dds::ParticipantOptions& o, const std::string& args) {
  return std::string(PP_TEST_FASTDDS_LISTEN) + " " + args + " --profile " + pp::test::source_dir() +
         "/deploy/dds/fastdds_loopback.xml --domain " + std::to_string(o.domain_id) + " --partition '" + o.partition + "'";
}

std::string shared_model(const std::string& name) {
  const char* env = std::getenv("PP_SHARED_DIR");
  return std::string(env && env[0] ? env : pp::test::source_dir() + "/../shared") + "/golden/" + name;
}

// Two Fast DDS readers (best effort and reliable, each its own process and
// participant) side by side; returns their outputs once both have ended.
std::pair<std::string, std::string> two_fastdds_readers(const pp::dds::ParticipantOptions& o, const std::string& args,
                                                        int* rc_best_effort, int* rc_reliable) {
  std::string out_be, out_rel;
  std::thread t([&] { *rc_reliable = pp::test::run_command(fastdds_listen(o, args + " --reader pp_features_reliable"), &out_rel); });
  *rc_best_effort = pp::test::run_command(fastdds_listen(o, args + " --reader pp_features_best_effort"), &out_be);
  t.join();
  return {out_be, out_rel};
}

// idl/ is plain OMG IDL: Fast DDS, with types generated by fastddsgen from the
// same file and the shipped profile, decodes every topic a Cyclone DDS process
// publishes, field by field.
TEST(Interop, FastDdsSubscriberDecodesEveryTopicFromCyclone) {
  auto opts = pp::test::isolated();
  auto argv = std::vector<std::string>{pp::test::peer_path(), "publish-loop", "--interval-ms", "50", "--duration-s",
                                       "60"};
  for (auto& a : pp::test::dds_args(opts)) argv.push_back(a);
  pp::ChildProcess peer(argv);
  std::string out;
  int rc = pp::test::run_command(fastdds_listen(opts, "topics --timeout-s 40"), &out);
  EXPECT_EQ(rc, 0) << out;
  EXPECT_NE(out.find("FASTDDS INTEROP OK"), std::string::npos) << out;
  EXPECT_EQ(out.find("bad=1"), std::string::npos) << out;
}

// Both shipped Fast DDS profiles parse in Fast DDS and set what
// docs/DEPLOY.md says: UDPv4 only, the receive buffer, the peer range, and
// the three reader profiles.
TEST(Interop, ShippedFastDdsProfilesParseAndSetTheDocumentedValues) {
  for (const auto& [file, profile, buffer, range] :
       std::vector<std::tuple<std::string, std::string, std::string, std::string>>{
           {"fastdds_loopback.xml", "pp_loopback", "4194304", "61"}, {"fastdds_multihost.xml", "pp_multihost", "16777216", "31"}}) {
    std::string out;
    EXPECT_EQ(pp::test::run_command(std::string(PP_TEST_FASTDDS_LISTEN) + " check-profile --profile " +
                                        pp::test::source_dir() + "/deploy/dds/" + file + " --participant-profile " + profile,
                                    &out),
              0)
        << out;
    EXPECT_NE(out.find("builtin transports off, 1 user transport(s)"), std::string::npos) << out;
    EXPECT_NE(out.find("receiveBufferSize=" + buffer), std::string::npos) << out;
    EXPECT_NE(out.find("maxMessageSize=65500 maxInitialPeersRange=" + range), std::string::npos) << out;
    EXPECT_NE(out.find("reader pp_features_best_effort: best effort, volatile, keep-last 8"), std::string::npos) << out;
    EXPECT_NE(out.find("reader pp_features_reliable: reliable, volatile, keep-last 8"), std::string::npos) << out;
    EXPECT_NE(out.find("reader pp_reader: best effort"), std::string::npos) << out;
  }
}

// ROS 2 conventions (dds { topic_names: ROS2 } / --topic-names ros2): a Fast
// DDS reader that uses the names a ROS 2 node would ("rt/pp/...", type
// "pp::msg::dds_::X_") decodes every topic field by field, and a service
// started with that naming publishes under it.
TEST(Interop, FastDdsReadsEveryTopicUnderRos2Names) {
  auto opts = pp::test::isolated();
  auto argv = std::vector<std::string>{pp::test::peer_path(), "publish-loop", "--interval-ms", "50", "--duration-s",
                                       "60", "--topic-names", "ros2"};
  for (auto& a : pp::test::dds_args(opts)) argv.push_back(a);
  pp::ChildProcess peer(argv);
  std::string out;
  EXPECT_EQ(pp::test::run_command(fastdds_listen(opts, "topics --names ros2 --timeout-s 40"), &out), 0) << out;
  EXPECT_NE(out.find("rt/pp/patch_features"), std::string::npos) << out;
  EXPECT_NE(out.find("FASTDDS INTEROP OK"), std::string::npos) << out;
  peer.signal(SIGTERM);
  ASSERT_TRUE(peer.wait_for(10000));

  // The same reader with the DDS names sees nothing of a ROS 2-named system.
  auto dir = pp::test::temp_dir();
  const std::string cfg = dir + "/camera_encoder.pbtxt";
  std::ofstream(cfg) << "identity { service_id: \"enc_ros2\" cell_id: \"cell5\" }\n"
                     << "dds { domain_id: " << opts.domain_id << " partition: \"" << opts.partition
                     << "\" cyclone_config: \"" << opts.cyclone_config << "\" topic_names: ROS2 }\nlog { level: \"warn\" }\n"
                     << "cameras { id: \"cam0\" width: 320 height: 240 fps: 30 seed: 1 }\n"
                     << "encoder { model_dir: \"" << shared_model("dinov2_tiny_reg4") << "\" threads: 1 }\nrate_hz: 10\n";
  pp::ChildProcess enc({PP_TEST_CAMERA_ENCODER, "--config", cfg}, dir + "/encoder.log");
  std::string ros2, plain;
  std::thread t([&] {
    pp::test::run_command(fastdds_listen(opts, "features --names dds --seconds 2 --wait-s 8 --reader pp_features_best_effort"),
                          &plain);
  });
  EXPECT_EQ(pp::test::run_command(
                fastdds_listen(opts, "features --names ros2 --seconds 2 --wait-s 20 --reader pp_features_reliable"), &ros2),
            0)
      << ros2;
  t.join();
  EXPECT_NE(ros2.find("stream=enc_ros2/cell5"), std::string::npos) << ros2;
  EXPECT_NE(plain.find("received 0 samples"), std::string::npos) << plain;
  enc.signal(SIGTERM);
  EXPECT_TRUE(enc.wait_for(10000));
  std::filesystem::remove_all(dir);
}

// A real camera-encoder at 30 Hz (four views of the tiny DINOv2: 396 kB
// samples): through the shipped profile a best-effort and a reliable Fast DDS
// reader each receive at least 99 % of the samples published during 10 s
// (a missing header.seq is a lost sample), every one self-consistent.
TEST(Interop, FastDdsProfileReceivesNinetyNinePercentOfCameraEncoderFeatures) {
  auto opts = pp::test::isolated();
  auto dir = pp::test::temp_dir();
  const std::string model = shared_model("dinov2_tiny_reg4");
  const std::string cfg = dir + "/camera_encoder.pbtxt";
  std::ofstream(cfg) << "identity { service_id: \"enc_interop\" cell_id: \"cell4\" }\n"
                     << "dds { domain_id: " << opts.domain_id << " partition: \"" << opts.partition
                     << "\" cyclone_config: \"" << opts.cyclone_config << "\" }\nlog { level: \"warn\" }\n"
                     << "cameras { id: \"cam0\" width: 320 height: 240 fps: 30 seed: 1 }\n"
                     << "cameras { id: \"cam1\" width: 320 height: 240 fps: 30 seed: 2 }\n"
                     << "cameras { id: \"cam2\" width: 320 height: 240 fps: 30 seed: 3 }\n"
                     << "cameras { id: \"cam3\" width: 320 height: 240 fps: 30 seed: 4 }\n"
                     << "encoder { model_dir: \"" << model << "\" threads: 1 }\nrate_hz: 30\n";
  pp::ChildProcess enc({PP_TEST_CAMERA_ENCODER, "--config", cfg}, dir + "/encoder.log");
  int rc_be = -1, rc_rel = -1;
  auto [be, rel] = two_fastdds_readers(opts, "features --seconds 10 --wait-s 30", &rc_be, &rc_rel);
  EXPECT_EQ(rc_be, 0) << be;
  EXPECT_EQ(rc_rel, 0) << rel;
  for (const auto* out : {&be, &rel}) {
    EXPECT_NE(out->find("stream=enc_interop/cell4"), std::string::npos) << *out;
    EXPECT_NE(out->find("sample_bytes=396288"), std::string::npos) << *out;  // 4 x 256 x 96 x 4 + cls + pooled
  }
  enc.signal(SIGTERM);
  EXPECT_TRUE(enc.wait_for(10000));
  std::filesystem::remove_all(dir);
}

// 2 MB samples at 30 Hz (the largest PatchFeatures the system publishes):
// both readers receive at least 99 % over 8 s, each equal to what was sent.
TEST(Interop, FastDdsProfileReceivesTwoMegabyteFeaturesAt30Hz) {
  auto opts = pp::test::isolated();
  auto argv = std::vector<std::string>{pp::test::peer_path(), "features-stream", "--views", "4", "--grid", "16", "--dim",
                                       "512", "--rate", "30", "--duration-s", "12"};
  for (auto& a : pp::test::dds_args(opts)) argv.push_back(a);
  pp::ChildProcess peer(argv);
  int rc_be = -1, rc_rel = -1;
  auto [be, rel] = two_fastdds_readers(opts, "features --seconds 8 --wait-s 30 --synthetic 4,16,512", &rc_be, &rc_rel);
  EXPECT_EQ(rc_be, 0) << be;
  EXPECT_EQ(rc_rel, 0) << rel;
  for (const auto* out : {&be, &rel}) EXPECT_NE(out->find("sample_bytes=2097152"), std::string::npos) << *out;
  EXPECT_TRUE(peer.wait_for(30000));
}

}  // namespace
#endif
