// The `secure` profile (DDS Security with the plugins Debian's Cyclone
// ships; docs/SECURITY.md): real services with identities made by
// tools/security/pp_pki.sh, and participants without an identity or without
// a permission, which can neither read features nor get a chunk executed.

#include <gtest/gtest.h>
#include <signal.h>

#include <filesystem>
#include <fstream>
#include <map>

#include "pp/dds/endpoint.hpp"
#include "pp/msgs/types.hpp"
#include "pp/util/process.hpp"
#include "support.hpp"

namespace {

namespace fs = std::filesystem;
constexpr const char* kPlugins = "/usr/lib/x86_64-linux-gnu/libddsc0debian";

struct SecureCell {
  std::string dir, pki, base;
  pp::dds::ParticipantOptions opts;
  std::string sec(const std::string& identity) const { return base + "," + pki + "/" + identity + "/security.xml"; }
  std::string dds_block(const std::string& identity) const {
    return "dds { domain_id: " + std::to_string(opts.domain_id) + " partition: \"" + opts.partition +
           "\" cyclone_config: \"" + base + "\" security_config: \"" + pki + "/" + identity + "/security.xml\" }\n";
  }
  // pp_test_peer MODE as `identity` ("" = no identity: the plain profile).
  int peer(const std::string& identity, const std::string& args, std::string* out) const {
    const std::string cyclone = identity.empty() ? base : sec(identity);
    return pp::test::run_command(std::string(PP_TEST_PEER) + " " + args + " --domain " + std::to_string(opts.domain_id) +
                                     " --partition " + opts.partition + " --cyclone " + cyclone,
                                 out);
  }
};

TEST(Security, OnlyPermittedIdentitiesReadFeaturesAndGetChunksExecuted) {
  if (!fs::exists(std::string(kPlugins) + "/libdds_security_auth.so") || std::system("openssl version >/dev/null 2>&1") != 0)
    GTEST_SKIP() << "DDS Security plugins (libddsc0debian) or openssl not installed";
  SecureCell c;
  c.opts = pp::test::isolated();
  c.dir = pp::test::temp_dir();
  c.pki = c.dir + "/pki";
  c.base = c.opts.cyclone_config;
  std::string out;
  const std::string d = std::to_string(c.opts.domain_id);
  ASSERT_EQ(pp::test::run_command(pp::test::source_dir() + "/tools/security/pp_pki.sh --out " + c.pki + " --domains " + d +
                                      "-" + d +
                                      " --identity camera_encoder:camera_encoder --identity policy_trunk:policy_trunk"
                                      " --identity franka_bridge:franka_bridge --identity operator:operator"
                                      " --identity intruder:none --identity observer:observer",
                                  &out),
            0)
      << out;

  // The operator's console: this process (reads the services' status).
  pp::dds::ParticipantOptions op = c.opts;
  op.cyclone_config = c.sec("operator");
  pp::dds::Participant part(op);
  pp::dds::Reader<pp_msg_ServiceStatus> status(part);
  pp::dds::WaitSet ws(part);
  std::map<std::string, std::map<std::string, uint64_t>> counters;
  ws.on_data(status, [&] {
    status.take_each([&](const pp_msg_ServiceStatus& s, const dds_sample_info_t&) {
      for (uint32_t i = 0; i < s.counters._length; ++i)
        counters[s.service_kind][s.counters._buffer[i].name] = s.counters._buffer[i].value;
    });
  });

  // A camera-encoder and a franka-bridge, each with its own identity.
  const std::string enc_cfg = c.dir + "/camera_encoder.pbtxt";
  std::ofstream(enc_cfg) << "identity { service_id: \"camera_encoder\" cell_id: \"cell0\" }\n"
                         << c.dds_block("camera_encoder") << "log { level: \"warn\" }\n"
                         << "cameras { id: \"cam0\" width: 160 height: 120 fps: 30 seed: 1 }\n"
                         << "encoder { model_dir: \"" << pp::test::source_dir()
                         << "/../shared/golden/dinov2_tiny_reg4\" threads: 1 }\nrate_hz: 10\nstatus_period_s: 0.2\n";
  const std::string br_cfg = c.dir + "/franka_bridge.pbtxt";
  std::ofstream(br_cfg) << "identity { service_id: \"franka_bridge\" cell_id: \"cell0\" }\n"
                        << c.dds_block("franka_bridge") << "log { level: \"warn\" }\nstatus_period_s: 0.2\n"
                        << "state_rate_hz: 50\nchunk_deadline_ms: 400\nmax_chunk_age_ms: 1000\n";
  pp::ChildProcess enc({PP_TEST_CAMERA_ENCODER, "--config", enc_cfg}, c.dir + "/encoder.log");
  pp::ChildProcess bridge({PP_TEST_FRANKA_BRIDGE, "--config", br_cfg}, c.dir + "/bridge.log");
  ASSERT_TRUE(pp::test::dispatch_until(
      ws, [&] { return counters.count("camera_encoder") && counters.count("franka_bridge"); }, 60 * pp::kNsPerS))
      << "no status from the secure services; logs in " << c.dir;

  // Features: the policy-trunk's identity reads them (the control); a
  // participant without an identity sees nothing; an identity without the
  // permission may not even create the reader.
  ASSERT_EQ(c.peer("policy_trunk", "read-features --duration-s 3", &out), 0) << out;
  EXPECT_NE(out.find("received "), std::string::npos) << out;
  EXPECT_EQ(out.find("received 0 of"), std::string::npos) << "the permitted identity got no features: " << out;
  ASSERT_EQ(c.peer("", "read-features --duration-s 3", &out), 0) << out;
  EXPECT_NE(out.find("received 0 of"), std::string::npos) << "features reached an unauthenticated participant: " << out;
  // An identity with no grant on this domain may not even join it; one that
  // may read only status (an observer) may not read features.
  EXPECT_NE(c.peer("intruder", "read-features --duration-s 1", &out), 0) << out;
  EXPECT_NE(out.find("not allowed to create participant"), std::string::npos) << out;
  EXPECT_NE(c.peer("observer", "read-features --duration-s 1", &out), 0) << out;
  EXPECT_NE(out.find("Not Allowed By Security"), std::string::npos) << out;

  // Chunks: without an identity the bridge is never matched; without the
  // permission the writer cannot be created. Not one chunk reaches the gate.
  EXPECT_EQ(c.peer("", "chunks --cell cell0 --source policy_trunk --count 5", &out), 3) << out;
  EXPECT_NE(out.find("no reader"), std::string::npos) << out;
  EXPECT_NE(c.peer("intruder", "chunks --cell cell0 --source policy_trunk --count 5", &out), 0) << out;
  EXPECT_NE(out.find("not allowed to create participant"), std::string::npos) << out;
  EXPECT_NE(c.peer("observer", "chunks --cell cell0 --source policy_trunk --count 5", &out), 0) << out;
  EXPECT_NE(out.find("Not Allowed By Security"), std::string::npos) << out;
  pp::test::dispatch_until(ws, [] { return false; }, 500 * pp::kNsPerMs);
  uint64_t outcomes = 0;
  for (const auto& [name, v] : counters["franka_bridge"])
    if (name == "chunks_accepted" || name.rfind("chunks_rejected_", 0) == 0) outcomes += v;
  EXPECT_EQ(outcomes, 0u) << "a chunk from an unpermitted participant reached the bridge";

  // The policy-trunk's identity: its chunks are executed (the control).
  ASSERT_EQ(c.peer("policy_trunk", "chunks --cell cell0 --source policy_trunk --count 5", &out), 0) << out;
  EXPECT_TRUE(pp::test::dispatch_until(ws, [&] { return counters["franka_bridge"]["chunks_accepted"] >= 1; },
                                       5 * pp::kNsPerS))
      << "logs in " << c.dir;
  EXPECT_EQ(counters["franka_bridge"]["safety_violations"], 0u);
  enc.signal(SIGTERM);
  bridge.signal(SIGTERM);
  EXPECT_TRUE(enc.wait_for(10000));
  EXPECT_TRUE(bridge.wait_for(10000));
  fs::remove_all(c.dir);
}

}  // namespace
