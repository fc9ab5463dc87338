#pragma once
/// @file
/// Demo models for the loopback deployment: an encoder folder in
/// dinov2-small's exact format and a policy checkpoint that matches any
/// encoder folder, both with RANDOM weights (config.json says
/// "pp_random_weights": true; the services log it). They exercise the whole
/// system; they do not control a robot meaningfully.

#include <cstdint>
#include <string>
#include <utility>
#include <vector>

namespace pp::launch {

/// Writes `<dir>/dinov2-small-demo` (HF Dinov2Model folder, random weights).
std::string write_demo_encoder(const std::string& dir, unsigned seed = 1);

/// Writes a VQ-BeT checkpoint for features of the encoder in `encoder_dir`
/// (its token width and patch grid for `views` cameras of `cam_w` x `cam_h`
/// after its preprocessing), end-effector delta actions scaled to a few
/// millimetres per step, and returns its folder (`<dir>/vqbet-demo`).
/// `real_robot`: the paper's real-robot trunk and head instead of the light
/// demo ones (d 384, 8 layers, 8 heads, VQ-BeT 2 x 16 codes, latent 512).
std::string write_demo_policy(const std::string& dir, const std::string& encoder_dir, int views, int cam_w, int cam_h,
                              unsigned seed = 2, const std::string& name = "vqbet-demo", bool real_robot = false);

struct LoopbackOptions {
  std::string encoder_dir, policy_dir;  ///< absolute paths
  int views = 1;
  double rate_hz = 5.0;
  uint32_t domain_id = 0;
  std::string partition, cyclone_config;
  double chunk_deadline_ms = 2000, chunk_lease_ms = 3000, max_chunk_age_ms = 2000;
  /// Precision of the camera-encoder's and the policy-trunk's products on
  /// their CPU backends: "fp32" or "bf16" (engine::make_backend).
  std::string precision = "fp32";
  /// More policies for the trunk's registry: {encoder folder, checkpoint} (hot swaps).
  std::vector<std::pair<std::string, std::string>> more_policies;
};
/// Writes the three service configs and `loopback.deploy.pbtxt` (all three
/// services on localhost, SimFranka, synthetic 320x240 cameras) into
/// `run_dir`; returns the deployment file.
std::string write_loopback_deployment(const std::string& run_dir, const LoopbackOptions& options);

/// The simulated cell on this host: pp_sim_world, pp_franka_bridge
/// (SIM_WORLD) and either the scripted expert or camera-encoder +
/// policy-trunk on the rendered front and wrist views (224x224).
struct SimCellOptions {
  std::string task;
  bool simulated_time = true;
  long long episodes = 5, first_seed = 0;
  double episode_s = 0;           ///< 0: the task's limit
  int image_size = 224;           ///< the cameras render image_size x image_size
  std::string video;              ///< MP4 of the front view (absolute path), empty: none
  bool recorder = false;          ///< a pp_record joins: both views, the world waits for it, states at 1 kHz
  bool policy = false;            ///< camera-encoder + policy-trunk instead of the expert
  std::string encoder_dir, checkpoint_dir;  ///< absolute paths (policy)
  uint32_t domain_id = 0;
  std::string partition, cyclone_config;
};
/// Writes the service configs and `sim_cell.deploy.pbtxt` into `run_dir`;
/// returns the deployment file. The encoder id is the encoder folder's name.
std::string write_sim_cell_deployment(const std::string& run_dir, const SimCellOptions& options);

}  // namespace pp::launch
