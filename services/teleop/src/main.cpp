// pp_teleop: teleoperation from a SpaceMouse, gamepad or keyboard (Linux
// evdev) as ActionChunks for the franka-bridge, with episode buttons for
// recording demonstrations (docs/TELEOP.md).
//
//   pp_teleop --config deploy/teleop.pbtxt [--set device=/dev/input/event5]...

#include "pp/service/main.hpp"
#include "pp/teleop/service.hpp"
#include "teleop.pb.h"

int main(int argc, char** argv) {
  return pp::service::service_main<pp::config::TeleopConfig, pp::teleop::TeleopService>(argc, argv, "pp_teleop",
                                                                                        "teleop");
}
