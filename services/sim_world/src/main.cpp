// pp_sim_world: the simulated robot cell (MuJoCo physics, rendered cameras,
// tasks and episodes) on DDS; the franka-bridge drives its arm with backend
// SIM_WORLD.
//
//   pp_sim_world --config deploy/sim_world.pbtxt [--set field.path=value]...

#include "pp/service/main.hpp"
#include "pp/sim_world/service.hpp"
#include "sim_world.pb.h"

int main(int argc, char** argv) {
  return pp::service::service_main<pp::config::SimWorldConfig, pp::sim_world::WorldService>(argc, argv, "pp_sim_world",
                                                                                            "sim_world");
}
