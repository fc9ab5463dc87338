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
// With --world TASK (push_cube, pick_place, stack) the camera is the
// simulated cell instead (pp_sim_world: MuJoCo physics, rendered front and
// wrist views) and the franka-bridge drives its arm (backend SIM_WORLD);
// chunks come from the scripted expert (--producer expert, the default) or
// from camera-encoder + policy-trunk on the rendered views (--producer
// policy). It runs --episodes N (default 5) from --seed S and prints each
// episode's result and the success rate (--episode-s caps an episode's
// simulated seconds). --time realtime runs the world at
// wall-clock pace (default: simulated time, deterministic). --video FILE
// writes the front view as MP4. --record DIR also runs pp_record: the
// episodes become demonstrations in DIR (docs/DATASETS.md, docs/TRAINING.md).
//
// --duration-s 0 runs until Ctrl-C. Without --encoder-model the demo models
// built with the project are used: RANDOM weights in the real shapes (they
// exercise every part of the system; the robot's motion is meaningless).
// With a real HF model folder and a real checkpoint, the same launcher runs
// them. Exit code 0 when features, chunks and executed chunks all flowed
// and every service stopped cleanly.

#include <unistd.h>

#include <csignal>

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
#include "pp/msgs/sim_types.hpp"
#include "pp/util/process.hpp"

namespace {

pp::tools::Shutdown g_shutdown;

// The simulated cell: pp_sim_world + pp_franka_bridge (SIM_WORLD) + the
// expert or camera-encoder and policy-trunk; episodes are counted from the
// world's EpisodeEvents.
int run_world(const pp::Args& args, const std::string& run_dir) {
  const std::string task = args.get("world", "");
  const std::string producer = args.get("producer", "expert");
  if (producer != "expert" && producer != "policy") {
    throw pp::ConfigError("--producer: expected expert or policy, got '" + producer + "'");
  }
  const std::string time = args.get("time", "simulated");
  if (time != "simulated" && time != "realtime") throw pp::ConfigError("--time: expected simulated or realtime, got '" + time + "'");
  const long long episodes = args.get_int("episodes", 5);
  if (episodes < 1) throw pp::ConfigError("--episodes: expected >= 1");
  const bool policy = producer == "policy";
  const std::string video = args.has("video") ? std::filesystem::absolute(args.get("video")).string() : "";
  const pp::dds::ParticipantOptions dds = pp::tools::dds_options(args, "pp_loopback_demo");
  const std::string partition = args.has("partition") ? dds.partition : "world-" + std::to_string(getpid());
  const std::string record = args.has("record") ? std::filesystem::absolute(args.get("record")).string() : "";
  pp::launch::SimCellOptions so;
  so.task = task;
  so.simulated_time = time == "simulated";
  so.episodes = episodes;
  so.first_seed = args.get_int("seed", 0);
  so.episode_s = args.get_double("episode-s", 0);
  so.image_size = static_cast<int>(args.get_int("image-size", 224));
  if (so.image_size < 16 || so.image_size > 1024) {
    throw pp::ConfigError("--image-size: expected 16..1024 pixels, got " + std::to_string(so.image_size));
  }
  so.video = video;
  so.recorder = !record.empty();
  so.policy = policy;
  so.domain_id = dds.domain_id;
  so.partition = partition;
  so.cyclone_config = dds.cyclone_config;
  if (policy) {
    std::string encoder = args.get("encoder-model", "");
    std::string ckpt = args.get("policy-checkpoint", "");
    if (encoder.empty()) {
      encoder = std::string(PP_DEMO_MODELS_DIR) + "/dinov2-small-demo";
      if (!std::filesystem::exists(encoder + "/model.safetensors")) encoder = pp::launch::write_demo_encoder(run_dir);
    }
    so.encoder_dir = std::filesystem::absolute(encoder).string();
    if (ckpt.empty()) ckpt = pp::launch::write_demo_policy(run_dir, so.encoder_dir, 2, 224, 224, 2, "vqbet-world-demo");
    so.checkpoint_dir = std::filesystem::absolute(ckpt).string();
    std::printf("  policy %s on encoder %s%s\n", so.checkpoint_dir.c_str(),
                std::filesystem::path(so.encoder_dir).filename().c_str(),
                args.has("policy-checkpoint") ? "" : " (RANDOM WEIGHTS: the demo policy cannot solve the task)");
  }
  const std::string deployment = pp::launch::write_sim_cell_deployment(run_dir, so);
  pp::config::Deployment d;
  pp::config::load(deployment, {}, d);

  pp::ShutdownSignal signals([](int) { g_shutdown.request(); });
  pp::launch::Launcher launcher(d, deployment, "localhost", run_dir, pp::launch::built_binaries());
  pp::dds::Participant participant(launcher.dds_options("pp_loopback_demo"));
  pp::dds::QosSpec eq = pp::dds::profile("commands");
  eq.depth = 64;
  pp::dds::Reader<pp_msg_EpisodeEvent> events(participant, eq);
  pp::dds::WaitSet ws(participant);
  pp::dds::GuardCondition guard(participant);
  pp::tools::Shutdown::Attach attach(g_shutdown, guard);
  ws.on_guard(guard, [&] { guard.reset(); });
  long long ended = 0, successes = 0;
  double sim_s = 0;
  ws.on_data(events, [&] {
    events.take_each([&](const pp_msg_EpisodeEvent& e, const dds_sample_info_t&) {
      if (e.kind != pp_msg_EPISODE_EVENT_END) return;
      ++ended;
      successes += e.success ? 1 : 0;
      const double s = static_cast<double>(e.end_ns - e.start_ns) * 1e-9;
      sim_s += s;
      std::printf("  episode %llu  %-10s seed %-4llu %s  %.1f s%s%s\n", static_cast<unsigned long long>(e.episode_id), e.task,
                  static_cast<unsigned long long>(e.seed), e.success ? "SUCCESS" : "failure", s, e.success ? "" : ": ",
                  e.success ? "" : e.reason);
      std::fflush(stdout);
    });
  });
  std::printf("simulated cell: %s, %s time, chunks from %s; %lld episode%s; configs and logs: %s\n", task.c_str(),
              time.c_str(), policy ? "camera-encoder + policy-trunk (rendered front and wrist views)" : "the scripted expert",
              episodes, episodes == 1 ? "" : "s", run_dir.c_str());
  std::fflush(stdout);
  const int64_t t0 = pp::mono_ns();
  const double limit_s = args.get_double("duration-s", 0);
  // The recorder first: the world waits for its frame reader before the first observation.
  std::unique_ptr<pp::ChildProcess> recorder;
  if (!record.empty()) {
    const pp::dds::ParticipantOptions ro = launcher.dds_options("pp_record");
    std::vector<std::string> argv = {PP_BIN_RECORD, "--out", record, "--cameras", "front,wrist", "--cell", "cell0",
                                     "--episodes", std::to_string(episodes), "--no-progress",
                                     "--domain", std::to_string(ro.domain_id), "--partition", ro.partition};
    if (!ro.cyclone_config.empty()) argv.insert(argv.end(), {"--cyclone", ro.cyclone_config});
    recorder = std::make_unique<pp::ChildProcess>(argv, run_dir + "/pp_record.log");
    std::printf("  recording into %s (log %s/pp_record.log)\n", record.c_str(), run_dir.c_str());
    std::fflush(stdout);
  }
  launcher.start();
  bool crashed = false;
  while (!g_shutdown.requested() && ended < episodes) {
    ws.dispatch(200 * pp::kNsPerMs);
    if (limit_s > 0 && static_cast<double>(pp::mono_ns() - t0) * 1e-9 > limit_s) break;
    for (const auto& n : launcher.exited()) {
      if (n != "sim_world") crashed = true;
    }
    if (crashed) break;
    if (ended < episodes) {
      const auto gone = launcher.exited();
      if (std::find(gone.begin(), gone.end(), "sim_world") != gone.end()) {
        ws.dispatch(500 * pp::kNsPerMs);  // its last events
        break;
      }
    }
  }
  const double wall = static_cast<double>(pp::mono_ns() - t0) * 1e-9;
  bool clean = true;
  if (recorder) {
    // It ends by itself after the last episode (its END event and frames).
    if (!recorder->wait_for(15000)) {
      recorder->signal(SIGINT);
      recorder->wait_for(10000);
    }
    std::ifstream in(run_dir + "/pp_record.log");
    for (std::string l; std::getline(in, l);) {
      if (l.rfind("demo_", 0) == 0 || l.rfind("pp_record", 0) == 0 || l.find("error") != std::string::npos) {
        std::printf("  %s\n", l.c_str());
      }
    }
    if (recorder->exit_code() != 0) {
      std::fprintf(stderr, "pp_record exited with %d; log %s/pp_record.log\n", recorder->exit_code(), run_dir.c_str());
      clean = false;
    }
  }
  const auto codes = launcher.stop();
  for (const auto& [name, code] : codes) clean = clean && code == 0;
  std::printf("success: %lld/%lld episodes of %s (%.0f%%), %.1f simulated s in %.1f wall s%s\n", successes, ended,
              task.c_str(), ended > 0 ? 100.0 * static_cast<double>(successes) / static_cast<double>(ended) : 0.0, sim_s,
              wall, video.empty() ? "" : ("; video " + video).c_str());
  if (crashed || !clean) std::fprintf(stderr, "a service failed; logs in %s\n", run_dir.c_str());
  return !crashed && clean && ended == episodes ? 0 : 1;
}

}  // namespace

namespace {

// The run's latency report beside its logs: latency.json and timeline.csv,
// and the PNGs of tools/plot_latency.py when python3-matplotlib is there.
void write_latency_report(const pp::launch::Monitor& monitor, const std::string& dir, double seconds) {
  try {
    monitor.write_latency_report(dir, seconds);
  } catch (const pp::Error& e) {
    std::fprintf(stderr, "latency report: %s\n", e.what());
    return;
  }
  std::string pngs;
  if (std::filesystem::exists(PP_PLOT_LATENCY) && std::filesystem::exists("/usr/bin/python3")) {
    pp::ChildProcess plot({"/usr/bin/python3", PP_PLOT_LATENCY, dir}, dir + "/plot.log");
    if (plot.wait_for(120000) && plot.exit_code() == 0) pngs = ", latency_hist.png, latency_timeline.png";
  }
  std::printf("latency report: %s (latency.json, timeline.csv%s; tools/plot_latency.py, docs/DEPLOY.md)\n", dir.c_str(),
              pngs.empty() ? "; no PNG: see plot.log" : pngs.c_str());
}

}  // namespace

int main(int argc, char** argv) {
  try {
    pp::Args args(argc, argv,
                  {"duration-s", "encoder-model", "policy-checkpoint", "views", "rate-hz", "run-dir", "domain",
                   "partition", "cyclone", "world", "producer", "time", "episodes", "seed", "video", "episode-s", "record",
                   "image-size", "precision"},
                  {"help", "quiet", "real-robot-policy"});
    if (args.has("help")) {
      std::printf(
          "usage: pp_loopback_demo [--duration-s 20] [--encoder-model HF_DIR] [--policy-checkpoint DIR] [--views 1]\n"
          "                        [--rate-hz 5] [--run-dir DIR] [--real-robot-policy] [--precision fp32|bf16] [--quiet]\n"
          "  --real-robot-policy   a random policy in the paper's real-robot trunk/head shapes (else a light one)\n"
          "  --precision P         the encoder's and the trunk's products: fp32 (default) or bf16 (a CPU with\n"
          "                        AVX-512 BF16 or AMX)\n"
          "       pp_loopback_demo --world push_cube|pick_place|stack [--producer expert|policy] [--episodes 5]\n"
          "                        [--seed 0] [--time simulated|realtime] [--video FILE.mp4] [--episode-s S] [--run-dir DIR]\n"
          "                        [--record DIR] [--image-size 224]\n"
          "  --image-size N        the simulated cameras render N x N (record at the size the policy will see)\n"
          "  --record DIR          record the episodes with pp_record into DIR (HDF5, docs/DATASETS.md)\n"
          "  --world TASK          the simulated cell (MuJoCo) instead of the synthetic camera; prints task success\n%s",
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
    if (args.has("world")) return run_world(args, run_dir);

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
    lo.precision = args.get("precision", "fp32");
    if (lo.precision != "fp32" && lo.precision != "bf16") {
      throw pp::ConfigError("--precision: expected fp32 or bf16, got \"" + lo.precision + "\"");
    }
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
    monitor.keep_timeline(1u << 20);
    launcher.start();
    const auto r = pp::launch::watch(launcher, monitor, duration, g_shutdown, !args.has("quiet"));
    write_latency_report(monitor, run_dir + "/latency", r.seconds);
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
