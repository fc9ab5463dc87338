#pragma once
/// @file
/// The franka-bridge service: ActionChunk -> ChunkGate (checks, IK, joint
/// plan) -> lock-free handoff -> Controller on the control thread (1 kHz,
/// jerk-limited, safety-checked) -> RobotBackend (SimFranka or libfranka).
/// RobotState at state_rate_hz; ServiceStatus with every rejection and
/// watchdog event counted. DDS deadline missed or liveliness lost on the
/// chunk stream and the emergency-stop topic bring the robot to a hold.
///
/// Threads: the control thread (optionally SCHED_FIFO, memory locked,
/// pinned; it never touches DDS) and the thread that calls run() (DDS,
/// chunk checks, state and status publishing, fault recovery).

#include <memory>

#include "franka_bridge.pb.h"

namespace pp::franka_bridge {

class BridgeService {
 public:
  /// Creates the backend, the DDS endpoints and (when configured) takes the
  /// real-time resources; throws pp::ConfigError loudly when
  /// realtime.required and SCHED_FIFO or mlockall is denied.
  explicit BridgeService(const config::FrankaBridgeConfig& config);
  ~BridgeService();
  BridgeService(const BridgeService&) = delete;
  BridgeService& operator=(const BridgeService&) = delete;

  int run();
  void stop() noexcept;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace pp::franka_bridge
