#include "support.hpp"

#include <cstdio>
#include <cstdlib>
#include <sys/wait.h>

namespace pp::test {

int ppctl(const pp::dds::ParticipantOptions& o, const std::string& args, std::string* output) {
  std::string cmd = ppctl_path();
  for (const auto& a : dds_args(o)) cmd += " '" + a + "'";
  return run_command(cmd + " " + args, output);
}

}  // namespace pp::test
