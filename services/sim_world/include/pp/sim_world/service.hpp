#pragma once
/// @file
/// The simulated cell as a process (pp_sim_world): World (physics, task)
/// and Renderer (cameras) on DDS.
///
/// - Robot link: SimRobotState every control cycle to the franka-bridge's
///   SIM_WORLD backend, which answers with the SimJointCommand of that
///   cycle (the bridge's controller never knows it is a simulation).
/// - Cameras: CameraFrame per view at observation_rate_hz, capture_ns on
///   the simulation clock, exactly as a camera host publishes them;
///   CameraInfo (intrinsics, pose) per view.
/// - SimWorldState (privileged: object poses, success) with every
///   observation, SimClock, EpisodeEvent (start, end with success and
///   reason); EpisodeCommand resets or stops episodes.
///
/// Time: SIMULATED steps in lockstep with the bridge (every cycle waits for
/// its command) and, after each observation, waits until the bridge has
/// decided on (accepted or refused) a chunk computed from it, so a run
/// depends on the seed only.
/// REALTIME steps at wall-clock pace with whatever command arrived last.
/// Waits are bounded (wall clock): a silent bridge or producer ends the
/// episode with a reason; the world never blocks another process.

#include <memory>

#include "sim_world.pb.h"

namespace pp::sim_world {

class WorldService {
 public:
  explicit WorldService(const config::SimWorldConfig& config);
  ~WorldService();
  WorldService(const WorldService&) = delete;
  WorldService& operator=(const WorldService&) = delete;

  /// Runs episodes until stop() or the configured number is done; 0 on a
  /// clean stop.
  int run();
  void stop() noexcept;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

/// The MJCF folder of the source tree (the default of mjcf_dir).
const char* default_mjcf_dir() noexcept;

}  // namespace pp::sim_world
