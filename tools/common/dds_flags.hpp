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

inline pp::dds::ParticipantOptions dds_options(const Args& args, const std::string& name) {
  pp::dds::ParticipantOptions o;
  long long domain = args.get_int("domain", 0);
  if (domain < 0 || domain > 232) throw ConfigError("flag --domain: expected 0..232, got " + std::to_string(domain));
  o.domain_id = static_cast<uint32_t>(domain);
  o.partition = args.get("partition");
  const char* env = std::getenv("CYCLONEDDS_URI");
  o.cyclone_config = args.get("cyclone", env != nullptr && env[0] != '\0' ? "" : PP_DEFAULT_CYCLONE_CONFIG);
  o.name = name;
  return o;
}

}  // namespace pp::tools
