#pragma once
/// @file
/// Helpers shared by the service processes: DDS endpoints configured from a
/// service's `dds` config block, and the ServiceStatus report.

#include <cstdint>
#include <string>
#include <vector>

#include "patch_policy.h"
#include "pp/config/common.pb.h"
#include "pp/dds/endpoint.hpp"
#include "pp/dds/participant.hpp"
#include "pp/dds/qos.hpp"
#include "pp/msgs/types.hpp"
#include "pp/util/stats.hpp"

namespace pp::service {

/// Participant options of a service: domain, partition, Cyclone XML, and
/// the service id as the participant name.
dds::ParticipantOptions participant_options(const config::ServiceIdentity& identity, const config::DdsConfig& dds);

/// The named QoS profile with the overrides of `dds.qos` for it applied.
/// Throws pp::ConfigError when an override names an unknown profile.
dds::QosSpec qos(const config::DdsConfig& dds, const std::string& profile);
/// The same with a service's own deadline and liveliness lease (its
/// chunk_deadline_ms / chunk_lease_ms) unless `dds.qos` overrides the
/// profile, which then wins whole.
dds::QosSpec qos(const config::DdsConfig& dds, const std::string& profile, double deadline_ms, double lease_ms);

/// Endpoint options: the config's max_sample_bytes.
dds::EndpointOptions endpoint_options(const config::DdsConfig& dds);

/// Builds and publishes one ServiceStatus. Add what the window measured,
/// then publish(); reuse the object (its vectors keep their capacity).
class StatusReport {
 public:
  StatusReport(std::string service_id, std::string kind, std::string cell_id);
  void rate(const char* name, double hz);
  void latency(const char* name, const LatencyWindow& window);
  void counter(const std::string& name, uint64_t value);
  /// Publishes and clears. `message`: why the state is not RUNNING.
  dds::Status publish(dds::Writer<pp_msg_ServiceStatus>& writer, pp_msg_ServiceState state, const std::string& message,
                      int64_t window_ns);
  int64_t start_ns() const noexcept { return start_ns_; }

 private:
  std::string service_id_, kind_, cell_id_;
  int64_t start_ns_;
  uint64_t seq_ = 0;
  std::vector<pp_msg_RateStat> rates_;
  std::vector<pp_msg_LatencyStat> latencies_;
  std::vector<pp_msg_Counter> counters_;
};

}  // namespace pp::service
