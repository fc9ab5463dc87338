#pragma once
/// @file
/// Watches a running deployment over DDS: every service's ServiceStatus,
/// and PatchFeatures -> ActionChunk -> RobotState joined by sequence
/// numbers for the per-stage latencies of the pipeline (all stamps are
/// CLOCK_REALTIME; across hosts they need synchronised clocks).

#include <cstdint>
#include <map>
#include <string>

#include "pp/dds/participant.hpp"
#include "pp/dds/waitset.hpp"
#include "pp/util/stats.hpp"

namespace pp::launch {

class Monitor {
 public:
  explicit Monitor(dds::Participant& participant);
  ~Monitor();
  /// Dispatches DDS events for up to `timeout_ns`.
  void poll(int64_t timeout_ns);
  /// "t=12s features 9.9 Hz | chunks 9.8 Hz | robot TRAJECTORY seq 118 | rejected 0 | holds 0".
  std::string line(double t_s);
  /// The end-of-run report: rates, stage latencies, counters of every service.
  std::string summary(double duration_s) const;

  struct ServiceView {
    std::string kind, message;
    int state = -1;
    std::map<std::string, uint64_t> counters;
    std::map<std::string, double> rates;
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
  Impl* impl_;
  std::map<std::string, ServiceView> services_;
  uint64_t n_features_ = 0, n_chunks_ = 0, n_states_ = 0, n_executed_ = 0;
  int robot_mode_ = -1;
  double q_[7] = {};
  std::string encoder_id_;
  friend struct Impl;
};

}  // namespace pp::launch
