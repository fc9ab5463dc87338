// pp_franka_bridge: executes ActionChunks on the robot at the control rate,
// within the safety envelope, holding when chunks stop or are refused.
//
//   pp_franka_bridge --config deploy/franka_bridge.pbtxt [--set field.path=value]...

#include "franka_bridge.pb.h"
#include "pp/franka_bridge/service.hpp"
#include "pp/service/main.hpp"

int main(int argc, char** argv) {
  return pp::service::service_main<pp::config::FrankaBridgeConfig, pp::franka_bridge::BridgeService>(
      argc, argv, "pp_franka_bridge", "franka_bridge");
}
