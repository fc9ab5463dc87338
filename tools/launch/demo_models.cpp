#include "demo_models.hpp"

#include <algorithm>
#include <filesystem>
#include <fstream>

#include "pp/models/vit.hpp"
#include "pp/models/policy.hpp"
#include "pp/util/error.hpp"
#include "pp/vision/preprocess.hpp"

namespace pp::launch {

std::string write_demo_encoder(const std::string& dir, unsigned seed) {
  const std::string out = dir + "/dinov2-small-demo";
  models::write_random_encoder(out, models::dinov2_small_config(), seed);
  return out;
}

std::string write_demo_policy(const std::string& dir, const std::string& encoder_dir, int views, int cam_w, int cam_h,
                              unsigned seed, const std::string& name, bool real_robot) {
  const models::VitConfig enc = models::VitConfig::load(encoder_dir);
  const vision::PreprocessConfig pc = vision::PreprocessConfig::for_model(encoder_dir);
  const auto [h, w] = pc.output_size(cam_h, cam_w);
  models::PolicyConfig c;
  c.policy_id = name;
  c.encoder_id = std::filesystem::path(encoder_dir).filename().string();
  c.encoder_fingerprint = 0;  // any weights of this encoder id: the demo encoder is random too
  c.obs.frames = 2;
  c.obs.views = views;
  c.obs.grid_h = h / enc.patch;
  c.obs.grid_w = w / enc.patch;
  c.obs.token_dim = enc.hidden;
  c.obs.proprio_dim = 8;
  // End-effector deltas: random outputs of order 1 become millimetres.
  c.action.dim = 7;
  c.action.chunk = 10;
  c.action.dt_s = 0.1;
  c.action.space = models::ActionSpaceKind::kEeDeltaPose;
  c.action.scale = {400, 400, 400, 100, 100, 100, 50};
  c.action.offset = {0, 0, 0, 0, 0, 0, -2};  // gripper = (n + 2) / 50: about 4 cm
  c.trunk.d_model = 256;
  c.trunk.layers = 4;
  c.trunk.heads = 4;
  c.trunk.mlp_hidden = 1024;
  c.trunk.max_positions = c.obs.frames * c.obs.tokens_per_frame();
  c.vqbet.groups = 2;
  c.vqbet.codes = 16;
  c.vqbet.latent = 128;
  c.vqbet.bin_hidden = {256, 256};
  c.vqbet.offset_hidden = {256, 256};
  c.vqbet.decoder_hidden = {128, 128};
  if (real_robot) {
    const models::PolicyConfig rr = models::vqbet_real_robot_config();
    c.trunk = rr.trunk;
    c.vqbet = rr.vqbet;
    c.trunk.max_positions = c.obs.frames * c.obs.tokens_per_frame();
  }
  const std::string out = dir + "/" + name;
  models::write_random_policy(out, c, seed);
  return out;
}

namespace {
void write(const std::string& path, const std::string& text) {
  std::ofstream f(path);
  if (!f) throw Error(path + ": cannot write");
  f << text;
}
}  // namespace

std::string write_loopback_deployment(const std::string& run_dir, const LoopbackOptions& o) {
  std::filesystem::create_directories(run_dir);
  const std::string encoder_id = std::filesystem::path(o.encoder_dir).filename().string();
  std::string cams;
  for (int v = 0; v < o.views; ++v) {
    cams += "cameras { id: \"cam" + std::to_string(v) + "\" width: 320 height: 240 fps: 30 seed: " +
            std::to_string(v + 1) + " }\n";
  }
  write(run_dir + "/camera_encoder.pbtxt",
        "identity { service_id: \"camera_encoder\" cell_id: \"cell0\" }\nlog { level: \"warn\" }\n" + cams +
            "encoder { model_dir: \"" + o.encoder_dir + "\" threads: 1 precision: \"" + o.precision +
            "\" }\nrate_hz: " + std::to_string(o.rate_hz) +
            "\nstatus_period_s: 0.5\n");
  std::string more;
  for (const auto& [enc, ckpt] : o.more_policies) {
    more += "policies { encoder_id: \"" + std::filesystem::path(enc).filename().string() + "\" checkpoint_dir: \"" +
            ckpt + "\" }\n";
  }
  write(run_dir + "/policy_trunk.pbtxt",
        "identity { service_id: \"policy_trunk\" cell_id: \"cell0\" }\nlog { level: \"warn\" }\n"
        "policies { encoder_id: \"" + encoder_id + "\" checkpoint_dir: \"" + o.policy_dir +
            "\" }\n" + more + "threads: 1\nprecision: \"" + o.precision +
            "\"\nargmax: true\nmax_feature_age_ms: 2000\nmax_state_age_ms: 2000\nstatus_period_s: 0.5\n"
            "chunk_deadline_ms: " + std::to_string(std::min(500.0, o.chunk_deadline_ms)) +
            "\nchunk_lease_ms: " + std::to_string(std::min(1000.0, o.chunk_lease_ms)) + "\n");
  write(run_dir + "/franka_bridge.pbtxt",
        "identity { service_id: \"franka_bridge\" cell_id: \"cell0\" }\nlog { level: \"warn\" }\nbackend: SIM\n"
        "mode: RECEDING_HORIZON\nreceding_steps: 3\nmax_chunk_age_ms: " + std::to_string(o.max_chunk_age_ms) +
            "\nchunk_deadline_ms: " + std::to_string(o.chunk_deadline_ms) + "\nchunk_lease_ms: " +
            std::to_string(o.chunk_lease_ms) + "\nstatus_period_s: 0.5\nstate_rate_hz: 100\n");
  std::string dep = "name: \"loopback\"\ndomain_id: " + std::to_string(o.domain_id) + "\npartition: \"" +
                    o.partition + "\"\n";
  if (!o.cyclone_config.empty()) dep += "cyclone_config: \"" + o.cyclone_config + "\"\n";
  dep +=
      "services { name: \"franka_bridge\" kind: FRANKA_BRIDGE config: \"franka_bridge.pbtxt\" }\n"
      "services { name: \"policy_trunk\" kind: POLICY_TRUNK config: \"policy_trunk.pbtxt\" }\n"
      "services { name: \"camera_encoder\" kind: CAMERA_ENCODER config: \"camera_encoder.pbtxt\" }\n";
  const std::string path = run_dir + "/loopback.deploy.pbtxt";
  write(path, dep);
  return path;
}

std::string write_sim_cell_deployment(const std::string& run_dir, const SimCellOptions& o) {
  const std::string log = "log { level: \"warn\" }\n";
  const std::string wh = "width: " + std::to_string(o.image_size) + " height: " + std::to_string(o.image_size);
  std::string cams;
  if (o.policy || !o.video.empty() || o.recorder) cams += "cameras { name: \"front\" " + wh + " }\n";
  if (o.policy || o.recorder) cams += "cameras { name: \"wrist\" " + wh + " }\n";
  const int frame_readers = (o.policy ? 1 : 0) + (o.recorder ? 1 : 0);
  write(run_dir + "/sim_world.pbtxt",
        "identity { service_id: \"sim_world\" cell_id: \"cell0\" }\nlog { level: \"info\" }\ntask: \"" + o.task +
            "\"\ntime: " + (o.simulated_time ? "SIMULATED" : "REALTIME") + "\nepisodes: " + std::to_string(o.episodes) +
            "\nfirst_seed: " + std::to_string(o.first_seed) + "\n" +
            (o.episode_s > 0 ? "max_episode_s: " + std::to_string(o.episode_s) + "\n" : "") + cams +
            "min_frame_readers: " + std::to_string(frame_readers) + "\n" +
            (o.video.empty() ? "" : "video_path: \"" + o.video + "\"\n"));
  write(run_dir + "/franka_bridge.pbtxt",
        "identity { service_id: \"franka_bridge\" cell_id: \"cell0\" }\n" + log +
            "backend: SIM_WORLD\nmode: RECEDING_HORIZON\nreceding_steps: 2\nmax_chunk_age_ms: 300\n"
            "chunk_deadline_ms: " + std::string(o.policy ? "60000" : "2000") + "\nchunk_lease_ms: 3000\n"
            "workspace { x_min_m: 0.25 x_max_m: 0.75 y_min_m: -0.35 y_max_m: 0.35 z_min_m: 0.01 z_max_m: 0.70 }\n"
            "status_period_s: 0.5\n" + (o.recorder ? "state_rate_hz: 1000\n" : ""));
  std::string services = "services { name: \"sim_world\" kind: SIM_WORLD config: \"sim_world.pbtxt\" }\n"
                         "services { name: \"franka_bridge\" kind: FRANKA_BRIDGE config: \"franka_bridge.pbtxt\" }\n";
  if (o.policy) {
    const std::string encoder_id = std::filesystem::path(o.encoder_dir).filename().string();
    write(run_dir + "/camera_encoder.pbtxt",
          "identity { service_id: \"camera_encoder\" cell_id: \"cell0\" }\n" + log +
              "cameras { id: \"cell0/front\" kind: DDS " + wh + " }\n"
              "cameras { id: \"cell0/wrist\" kind: DDS " + wh + " }\n"
              "encoder { model_dir: \"" + o.encoder_dir + "\" threads: 1 }\nstatus_period_s: 0.5\n");
    write(run_dir + "/policy_trunk.pbtxt",
          "identity { service_id: \"policy_trunk\" cell_id: \"cell0\" }\n" + log +
              "policies { encoder_id: \"" + encoder_id + "\" checkpoint_dir: \"" + o.checkpoint_dir +
              "\" }\nthreads: 1\nargmax: true\nmax_feature_age_ms: 2000\nmax_state_age_ms: 2000\n"
              "chunk_deadline_ms: 60000\nchunk_lease_ms: 3000\nstatus_period_s: 0.5\n" +
              (o.simulated_time ? "use_sim_time: true\n" : ""));
    services += "services { name: \"policy_trunk\" kind: POLICY_TRUNK config: \"policy_trunk.pbtxt\" }\n"
                "services { name: \"camera_encoder\" kind: CAMERA_ENCODER config: \"camera_encoder.pbtxt\" }\n";
  } else {
    write(run_dir + "/sim_expert.pbtxt",
          "identity { service_id: \"sim_expert\" cell_id: \"cell0\" }\n" + log + "chunk_lease_ms: 3000\n");
    services += "services { name: \"sim_expert\" kind: SIM_EXPERT config: \"sim_expert.pbtxt\" }\n";
  }
  std::string dep = "name: \"sim-cell\"\ndomain_id: " + std::to_string(o.domain_id) + "\npartition: \"" + o.partition + "\"\n";
  if (!o.cyclone_config.empty()) dep += "cyclone_config: \"" + o.cyclone_config + "\"\n";
  const std::string deployment = run_dir + "/sim_cell.deploy.pbtxt";
  write(deployment, dep + services);
  return deployment;
}

}  // namespace pp::launch
