// ppctl against a real publisher process, the demo end to end, and the
// small utilities (args, stats, rate limiter).

#include <gtest/gtest.h>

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

TEST(Util, ArgsParsesAndRejects) {
  const char* argv[] = {"prog", "--domain", "5", "--count=3", "--verbose", "pos", "--set", "a=1", "--set", "b=2"};
  pp::Args a(10, argv, {"domain", "count", "set"}, {"verbose"});
  EXPECT_EQ(a.get_int("domain", 0), 5);
  EXPECT_EQ(a.get_int("count", 0), 3);
  EXPECT_TRUE(a.has("verbose"));
  EXPECT_EQ(a.positional(), std::vector<std::string>{"pos"});
  EXPECT_EQ(a.values("set"), (std::vector<std::string>{"a=1", "b=2"}));
  const char* bad[] = {"prog", "--cuont", "3"};
  try {
    pp::Args b(3, bad, {"count"}, {});
    FAIL();
  } catch (const pp::ConfigError& e) {
    EXPECT_NE(std::string(e.what()).find("did you mean --count"), std::string::npos);
  }
  const char* nonint[] = {"prog", "--count", "x"};
  pp::Args c(3, nonint, {"count"}, {});
  EXPECT_THROW(c.get_int("count", 0), pp::ConfigError);
}

TEST(Util, LatencyWindowPercentiles) {
  pp::LatencyWindow w(100);
  for (int i = 1; i <= 100; ++i) w.record(i);
  auto s = w.summarize();
  EXPECT_EQ(s.count, 100u);
  EXPECT_EQ(s.p50_ns, 51);  // nearest rank on 0..99 at 49.5 -> index 50
  EXPECT_EQ(s.p99_ns, 99);
  EXPECT_EQ(s.max_ns, 100);
  EXPECT_EQ(s.min_ns, 1);
  for (int i = 0; i < 100; ++i) w.record(1000);  // the window slides
  EXPECT_EQ(w.summarize().p50_ns, 1000);
}

TEST(Util, RateLimiterAdmitsOnePerPeriodAndCountsTheRest) {
  pp::log::RateLimiter r(1000);
  EXPECT_TRUE(r.admit(0));
  EXPECT_FALSE(r.admit(10));
  EXPECT_FALSE(r.admit(999));
  EXPECT_TRUE(r.admit(1000));
  EXPECT_EQ(r.suppressed(), 2u);
}

TEST(Util, LogLevelTypoIsAConfigError) {
  EXPECT_THROW(pp::log::init("t-bad", "verbose"), pp::ConfigError);
}

}  // namespace

#ifdef PP_TEST_FASTDDS_LISTEN
namespace {
// idl/ is plain OMG IDL: Fast DDS, with types generated by fastddsgen from the
// same file, decodes every topic a Cyclone DDS process publishes, field by field.
TEST(Interop, FastDdsSubscriberDecodesEveryTopicFromCyclone) {
  auto opts = pp::test::isolated();
  auto argv = std::vector<std::string>{pp::test::peer_path(), "publish-loop", "--interval-ms", "50", "--duration-s",
                                       "60"};
  for (auto& a : pp::test::dds_args(opts)) argv.push_back(a);
  pp::ChildProcess peer(argv);
  std::string out;
  int rc = pp::test::run_command(std::string(PP_TEST_FASTDDS_LISTEN) + " --domain " + std::to_string(opts.domain_id) +
                                     " --partition '" + opts.partition + "' --timeout-s 40",
                                 &out);
  EXPECT_EQ(rc, 0) << out;
  EXPECT_NE(out.find("FASTDDS INTEROP OK"), std::string::npos) << out;
  EXPECT_EQ(out.find("bad=1"), std::string::npos) << out;
}
}  // namespace
#endif
