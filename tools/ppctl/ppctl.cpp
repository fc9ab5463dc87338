// ppctl: look at a running Patch Policy system through DDS.
//
//   ppctl list                 participants, topics, types and endpoints (built-in topics)
//   ppctl echo TOPIC           one decoded line per sample
//   ppctl hz TOPIC             rate, sample size and age per window
//   ppctl encoder swap --target SERVICE --model DIR   hot-swap a camera-encoder's model
//   ppctl encoder cancel|report --target SERVICE
//   ppctl clock [--window-s 5] [--max-offset-ms 5]   clock offset of every publishing host
//   ppctl top                  live view: every service and cell, refreshed each second (q quits)
//   ppctl latency --seconds N --out DIR   per-stage latency report: JSON, CSV, PNG histograms and timeline
//
// Exit codes: 0 ok, 1 nothing received before --timeout, 2 bad usage.

#include <algorithm>
#include <cmath>
#include <atomic>
#include <cstdio>
#include <map>
#include <set>
#include <string>

#include "../common/dds_flags.hpp"
#include "../common/shutdown.hpp"
#include "top.hpp"
#include "pp/dds/discovery.hpp"
#include "pp/dds/endpoint.hpp"
#include "pp/dds/waitset.hpp"
#include "pp/msgs/names.hpp"
#include "pp/msgs/registry.hpp"
#include "pp/msgs/sample.hpp"
#include "pp/msgs/types.hpp"
#include "pp/util/args.hpp"
#include "pp/util/process.hpp"
#include "pp/util/stats.hpp"
#include "pp/util/time.hpp"

namespace {

const char* kUsage =
    "usage: ppctl [flags] list | echo TOPIC | hz TOPIC | encoder swap|cancel|report --target SERVICE [--model DIR]\n"
    "             | clock | top | latency --out DIR\n"
    "\n"
    "  list              participants, topics, types and endpoints on the domain\n"
    "  echo TOPIC        print a one-line summary of each sample\n"
    "  hz TOPIC          print rate, sample size and age (now - header.publish_ns) per window\n"
    "  encoder swap      make camera-encoder SERVICE load the HF model folder DIR (a path on its\n"
    "                    host) in the background and switch to it; waits for the outcome\n"
    "                    (--timeout-s, default 120) and prints it; exit 0 switched, 1 failed\n"
    "  encoder cancel    abandon a pending swap; encoder report: print the encoder's status\n"
    "  clock             per publisher: receive time - publish stamp of its samples (ServiceStatus,\n"
    "                    RobotState, ActionChunk, PatchFeatures) over --window-s; the minimum is\n"
    "                    its clock's offset from this host plus the fastest one-way delivery.\n"
    "                    Exit 1 if any |minimum| exceeds --max-offset-ms (default 5)\n"
    "  top               live view, redrawn every --period-s (1): per service its state, rates,\n"
    "                    latency percentiles, counters and status age; per cell the robot mode,\n"
    "                    encoder and policy ids and the stage latencies from capture to executing\n"
    "                    (recent 256 samples). q or Ctrl-C quits; works over SSH (plain ANSI)\n"
    "  latency           watch --seconds (10), then write DIR/latency.json (per cell and stage:\n"
    "                    count, p50/p90/p99/max/mean ms), DIR/timeline.csv and, with\n"
    "                    python3-matplotlib, DIR/latency_hist.png and DIR/latency_timeline.png\n"
    "                    (tools/plot_latency.py; --no-plot skips them)\n"
    "  --f16             encoder swap: publish f16 features from the new model\n"
    "\n"
    "TOPIC is a topic name (pp/patch_features) or a type name (PatchFeatures).\n"
    "\n"
    "flags:\n"
    "  --wait-ms MS      list: stop when nothing new was discovered for MS (default 1000)\n"
    "  --count N         echo: stop after N samples; hz: after N windows; top: after N screens\n"
    "                    (default: until Ctrl-C)\n"
    "  --timeout-s S     stop after S seconds; exit 1 if nothing arrived (default: none)\n"
    "  --window-s S      hz: window length (default 1)\n";

// Set from the signal thread (SIGINT/SIGTERM) or when --count is reached.
pp::tools::Shutdown g_shutdown;

int cmd_list(pp::dds::Participant& participant, const pp::Args& args) {
  pp::dds::Discovery discovery(participant);
  const int64_t quiet = args.get_int("wait-ms", 1000) * pp::kNsPerMs;
  auto snap = discovery.collect(quiet, std::max<int64_t>(quiet * 5, 5 * pp::kNsPerS));

  const std::string own = pp::dds::guid_to_string([&] {
    dds_guid_t g{};
    dds_get_guid(participant.handle(), &g);
    return g;
  }());

  std::printf("participants (%zu):\n", snap.participants.size());
  for (const auto& p : snap.participants) {
    std::printf("  %s  %s%s\n", p.guid.c_str(), p.user_data.empty() ? "(no user data)" : p.user_data.c_str(),
                p.guid == own ? "  [this ppctl]" : "");
  }

  struct TopicRow {
    std::set<std::string> types;
    int writers = 0, readers = 0;
    std::set<std::string> qos, partitions;
  };
  std::map<std::string, TopicRow> rows;
  for (const auto& e : snap.endpoints) {
    if (e.participant_guid == own) continue;
    auto& r = rows[e.topic];
    r.types.insert(e.type);
    (e.is_writer ? r.writers : r.readers)++;
    r.qos.insert(std::string(e.is_writer ? "W:" : "R:") + e.qos);
    r.partitions.insert(e.partitions.empty() ? "(default)" : e.partitions);
  }
  std::printf("topics (%zu):\n", rows.size());
  for (const auto& [topic, r] : rows) {
    std::string types, qos, parts;
    for (const auto& t : r.types) types += (types.empty() ? "" : " | ") + t;
    for (const auto& q : r.qos) qos += (qos.empty() ? "" : " ") + q;
    for (const auto& p : r.partitions) parts += (parts.empty() ? "" : ",") + p;
    std::printf("  %-22s %-26s writers=%d readers=%d partitions=%s qos=%s\n", topic.c_str(), types.c_str(), r.writers,
                r.readers, parts.c_str(), qos.c_str());
  }
  auto conflicts = pp::msgs::type_conflicts(snap);
  for (const auto& c : conflicts) std::printf("TYPE MISMATCH: %s\n", c.c_str());
  std::printf("endpoints (%zu):\n", snap.endpoints.size());
  for (const auto& e : snap.endpoints) {
    if (e.participant_guid == own) continue;
    std::printf("  %s %s %s %s participant=%s\n", e.is_writer ? "writer" : "reader", e.guid.c_str(), e.topic.c_str(),
                e.type.c_str(), e.participant_guid.c_str());
  }
  return 0;
}

// Runs `on_sample(sample, bytes)` for each sample of `info`'s topic; every
// `window_ns` calls on_window(). Returns the number of samples.
template <class OnSample, class OnWindow>
uint64_t receive(pp::dds::Participant& participant, const pp::msgs::TopicInfo& info, int64_t timeout_ns,
                 int64_t window_ns, OnSample&& on_sample, OnWindow&& on_window) {
  pp::dds::QosSpec qos = pp::dds::profile(info.profile);
  pp::dds::UntypedReader reader(participant, info.descriptor, info.topic, qos);
  pp::dds::GuardCondition guard(participant);
  pp::tools::Shutdown::Attach attach(g_shutdown, guard);
  pp::dds::WaitSet ws(participant);
  uint64_t received = 0;
  ws.on_data(reader, [&] {
    for (;;) {
      const int n = reader.take();
      for (int i = 0; i < n; ++i) {
        if (!reader.info(i).valid_data || g_shutdown.requested()) continue;
        ++received;
        on_sample(reader.sample(i), info.size_bytes(reader.sample(i)));
      }
      if (n < reader.batch()) break;
    }
  });
  ws.on_guard(guard, [] {});
  const int64_t start = pp::mono_ns();
  int64_t next_window = start + window_ns;
  while (!g_shutdown.requested()) {
    int64_t now = pp::mono_ns();
    if (timeout_ns > 0 && now - start >= timeout_ns) break;
    if (now >= next_window) {
      if (!on_window()) break;
      next_window += window_ns;
    }
    int64_t wait = next_window - now;
    if (timeout_ns > 0) wait = std::min(wait, start + timeout_ns - now);
    ws.dispatch(std::max<int64_t>(wait, 0));
  }
  return received;
}

int cmd_echo(pp::dds::Participant& participant, const pp::msgs::TopicInfo& info, const pp::Args& args) {
  const long long count = args.get_int("count", 0);
  long long seen = 0;
  uint64_t n = receive(
      participant, info, static_cast<int64_t>(args.get_double("timeout-s", 0) * 1e9), pp::kNsPerS,
      [&](const void* sample, size_t bytes) {
        const char* problem = info.check(sample);
        const auto& h = pp::msgs::header(sample);
        double age_ms = static_cast<double>(pp::wall_ns() - h.publish_ns) / 1e6;
        std::printf("%s %s  [%zu B, age %.2f ms]%s%s\n", info.topic, info.summary(sample).c_str(), bytes, age_ms,
                    problem ? "  MALFORMED: " : "", problem ? problem : "");
        std::fflush(stdout);
        if (count > 0 && ++seen >= count) g_shutdown.set();
      },
      [] { return true; });
  return n > 0 ? 0 : 1;
}

int cmd_hz(pp::dds::Participant& participant, const pp::msgs::TopicInfo& info, const pp::Args& args) {
  const long long count = args.get_int("count", 0);
  const double window_s = args.get_double("window-s", 1.0);
  if (window_s <= 0) throw pp::ConfigError("flag --window-s: expected > 0, got " + std::to_string(window_s));
  pp::RateMeter rate;
  pp::LatencyWindow age(8192);
  std::map<std::string, uint64_t> last_seq;
  uint64_t gaps = 0;
  long long windows = 0;
  uint64_t n = receive(
      participant, info, static_cast<int64_t>(args.get_double("timeout-s", 0) * 1e9),
      static_cast<int64_t>(window_s * 1e9),
      [&](const void* sample, size_t bytes) {
        const auto& h = pp::msgs::header(sample);
        rate.tick(pp::mono_ns(), bytes);
        age.record(pp::wall_ns() - h.publish_ns);
        auto& last = last_seq[std::string(h.source_id) + "/" + info.key(sample)];
        if (last != 0 && h.seq > last + 1) gaps += h.seq - last - 1;
        last = h.seq;
      },
      [&] {
        auto r = rate.take(pp::mono_ns());
        auto a = age.summarize();
        age.clear();
        std::printf("%s: %.2f Hz  %.1f KB/sample  %.2f MB/s  age p50 %.3f ms  max %.3f ms  seq gaps %llu\n", info.topic,
                    r.hz, r.events ? r.bytes_per_s / r.hz / 1024.0 : 0.0, r.bytes_per_s / 1e6,
                    static_cast<double>(a.p50_ns) / 1e6, static_cast<double>(a.max_ns) / 1e6,
                    static_cast<unsigned long long>(gaps));
        std::fflush(stdout);
        return !(count > 0 && ++windows >= count);
      });
  return n > 0 ? 0 : 1;
}

// Clock check: for every publisher (header.source_id), receive time minus
// header.publish_ns. On one host that is the delivery latency; across hosts
// it adds the sender's clock offset, so min() = offset + fastest delivery
// (an upper bound of the offset when the sender's clock is ahead, a lower
// one when it is behind: compare the figures from both hosts for the
// two-way picture).
int cmd_clock(pp::dds::Participant& p, const pp::Args& args) {
  const double window = args.get_double("window-s", 5.0);
  const double max_offset_ms = args.get_double("max-offset-ms", 5.0);
  struct Src {
    std::vector<int64_t> d;
  };
  std::map<std::string, Src> by_source;
  pp::dds::WaitSet ws(p);
  const int64_t started = pp::wall_ns();
  auto watch = [&](auto& reader) {
    ws.on_data(reader, [&] {
      reader.take_each([&](const auto& s, const dds_sample_info_t&) {
        // Samples kept for late joiners (transient-local status) are old
        // by design: only samples published after we started count.
        if (s.header.publish_ns < started - 100 * pp::kNsPerMs) return;
        by_source[s.header.source_id].d.push_back(pp::wall_ns() - s.header.publish_ns);
      });
    });
  };
  pp::dds::Reader<pp_msg_ServiceStatus> status(p);
  pp::dds::Reader<pp_msg_RobotState> state(p);
  pp::dds::Reader<pp_msg_ActionChunk> chunks(p);
  pp::dds::Reader<pp_msg_PatchFeatures> features(p);
  watch(status);
  watch(state);
  watch(chunks);
  watch(features);
  const int64_t end = pp::mono_ns() + static_cast<int64_t>(window * 1e9);
  while (pp::mono_ns() < end && !g_shutdown.requested()) ws.dispatch(100 * pp::kNsPerMs);
  if (by_source.empty()) {
    std::fprintf(stderr, "ppctl clock: nothing received in %.1f s\n", window);
    return 1;
  }
  std::printf("%-32s %8s %12s %12s %12s\n", "publisher", "samples", "min ms", "median ms", "max ms");
  bool ok = true;
  for (auto& [src, v] : by_source) {
    std::sort(v.d.begin(), v.d.end());
    const double mn = static_cast<double>(v.d.front()) / 1e6, md = static_cast<double>(v.d[v.d.size() / 2]) / 1e6,
                 mx = static_cast<double>(v.d.back()) / 1e6;
    const bool bad = std::fabs(mn) > max_offset_ms;
    ok = ok && !bad;
    std::printf("%-32s %8zu %12.3f %12.3f %12.3f%s\n", src.c_str(), v.d.size(), mn, md, mx,
                bad ? "   <- clock offset beyond --max-offset-ms" : "");
  }
  return ok ? 0 : 1;
}

// Sends an EncoderCommand and follows the target's EncoderStatus to the outcome.
int cmd_encoder(pp::dds::Participant& p, const pp::Args& args) {
  const auto& pos = args.positional();
  if (pos.size() != 2 || (pos[1] != "swap" && pos[1] != "cancel" && pos[1] != "report")) {
    std::fprintf(stderr, "ppctl encoder: expected swap, cancel or report\n");
    return 2;
  }
  if (!args.has("target")) {
    std::fprintf(stderr, "ppctl encoder: --target SERVICE (the camera-encoder's identity.service_id) is required\n");
    return 2;
  }
  const std::string target = args.get("target"), verb = pos[1];
  if (verb == "swap" && !args.has("model")) {
    std::fprintf(stderr, "ppctl encoder swap: --model DIR is required\n");
    return 2;
  }
  pp::dds::Writer<pp_msg_EncoderCommand> writer(p);
  pp::dds::Reader<pp_msg_EncoderStatus> reader(p);
  pp::dds::WaitSet ws(p);
  const double timeout_s = args.get_double("timeout-s", 120.0);
  if (!writer.wait_for_readers(1, static_cast<int64_t>(std::min(timeout_s, 10.0) * 1e9))) {
    std::fprintf(stderr, "ppctl encoder: no camera-encoder is listening for commands\n");
    return 1;
  }
  pp_msg_EncoderCommand c{};
  const uint64_t id = static_cast<uint64_t>(pp::wall_ns());
  pp::msgs::set_header(c.header, "ppctl", 1, pp::wall_ns());
  pp::msgs::set_string(c.target_service_id, target);
  c.command_id = id;
  c.kind = verb == "swap" ? pp_msg_ENCODER_COMMAND_SWAP : verb == "cancel" ? pp_msg_ENCODER_COMMAND_CANCEL
                                                                            : pp_msg_ENCODER_COMMAND_REPORT;
  pp::msgs::set_string(c.model_dir, args.get("model", ""));
  c.output_dtype = args.has("f16") ? pp_msg_TENSOR_DTYPE_F16 : pp_msg_TENSOR_DTYPE_F32;
  if (writer.write(c) != pp::dds::Status::kOk) {
    std::fprintf(stderr, "ppctl encoder: writing the command failed\n");
    return 1;
  }
  int rc = -1;
  const int64_t t0 = pp::mono_ns();
  ws.on_data(reader, [&] {
    reader.take_each([&](const pp_msg_EncoderStatus& s, const dds_sample_info_t&) {
      if (target != s.service_id) return;
      const bool ours = s.last_command_id == id;
      std::printf("%s: %s, serving %s (%016llx), last command %s %s: %s\n", s.service_id, pp::msgs::name_of(s.state),
                  s.encoder_id, static_cast<unsigned long long>(s.encoder_fingerprint), ours ? "ours" : "other",
                  pp::msgs::name_of(s.last_result), s.message);
      if (verb == "report") rc = 0;
      if (!ours) return;
      if (s.last_result == pp_msg_COMMAND_RESULT_SUCCEEDED) {
        if (verb == "swap") {
          std::printf("switched after %.0f ms (load %.0f ms, warm-up %.0f ms)\n",
                      static_cast<double>(pp::mono_ns() - t0) / 1e6, static_cast<double>(s.load_ns) / 1e6,
                      static_cast<double>(s.warm_ns) / 1e6);
        } else {
          std::printf("%s done\n", verb.c_str());
        }
        rc = 0;
      } else if (s.last_result == pp_msg_COMMAND_RESULT_FAILED || s.last_result == pp_msg_COMMAND_RESULT_REJECTED) {
        rc = 1;
      }
    });
  });
  while (rc < 0 && !g_shutdown.requested() &&
         static_cast<double>(pp::mono_ns() - t0) < timeout_s * 1e9) {
    ws.dispatch(100 * pp::kNsPerMs);
  }
  if (rc < 0) {
    std::fprintf(stderr, "ppctl encoder: no outcome within %.0f s\n", timeout_s);
    return 1;
  }
  return rc;
}

}  // namespace

int main(int argc, char** argv) {
  try {
    pp::Args args(argc, argv,
                  {"domain", "partition", "cyclone", "topic-names", "wait-ms", "count", "timeout-s", "window-s", "target", "model",
                   "max-offset-ms", "period-s", "out", "seconds", "plot-script"},
                  {"help", "f16", "no-plot"});
    if (args.has("help") || args.positional().empty()) {
      std::printf("%s%s%s", kUsage, pp::tools::kDdsFlagsHelp, pp::tools::kTopicNamesHelp);
      return args.has("help") ? 0 : 2;
    }
    const std::string cmd = args.positional()[0];
    const pp::msgs::TopicInfo* info = nullptr;
    if (cmd == "echo" || cmd == "hz") {
      if (args.positional().size() != 2) {
        std::fprintf(stderr, "ppctl %s: expected one TOPIC\n", cmd.c_str());
        return 2;
      }
      info = pp::msgs::find_topic(args.positional()[1]);
      if (info == nullptr) {
        std::fprintf(stderr, "ppctl %s: unknown topic or type '%s'; known topics: %s\n", cmd.c_str(),
                     args.positional()[1].c_str(), pp::msgs::topic_names().c_str());
        return 2;
      }
    } else if (cmd != "list" && cmd != "encoder" && cmd != "clock" && cmd != "top" && cmd != "latency") {
      std::fprintf(stderr, "ppctl: unknown command '%s'; expected list, echo, hz, encoder, clock, top or latency\n",
                   cmd.c_str());
      return 2;
    }
    // Before any DDS thread exists, so that every thread inherits the mask.
    pp::ShutdownSignal signals([](int) { g_shutdown.request(); });
    pp::dds::Participant participant(pp::tools::dds_options(args, "ppctl"));
    if (cmd == "list") return cmd_list(participant, args);
    if (cmd == "encoder") return cmd_encoder(participant, args);
    if (cmd == "clock") return cmd_clock(participant, args);
    if (cmd == "top") return pp::tools::cmd_top(participant, args, g_shutdown);
    if (cmd == "latency") return pp::tools::cmd_latency(participant, args, g_shutdown);
    if (cmd == "echo") return cmd_echo(participant, *info, args);
    return cmd_hz(participant, *info, args);
  } catch (const pp::Error& e) {
    std::fprintf(stderr, "ppctl: %s\n", e.what());
    return 2;
  } catch (const std::exception& e) {  // unwinds, so top's terminal is restored
    std::fprintf(stderr, "ppctl: %s\n", e.what());
    return 2;
  }
}
