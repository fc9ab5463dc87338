// pp_record: records demonstrations of a cell over DDS into an HDF5 dataset
// in robomimic's layout (docs/DATASETS.md): one episode per EpisodeEvent
// START..END, camera frames, robot state and the executed actions aligned
// by capture stamp.
//
//   pp_record --out DIR --cameras front,wrist [--cell cell0] [--episodes N]
//             [--sync-tolerance-ms 20] [--state-tolerance-ms 25]
//             [--reorder-window-ms 300] [--camera-timeout-ms 1000]
//             [--gzip 0..9] [--no-progress] [--domain N] [--partition P] [--cyclone FILE]
//
// Exit status: 0 when the requested episodes (or all until Ctrl-C) were
// written, 1 when recording stopped on a write failure (the message names
// the file and the reason; finished episodes stay valid), 2 on bad flags.

#include <cstdio>
#include <sstream>

#include "../common/dds_flags.hpp"
#include "pp/log/log.hpp"
#include "pp/recorder/recorder.hpp"
#include "pp/util/args.hpp"
#include "pp/util/error.hpp"
#include "pp/util/process.hpp"

namespace {
pp::recorder::Recorder* g_recorder = nullptr;
}

int main(int argc, char** argv) {
  try {
    pp::Args args(argc, argv,
                  {"out", "cameras", "cell", "episodes", "sync-tolerance-ms", "state-tolerance-ms", "reorder-window-ms",
                   "camera-timeout-ms", "gzip", "domain", "partition", "cyclone", "topic-names", "log-level"},
                  {"help", "no-progress"});
    if (args.has("help") || !args.has("out") || !args.has("cameras")) {
      std::printf(
          "usage: pp_record --out DIR --cameras NAME[,NAME...] [--cell cell0] [--episodes N]\n"
          "                 [--sync-tolerance-ms 20] [--state-tolerance-ms 25] [--reorder-window-ms 300]\n"
          "                 [--camera-timeout-ms 1000] [--gzip 0..9] [--no-progress] [--log-level info]\n%s%s"
          "Records one episode per EpisodeEvent START..END of the cell into DIR (docs/DATASETS.md).\n",
          pp::tools::kDdsFlagsHelp, pp::tools::kTopicNamesHelp);
      return args.has("help") ? 0 : 2;
    }
    pp::log::init("pp_record", args.get("log-level", "info"));
    // Before any DDS thread starts: they inherit the blocked signals.
    pp::ShutdownSignal signals([](int) {
      if (g_recorder != nullptr) g_recorder->stop();
    });
    pp::recorder::RecorderOptions o;
    o.out_dir = args.get("out");
    o.cell_id = args.get("cell", "cell0");
    std::stringstream ss(args.get("cameras"));
    for (std::string c; std::getline(ss, c, ',');) {
      if (!c.empty()) o.cameras.push_back(c);
    }
    auto ms = [&](const char* flag, double def) {
      const double v = args.get_double(flag, def);
      if (!(v > 0 && v < 3.6e6)) throw pp::ConfigError(std::string("--") + flag + ": expected > 0 ms, got " + std::to_string(v));
      return static_cast<int64_t>(v * 1e6);
    };
    o.align.sync_tolerance_ns = ms("sync-tolerance-ms", 20);
    o.align.state_tolerance_ns = ms("state-tolerance-ms", 25);
    o.align.reorder_window_ns = ms("reorder-window-ms", 300);
    o.align.camera_timeout_ns = ms("camera-timeout-ms", 1000);
    o.gzip = static_cast<int>(args.get_int("gzip", 0));
    o.episodes = args.get_int("episodes", 0);
    if (o.episodes < 0) throw pp::ConfigError("--episodes: expected >= 0");
    o.progress = !args.has("no-progress");
    o.dds = pp::tools::dds_options(args, "pp_record");
    pp::recorder::Recorder rec(o);
    g_recorder = &rec;
    const pp::recorder::RecorderSummary s = rec.run();
    g_recorder = nullptr;
    std::printf("pp_record: %lld episodes written (%lld samples, %llu frames received, %.1f MB) in %.1f s; %lld discarded, %lld lost -> %s/dataset.hdf5\n",
                static_cast<long long>(s.finished), static_cast<long long>(s.samples),
                static_cast<unsigned long long>(s.frames), static_cast<double>(s.bytes) / 1e6, s.wall_s,
                static_cast<long long>(s.discarded), static_cast<long long>(s.lost), o.out_dir.c_str());
    if (!s.error.empty()) {
      std::fprintf(stderr, "pp_record: %s\n", s.error.c_str());
      return 1;
    }
    return 0;
  } catch (const pp::ConfigError& e) {
    std::fprintf(stderr, "pp_record: %s\n", e.what());
    return 2;
  } catch (const pp::Error& e) {
    std::fprintf(stderr, "pp_record: %s\n", e.what());
    return 1;
  }
}
