// DDS layer and message types over real DDS on loopback: round trips of
// every type (in one process and between two), a 2 MB features stream with
// zero loss, deadline and liveliness events, refusal and counting of bad
// samples, and a peer with a mismatched type.

#include <gtest/gtest.h>
#include <signal.h>

#include <cmath>
#include <cstring>
#include <map>

#include "pp/dds/discovery.hpp"
#include "pp/dds/waitset.hpp"
#include "pp/msgs/registry.hpp"
#include "pp/msgs/sample.hpp"
#include "pp/msgs/synthetic.hpp"
#include "pp/msgs/types.hpp"
#include "pp/util/checksum.hpp"
#include "pp/util/process.hpp"
#include "support.hpp"

namespace {

using pp::dds::Participant;
using pp::dds::Reader;
using pp::dds::Status;
using pp::dds::WaitSet;
using pp::dds::Writer;
using pp::msgs::Synthetic;

constexpr int64_t kSecond = pp::kNsPerS;

// ------------------------------------------------------------ in-process

template <class T>
void round_trip_in_process() {
  Participant p(pp::test::isolated());
  Writer<T> w(p);
  Reader<T> r(p);
  ASSERT_TRUE(w.wait_for_readers(1, 5 * kSecond)) << w.topic();
  Synthetic sent("writer", "k0"), expected("writer", "k0");
  WaitSet ws(p);
  std::vector<std::string> diffs;
  uint64_t last = 0;
  ws.on_data(r, [&] {
    r.take_each([&](const T& s, const dds_sample_info_t&) {
      diffs.push_back(pp::msgs::diff(s, expected.make<T>(s.header.seq)));
      last = s.header.seq;
    });
  });
  for (uint64_t seq = 1; seq <= 3; ++seq) {
    ASSERT_EQ(w.write(sent.make<T>(seq)), Status::kOk);
    // One at a time: keep-last-1 readers would otherwise see only the last.
    ASSERT_TRUE(pp::test::dispatch_until(ws, [&] { return last == seq; }, 5 * kSecond)) << w.topic() << " seq " << seq;
  }
  ASSERT_EQ(diffs.size(), 3u);
  for (const auto& d : diffs) EXPECT_EQ(d, "") << w.topic();
}

TEST(RoundTripInProcess, CameraFrame) { round_trip_in_process<pp_msg_CameraFrame>(); }
TEST(RoundTripInProcess, PatchFeatures) { round_trip_in_process<pp_msg_PatchFeatures>(); }
TEST(RoundTripInProcess, Goal) { round_trip_in_process<pp_msg_Goal>(); }
TEST(RoundTripInProcess, RobotState) { round_trip_in_process<pp_msg_RobotState>(); }
TEST(RoundTripInProcess, ActionChunk) { round_trip_in_process<pp_msg_ActionChunk>(); }
TEST(RoundTripInProcess, EmergencyStop) { round_trip_in_process<pp_msg_EmergencyStop>(); }
TEST(RoundTripInProcess, EncoderCommand) { round_trip_in_process<pp_msg_EncoderCommand>(); }
TEST(RoundTripInProcess, EncoderStatus) { round_trip_in_process<pp_msg_EncoderStatus>(); }
TEST(RoundTripInProcess, ServiceStatus) { round_trip_in_process<pp_msg_ServiceStatus>(); }

// --------------------------------------------------------- cross-process

struct Received {
  uint64_t count = 0, mismatches = 0;
  std::string first_diff;
};

template <class T>
void expect_from_peer(Participant& p, WaitSet& ws, std::vector<std::shared_ptr<void>>& keep,
                      std::map<std::string, Received>& got, Synthetic& expected) {
  // The topic's profile with a deeper reader history: this test counts every
  // sample, and with keep-last 1 a test process descheduled for a few ms on a
  // loaded machine would see a newer sample replace one it had not taken.
  pp::dds::QosSpec qos = pp::dds::profile(pp::dds::TopicTraits<T>::kProfile);
  qos.depth = 16;
  auto r = std::make_shared<Reader<T>>(p, qos);
  keep.push_back(r);
  Received* slot = &got[r->topic()];
  ws.on_data(*r, [rp = r.get(), slot, &expected] {
    rp->take_each([&](const T& s, const dds_sample_info_t&) {
      ++slot->count;
      std::string d = pp::msgs::diff(s, expected.make<T>(s.header.seq));
      if (!d.empty()) {
        ++slot->mismatches;
        if (slot->first_diff.empty()) slot->first_diff = d;
      }
    });
  });
}

TEST(RoundTripCrossProcess, EveryTypeArrivesExact) {
  auto opts = pp::test::isolated();
  Participant p(opts);
  WaitSet ws(p);
  std::vector<std::shared_ptr<void>> keep;
  std::map<std::string, Received> got;
  Synthetic expected("peer", "k0");
  expect_from_peer<pp_msg_CameraFrame>(p, ws, keep, got, expected);
  expect_from_peer<pp_msg_PatchFeatures>(p, ws, keep, got, expected);
  expect_from_peer<pp_msg_Goal>(p, ws, keep, got, expected);
  expect_from_peer<pp_msg_RobotState>(p, ws, keep, got, expected);
  expect_from_peer<pp_msg_ActionChunk>(p, ws, keep, got, expected);
  expect_from_peer<pp_msg_EmergencyStop>(p, ws, keep, got, expected);
  expect_from_peer<pp_msg_EncoderCommand>(p, ws, keep, got, expected);
  expect_from_peer<pp_msg_EncoderStatus>(p, ws, keep, got, expected);
  expect_from_peer<pp_msg_ServiceStatus>(p, ws, keep, got, expected);

  auto argv = std::vector<std::string>{pp::test::peer_path(), "publish-all", "--count", "5"};
  for (auto& a : pp::test::dds_args(opts)) argv.push_back(a);
  pp::ChildProcess peer(argv);
  auto all_in = [&] {
    for (const auto& t : pp::msgs::topics()) {
      // Reliable topics deliver all 5; best-effort ones at least one.
      const bool reliable = std::string(t.profile) != "frames" && std::string(t.profile) != "state";
      if (got[t.topic].count < (reliable ? 5u : 1u)) return false;
    }
    return true;
  };
  EXPECT_TRUE(pp::test::dispatch_until(ws, all_in, 30 * kSecond)) << [&] {
    std::string counts;
    for (const auto& t : pp::msgs::topics()) counts += std::string(" ") + t.topic + "=" + std::to_string(got[t.topic].count);
    return "received:" + counts;
  }();
  ASSERT_TRUE(peer.wait_for(10000));
  EXPECT_EQ(peer.exit_code(), 0);
  for (const auto& t : pp::msgs::topics()) {
    const auto& g = got[t.topic];
    EXPECT_GT(g.count, 0u) << t.topic;
    EXPECT_EQ(g.mismatches, 0u) << t.topic << ": first differing field " << g.first_diff;
  }
}

// 2 MB PatchFeatures at 30 Hz for 10 s on reliable QoS: every sample arrives,
// in order, and its content (checksummed against the regenerated sample) is exact.
TEST(FeaturesStream, TwoMegabytesAt30HzZeroLoss) {
  auto opts = pp::test::isolated();
  Participant p(opts);
  pp::dds::EndpointOptions eo;
  eo.max_sample_bytes = 4u << 20;
  pp::dds::QosSpec q = pp::dds::profile("features");
  q.depth = 16;  // as the peer's writer: a reader descheduled for a period must not overwrite
  Reader<pp_msg_PatchFeatures> r(p, q, eo);
  WaitSet ws(p);
  pp::msgs::SyntheticSizes sizes;
  sizes.views = 4;
  sizes.grid_h = sizes.grid_w = 16;
  sizes.token_dim = 512;
  sizes.cls_and_pooled = false;
  Synthetic expected("peer", "cell0", sizes);
  ASSERT_EQ(expected.features_payload_bytes(), 2u << 20);
  uint64_t received = 0, last = 0, out_of_order = 0, corrupt = 0;
  ws.on_data(r, [&] {
    r.take_each([&](const pp_msg_PatchFeatures& s, const dds_sample_info_t&) {
      ++received;
      if (s.header.seq != last + 1) ++out_of_order;
      last = s.header.seq;
      const auto& e = expected.patch_features(s.header.seq);
      if (pp::hash64(s.payload._buffer, s.payload._length) != pp::hash64(e.payload._buffer, e.payload._length) ||
          !pp::msgs::diff(s, e).empty())
        ++corrupt;
    });
  });
  auto argv = std::vector<std::string>{pp::test::peer_path(), "features-stream", "--views", "4",  "--grid",
                                       "16",                  "--dim",           "512",     "--rate", "30",
                                       "--duration-s",        "10"};
  for (auto& a : pp::test::dds_args(opts)) argv.push_back(a);
  pp::ChildProcess peer(argv);
  pp::test::dispatch_until(ws, [&] { return received >= 300; }, 40 * kSecond);
  ASSERT_TRUE(peer.wait_for(10000));
  EXPECT_EQ(peer.exit_code(), 0);
  EXPECT_EQ(received, 300u);
  EXPECT_EQ(out_of_order, 0u);
  EXPECT_EQ(corrupt, 0u);
  EXPECT_EQ(r.counters().too_large.load(), 0u);
}

// -------------------------------------------------------------- events

TEST(Events, DeadlineMissedFiresWhenWriterStops) {
  Participant p(pp::test::isolated());
  pp::dds::QosSpec qos = pp::dds::profile("chunks");
  qos.deadline_ns = 100 * pp::kNsPerMs;
  Writer<pp_msg_ActionChunk> w(p, qos);
  Reader<pp_msg_ActionChunk> r(p, qos);
  ASSERT_TRUE(w.wait_for_readers(1, 5 * kSecond));
  WaitSet ws(p);
  int64_t missed_at = -1;
  uint64_t misses_while_writing = 0;
  bool writing = true;
  ws.on_data(r, [&] { r.take_each([](const pp_msg_ActionChunk&, const dds_sample_info_t&) {}); });
  ws.on_status(r.handle(), DDS_REQUESTED_DEADLINE_MISSED_STATUS, [&](uint32_t) {
    if (writing) {
      ++misses_while_writing;
    } else if (missed_at < 0) {
      missed_at = pp::mono_ns();
    }
  });
  Synthetic synth("w", "cell0");
  for (uint64_t seq = 1; seq <= 25; ++seq) {  // 50 Hz for 0.5 s, well inside the 100 ms deadline
    ASSERT_EQ(w.write(synth.action_chunk(seq)), Status::kOk);
    pp::test::dispatch_until(ws, [] { return false; }, 20 * pp::kNsPerMs);
  }
  writing = false;
  const int64_t stopped = pp::mono_ns();
  ASSERT_TRUE(pp::test::dispatch_until(ws, [&] { return missed_at >= 0; }, 2 * kSecond));
  EXPECT_EQ(misses_while_writing, 0u);
  const double after_ms = static_cast<double>(missed_at - stopped) / 1e6;
  EXPECT_LT(after_ms, 300.0) << "deadline event came " << after_ms << " ms after the last write";
  EXPECT_GE(r.events().deadline_missed_total, 1u);
}

TEST(Events, LivelinessLostWhenWriterProcessIsKilled) {
  auto opts = pp::test::isolated();
  Participant p(opts);
  pp::dds::QosSpec qos = pp::dds::profile("chunks");
  qos.lease_ns = 500 * pp::kNsPerMs;
  Reader<pp_msg_ActionChunk> r(p, qos);
  WaitSet ws(p);
  uint32_t alive = 0;
  bool got_sample = false;
  ws.on_data(r, [&] { r.take_each([&](const pp_msg_ActionChunk&, const dds_sample_info_t&) { got_sample = true; }); });
  ws.on_status(r.handle(), DDS_LIVELINESS_CHANGED_STATUS, [&](uint32_t) { alive = r.events().alive_writers; });
  auto argv = std::vector<std::string>{pp::test::peer_path(), "liveliness", "--lease-ms", "500"};
  for (auto& a : pp::test::dds_args(opts)) argv.push_back(a);
  pp::ChildProcess peer(argv);
  ASSERT_TRUE(pp::test::dispatch_until(ws, [&] { return got_sample && alive == 1; }, 20 * kSecond));
  peer.signal(SIGKILL);
  const int64_t killed = pp::mono_ns();
  ASSERT_TRUE(pp::test::dispatch_until(ws, [&] { return alive == 0; }, 10 * kSecond))
      << "liveliness still alive 10 s after kill -9";
  const double after_ms = static_cast<double>(pp::mono_ns() - killed) / 1e6;
  // The lease is 500 ms; Cyclone checks leases on its own timer, so allow slack.
  EXPECT_LT(after_ms, 3000.0);
  EXPECT_EQ(r.events().not_alive_writers, 1u);
}

// ------------------------------------------------------------ bad input

TEST(BadInput, WriterRefusesSamplesOverTheConfiguredMaximum) {
  Participant p(pp::test::isolated());
  pp::dds::EndpointOptions eo;
  eo.max_sample_bytes = 1u << 20;
  Writer<pp_msg_PatchFeatures> w(p, eo);
  pp::msgs::SyntheticSizes big;
  big.views = 4;
  big.token_dim = 512;  // 2 MB
  Synthetic synth("w", "cell0", big);
  EXPECT_EQ(w.write(synth.patch_features(1)), Status::kTooLarge);
  EXPECT_EQ(w.counters().too_large.load(), 1u);
  EXPECT_EQ(w.counters().ok.load(), 0u);
}

TEST(BadInput, ReaderDropsAndCountsMalformedSamples) {
  Participant p(pp::test::isolated());
  pp::dds::EndpointOptions raw;
  raw.check_samples = false;  // a rogue writer that does not check
  Writer<pp_msg_ActionChunk> rogue(p, raw);
  Reader<pp_msg_ActionChunk> r(p);
  ASSERT_TRUE(rogue.wait_for_readers(1, 5 * kSecond));
  WaitSet ws(p);
  std::vector<uint64_t> delivered;
  ws.on_data(r, [&] {
    r.take_each([&](const pp_msg_ActionChunk& s, const dds_sample_info_t&) { delivered.push_back(s.header.seq); });
  });
  Synthetic synth("rogue", "cell0");
  auto send_and_wait = [&](const pp_msg_ActionChunk& s) {
    const uint64_t before = r.counters().ok + r.counters().invalid;
    ASSERT_EQ(rogue.write(s), Status::kOk);
    pp::test::dispatch_until(ws, [&] { return r.counters().ok + r.counters().invalid > before; }, 5 * kSecond);
  };
  pp_msg_ActionChunk nan = synth.action_chunk(1);
  std::vector<float> values(nan.payload._buffer, nan.payload._buffer + nan.payload._length);
  values[3] = std::nanf("");
  pp::msgs::borrow(nan.payload, values.data(), values.size());
  send_and_wait(nan);
  pp_msg_ActionChunk shape = synth.action_chunk(2);
  shape.horizon += 1;  // payload no longer horizon x action_dim
  send_and_wait(shape);
  pp_msg_ActionChunk space = synth.action_chunk(3);
  space.action_space = static_cast<pp_msg_ActionSpace>(42);
  rogue.write(space);  // Cyclone itself may reject an out-of-range enum
  send_and_wait(synth.action_chunk(4));
  EXPECT_EQ(delivered, std::vector<uint64_t>{4});
  EXPECT_GE(r.counters().invalid.load(), 2u);
  // A checking writer refuses the wrong shape before it leaves; values (NaN)
  // are checked where they are received, the trust boundary.
  Writer<pp_msg_ActionChunk> checked(p);
  EXPECT_EQ(checked.write(shape), Status::kInvalid);
  EXPECT_EQ(checked.counters().invalid.load(), 1u);
}

TEST(BadInput, PeerWithMismatchedTypeIsReportedAndIgnored) {
  auto opts = pp::test::isolated();
  Participant p(opts);
  Reader<pp_msg_PatchFeatures> r(p);
  WaitSet ws(p);
  uint64_t got = 0;
  ws.on_data(r, [&] { got += r.take_each([](const pp_msg_PatchFeatures&, const dds_sample_info_t&) {}); });
  auto argv = std::vector<std::string>{pp::test::peer_path(), "wrong-type", "--duration-s", "20"};
  for (auto& a : pp::test::dds_args(opts)) argv.push_back(a);
  pp::ChildProcess peer(argv);
  pp::dds::Discovery discovery(p);
  std::vector<std::string> conflicts;
  const int64_t end = pp::mono_ns() + 15 * kSecond;
  while (conflicts.empty() && pp::mono_ns() < end) {
    conflicts = pp::msgs::type_conflicts(discovery.collect(300 * pp::kNsPerMs, kSecond));
  }
  ASSERT_EQ(conflicts.size(), 1u);
  EXPECT_NE(conflicts[0].find("expected type pp::msg::PatchFeatures, got pp::msg::RobotState"), std::string::npos)
      << conflicts[0];
  pp::test::dispatch_until(ws, [] { return false; }, 500 * pp::kNsPerMs);
  EXPECT_EQ(got, 0u);
  EXPECT_EQ(r.events().matched_writers, 0u);
  EXPECT_TRUE(peer.running()) << "the mismatched peer should be unaffected";
}

TEST(BadInput, TopicNameReusedWithAnotherTypeInOneProcessThrows) {
  Participant p(pp::test::isolated());
  Reader<pp_msg_PatchFeatures> r(p);
  pp::dds::EndpointOptions o;
  o.topic = pp::msgs::kPatchFeaturesTopic;
  try {
    Writer<pp_msg_RobotState> w(p, o);
    FAIL() << "expected DdsError";
  } catch (const pp::dds::DdsError& e) {
    EXPECT_NE(std::string(e.what()).find("pp/patch_features"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("pp::msg::RobotState"), std::string::npos) << e.what();
  }
}

TEST(Participant, RejectsBadDomainAndMissingConfig) {
  pp::dds::ParticipantOptions o = pp::test::isolated();
  o.domain_id = 300;
  EXPECT_THROW(Participant{o}, pp::ConfigError);
  o = pp::test::isolated();
  o.cyclone_config = "/nonexistent/cyclone.xml";
  try {
    Participant bad(o);
    FAIL();
  } catch (const pp::ConfigError& e) {
    EXPECT_NE(std::string(e.what()).find("/nonexistent/cyclone.xml"), std::string::npos);
  }
}

TEST(Qos, ProfilesAreWhatTheArchitectureSays) {
  using pp::dds::Durability;
  using pp::dds::Reliability;
  EXPECT_EQ(pp::dds::profile("frames").reliability, Reliability::kBestEffort);
  EXPECT_EQ(pp::dds::profile("features").reliability, Reliability::kReliable);
  EXPECT_EQ(pp::dds::profile("features").depth, 1);
  EXPECT_EQ(pp::dds::profile("chunks").reliability, Reliability::kReliable);
  EXPECT_EQ(pp::dds::profile("commands").durability, Durability::kTransientLocal);
  EXPECT_EQ(pp::dds::profile("status").durability, Durability::kTransientLocal);
  try {
    pp::dds::profile("featurs");
    FAIL();
  } catch (const pp::ConfigError& e) {
    EXPECT_NE(std::string(e.what()).find("got 'featurs'"), std::string::npos);
    EXPECT_NE(std::string(e.what()).find("features"), std::string::npos);
  }
}

}  // namespace

