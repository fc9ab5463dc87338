// pp::util (args, latency windows) and pp::log (rate limiter, levels).

#include <gtest/gtest.h>

#include <string>
#include <vector>

#include "pp/log/log.hpp"
#include "pp/util/args.hpp"
#include "pp/util/error.hpp"
#include "pp/util/stats.hpp"

namespace {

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
