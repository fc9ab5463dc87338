#pragma once
/// @file
/// What is on the domain, from DDS's built-in topics (DCPSParticipant,
/// DCPSPublication, DCPSSubscription). Used by `ppctl list` and by services
/// to spot a peer that uses one of our topic names with another type.

#include <cstdint>
#include <string>
#include <vector>

#include "pp/dds/endpoint.hpp"
#include "pp/dds/participant.hpp"

namespace pp::dds {

struct ParticipantInfo {
  std::string guid;
  std::string user_data;   ///< "name=... host=... pid=..." for our processes
};

struct EndpointInfo {
  std::string guid;
  std::string participant_guid;
  std::string topic;
  std::string type;
  std::string partitions;  ///< comma-separated; empty = default partition
  std::string qos;         ///< e.g. "reliable/volatile"
  bool is_writer = false;
};

struct DiscoverySnapshot {
  std::vector<ParticipantInfo> participants;
  std::vector<EndpointInfo> endpoints;
};

/// Built-in topic readers on a participant. Not thread-safe.
class Discovery {
 public:
  explicit Discovery(Participant& participant);
  /// Waits until nothing new was discovered for `quiet_ns` or `max_ns` passed
  /// (WaitSet on the built-in readers), then returns everything seen so far,
  /// including this process's own participant and endpoints.
  DiscoverySnapshot collect(int64_t quiet_ns, int64_t max_ns);

 private:
  Participant& participant_;
  Entity participants_, publications_, subscriptions_;
};

/// "0110abcd:..." text form of a GUID.
std::string guid_to_string(const dds_guid_t& guid);

}  // namespace pp::dds
