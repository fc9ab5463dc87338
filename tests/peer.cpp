// pp_test_peer: the other process of the cross-process tests.
//
//   pp_test_peer publish-all    --count N [--interval-ms MS] [--linger-s S]
//   pp_test_peer features-stream --views V --grid G --dim D --rate HZ --duration-s S
//   pp_test_peer liveliness     --lease-ms MS       (writes once, then waits to be killed)
//   pp_test_peer wrong-type                         (RobotState samples on the PatchFeatures topic)
//   pp_test_peer stall          --period-ms MS --samples N  (N samples, then silence until killed)
//   pp_test_peer chunks         --cell C --source S --count N [--interval-ms MS]
//       joint-position chunks holding the Panda's ready pose (the bridge accepts them)
//   pp_test_peer read-features  --duration-s S   prints "received N of seq A..B" (PatchFeatures of any cell)
//
// plus --domain/--partition/--cyclone. Every mode waits (bounded) for its
// readers before it writes, and exits non-zero when a write fails.

#include <signal.h>
#include <time.h>
#include <unistd.h>

#include <cstdio>
#include <memory>
#include <string>
#include <vector>

#include "../tools/common/dds_flags.hpp"
#include "pp/dds/endpoint.hpp"
#include "pp/dds/waitset.hpp"
#include "pp/msgs/sample.hpp"
#include "pp/msgs/synthetic.hpp"
#include "pp/msgs/types.hpp"
#include "pp/util/args.hpp"
#include "pp/util/time.hpp"

namespace {

constexpr int64_t kMatchTimeout = 15 * pp::kNsPerS;

void sleep_until(int64_t mono) {
  timespec ts{static_cast<time_t>(mono / pp::kNsPerS), static_cast<long>(mono % pp::kNsPerS)};
  clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, nullptr);
}

template <class T>
int publish_n(pp::dds::Participant& p, pp::msgs::Synthetic& synth, int count, int64_t interval_ns) {
  pp::dds::Writer<T> w(p);
  if (!w.wait_for_readers(1, kMatchTimeout)) {
    std::fprintf(stderr, "peer: no reader on %s\n", w.topic().c_str());
    return 3;
  }
  // Matching is not symmetric in time: give the reader's side a moment to
  // discover this writer, or best-effort samples sent now are dropped there.
  usleep(200'000);
  for (int i = 1; i <= count; ++i) {
    auto st = w.write(synth.make<T>(static_cast<uint64_t>(i)));
    if (st != pp::dds::Status::kOk) {
      std::fprintf(stderr, "peer: write %d on %s: %s\n", i, w.topic().c_str(), pp::dds::to_string(st));
      return 4;
    }
    usleep(static_cast<useconds_t>(interval_ns / 1000));
  }
  return 0;
}

int publish_all(pp::dds::Participant& p, const pp::Args& args) {
  const int count = static_cast<int>(args.get_int("count", 5));
  const int64_t interval = args.get_int("interval-ms", 20) * pp::kNsPerMs;
  pp::msgs::Synthetic synth("peer", "k0");
  // The first failure ends the run with its own exit code.
  int rc = 0;
  (rc = publish_n<pp_msg_CameraFrame>(p, synth, count, interval)) ||
      (rc = publish_n<pp_msg_PatchFeatures>(p, synth, count, interval)) ||
      (rc = publish_n<pp_msg_Goal>(p, synth, count, interval)) ||
      (rc = publish_n<pp_msg_RobotState>(p, synth, count, interval)) ||
      (rc = publish_n<pp_msg_ActionChunk>(p, synth, count, interval)) ||
      (rc = publish_n<pp_msg_EmergencyStop>(p, synth, count, interval)) ||
      (rc = publish_n<pp_msg_EncoderCommand>(p, synth, count, interval)) ||
      (rc = publish_n<pp_msg_EncoderStatus>(p, synth, count, interval)) ||
      (rc = publish_n<pp_msg_ServiceStatus>(p, synth, count, interval));
  if (rc != 0) return rc;
  // Keep the writers' participant up so reliable data is acknowledged.
  usleep(static_cast<useconds_t>(args.get_double("linger-s", 1.0) * 1e6));
  return rc;
}

// Publishes all types repeatedly until killed (for ppctl and interop tests).
int publish_loop(pp::dds::Participant& p, const pp::Args& args) {
  const int64_t interval = args.get_int("interval-ms", 50) * pp::kNsPerMs;
  pp::msgs::SyntheticSizes sizes;
  sizes.views = 1;  // small features: this mode is about coverage, not volume
  pp::msgs::Synthetic synth("peer", "k0", sizes);
  pp::dds::Writer<pp_msg_CameraFrame> w1(p);
  pp::dds::Writer<pp_msg_PatchFeatures> w2(p);
  pp::dds::Writer<pp_msg_Goal> w3(p);
  pp::dds::Writer<pp_msg_RobotState> w4(p);
  pp::dds::Writer<pp_msg_ActionChunk> w5(p);
  pp::dds::Writer<pp_msg_EmergencyStop> w6(p);
  pp::dds::Writer<pp_msg_EncoderCommand> w7(p);
  pp::dds::Writer<pp_msg_EncoderStatus> w8(p);
  pp::dds::Writer<pp_msg_ServiceStatus> w9(p);
  const int64_t end = pp::mono_ns() + static_cast<int64_t>(args.get_double("duration-s", 60) * 1e9);
  int64_t next = pp::mono_ns();
  for (uint64_t seq = 1; pp::mono_ns() < end; ++seq) {
    w1.write(synth.camera_frame(seq));
    w2.write(synth.patch_features(seq));
    w3.write(synth.goal(seq));
    w4.write(synth.robot_state(seq));
    w5.write(synth.action_chunk(seq));
    w6.write(synth.emergency_stop(seq));
    w7.write(synth.encoder_command(seq));
    w8.write(synth.encoder_status(seq));
    w9.write(synth.service_status(seq));
    next += interval;
    sleep_until(next);
  }
  return 0;
}

int features_stream(pp::dds::Participant& p, const pp::Args& args) {
  pp::msgs::SyntheticSizes sizes;
  sizes.views = static_cast<uint16_t>(args.get_int("views", 4));
  sizes.grid_h = sizes.grid_w = static_cast<uint16_t>(args.get_int("grid", 16));
  sizes.token_dim = static_cast<uint16_t>(args.get_int("dim", 512));
  sizes.cls_and_pooled = false;
  pp::msgs::Synthetic synth("peer", "cell0", sizes);
  // A 16-deep history on both sides: the transport is what is tested; with
  // the profile's keep-last 1 a reader descheduled for one period would
  // (by design) only see the newest sample.
  pp::dds::QosSpec q = pp::dds::profile("features");
  q.depth = 16;
  pp::dds::Writer<pp_msg_PatchFeatures> w(p, q);
  if (!w.wait_for_readers(1, kMatchTimeout)) return 3;
  const double rate = args.get_double("rate", 30);
  const int n = static_cast<int>(args.get_double("duration-s", 10) * rate);
  const int64_t period = static_cast<int64_t>(1e9 / rate);
  int64_t next = pp::mono_ns();
  for (int i = 1; i <= n; ++i) {
    auto st = w.write(synth.patch_features(static_cast<uint64_t>(i)));
    if (st != pp::dds::Status::kOk) {
      std::fprintf(stderr, "peer: write %d: %s\n", i, pp::dds::to_string(st));
      return 4;
    }
    next += period;
    sleep_until(next);
  }
  usleep(static_cast<useconds_t>(args.get_double("linger-s", 2.0) * 1e6));
  return 0;
}

int liveliness(pp::dds::Participant& p, const pp::Args& args) {
  pp::dds::QosSpec qos = pp::dds::profile("chunks");
  qos.lease_ns = args.get_int("lease-ms", 500) * pp::kNsPerMs;
  pp::dds::Writer<pp_msg_ActionChunk> w(p, qos);
  if (!w.wait_for_readers(1, kMatchTimeout)) return 3;
  pp::msgs::Synthetic synth("peer", "cell0");
  if (w.write(synth.action_chunk(1)) != pp::dds::Status::kOk) return 4;
  std::printf("ready\n");
  std::fflush(stdout);
  for (;;) pause();  // until killed
}

int stall(pp::dds::Participant& p, const pp::Args& args) {
  pp::dds::Writer<pp_msg_ActionChunk> w(p);
  if (!w.wait_for_readers(1, kMatchTimeout)) return 3;
  pp::msgs::Synthetic synth("peer", "cell0");
  const int64_t period = args.get_int("period-ms", 20) * pp::kNsPerMs;
  const int n = static_cast<int>(args.get_int("samples", 25));
  for (int i = 1; i <= n; ++i) {
    if (w.write(synth.action_chunk(static_cast<uint64_t>(i))) != pp::dds::Status::kOk) return 4;
    usleep(static_cast<useconds_t>(period / 1000));
  }
  for (;;) pause();
}

int chunks(pp::dds::Participant& p, const pp::Args& args) {
  // Offers what a bridge requests by default (deadline 500 ms, lease 1 s).
  pp::dds::QosSpec q = pp::dds::profile("chunks");
  q.deadline_ns = 200 * pp::kNsPerMs;
  q.lease_ns = 500 * pp::kNsPerMs;
  pp::dds::Writer<pp_msg_ActionChunk> w(p, q);
  if (!w.wait_for_readers(1, 5 * pp::kNsPerS)) {
    std::printf("no reader\n");
    return 3;
  }
  usleep(200'000);
  const double ready[7] = {0.0, -0.785398, 0.0, -2.356194, 0.0, 1.570796, 0.785398};
  std::vector<float> a;
  for (int k = 0; k < 10; ++k) {
    for (double qj : ready) a.push_back(static_cast<float>(qj));
    a.push_back(0.04f);
  }
  const int n = static_cast<int>(args.get_int("count", 10));
  const std::string source = args.get("source", "peer");
  for (int i = 1; i <= n; ++i) {
    const int64_t now = pp::wall_ns();
    pp_msg_ActionChunk c{};
    pp::msgs::set_header(c.header, source, static_cast<uint64_t>(i), now);
    pp::msgs::set_string(c.cell_id, args.get("cell", "cell0"));
    pp::msgs::set_string(c.policy_id, "peer");
    c.epoch = 1;
    c.source_capture_ns = c.t0_ns = now;
    c.dt_ns = 50 * pp::kNsPerMs;
    c.horizon = 10;
    c.action_dim = 8;
    c.action_space = pp_msg_ACTION_SPACE_JOINT_POSITION;
    pp::msgs::borrow(c.payload, a.data(), a.size());
    if (w.write(c) != pp::dds::Status::kOk) return 4;
    usleep(static_cast<useconds_t>(args.get_int("interval-ms", 100) * 1000));
  }
  std::printf("wrote %d\n", n);
  usleep(500'000);
  return 0;
}

int read_features(pp::dds::Participant& p, const pp::Args& args) {
  pp::dds::Reader<pp_msg_PatchFeatures> r(p);
  pp::dds::WaitSet ws(p);
  size_t n = 0;
  uint64_t first = 0, last = 0;  // header.seq span (one publisher): the samples sent while this reader listened
  ws.on_data(r, [&] {
    r.take_each([&](const pp_msg_PatchFeatures& s, const dds_sample_info_t&) {
      if (n++ == 0) first = s.header.seq;
      last = s.header.seq;
    });
  });
  const int64_t end = pp::mono_ns() + static_cast<int64_t>(args.get_double("duration-s", 3) * 1e9);
  while (pp::mono_ns() < end) ws.dispatch(100 * pp::kNsPerMs);
  std::printf("received %zu of seq %llu..%llu\n", n, static_cast<unsigned long long>(first),
              static_cast<unsigned long long>(last));
  return 0;
}

int wrong_type(pp::dds::Participant& p, const pp::Args& args) {
  pp::dds::EndpointOptions o;
  o.topic = pp::msgs::kPatchFeaturesTopic;  // our topic name, another type
  pp::dds::Writer<pp_msg_RobotState> w(p, pp::dds::profile("features"), o);
  pp::msgs::Synthetic synth("peer", "cell0");
  const int64_t end = pp::mono_ns() + static_cast<int64_t>(args.get_double("duration-s", 30) * 1e9);
  for (uint64_t seq = 1; pp::mono_ns() < end; ++seq) {
    w.write(synth.robot_state(seq));
    usleep(20000);
  }
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  try {
    pp::Args args(argc, argv,
                  {"domain", "partition", "cyclone", "topic-names", "count", "interval-ms", "linger-s", "views", "grid", "dim", "rate",
                   "duration-s", "lease-ms", "period-ms", "samples", "cell", "source"},
                  {});
    if (args.positional().size() != 1) {
      std::fprintf(stderr, "usage: pp_test_peer MODE [flags]\n");
      return 2;
    }
    const std::string mode = args.positional()[0];
    pp::dds::Participant p(pp::tools::dds_options(args, "test-peer-" + mode));
    if (mode == "publish-all") return publish_all(p, args);
    if (mode == "publish-loop") return publish_loop(p, args);
    if (mode == "features-stream") return features_stream(p, args);
    if (mode == "liveliness") return liveliness(p, args);
    if (mode == "stall") return stall(p, args);
    if (mode == "wrong-type") return wrong_type(p, args);
    if (mode == "chunks") return chunks(p, args);
    if (mode == "read-features") return read_features(p, args);
    std::fprintf(stderr, "pp_test_peer: unknown mode '%s'\n", mode.c_str());
    return 2;
  } catch (const pp::Error& e) {
    std::fprintf(stderr, "pp_test_peer: %s\n", e.what());
    return 2;
  }
}
