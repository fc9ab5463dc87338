// pp_eval: closed-loop evaluation of a policy checkpoint in the simulated
// cell through the full path: world -> CameraFrame -> camera-encoder ->
// PatchFeatures -> policy-trunk -> ActionChunk -> franka-bridge -> world.
// K rollouts on seeds first-seed .. first-seed + K - 1 (keep them disjoint
// from the recorded training seeds); success is the world's own test.
//
//   pp_eval --task push_cube --checkpoint CKPT --encoder-model HF_DIR [--rollouts 10] [--first-seed 1000]
//           [--time simulated|realtime] [--episode-s S] [--image-size 224] [--out DIR] [--videos 2]
//           [--no-plot] [--video FILE.mp4] [--run-dir DIR] [--domain N] [--partition P] [--cyclone FILE]
//
// Per rollout: seed, success, the world's end reason, simulated seconds,
// observations (front frames), chunks the policy published, the bridge's
// accepted / rejected chunks and hold requests (deltas of its ServiceStatus
// counters, published every 0.5 s, so a chunk decided in the last half
// second may count in the next rollout), the policy's inference time and
// the end-to-end latency percentiles: from the world writing a frame to
// the policy writing the chunk computed from it (DDS source timestamps of
// both samples, one host clock; encoder + trunk + transport, wall time in
// either time mode). Overall: the success rate with its 95 % Wilson
// interval, latency percentiles over all chunks. DIR/results.json,
// DIR/results.md, DIR/results.png (tools/eval/plot_eval.py) and MP4s of
// the front view of the first success and the first failure
// (DIR/rollout_<n>_seed<seed>_<success|failure>.mp4, --videos 0: none);
// default DIR: the run folder. One line per rollout on the terminal. Exit 0
// when every rollout ran to its end (whatever the successes), 1 when a
// service failed.

#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/videoio.hpp>

#include "../common/dds_flags.hpp"
#include "../common/shutdown.hpp"
#include "../launch/demo_models.hpp"
#include "../launch/launcher.hpp"
#include "deployment.pb.h"
#include "pp/config/config.hpp"
#include "pp/log/log.hpp"
#include "pp/msgs/sim_types.hpp"
#include "pp/msgs/types.hpp"
#include "pp/util/args.hpp"
#include "pp/util/process.hpp"
#include "pp/util/time.hpp"

namespace {

pp::tools::Shutdown g_shutdown;

struct Rollout {
  uint64_t episode_id = 0, seed = 0;
  bool success = false, ended = false;
  std::string reason;
  double sim_s = 0;
  uint64_t chunks = 0, accepted = 0, rejected = 0, holds = 0, observations = 0;
  std::vector<double> infer_ms, e2e_ms;
  std::string video;
};

// The front view of the running rollout, for its MP4.
struct Film {
  std::vector<cv::Mat> frames;  // BGR
  bool overflow = false;
  static constexpr size_t kMaxFrames = 3000;
};

bool write_mp4(const std::string& path, const std::vector<cv::Mat>& frames, double fps) {
  if (frames.empty()) return false;
  cv::VideoWriter w(path, cv::VideoWriter::fourcc('m', 'p', '4', 'v'), fps, frames.front().size());
  if (!w.isOpened()) return false;
  for (const auto& f : frames) w.write(f);
  w.release();
  return std::filesystem::exists(path) && std::filesystem::file_size(path) > 0;
}

double pct(std::vector<double> v, double q) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v[static_cast<size_t>(std::min<double>(static_cast<double>(v.size() - 1), q * static_cast<double>(v.size())))];
}

// 95 % Wilson score interval of s successes in n trials.
std::pair<double, double> wilson(long long s, long long n) {
  if (n == 0) return {0, 0};
  const double z = 1.959964, p = static_cast<double>(s) / static_cast<double>(n), nn = static_cast<double>(n);
  const double d = 1 + z * z / nn, c = (p + z * z / (2 * nn)) / d;
  const double h = z * std::sqrt(p * (1 - p) / nn + z * z / (4 * nn * nn)) / d;
  return {std::max(0.0, c - h), std::min(1.0, c + h)};
}

struct BridgeCounters {
  uint64_t accepted = 0, rejected = 0, holds = 0;
};

int run(const pp::Args& args) {
  const std::string task = args.get("task", "");
  if (task.empty()) throw pp::ConfigError("--task: expected push_cube, pick_place or stack");
  if (!args.has("checkpoint")) throw pp::ConfigError("--checkpoint: expected the policy checkpoint folder");
  const std::string time = args.get("time", "simulated");
  if (time != "simulated" && time != "realtime") throw pp::ConfigError("--time: expected simulated or realtime, got '" + time + "'");
  const long long K = args.get_int("rollouts", 10);
  if (K < 1) throw pp::ConfigError("--rollouts: expected >= 1");
  const std::string run_dir =
      std::filesystem::absolute(args.get("run-dir", "/tmp/pp-eval-" + std::to_string(getpid()))).string();
  std::filesystem::create_directories(run_dir);
  const std::string out = args.has("out") ? std::filesystem::absolute(args.get("out")).string() : run_dir;
  std::filesystem::create_directories(out);
  const pp::dds::ParticipantOptions dds = pp::tools::dds_options(args, "pp_eval");
  pp::launch::SimCellOptions so;
  so.task = task;
  so.simulated_time = time == "simulated";
  so.episodes = K;
  so.first_seed = args.get_int("first-seed", 1000);
  so.episode_s = args.get_double("episode-s", 0);
  so.image_size = static_cast<int>(args.get_int("image-size", 224));
  if (so.image_size < 16 || so.image_size > 1024) {
    throw pp::ConfigError("--image-size: expected 16..1024 pixels, got " + std::to_string(so.image_size));
  }
  const long long videos = args.get_int("videos", 2);
  if (videos < 0 || videos > 2) throw pp::ConfigError("--videos: expected 0, 1 (first success) or 2 (and first failure)");
  so.video = args.has("video") ? std::filesystem::absolute(args.get("video")).string() : "";
  so.policy = true;
  so.checkpoint_dir = std::filesystem::absolute(args.get("checkpoint")).string();
  so.encoder_dir = std::filesystem::absolute(args.get("encoder-model", PP_DEMO_MODELS_DIR "/dinov2-small-demo")).string();
  so.domain_id = dds.domain_id;
  so.partition = args.has("partition") ? dds.partition : "eval-" + std::to_string(getpid());
  so.cyclone_config = dds.cyclone_config;
  std::string policy_id;
  {
    std::ifstream f(so.checkpoint_dir + "/config.json");
    if (!f) throw pp::Error(so.checkpoint_dir + "/config.json: cannot open (not a policy checkpoint folder)");
    nlohmann::json j;
    try {
      f >> j;
      policy_id = j.at("policy_id").get<std::string>();
    } catch (const std::exception& e) {
      throw pp::Error(so.checkpoint_dir + "/config.json: policy_id: " + e.what());
    }
  }
  const std::string deployment = pp::launch::write_sim_cell_deployment(run_dir, so);
  pp::config::Deployment d;
  pp::config::load(deployment, {}, d);

  pp::ShutdownSignal signals([](int) { g_shutdown.request(); });
  pp::launch::Launcher launcher(d, deployment, "localhost", run_dir, pp::launch::built_binaries());
  pp::dds::Participant participant(launcher.dds_options("pp_eval"));
  pp::dds::QosSpec eq = pp::dds::profile("commands");
  eq.depth = 64;
  pp::dds::Reader<pp_msg_EpisodeEvent> events(participant, eq);
  pp::dds::QosSpec cq = pp::dds::profile("chunks");
  cq.depth = 64;
  pp::dds::Reader<pp_msg_ActionChunk> chunks(participant, cq);
  pp::dds::QosSpec sq = pp::dds::profile("status");
  sq.depth = 8;
  pp::dds::Reader<pp_msg_ServiceStatus> status(participant, sq);
  pp::dds::QosSpec fq = pp::dds::profile("frames");
  fq.depth = 64;
  pp::dds::Reader<pp_msg_CameraFrame> frames(participant, fq);
  pp::dds::WaitSet ws(participant);
  pp::dds::GuardCondition guard(participant);
  pp::tools::Shutdown::Attach attach(g_shutdown, guard);
  ws.on_guard(guard, [&] { guard.reset(); });

  std::vector<Rollout> rollouts;
  Rollout* current = nullptr;
  BridgeCounters bridge, at_start;
  Film film;
  bool filmed_success = false, filmed_failure = false;
  const double fps = 10.0;  // sim_world's default observation rate (write_sim_cell_deployment keeps it)
  // capture stamp -> DDS source timestamp of the front frame; chunks whose
  // frame has not been seen yet wait in `early`.
  std::map<int64_t, int64_t> frame_written, early;
  std::vector<double> all_e2e;
  auto e2e = [&](int64_t frame_ns, int64_t chunk_ns) {
    const double ms = static_cast<double>(chunk_ns - frame_ns) * 1e-6;
    if (current != nullptr) current->e2e_ms.push_back(ms);
    all_e2e.push_back(ms);
  };
  ws.on_data(frames, [&] {
    frames.take_each([&](const pp_msg_CameraFrame& f, const dds_sample_info_t& info) {
      if (std::string(f.camera_id) != "cell0/front") return;
      frame_written[f.capture_ns] = info.source_timestamp;
      if (const auto it = early.find(f.capture_ns); it != early.end()) {
        e2e(info.source_timestamp, it->second);
        early.erase(it);
      }
      while (frame_written.size() > 256) frame_written.erase(frame_written.begin());
      if (current == nullptr) return;
      ++current->observations;
      const bool want = (!filmed_success || (videos > 1 && !filmed_failure)) && videos > 0;
      if (!want || f.encoding == pp_msg_IMAGE_ENCODING_JPEG) return;
      if (f.data._length != static_cast<size_t>(f.width) * f.height * 3) return;
      if (film.frames.size() >= Film::kMaxFrames) {
        film.overflow = true;
        return;
      }
      cv::Mat img(static_cast<int>(f.height), static_cast<int>(f.width), CV_8UC3, f.data._buffer), bgr;
      if (f.encoding == pp_msg_IMAGE_ENCODING_RAW_RGB8) {
        cv::cvtColor(img, bgr, cv::COLOR_RGB2BGR);
      } else {
        bgr = img.clone();
      }
      film.frames.push_back(std::move(bgr));
    });
  });
  ws.on_data(status, [&] {
    status.take_each([&](const pp_msg_ServiceStatus& s, const dds_sample_info_t&) {
      if (std::string(s.service_id) != "franka_bridge") return;
      BridgeCounters b;
      for (uint32_t i = 0; i < s.counters._length; ++i) {
        const std::string n = s.counters._buffer[i].name;
        const uint64_t v = s.counters._buffer[i].value;
        if (n == "chunks_accepted") b.accepted = v;
        if (n.rfind("chunks_rejected_", 0) == 0 && n != "chunks_rejected_other_cell") b.rejected += v;
        if (n == "hold_requests") b.holds = v;
      }
      bridge = b;
    });
  });
  ws.on_data(chunks, [&] {
    chunks.take_each([&](const pp_msg_ActionChunk& c, const dds_sample_info_t& info) {
      if (current == nullptr || policy_id != c.policy_id) return;
      ++current->chunks;
      current->infer_ms.push_back(static_cast<double>(c.inference_end_ns - c.inference_start_ns) * 1e-6);
      if (const auto it = frame_written.find(c.source_capture_ns); it != frame_written.end()) {
        e2e(it->second, info.source_timestamp);
      } else {
        early[c.source_capture_ns] = info.source_timestamp;
        while (early.size() > 64) early.erase(early.begin());
      }
    });
  });
  long long ended = 0, successes = 0;
  const int64_t t0 = pp::mono_ns();
  ws.on_data(events, [&] {
    events.take_each([&](const pp_msg_EpisodeEvent& e, const dds_sample_info_t&) {
      if (e.kind == pp_msg_EPISODE_EVENT_START) {
        rollouts.push_back({});
        current = &rollouts.back();
        current->episode_id = e.episode_id;
        current->seed = e.seed;
        at_start = bridge;
        film = Film{};
        return;
      }
      if (current == nullptr || current->episode_id != e.episode_id) return;
      Rollout& r = *current;
      r.ended = true;
      r.success = e.success;
      r.reason = e.reason;
      r.sim_s = static_cast<double>(e.end_ns - e.start_ns) * 1e-9;
      r.accepted = bridge.accepted - at_start.accepted;
      r.rejected = bridge.rejected - at_start.rejected;
      r.holds = bridge.holds - at_start.holds;
      ++ended;
      successes += e.success ? 1 : 0;
      if (videos > 0 && ((e.success && !filmed_success) || (!e.success && videos > 1 && !filmed_failure))) {
        char name[128];
        std::snprintf(name, sizeof name, "/rollout_%lld_seed%llu_%s.mp4", ended, static_cast<unsigned long long>(r.seed),
                      e.success ? "success" : "failure");
        if (write_mp4(out + name, film.frames, fps)) {
          r.video = out + name;
          (e.success ? filmed_success : filmed_failure) = true;
        } else {
          std::fprintf(stderr, "pp_eval: could not write %s%s (%zu frames)\n", out.c_str(), name, film.frames.size());
        }
      }
      film = Film{};
      std::printf("rollout %lld/%lld  seed %-5llu %s  %5.1f s  chunks %llu (accepted %llu, rejected %llu), holds %llu, "
                  "inference p50 %.0f ms, frame-to-chunk p50 %.0f ms  [%lld/%lld successes, %.0f s]%s%s\n",
                  ended, K, static_cast<unsigned long long>(r.seed), r.success ? "SUCCESS" : "failure", r.sim_s,
                  static_cast<unsigned long long>(r.chunks), static_cast<unsigned long long>(r.accepted),
                  static_cast<unsigned long long>(r.rejected), static_cast<unsigned long long>(r.holds), pct(r.infer_ms, 0.5),
                  pct(r.e2e_ms, 0.5), successes, ended, static_cast<double>(pp::mono_ns() - t0) * 1e-9,
                  r.success ? "" : ": ", r.success ? "" : r.reason.c_str());
      std::fflush(stdout);
      current = nullptr;
    });
  });
  std::printf("pp_eval: %s, %lld rollouts from seed %lld, %s time, policy %s (%s) on encoder %s; logs in %s\n", task.c_str(),
              K, so.first_seed, time.c_str(), policy_id.c_str(), so.checkpoint_dir.c_str(),
              std::filesystem::path(so.encoder_dir).filename().c_str(), run_dir.c_str());
  std::fflush(stdout);
  launcher.start();
  bool crashed = false;
  while (!g_shutdown.requested() && ended < K) {
    ws.dispatch(200 * pp::kNsPerMs);
    const auto gone = launcher.exited();
    if (std::find_if(gone.begin(), gone.end(), [](const std::string& n) { return n != "sim_world"; }) != gone.end()) {
      crashed = true;
      break;
    }
    if (std::find(gone.begin(), gone.end(), "sim_world") != gone.end()) {
      ws.dispatch(500 * pp::kNsPerMs);
      break;
    }
  }
  const double wall = static_cast<double>(pp::mono_ns() - t0) * 1e-9;
  const auto codes = launcher.stop();
  bool clean = true;
  for (const auto& [name, code] : codes) clean = clean && code == 0;

  const auto ci = wilson(successes, ended);
  std::vector<double> all_infer;
  for (const auto& r : rollouts) all_infer.insert(all_infer.end(), r.infer_ms.begin(), r.infer_ms.end());
  auto percentiles = [](const std::vector<double>& v) {
    return nlohmann::json{{"n", v.size()}, {"p50", pct(v, 0.5)}, {"p90", pct(v, 0.9)}, {"p99", pct(v, 0.99)}, {"max", pct(v, 1.0)}};
  };
  nlohmann::json j = {{"task", task},
                      {"checkpoint", so.checkpoint_dir},
                      {"policy_id", policy_id},
                      {"encoder", so.encoder_dir},
                      {"time", time},
                      {"first_seed", so.first_seed},
                      {"rollouts_requested", K},
                      {"rollouts", nlohmann::json::array()},
                      {"ended", ended},
                      {"successes", successes},
                      {"success_rate", ended > 0 ? static_cast<double>(successes) / static_cast<double>(ended) : 0.0},
                      {"ci95", {ci.first, ci.second}},
                      {"image_size", so.image_size},
                      {"latency_ms", {{"inference", percentiles(all_infer)}, {"frame_to_chunk", percentiles(all_e2e)}}},
                      {"wall_s", wall}};
  std::string md = "| rollout | seed | result | simulated s | observations | chunks | accepted | rejected | holds | "
                   "inference p50 / p90 / max ms | frame-to-chunk p50 / p90 / max ms |\n"
                   "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n";
  for (size_t i = 0; i < rollouts.size(); ++i) {
    const Rollout& r = rollouts[i];
    j["rollouts"].push_back({{"episode_id", r.episode_id},
                             {"seed", r.seed},
                             {"ended", r.ended},
                             {"success", r.success},
                             {"reason", r.reason},
                             {"sim_s", r.sim_s},
                             {"observations", r.observations},
                             {"chunks", r.chunks},
                             {"chunks_accepted", r.accepted},
                             {"chunks_rejected", r.rejected},
                             {"hold_requests", r.holds},
                             {"inference_ms", percentiles(r.infer_ms)},
                             {"frame_to_chunk_ms", percentiles(r.e2e_ms)},
                             {"video", r.video}});
    char row[512];
    std::snprintf(row, sizeof row, "| %zu | %llu | %s | %.1f | %llu | %llu | %llu | %llu | %llu | %.0f / %.0f / %.0f | %.0f / %.0f / %.0f |\n",
                  i + 1, static_cast<unsigned long long>(r.seed),
                  r.ended ? (r.success ? "success" : r.reason.c_str()) : "did not end", r.sim_s,
                  static_cast<unsigned long long>(r.observations), static_cast<unsigned long long>(r.chunks),
                  static_cast<unsigned long long>(r.accepted), static_cast<unsigned long long>(r.rejected),
                  static_cast<unsigned long long>(r.holds), pct(r.infer_ms, 0.5), pct(r.infer_ms, 0.9), pct(r.infer_ms, 1.0),
                  pct(r.e2e_ms, 0.5), pct(r.e2e_ms, 0.9), pct(r.e2e_ms, 1.0));
    md += row;
  }
  char sum[256];
  std::snprintf(sum, sizeof sum, "\n%s: %lld/%lld successes (%.0f %%, 95 %% CI %.0f-%.0f %%) in %.0f s wall\n", task.c_str(),
                successes, ended, ended > 0 ? 100.0 * static_cast<double>(successes) / static_cast<double>(ended) : 0.0,
                100 * ci.first, 100 * ci.second, wall);
  md += sum;
  char lat[256];
  std::snprintf(lat, sizeof lat, "latency over %zu chunks: inference p50 %.1f / p99 %.1f ms, frame-to-chunk p50 %.1f / p99 %.1f ms\n",
                all_infer.size(), pct(all_infer, 0.5), pct(all_infer, 0.99), pct(all_e2e, 0.5), pct(all_e2e, 0.99));
  md += lat;
  std::ofstream(out + "/results.json") << j.dump(2) << "\n";
  std::ofstream(out + "/results.md") << md;
  std::printf("%s%s", sum + 1, lat);
  std::printf("results: %s/results.json, %s/results.md\n", out.c_str(), out.c_str());
  if (!args.has("no-plot")) {
    const std::string cmd = "/usr/bin/python3 '" PP_SOURCE_DIR "/tools/eval/plot_eval.py' --out '" + out +
                            "/results.png' '" + out + "/results.json' > '" + run_dir + "/plot.log' 2>&1";
    if (std::system(cmd.c_str()) == 0) {
      std::printf("plot: %s/results.png\n", out.c_str());
    } else {
      std::fprintf(stderr, "pp_eval: the plot failed (%s/plot.log)\n", run_dir.c_str());
    }
  }
  if (crashed || !clean) std::fprintf(stderr, "pp_eval: a service failed; logs in %s\n", run_dir.c_str());
  return !crashed && clean && ended == K ? 0 : 1;
}

}  // namespace

int main(int argc, char** argv) {
  try {
    pp::Args args(argc, argv,
                  {"task", "checkpoint", "encoder-model", "rollouts", "first-seed", "time", "episode-s", "out", "video",
                   "run-dir", "domain", "partition", "cyclone", "image-size", "videos"},
                  {"help", "no-plot"});
    if (args.has("help")) {
      std::printf(
          "usage: pp_eval --task push_cube|pick_place|stack --checkpoint CKPT [--encoder-model HF_DIR] [--rollouts 10]\n"
          "               [--first-seed 1000] [--time simulated|realtime] [--episode-s S] [--image-size 224]\n"
          "               [--out DIR] [--videos 2] [--no-plot] [--video FILE.mp4] [--run-dir DIR]\n"
          "  --videos N     MP4s of the first success (1) and the first failure (2) in DIR; 0: none\n"
          "  --video FILE   the world's own MP4 of the front view over all rollouts\n%s",
          pp::tools::kDdsFlagsHelp);
      return 0;
    }
    pp::log::init("pp_eval", "warn");
    return run(args);
  } catch (const pp::ConfigError& e) {
    std::fprintf(stderr, "pp_eval: %s\n", e.what());
    return 2;
  } catch (const pp::Error& e) {
    std::fprintf(stderr, "pp_eval: %s\n", e.what());
    return 1;
  }
}
