#pragma once
/// @file
/// SimFranka: a kinematic Franka Panda behind the RobotBackend seam. It
/// executes joint-position commands like an ideal position controller (the
/// measured state follows the command one cycle later), checks every command
/// against the datasheet limits as the real robot does (a violation is a
/// reflex: the robot stops and reports an error until recover()), moves the
/// gripper at its rated speed, and can be stepped deterministically (tests)
/// or run in real time at its control rate (the service, benchmarks).
///
/// Faults can be injected: dropped cycles (commands not received; the robot
/// extrapolates, as libfranka tolerates lost packets) and reflex errors.

#include <atomic>
#include <cstdint>

#include "pp/franka_bridge/robot.hpp"

namespace pp::franka_bridge {

struct SimOptions {
  Joints q0{0.0, -0.785398163, 0.0, -2.35619449, 0.0, 1.57079633, 0.785398163};  ///< Franka's "ready" pose
  double gripper0_m = 0.04;
  int64_t period_ns = 1'000'000;
  bool realtime = true;  ///< run(): sleep to each period (else as fast as possible, simulated clock)
  int64_t start_ns = 0;  ///< simulated clock start for stepping (0: now)
};

class SimFranka final : public RobotBackend {
 public:
  explicit SimFranka(const SimOptions& options = {});

  const char* name() const noexcept override { return "SimFranka"; }
  RobotSample read() override { return state_; }
  void run(CycleHandler& handler) override;
  bool recover() override;
  void stop() noexcept override { stop_.store(true, std::memory_order_relaxed); }
  int64_t period_ns() const noexcept override { return opt_.period_ns; }

  /// One control cycle with this command (deterministic; the simulated clock
  /// advances by one period). Returns the state measured after it.
  const RobotSample& step(const JointCommand& command) noexcept;
  /// Simulated time of the next cycle (stepped mode).
  int64_t now_ns() const noexcept { return now_ns_; }

  // fault injection (any thread)
  void drop_next_cycles(int n) noexcept { drop_.store(n, std::memory_order_relaxed); }
  void inject_reflex() noexcept { reflex_.store(true, std::memory_order_relaxed); }

  /// Commands the robot refused (limit violations), cycles dropped.
  uint64_t violations() const noexcept { return violations_.load(std::memory_order_relaxed); }
  uint64_t dropped() const noexcept { return dropped_.load(std::memory_order_relaxed); }
  uint64_t cycles() const noexcept { return cycles_; }
  /// What the last violation exceeded (pp_msg ROBOT_ERROR_* bits).
  uint64_t last_violation() const noexcept { return last_violation_; }

 private:
  SimOptions opt_;
  RobotSample state_;
  Joints last_cmd_{}, last_v_{}, last_a_{};
  int since_cmd_ = 1;  // cycles since the last received command
  int resync_ = 0;     // commands until acceleration / jerk are checked again after a gap
  int64_t now_ns_ = 0;
  uint64_t cycles_ = 0, last_violation_ = 0;
  std::atomic<bool> stop_{false}, reflex_{false};
  std::atomic<int> drop_{0};
  std::atomic<uint64_t> violations_{0}, dropped_{0};
  std::atomic<bool> recover_request_{false};
};

}  // namespace pp::franka_bridge
