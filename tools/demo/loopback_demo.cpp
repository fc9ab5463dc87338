// The loopback demo (the README's first command): the whole system on one
// host. camera-encoder (a synthetic camera scene, a ViT in dinov2-small's
// format), policy-trunk (a VQ-BeT policy registered for that encoder) and
// franka-bridge (SimFranka) run as three processes over DDS on loopback;
// this program launches them, prints a live status line, and at the end a
// summary: rates per topic, per-stage latency percentiles (capture ->
// encode -> publish -> policy -> chunk -> executing on the robot), rejected
// chunks and watchdog events.
//
//   pp_loopback_demo [--duration-s 20] [--encoder-model HF_DIR] [--policy-checkpoint DIR]
//                    [--views 1] [--rate-hz 5] [--run-dir DIR] [--domain N] [--partition P]
//
// --duration-s 0 runs until Ctrl-C. Without --encoder-model the demo models
// built with the project are used: RANDOM weights in the real shapes (they
// exercise every part of the system; the robot's motion is meaningless).
// With a real HF model folder and a real checkpoint, the same launcher runs
// them. Exit code 0 when features, chunks and executed chunks all flowed
// and every service stopped cleanly.

#include <unistd.h>

#include <cstdio>
#include <filesystem>
#include <fstream>

#include "../common/dds_flags.hpp"
#include "../common/shutdown.hpp"
#include "../launch/demo_models.hpp"
#include "../launch/launcher.hpp"
#include "../launch/monitor.hpp"
#include "../launch/run.hpp"
#include "deployment.pb.h"
#include "pp/config/config.hpp"
#include "pp/log/log.hpp"
#include "pp/util/args.hpp"
#include "pp/util/process.hpp"

namespace {

pp::tools::Shutdown g_shutdown;

}  // namespace

int main(int argc, char** argv) {
  try {
    pp::Args args(argc, argv,
                  {"duration-s", "encoder-model", "policy-checkpoint", "views", "rate-hz", "run-dir", "domain",
                   "partition", "cyclone"},
                  {"help", "quiet", "real-robot-policy"});
    if (args.has("help")) {
      std::printf(
          "usage: pp_loopback_demo [--duration-s 20] [--encoder-model HF_DIR] [--policy-checkpoint DIR] [--views 1]\n"
          "                        [--rate-hz 5] [--run-dir DIR] [--real-robot-policy] [--quiet]\n"
          "  --real-robot-policy   a random policy in the paper's real-robot trunk/head shapes (else a light one)\n%s",
          pp::tools::kDdsFlagsHelp);
      return 0;
    }
    pp::log::init("pp_loopback_demo", "warn");
    const double duration = args.get_double("duration-s", 20.0);
    const int views = static_cast<int>(args.get_int("views", 1));
    if (views < 1 || views > 4) throw pp::ConfigError("--views: expected 1..4, got " + std::to_string(views));
    const double rate = args.get_double("rate-hz", 5.0);
    const std::string run_dir = args.get("run-dir", "/tmp/pp-demo-" + std::to_string(getpid()));
    std::filesystem::create_directories(run_dir);

    // Models: the ones built with the project, or the given ones; a policy
    // matching a given encoder is generated when none is given.
    std::string encoder = args.get("encoder-model", "");
    std::string policy = args.get("policy-checkpoint", "");
    bool random = false;
    if (encoder.empty()) {
      encoder = std::string(PP_DEMO_MODELS_DIR) + "/dinov2-small-demo";
      if (!std::filesystem::exists(encoder + "/model.safetensors")) {
        std::printf("writing the demo encoder into %s (random weights) ...\n", run_dir.c_str());
        encoder = pp::launch::write_demo_encoder(run_dir);
      }
      random = true;
    }
    encoder = std::filesystem::absolute(encoder).string();
    if (policy.empty()) {
      const std::string built = std::string(PP_DEMO_MODELS_DIR) + "/vqbet-demo";
      policy = views == 1 && !args.has("real-robot-policy") && std::filesystem::exists(built + "/model.safetensors") &&
                       encoder == std::filesystem::absolute(std::string(PP_DEMO_MODELS_DIR) + "/dinov2-small-demo").string()
                   ? built
                   : pp::launch::write_demo_policy(run_dir, encoder, views, 320, 240, 2,
                                                   args.has("real-robot-policy") ? "vqbet-real-robot" : "vqbet-demo",
                                                   args.has("real-robot-policy"));
      random = true;
    }
    policy = std::filesystem::absolute(policy).string();
    const std::string encoder_id = std::filesystem::path(encoder).filename().string();

    const pp::dds::ParticipantOptions dds = pp::tools::dds_options(args, "pp_loopback_demo");
    pp::launch::LoopbackOptions lo;
    lo.encoder_dir = encoder;
    lo.policy_dir = policy;
    lo.views = views;
    lo.rate_hz = rate;
    lo.domain_id = dds.domain_id;
    lo.partition = args.has("partition") ? dds.partition : "demo-" + std::to_string(getpid());
    lo.cyclone_config = dds.cyclone_config;
    const std::string deployment = pp::launch::write_loopback_deployment(run_dir, lo);
    pp::config::Deployment dep;
    pp::config::load(deployment, {}, dep);

    pp::ShutdownSignal signals([](int) { g_shutdown.request(); });
    pp::launch::Launcher launcher(dep, deployment, "localhost", run_dir,
                                  pp::launch::built_binaries());
    pp::dds::Participant participant(launcher.dds_options("pp_loopback_demo"));
    pp::launch::Monitor monitor(participant);
    std::printf("loopback demo: camera-encoder (%d synthetic view%s, %s) -> policy-trunk (%s) -> franka-bridge "
                "(SimFranka)\n%s  configs and logs: %s\n",
                views, views == 1 ? "" : "s", encoder_id.c_str(),
                std::filesystem::path(policy).filename().string().c_str(),
                random ? "  models: RANDOM WEIGHTS (demo models: the motion is meaningless)\n" : "", run_dir.c_str());
    std::fflush(stdout);
    launcher.start();
    const auto r = pp::launch::watch(launcher, monitor, duration, g_shutdown, !args.has("quiet"));
    const bool flowed = monitor.features() > 0 && monitor.chunks() > 0 && monitor.executed_chunks() > 0;
    if (!flowed) {
      std::fprintf(stderr, "the pipeline did not flow end to end (features %llu, chunks %llu, executed %llu); logs in %s\n",
                   static_cast<unsigned long long>(monitor.features()), static_cast<unsigned long long>(monitor.chunks()),
                   static_cast<unsigned long long>(monitor.executed_chunks()), run_dir.c_str());
    }
    return flowed && !r.crashed && r.clean_exit ? 0 : 1;
  } catch (const pp::Error& e) {
    std::fprintf(stderr, "pp_loopback_demo: %s\n", e.what());
    return 2;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "pp_loopback_demo: %s\n", e.what());
    return 2;
  }
}
