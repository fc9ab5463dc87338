// pp_dds_bench: PatchFeatures over our DDS layer between two processes.
//
//   pp_dds_bench latency    --size BYTES [--duration-s 10] [--no-checks]
//       ping-pong: send a sample, the pong process echoes it, measure the
//       round trip; prints one line per second with one-way latency taken as
//       half the round trip (what ddsperf reports) and the round trip itself:
//       "latency size S one-way 50% Xus 90% Yus 99% Zus rtt 50% Xus cnt N"
//   pp_dds_bench throughput --size BYTES [--duration-s 10] [--no-checks]
//       the publisher writes as fast as the reliable writer lets it; the
//       subscriber prints one line per second:
//       "throughput size S samples/s R MB/s M lost L"
//
// BYTES is the features payload: 393216 (1 view, 16x16x384 f32: DINOv2
// ViT-S/14 at 224), 786432 (2 views), 2097152 (4 views x 16x16x512). The
// QoS is the features profile (reliable, keep-last 1), as in production;
// the same as ddsperf's ping/pong. tools/bench-dds.sh runs this next to
// ddsperf on the same sizes and Cyclone config.

#include <signal.h>
#include <time.h>
#include <unistd.h>

#include <algorithm>
#include <cstdio>
#include <string>

#include "../common/dds_flags.hpp"
#include "pp/dds/waitset.hpp"
#include "pp/msgs/synthetic.hpp"
#include "pp/msgs/types.hpp"
#include "pp/util/args.hpp"
#include "pp/util/process.hpp"
#include "pp/util/stats.hpp"
#include "pp/util/time.hpp"

namespace {

constexpr const char* kPing = "pp/bench/ping";
constexpr const char* kPong = "pp/bench/pong";
constexpr const char* kData = "pp/bench/data";

std::atomic<bool> g_stop{false};

pp::msgs::SyntheticSizes sizes_for(long long bytes) {
  pp::msgs::SyntheticSizes s;
  s.cls_and_pooled = false;
  s.grid_h = s.grid_w = 16;
  if (bytes % (16 * 16 * 512 * 4) == 0 && bytes >= 4 * 16 * 16 * 512 * 4) {
    s.token_dim = 512;
    s.views = static_cast<uint16_t>(bytes / (16 * 16 * 512 * 4));
  } else if (bytes % (16 * 16 * 384 * 4) == 0) {
    s.token_dim = 384;
    s.views = static_cast<uint16_t>(bytes / (16 * 16 * 384 * 4));
  } else {
    throw pp::ConfigError("--size: expected a multiple of 393216 (16x16x384 f32 views), got " + std::to_string(bytes));
  }
  if (s.views < 1 || s.views > 8) throw pp::ConfigError("--size: 1..8 views, got " + std::to_string(s.views));
  return s;
}

pp::dds::EndpointOptions endpoint(const char* topic, bool checks) {
  pp::dds::EndpointOptions o;
  o.topic = topic;
  o.check_samples = checks;
  return o;
}

// Echoes every ping back on the pong topic.
int run_pong(pp::dds::Participant& p, bool checks) {
  pp::dds::Reader<pp_msg_PatchFeatures> in(p, endpoint(kPing, checks));
  pp::dds::Writer<pp_msg_PatchFeatures> out(p, endpoint(kPong, checks));
  pp::dds::WaitSet ws(p);
  ws.on_data(in, [&] { in.take_each([&](const pp_msg_PatchFeatures& s, const dds_sample_info_t&) { out.write(s); }); });
  while (!g_stop) ws.dispatch(200 * pp::kNsPerMs);
  return 0;
}

int run_ping(pp::dds::Participant& p, long long size, double duration_s, bool checks) {
  pp::dds::Writer<pp_msg_PatchFeatures> out(p, endpoint(kPing, checks));
  pp::dds::Reader<pp_msg_PatchFeatures> in(p, endpoint(kPong, checks));
  if (!out.wait_for_readers(1, 20 * pp::kNsPerS)) {
    std::fprintf(stderr, "pp_dds_bench: pong did not appear\n");
    return 1;
  }
  pp::dds::WaitSet ws(p);
  pp::msgs::Synthetic synth("bench", "cell0", sizes_for(size));
  pp_msg_PatchFeatures sample = synth.patch_features(1);
  uint64_t seq = 0, echoed = 0;
  int64_t sent_at = 0;
  pp::LatencyWindow window(1 << 16);
  ws.on_data(in, [&] {
    in.take_each([&](const pp_msg_PatchFeatures& s, const dds_sample_info_t&) {
      if (s.header.seq == seq) {
        window.record(pp::mono_ns() - sent_at);
        echoed = seq;
      }
    });
  });
  const int64_t start = pp::mono_ns();
  const int64_t end = start + static_cast<int64_t>(duration_s * 1e9);
  int64_t next_report = start + pp::kNsPerS;
  uint64_t timeouts = 0;
  while (!g_stop && pp::mono_ns() < end) {
    sample.header.seq = ++seq;
    sent_at = pp::mono_ns();
    sample.header.publish_ns = pp::wall_ns();
    out.write(sample);
    const int64_t give_up = sent_at + pp::kNsPerS;
    while (echoed != seq && pp::mono_ns() < give_up) ws.dispatch(give_up - pp::mono_ns());
    if (echoed != seq) ++timeouts;
    if (pp::mono_ns() >= next_report) {
      auto s = window.summarize();
      std::printf("latency size %lld one-way 50%% %.1fus 90%% %.1fus 99%% %.1fus rtt 50%% %.1fus cnt %llu\n", size,
                  static_cast<double>(s.p50_ns) / 2e3, static_cast<double>(s.p90_ns) / 2e3,
                  static_cast<double>(s.p99_ns) / 2e3, static_cast<double>(s.p50_ns) / 1e3,
                  static_cast<unsigned long long>(s.count));
      std::fflush(stdout);
      window.clear();
      next_report += pp::kNsPerS;
    }
  }
  if (timeouts) std::fprintf(stderr, "pp_dds_bench: %llu pings unanswered within 1 s\n", static_cast<unsigned long long>(timeouts));
  return timeouts ? 1 : 0;
}

int run_sub(pp::dds::Participant& p, long long size, bool checks) {
  pp::dds::Reader<pp_msg_PatchFeatures> in(p, endpoint(kData, checks));
  pp::dds::WaitSet ws(p);
  pp::RateMeter rate;
  uint64_t last = 0, lost = 0;
  ws.on_data(in, [&] {
    in.take_each([&](const pp_msg_PatchFeatures& s, const dds_sample_info_t&) {
      rate.tick(pp::mono_ns(), s.payload._length);
      if (last && s.header.seq > last + 1) lost += s.header.seq - last - 1;
      last = s.header.seq;
    });
  });
  int64_t next_report = pp::mono_ns() + pp::kNsPerS;
  while (!g_stop) {
    ws.dispatch(std::max<int64_t>(0, next_report - pp::mono_ns()));
    if (pp::mono_ns() >= next_report) {
      auto r = rate.take(pp::mono_ns());
      if (r.events) {
        std::printf("throughput size %lld samples/s %.1f MB/s %.1f lost %llu\n", size, r.hz, r.bytes_per_s / 1e6,
                    static_cast<unsigned long long>(lost));
        std::fflush(stdout);
      }
      lost = 0;
      next_report += pp::kNsPerS;
    }
  }
  return 0;
}

int run_pub(pp::dds::Participant& p, long long size, double duration_s, bool checks) {
  pp::dds::Writer<pp_msg_PatchFeatures> out(p, endpoint(kData, checks));
  if (!out.wait_for_readers(1, 20 * pp::kNsPerS)) return 1;
  pp::msgs::Synthetic synth("bench", "cell0", sizes_for(size));
  pp_msg_PatchFeatures sample = synth.patch_features(1);
  const int64_t end = pp::mono_ns() + static_cast<int64_t>(duration_s * 1e9);
  for (uint64_t seq = 1; !g_stop && pp::mono_ns() < end; ++seq) {
    sample.header.seq = seq;
    sample.header.publish_ns = pp::wall_ns();
    out.write(sample);
  }
  // Let the subscriber print its last full window.
  usleep(1'500'000);
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  try {
    pp::Args args(argc, argv, {"domain", "partition", "cyclone", "size", "duration-s", "role"}, {"no-checks", "help"});
    if (args.has("help") || args.positional().size() != 1) {
      std::printf("usage: pp_dds_bench latency|throughput --size BYTES [--duration-s S] [--no-checks]\n%s",
                  pp::tools::kDdsFlagsHelp);
      return args.has("help") ? 0 : 2;
    }
    pp::ShutdownSignal signals([](int) { g_stop = true; });
    const std::string mode = args.positional()[0];
    const long long size = args.get_int("size", 393216);
    sizes_for(size);  // validate before starting anything
    const double duration = args.get_double("duration-s", 10);
    const bool checks = !args.has("no-checks");
    auto opts = pp::tools::dds_options(args, "dds-bench");
    if (!args.has("partition")) opts.partition = "bench-" + std::to_string(getpid());
    const std::string role = args.get("role");
    if (!role.empty()) {
      pp::dds::Participant p(opts);
      if (role == "pong") return run_pong(p, checks);
      if (role == "sub") return run_sub(p, size, checks);
      throw pp::ConfigError("--role: expected pong or sub, got '" + role + "'");
    }
    if (mode != "latency" && mode != "throughput") throw pp::ConfigError("mode: expected latency or throughput, got '" + mode + "'");
    std::vector<std::string> child = {pp::self_executable(), mode, "--role", mode == "latency" ? "pong" : "sub",
                                      "--size", std::to_string(size), "--domain", std::to_string(opts.domain_id),
                                      "--partition", opts.partition};
    if (!opts.cyclone_config.empty()) {
      child.push_back("--cyclone");
      child.push_back(opts.cyclone_config);
    }
    if (!checks) child.push_back("--no-checks");
    pp::ChildProcess peer(child);
    int rc;
    {
      pp::dds::Participant p(opts);
      rc = mode == "latency" ? run_ping(p, size, duration, checks) : run_pub(p, size, duration, checks);
    }
    peer.signal(SIGTERM);
    peer.wait_for(5000);
    return rc;
  } catch (const pp::Error& e) {
    std::fprintf(stderr, "pp_dds_bench: %s\n", e.what());
    return 2;
  }
}
