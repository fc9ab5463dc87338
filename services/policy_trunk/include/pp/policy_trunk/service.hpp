#pragma once
/// @file
/// The policy-trunk service: PatchFeatures (+ RobotState, Goal) -> rolling
/// window of T frames -> policy (trunk + action head) -> ActionChunk with
/// absolute times t_k = source capture time + k * dt.
///
/// Policies are registered per encoder (config `policies`); features are
/// served by the checkpoint registered for their encoder id and fingerprint,
/// and refused (nothing published, the reason on ServiceStatus) when none
/// matches or their shape differs from the checkpoint's observation spec.
/// Switching encoders (a hot swap upstream) switches the checkpoint, resets
/// the window and bumps the chunk epoch.
///
/// Image goals arrive as PatchFeatures of cell "<cell_id>/goal" (the goal
/// image encoded by the same encoder); vector goals as Goal samples.
/// Proprioception (checkpoints with proprio_dim 7 or 8): RobotState q_rad,
/// then gripper_width_m, from the newest state at the frame's arrival.
///
/// Threads: the one that calls run() does everything (receive, infer,
/// publish, status). stop() may be called from any thread.

#include <memory>

#include "policy_trunk.pb.h"

namespace pp::policy_trunk {

class PolicyService {
 public:
  /// Loads every registered checkpoint and creates the DDS endpoints. Throws
  /// pp::Error / pp::ConfigError / pp::dds::DdsError with context.
  explicit PolicyService(const config::PolicyTrunkConfig& config);
  ~PolicyService();
  PolicyService(const PolicyService&) = delete;
  PolicyService& operator=(const PolicyService&) = delete;

  /// Runs until stop(); returns the process exit code (0 = clean stop).
  int run();
  void stop() noexcept;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace pp::policy_trunk
