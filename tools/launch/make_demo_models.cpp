// pp_make_demo_models DIR: the loopback demo's models (random weights), run
// at build time: DIR/dinov2-small-demo (dinov2-small's exact format) and
// DIR/vqbet-demo (a policy checkpoint registered for it).

#include <cstdio>

#include "demo_models.hpp"
#include "pp/util/error.hpp"

int main(int argc, char** argv) {
  if (argc != 2) {
    std::fprintf(stderr, "usage: pp_make_demo_models DIR\n");
    return 2;
  }
  try {
    const std::string enc = pp::launch::write_demo_encoder(argv[1]);
    pp::launch::write_demo_policy(argv[1], enc, 1, 320, 240);
    return 0;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "pp_make_demo_models: %s\n", e.what());
    return 2;
  }
}
