// pp_sim_expert: the simulated cell's scripted expert, publishing
// ActionChunks like a policy does.
//
//   pp_sim_expert --config deploy/sim_expert.pbtxt [--set field.path=value]...

#include "pp/service/main.hpp"
#include "pp/sim_expert/service.hpp"
#include "sim_expert.pb.h"

int main(int argc, char** argv) {
  return pp::service::service_main<pp::config::SimExpertConfig, pp::sim_expert::ExpertService>(argc, argv, "pp_sim_expert",
                                                                                              "sim_expert");
}
