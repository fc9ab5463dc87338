#pragma once
/// @file
/// Run-time table of the system's topics, for tools that pick a topic by
/// name (ppctl echo/hz, the demo, the benchmarks).

#include <dds/dds.h>

#include <string>
#include <string_view>
#include <vector>

#include "patch_policy.h"
#include "pp/dds/discovery.hpp"

namespace pp::msgs {

struct TopicInfo {
  const char* topic;                       ///< default topic name, e.g. "pp/patch_features"
  const char* type_name;                   ///< DDS type name, e.g. "pp::msg::PatchFeatures"
  const char* profile;                     ///< default QoS profile
  const dds_topic_descriptor_t* descriptor;
  size_t (*size_bytes)(const void* sample);
  const char* (*check)(const void* sample);
  /// One line: key, seq, and the fields that matter for this type.
  std::string (*summary)(const void* sample);
  /// The key value (camera_id, cell_id or service_id).
  const char* (*key)(const void* sample);
};

/// All topics of the system, in IDL order.
const std::vector<TopicInfo>& topics();

/// The topic whose name is `name`, or whose type's short name ("PatchFeatures")
/// is `name`; nullptr if none.
const TopicInfo* find_topic(std::string_view name);

/// The header every sample starts with.
inline const pp_msg_MessageHeader& header(const void* sample) {
  return *static_cast<const pp_msg_MessageHeader*>(sample);
}

/// Endpoints that use one of our topic names with another type than ours
/// (a mismatched peer: DDS never matches it, so its data silently goes
/// nowhere). One line per endpoint naming topic, expected and actual type.
std::vector<std::string> type_conflicts(const pp::dds::DiscoverySnapshot& snapshot);

/// Comma-separated list of the topic names, for error messages.
std::string topic_names();

}  // namespace pp::msgs
