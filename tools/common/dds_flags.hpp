#pragma once
// DDS flags shared by the command-line tools: --domain, --partition, --cyclone.

#include <cstdlib>
#include <string>

#include "pp/dds/participant.hpp"
#include "pp/util/args.hpp"
#include "pp/util/error.hpp"

namespace pp::tools {

inline constexpr const char* kDdsFlagsHelp =
    "  --domain N        DDS domain id (default 0)\n"
    "  --partition P     DDS partition (default: the default partition)\n"
    "  --cyclone FILE    Cyclone DDS XML (default: $CYCLONEDDS_URI, else the\n"
    "                    repository's deploy/dds/loopback.xml)\n";
/// For the tools that take --topic-names (readers and single publishers;
/// the demo and pp_eval start their services with the default naming).
inline constexpr const char* kTopicNamesHelp =
    "  --topic-names dds|ros2  wire names of topics and types (default dds; ros2:\n"
    "                    rt/pp/... of type pp::msg::dds_::X_, as a system with\n"
    "                    dds { topic_names: ROS2 })\n";

/// Throws ConfigError for a bad flag value. --topic-names is read only when
/// the tool declared it (kTopicNamesHelp).
inline pp::dds::ParticipantOptions dds_options(const Args& args, const std::string& name) {
  pp::dds::ParticipantOptions o;
  long long domain = args.get_int("domain", 0);
  if (domain < 0 || domain > 232) throw ConfigError("flag --domain: expected 0..232, got " + std::to_string(domain));
  o.domain_id = static_cast<uint32_t>(domain);
  o.partition = args.get("partition");
  const char* env = std::getenv("CYCLONEDDS_URI");
  o.cyclone_config = args.get("cyclone", env != nullptr && env[0] != '\0' ? "" : PP_DEFAULT_CYCLONE_CONFIG);
  o.name = name;
  const std::string naming = args.get("topic-names", "dds");
  if (naming != "dds" && naming != "ros2") throw ConfigError("flag --topic-names: expected dds or ros2, got '" + naming + "'");
  o.topic_names = naming == "ros2" ? pp::dds::ParticipantOptions::TopicNames::kRos2
                                   : pp::dds::ParticipantOptions::TopicNames::kDds;
  return o;
}

}  // namespace pp::tools
