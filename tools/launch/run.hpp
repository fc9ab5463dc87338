#pragma once
/// @file
/// The watch loop shared by pp_launch and pp_loopback_demo: a live line per
/// second until the duration passes, Ctrl-C, or a service exits; then stop
/// everything and print the summary.

#include <cstdio>
#include <string>

#include "../common/shutdown.hpp"
#include "launcher.hpp"
#include "monitor.hpp"
#include "pp/util/time.hpp"

namespace pp::launch {

struct RunResult {
  double seconds = 0;
  bool crashed = false;       ///< a service exited before the end
  bool clean_exit = true;     ///< every service exited 0 when stopped
  std::string crashed_names;
};

inline RunResult watch(Launcher& launcher, Monitor& monitor, double duration_s, tools::Shutdown& shutdown,
                       bool live = true) {
  RunResult r;
  const int64_t t0 = mono_ns();
  int64_t next_line = t0 + kNsPerS;
  while (!shutdown.requested()) {
    const double t = static_cast<double>(mono_ns() - t0) / 1e9;
    if (duration_s > 0 && t >= duration_s) break;
    monitor.poll(100 * kNsPerMs);
    if (mono_ns() >= next_line) {
      next_line += kNsPerS;
      if (live) {
        std::printf("%s\n", monitor.line(t).c_str());
        std::fflush(stdout);
      }
      const auto gone = launcher.exited();
      if (!gone.empty()) {
        r.crashed = true;
        for (const auto& g : gone) r.crashed_names += (r.crashed_names.empty() ? "" : ", ") + g;
        std::fprintf(stderr, "service(s) exited: %s (logs in %s)\n", r.crashed_names.c_str(), launcher.run_dir().c_str());
        break;
      }
    }
  }
  r.seconds = static_cast<double>(mono_ns() - t0) / 1e9;
  for (int i = 0; i < 5; ++i) monitor.poll(50 * kNsPerMs);  // the last status samples
  if (!r.crashed) {  // one that exited in the last second
    for (const auto& g : launcher.exited()) {
      r.crashed = true;
      r.crashed_names += (r.crashed_names.empty() ? "" : ", ") + g;
    }
    if (r.crashed) std::fprintf(stderr, "service(s) exited early: %s\n", r.crashed_names.c_str());
  }
  for (const auto& [name, code] : launcher.stop()) {
    if (code != 0) {
      r.clean_exit = false;
      std::fprintf(stderr, "%s exited with %d (log %s/%s.log)\n", name.c_str(), code, launcher.run_dir().c_str(),
                   name.c_str());
    }
  }
  std::printf("%s", monitor.summary(r.seconds).c_str());
  return r;
}

}  // namespace pp::launch
