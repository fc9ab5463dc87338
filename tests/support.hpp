#pragma once
// Shared helpers of the test suite: per-test DDS isolation, paths of the
// helper programs, waiting on a WaitSet with a bounded timeout.

#include <gtest/gtest.h>
#include <unistd.h>

#include <functional>
#include <string>

#include "pp/dds/participant.hpp"
#include "pp/dds/waitset.hpp"
#include "pp/util/error.hpp"
#include "support_core.hpp"
#include "pp/util/time.hpp"

namespace pp::test {

/// A domain id and a partition that belong to the running test only: the
/// domain is derived from the test's name (1..200), the partition from its
/// name and the pid, so parallel ctest runs never see each other's data.
inline pp::dds::ParticipantOptions isolated(const std::string& role = "test") {
  const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
  std::string name = std::string(info->test_suite_name()) + "." + info->name();
  uint32_t h = 2166136261u;
  for (char c : name) h = (h ^ static_cast<uint8_t>(c)) * 16777619u;
  pp::dds::ParticipantOptions o;
  o.domain_id = 1 + h % 200;
  o.partition = "test-" + name + "-" + std::to_string(getpid());
  o.cyclone_config = PP_TEST_CYCLONE_CONFIG;
  o.name = role;
  return o;
}

/// Arguments that put a helper process on the same domain and partition.
inline std::vector<std::string> dds_args(const pp::dds::ParticipantOptions& o) {
  return {"--domain", std::to_string(o.domain_id), "--partition", o.partition, "--cyclone", o.cyclone_config};
}

inline std::string peer_path() { return PP_TEST_PEER; }
inline std::string ppctl_path() { return PP_TEST_PPCTL; }

/// Dispatches `ws` until `done()` or `timeout_ns`; returns done().
inline bool dispatch_until(pp::dds::WaitSet& ws, const std::function<bool()>& done, int64_t timeout_ns) {
  const int64_t end = pp::mono_ns() + timeout_ns;
  while (!done()) {
    const int64_t left = end - pp::mono_ns();
    if (left <= 0) return false;
    ws.dispatch(std::min<int64_t>(left, 50 * pp::kNsPerMs));
  }
  return true;
}

/// Runs `ppctl` on the DDS domain and partition of `o` with `args` (shell
/// words); returns its exit code, its output into *output.
int ppctl(const pp::dds::ParticipantOptions& o, const std::string& args, std::string* output);

}  // namespace pp::test
