#pragma once
/// @file
/// Logging set-up (spdlog). Services log start-up, configuration, state
/// changes and errors; per-sample events are only counted and reported in
/// rate-limited summaries (see RateLimiter). Never call a logger from a
/// real-time thread.

#include <spdlog/spdlog.h>

#include <cstdint>
#include <string>

namespace pp::log {

/// Installs the default logger for a process: name shown in each line,
/// level "trace" | "debug" | "info" | "warn" | "error" | "critical" | "off".
/// Throws pp::ConfigError naming the level on an unknown level.
void init(const std::string& process_name, const std::string& level = "info");

/// Admits one event per `period_ns`, counting the ones it suppressed, for
/// summaries of per-sample events ("dropped 17 malformed samples in 5 s").
/// Not thread-safe; no allocation.
class RateLimiter {
 public:
  explicit RateLimiter(int64_t period_ns) : period_ns_(period_ns) {}
  /// True when an event at monotonic time `now_ns` may be logged; otherwise
  /// counts it as suppressed.
  bool admit(int64_t now_ns) noexcept;
  /// Events suppressed since the last admitted one; reset by admit().
  uint64_t suppressed() const noexcept { return last_suppressed_; }

 private:
  int64_t period_ns_;
  int64_t last_ns_ = INT64_MIN / 2;
  uint64_t suppressed_ = 0, last_suppressed_ = 0;
};

}  // namespace pp::log
