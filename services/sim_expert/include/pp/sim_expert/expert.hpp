#pragma once
/// @file
/// Scripted experts of the simulated cell's tasks. Privileged: they read
/// object poses (SimWorldState) instead of images. Each observation gives
/// an end-effector trajectory (position, hand pointing down turned to the
/// cube's yaw, gripper width) with temporally correlated noise, as
/// OGBench's Cube data is generated; ExpertService publishes it as an
/// ActionChunk (ACTION_SPACE_EE_ABSOLUTE_POSE), so the bridge executes the
/// expert exactly like a learned policy and a recording holds exactly what
/// was commanded.

#include <array>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

namespace pp::sim_expert {

using Vec3 = std::array<double, 3>;

struct Observation {
  std::string task;
  uint64_t episode_id = 0, seed = 0;
  int64_t stamp_ns = 0;
  Vec3 tcp{};
  double gripper_width_m = 0;
  std::vector<std::pair<Vec3, double>> objects;  ///< position, yaw (rad)
  std::vector<Vec3> targets;
};

struct ExpertOptions {
  int horizon = 20;
  int64_t dt_ns = 50'000'000;
  double speed_m_s = 0.15;
  double noise_m = 0.004, noise_tau_s = 0.5;
  uint64_t noise_seed = 1;
};

/// One step of a chunk: [x y z rx ry rz gripper_width].
using Action = std::array<float, 7>;

class Expert {
 public:
  explicit Expert(const ExpertOptions& options);
  ~Expert();
  /// The trajectory for this observation (horizon steps from its stamp).
  /// Throws pp::Error for an unknown task. A new episode_id restarts the
  /// task's phases and the noise.
  const std::vector<Action>& plan(const Observation& obs);
  /// The phase the expert is in (logs, tests).
  const char* phase() const noexcept;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace pp::sim_expert
