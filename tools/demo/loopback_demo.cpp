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

void write(const std::string& path, const std::string& text) {
  std::ofstream f(path);
  if (!f) throw pp::Error(path + ": cannot write");
  f << text;
}

}  // namespace

int main(int argc, char** argv) {
  try {
    pp::Args args(argc, argv,
                  {"duration-s", "encoder-model", "policy-checkpoint", "views", "rate-hz", "run-dir", "domain",
                   "partition", "cyclone"},
                  {"help", "quiet"});
    if (args.has("help")) {
      std::printf(
          "usage: pp_loopback_demo [--duration-s 20] [--encoder-model HF_DIR] [--policy-checkpoint DIR] [--views 1]\n"
          "                        [--rate-hz 5] [--run-dir DIR] [--quiet]\n%s",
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
      policy = views == 1 && std::filesystem::exists(built + "/model.safetensors") &&
                       encoder == std::filesystem::absolute(std::string(PP_DEMO_MODELS_DIR) + "/dinov2-small-demo").string()
                   ? built
                   : pp::launch::write_demo_policy(run_dir, encoder, views, 320, 240);
      random = true;
    }
    policy = std::filesystem::absolute(policy).string();
    const std::string encoder_id = std::filesystem::path(encoder).filename().string();

    std::string cams;
    for (int v = 0; v < views; ++v) {
      cams += "cameras { id: \"cam" + std::to_string(v) + "\" width: 320 height: 240 fps: 30 seed: " +
              std::to_string(v + 1) + " }\n";
    }
    write(run_dir + "/camera_encoder.pbtxt",
          "identity { service_id: \"camera_encoder\" cell_id: \"cell0\" }\nlog { level: \"warn\" }\n" + cams +
              "encoder { model_dir: \"" + encoder + "\" threads: 1 }\nrate_hz: " + std::to_string(rate) +
              "\nstatus_period_s: 0.5\n");
    write(run_dir + "/policy_trunk.pbtxt",
          "identity { service_id: \"policy_trunk\" cell_id: \"cell0\" }\nlog { level: \"warn\" }\n"
          "policies { encoder_id: \"" + encoder_id + "\" checkpoint_dir: \"" + policy +
              "\" }\nthreads: 1\nargmax: true\nmax_feature_age_ms: 2000\nmax_state_age_ms: 2000\nstatus_period_s: 0.5\n");
    write(run_dir + "/franka_bridge.pbtxt",
          "identity { service_id: \"franka_bridge\" cell_id: \"cell0\" }\nlog { level: \"warn\" }\nbackend: SIM\n"
          "mode: RECEDING_HORIZON\nreceding_steps: 3\nmax_chunk_age_ms: 2000\nchunk_deadline_ms: 2000\n"
          "chunk_lease_ms: 3000\nstatus_period_s: 0.5\nstate_rate_hz: 100\n");
    const pp::dds::ParticipantOptions dds = pp::tools::dds_options(args, "pp_loopback_demo");
    const std::string partition = args.has("partition") ? dds.partition : "demo-" + std::to_string(getpid());
    std::string dep_text = "name: \"loopback-demo\"\ndomain_id: " + std::to_string(dds.domain_id) + "\npartition: \"" +
                           partition + "\"\n";
    if (!dds.cyclone_config.empty()) dep_text += "cyclone_config: \"" + dds.cyclone_config + "\"\n";
    dep_text +=
        "services { name: \"franka_bridge\" kind: FRANKA_BRIDGE config: \"franka_bridge.pbtxt\" }\n"
        "services { name: \"policy_trunk\" kind: POLICY_TRUNK config: \"policy_trunk.pbtxt\" }\n"
        "services { name: \"camera_encoder\" kind: CAMERA_ENCODER config: \"camera_encoder.pbtxt\" }\n";
    write(run_dir + "/loopback.deploy.pbtxt", dep_text);
    pp::config::Deployment dep;
    pp::config::load(run_dir + "/loopback.deploy.pbtxt", {}, dep);

    pp::ShutdownSignal signals([](int) { g_shutdown.request(); });
    pp::launch::Launcher launcher(dep, run_dir + "/loopback.deploy.pbtxt", "localhost", run_dir,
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
  }
}
