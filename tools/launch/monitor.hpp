#pragma once
/// @file
/// Watches a running deployment over DDS: every service's ServiceStatus,
/// and, per cell, PatchFeatures -> ActionChunk -> RobotState joined by
/// sequence numbers for the per-stage latencies of the pipeline (all stamps
/// are CLOCK_REALTIME; across hosts they need synchronised clocks). Used by
/// pp_launch and the loopback demo (live line, end-of-run summary), `ppctl
/// top` (the live screen) and `ppctl latency` (the latency report).

#include <array>
#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "pp/dds/participant.hpp"
#include "pp/dds/waitset.hpp"
#include "pp/util/stats.hpp"

namespace pp::launch {

/// The pipeline's stages, in order, as the summary and the report name them.
enum class Stage : int {
  kCaptureToEncode,
  kEncode,
  kEncodeToPublish,
  kFeaturesToPolicy,
  kPolicy,
  kPolicyToPublish,
  kChunkTransit,
  kChunkToExecution,
  kCaptureToExecution,
};
inline constexpr int kStages = 9;
/// "capture -> encode start", ...: the table's row names.
const char* stage_title(Stage s) noexcept;
/// "capture_to_encode", ...: the JSON and CSV keys.
const char* stage_key(Stage s) noexcept;

class Monitor {
 public:
  explicit Monitor(dds::Participant& participant);
  ~Monitor();
  Monitor(const Monitor&) = delete;
  Monitor& operator=(const Monitor&) = delete;
  /// Dispatches DDS events for up to `timeout_ns`.
  void poll(int64_t timeout_ns);
  /// "t=12s features 9.9 Hz | chunks 9.8 Hz | robot TRAJECTORY seq 118 | rejected 0 | holds 0".
  std::string line(double t_s);
  /// The end-of-run report: rates, stage latencies, counters of every service.
  std::string summary(double duration_s) const;
  /// One screen of `ppctl top`: every service (state, rates, latency
  /// percentiles, counters, ids, status age) and every cell (robot mode,
  /// encoder and policy, stage latencies over the recent samples), lines cut
  /// to `columns`.
  std::string screen(int columns) const;

  /// Keep every stage sample (time, cell, stage, value) for the latency
  /// report, up to `max_rows` (the oldest are kept; latency.json's "timeline_dropped" counts the rest).
  void keep_timeline(size_t max_rows);
  /// Writes DIR/latency.json (per cell and stage: count, p50, p90, p99, max,
  /// mean, ms) and DIR/timeline.csv (t_s,cell,stage,ms). Throws pp::Error
  /// naming the file when it cannot write.
  void write_latency_report(const std::string& dir, double duration_s) const;

  struct ServiceView {
    std::string kind, message, cell;
    int state = -1;
    int64_t received_mono_ns = 0;  ///< when its newest status arrived here
    double window_s = 0;
    std::map<std::string, uint64_t> counters;
    std::map<std::string, double> rates;
    struct Latency {
      uint64_t count = 0;
      int64_t p50_ns = 0, p90_ns = 0, p99_ns = 0, max_ns = 0;
    };
    std::map<std::string, Latency> latencies;
  };
  const std::map<std::string, ServiceView>& services() const noexcept { return services_; }
  uint64_t features() const noexcept { return n_features_; }
  uint64_t chunks() const noexcept { return n_chunks_; }
  uint64_t states() const noexcept { return n_states_; }
  int robot_mode() const noexcept { return robot_mode_; }
  uint64_t executed_chunks() const noexcept { return n_executed_; }
  const double* robot_q() const noexcept { return q_; }
  /// Encoder id of the newest features.
  const std::string& encoder_id() const noexcept { return encoder_id_; }
  uint64_t counter(const std::string& service_kind, const std::string& name) const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
  std::map<std::string, ServiceView> services_;
  uint64_t n_features_ = 0, n_chunks_ = 0, n_states_ = 0, n_executed_ = 0;
  int robot_mode_ = -1;
  double q_[7] = {};
  std::string encoder_id_;
};

}  // namespace pp::launch
