// The services' textproto config loader with command-line overrides. The
// first byte picks the schema; the text up to a line "#--set" is the file,
// each line after it one --set override (field.path=value).
#include <memory>
#include <string>
#include <vector>

#include "camera_encoder.pb.h"
#include "franka_bridge.pb.h"
#include "fuzz_support.hpp"
#include "policy_trunk.pb.h"
#include "pp/config/config.hpp"
#include "pp/util/error.hpp"

PP_FUZZ_TARGET {
  if (size < 1) return 0;
  std::unique_ptr<google::protobuf::Message> msg;
  switch (data[0] % 3) {
    case 0: msg = std::make_unique<pp::config::CameraEncoderConfig>(); break;
    case 1: msg = std::make_unique<pp::config::PolicyTrunkConfig>(); break;
    default: msg = std::make_unique<pp::config::FrankaBridgeConfig>(); break;
  }
  std::string text(reinterpret_cast<const char*>(data + 1), size - 1);
  std::vector<std::string> overrides;
  const std::string marker = "\n#--set\n";
  const size_t at = text.find(marker);
  if (at != std::string::npos) {
    std::string rest = text.substr(at + marker.size());
    text.resize(at + 1);
    size_t pos = 0;
    while (pos <= rest.size()) {
      const size_t nl = rest.find('\n', pos);
      overrides.push_back(rest.substr(pos, nl == std::string::npos ? std::string::npos : nl - pos));
      if (nl == std::string::npos) break;
      pos = nl + 1;
    }
  }
  const std::string path = pp::fuzz::write_scratch("service.pbtxt", reinterpret_cast<const uint8_t*>(text.data()),
                                                   text.size());
  try {
    pp::config::load(path, overrides, *msg);
    (void)pp::config::to_text(*msg);
  } catch (const pp::Error&) {
  }
  return 0;
}
