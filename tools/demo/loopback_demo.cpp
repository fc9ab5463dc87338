// The loopback demo (the README's first command, until the services land):
// a publisher process sends every topic of the system at realistic rates and
// sizes; this process receives them over DDS on loopback, checks each sample
// and prints rates, sizes, one-way latencies (receive - header.publish_ns,
// same host clock) and losses.
//
//   pp_loopback_demo [--duration-s 10] [--domain N] [--partition P] [--cyclone FILE]
//
// Exit code 0 when every topic arrived, with no malformed sample.

#include <time.h>

#include <cstdio>
#include <functional>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "../common/dds_flags.hpp"
#include "../common/shutdown.hpp"
#include "pp/dds/waitset.hpp"
#include "pp/log/log.hpp"
#include "pp/msgs/synthetic.hpp"
#include "pp/msgs/types.hpp"
#include "pp/util/args.hpp"
#include "pp/util/process.hpp"
#include "pp/util/stats.hpp"
#include "pp/util/time.hpp"

namespace {

pp::tools::Shutdown g_shutdown;

// ---------------------------------------------------------------- publisher

struct Stream {
  std::string name;
  int64_t period_ns;
  std::function<pp::dds::Status(uint64_t seq)> publish;
  int64_t next_ns = 0;
  uint64_t seq = 0;
  uint64_t refused = 0;
};

template <class T>
Stream make_stream(pp::dds::Participant& p, const std::string& name, double hz, const std::string& source,
                   const std::string& key, std::vector<std::shared_ptr<void>>& keep,
                   const pp::msgs::SyntheticSizes& sizes = {}) {
  auto writer = std::make_shared<pp::dds::Writer<T>>(p);
  auto synth = std::make_shared<pp::msgs::Synthetic>(source, key, sizes);
  keep.push_back(writer);
  keep.push_back(synth);
  writer->wait_for_readers(1, 10 * pp::kNsPerS);
  return Stream{name, static_cast<int64_t>(1e9 / hz),
                [w = writer.get(), s = synth.get()](uint64_t seq) { return w->write(s->make<T>(seq)); }};
}

int run_publisher(const pp::dds::ParticipantOptions& opts, double duration_s) {
  pp::dds::Participant p(opts);
  std::vector<std::shared_ptr<void>> keep;
  const std::string src = "demo-publisher";
  std::vector<Stream> streams;
  streams.push_back(make_stream<pp_msg_CameraFrame>(p, "frames cam0", 30, src, "cam0", keep));
  streams.push_back(make_stream<pp_msg_CameraFrame>(p, "frames cam1", 30, src, "cam1", keep));
  streams.push_back(make_stream<pp_msg_PatchFeatures>(p, "features", 30, src, "cell0", keep));
  streams.push_back(make_stream<pp_msg_RobotState>(p, "robot_state", 100, src, "cell0", keep));
  streams.push_back(make_stream<pp_msg_ActionChunk>(p, "chunks", 10, src, "cell0", keep));
  streams.push_back(make_stream<pp_msg_Goal>(p, "goal", 2, src, "cell0", keep));
  streams.push_back(make_stream<pp_msg_EmergencyStop>(p, "estop", 2, src, "cell0", keep));
  streams.push_back(make_stream<pp_msg_EncoderCommand>(p, "encoder_cmd", 2, src, "camera_encoder", keep));
  streams.push_back(make_stream<pp_msg_EncoderStatus>(p, "encoder_status", 2, src, "camera_encoder", keep));
  streams.push_back(make_stream<pp_msg_ServiceStatus>(p, "service_status", 2, src, "demo-publisher", keep));

  const int64_t start = pp::mono_ns();
  const int64_t end = start + static_cast<int64_t>(duration_s * 1e9);
  // Spread the streams' phases so that not every topic is written at the same
  // instant (as independent sources would not be).
  for (size_t i = 0; i < streams.size(); ++i) {
    streams[i].next_ns = start + streams[i].period_ns * static_cast<int64_t>(i) / static_cast<int64_t>(streams.size());
  }
  while (!g_shutdown.requested()) {
    // The publisher is the rate source: sleep until the next sample is due
    // (absolute deadlines, so the rates do not drift).
    int64_t due = end;
    for (auto& s : streams) due = std::min(due, s.next_ns);
    if (due >= end) break;
    timespec ts{static_cast<time_t>(due / pp::kNsPerS), static_cast<long>(due % pp::kNsPerS)};
    clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, nullptr);
    const int64_t now = pp::mono_ns();
    for (auto& s : streams) {
      if (s.next_ns > now) continue;
      if (s.publish(++s.seq) != pp::dds::Status::kOk) ++s.refused;
      s.next_ns += s.period_ns;
    }
  }
  int rc = 0;
  for (const auto& s : streams) {
    if (s.refused) {
      spdlog::error("{}: {} of {} writes failed", s.name, s.refused, s.seq);
      rc = 1;
    }
  }
  return rc;
}

// --------------------------------------------------------------- subscriber

struct TopicStats {
  std::string topic;
  pp::RateMeter window, total;
  pp::LatencyWindow latency{65536};
  std::map<std::string, uint64_t> last_seq;  // per key
  uint64_t lost = 0;
  int64_t last_ns = 0;  // monotonic time of the last sample
  std::function<const pp::dds::EndpointCounters&()> counters;
};

template <class T>
void subscribe(pp::dds::Participant& p, pp::dds::WaitSet& ws, std::vector<std::shared_ptr<void>>& keep,
               std::vector<std::unique_ptr<TopicStats>>& all, const char* (*key)(const T&)) {
  auto reader = std::make_shared<pp::dds::Reader<T>>(p);
  keep.push_back(reader);
  auto st = std::make_unique<TopicStats>();
  st->topic = reader->topic();
  TopicStats* s = st.get();
  st->counters = [r = reader.get()]() -> const pp::dds::EndpointCounters& { return r->counters(); };
  ws.on_data(*reader, [r = reader.get(), s, key] {
    r->take_each([&](const T& sample, const dds_sample_info_t&) {
      const int64_t now_wall = pp::wall_ns();
      const int64_t now = pp::mono_ns();
      s->latency.record(now_wall - sample.header.publish_ns);
      const size_t bytes = pp::dds::TopicTraits<T>::size_bytes(sample);
      s->window.tick(now, bytes);
      s->total.tick(now, bytes);
      s->last_ns = now;
      uint64_t& last = s->last_seq[key(sample)];
      if (last != 0 && sample.header.seq > last + 1) s->lost += sample.header.seq - last - 1;
      last = sample.header.seq;
    });
  });
  all.push_back(std::move(st));
}

int run_subscriber(const pp::dds::ParticipantOptions& opts, double duration_s, const std::vector<std::string>& argv) {
  pp::dds::Participant p(opts);
  pp::dds::WaitSet ws(p);
  pp::dds::GuardCondition guard(p);
  pp::tools::Shutdown::Attach attach(g_shutdown, guard);
  ws.on_guard(guard, [&] { guard.reset(); });
  std::vector<std::shared_ptr<void>> keep;
  std::vector<std::unique_ptr<TopicStats>> stats;
  subscribe<pp_msg_CameraFrame>(p, ws, keep, stats, [](const pp_msg_CameraFrame& s) -> const char* { return s.camera_id; });
  subscribe<pp_msg_PatchFeatures>(p, ws, keep, stats, [](const pp_msg_PatchFeatures& s) -> const char* { return s.cell_id; });
  subscribe<pp_msg_RobotState>(p, ws, keep, stats, [](const pp_msg_RobotState& s) -> const char* { return s.cell_id; });
  subscribe<pp_msg_ActionChunk>(p, ws, keep, stats, [](const pp_msg_ActionChunk& s) -> const char* { return s.cell_id; });
  subscribe<pp_msg_Goal>(p, ws, keep, stats, [](const pp_msg_Goal& s) -> const char* { return s.cell_id; });
  subscribe<pp_msg_EmergencyStop>(p, ws, keep, stats, [](const pp_msg_EmergencyStop& s) -> const char* { return s.cell_id; });
  subscribe<pp_msg_EncoderCommand>(p, ws, keep, stats, [](const pp_msg_EncoderCommand& s) -> const char* { return s.target_service_id; });
  subscribe<pp_msg_EncoderStatus>(p, ws, keep, stats, [](const pp_msg_EncoderStatus& s) -> const char* { return s.service_id; });
  subscribe<pp_msg_ServiceStatus>(p, ws, keep, stats, [](const pp_msg_ServiceStatus& s) -> const char* { return s.service_id; });

  std::printf("loopback demo: domain %u, partition '%s', %.0f s; publisher is a separate process\n", opts.domain_id,
              opts.partition.c_str(), duration_s);
  pp::ChildProcess publisher(argv);
  const int64_t start = pp::mono_ns();
  int64_t next_line = start + pp::kNsPerS;
  int64_t drain_until = -1;
  while (!g_shutdown.requested()) {
    const int64_t now = pp::mono_ns();
    if (drain_until < 0 && !publisher.running()) drain_until = now + 300 * pp::kNsPerMs;
    if (drain_until >= 0 && now >= drain_until) break;
    if (now >= next_line) {
      std::string line;
      for (auto& s : stats) {
        auto r = s->window.take(now);
        char buf[64];
        std::snprintf(buf, sizeof(buf), " %s %.0fHz", s->topic.c_str() + 3, r.hz);
        line += buf;
      }
      std::printf("t=%2.0fs%s\n", static_cast<double>(now - start) / 1e9, line.c_str());
      std::fflush(stdout);
      next_line += pp::kNsPerS;
    }
    int64_t wake = next_line;
    if (drain_until >= 0) wake = std::min(wake, drain_until);
    ws.dispatch(std::max<int64_t>(0, std::min(wake - now, 50 * pp::kNsPerMs)));
  }
  publisher.wait_for(5000);

  std::printf("\n%-20s %8s %9s %10s %10s %10s %10s %7s %9s\n", "topic", "samples", "rate Hz", "KB/sample", "MB/s",
              "lat p50 us", "lat p99 us", "lost", "malformed");
  bool ok = publisher.exit_code() == 0;
  for (auto& s : stats) {
    auto lat = s->latency.summarize();
    const uint64_t n = s->total.total();
    // Rates over first-to-last sample, so discovery time does not count.
    auto r = s->total.take(s->last_ns);
    const auto& c = s->counters();
    const uint64_t malformed = c.invalid.load() + c.too_large.load();
    std::printf("%-20s %8llu %9.1f %10.1f %10.2f %10.1f %10.1f %7llu %9llu\n", s->topic.c_str(),
                static_cast<unsigned long long>(n), r.hz, r.hz > 0 ? r.bytes_per_s / r.hz / 1024.0 : 0.0, r.bytes_per_s / 1e6,
                static_cast<double>(lat.p50_ns) / 1e3, static_cast<double>(lat.p99_ns) / 1e3,
                static_cast<unsigned long long>(s->lost), static_cast<unsigned long long>(malformed));
    if (n == 0 || malformed != 0) ok = false;
  }
  std::printf("\n%s (publisher exit code %d)\n", ok ? "OK: every topic arrived, no malformed sample" : "FAILED",
              publisher.exit_code());
  return ok ? 0 : 1;
}

}  // namespace

int main(int argc, char** argv) {
  try {
    pp::Args args(argc, argv, {"domain", "partition", "cyclone", "duration-s", "role"}, {"help"});
    if (args.has("help")) {
      std::printf("usage: pp_loopback_demo [--duration-s S]\n%s", pp::tools::kDdsFlagsHelp);
      return 0;
    }
    pp::log::init(args.get("role", "demo"));
    pp::ShutdownSignal signals([](int) { g_shutdown.request(); });
    const double duration = args.get_double("duration-s", 10.0);
    if (duration <= 0 || duration > 86400) throw pp::ConfigError("flag --duration-s: expected 0 < S <= 86400");
    auto opts = pp::tools::dds_options(args, "loopback-demo");
    if (!args.has("partition")) opts.partition = "demo-" + std::to_string(getpid());
    if (args.get("role") == "publisher") return run_publisher(opts, duration);
    if (args.has("role")) throw pp::ConfigError("flag --role: expected 'publisher', got '" + args.get("role") + "'");
    std::vector<std::string> child = {pp::self_executable(),  "--role",      "publisher",
                                      "--duration-s",         std::to_string(duration),
                                      "--domain",             std::to_string(opts.domain_id),
                                      "--partition",          opts.partition};
    if (!opts.cyclone_config.empty()) {
      child.push_back("--cyclone");
      child.push_back(opts.cyclone_config);
    }
    return run_subscriber(opts, duration, child);
  } catch (const pp::Error& e) {
    std::fprintf(stderr, "pp_loopback_demo: %s\n", e.what());
    return 2;
  }
}
