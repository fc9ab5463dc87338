// pp_policy_trunk: runs the policy registered for the incoming features'
// encoder, publishes ActionChunks.
//
//   pp_policy_trunk --config deploy/policy_trunk.pbtxt [--set field.path=value]...

#include "policy_trunk.pb.h"
#include "pp/policy_trunk/service.hpp"
#include "pp/service/main.hpp"

int main(int argc, char** argv) {
  return pp::service::service_main<pp::config::PolicyTrunkConfig, pp::policy_trunk::PolicyService>(
      argc, argv, "pp_policy_trunk", "policy_trunk");
}
