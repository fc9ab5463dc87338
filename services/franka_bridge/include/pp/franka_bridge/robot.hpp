#pragma once
/// @file
/// The robot seam: what the bridge's control loop needs from a robot, the
/// same for SimFranka and for a real Franka through libfranka.
///
/// The backend owns the timing (libfranka calls its control callback at
/// 1 kHz; SimFranka sleeps to the period, or is stepped by tests) and calls
/// CycleHandler::on_cycle once per period with the measured state; the
/// handler fills the joint-position command that leaves this cycle. The
/// handler runs on the real-time thread: it must not block, lock, log or
/// allocate.

#include <array>
#include <cstdint>

#include "pp/util/time.hpp"

namespace pp::franka_bridge {

constexpr int kJoints = 7;
using Joints = std::array<double, kJoints>;

/// Franka Panda limits from Franka's published datasheet (the values
/// libfranka's rate limiter uses).
struct RobotLimits {
  Joints q_min, q_max;  ///< rad
  Joints dq_max;        ///< rad/s
  Joints ddq_max;       ///< rad/s^2
  Joints dddq_max;      ///< rad/s^3
  double ee_v_max = 1.7;      ///< m/s, translational
  double ee_a_max = 13.0;     ///< m/s^2, translational
  double ee_w_max = 2.5;      ///< rad/s, rotational
  double gripper_max_m = 0.08;
  double gripper_speed_m_s = 0.1;
};
RobotLimits panda_limits() noexcept;

/// Measured state of one cycle.
struct RobotSample {
  Joints q{}, dq{}, tau{};
  double gripper_width_m = 0;
  uint64_t error_flags = 0;  ///< pp_msg ROBOT_ERROR_* bits; non-zero: the robot stopped itself
};

/// What leaves a cycle.
struct JointCommand {
  Joints q{};
  double gripper_width_m = 0;
};

class CycleHandler {
 public:
  virtual ~CycleHandler() = default;
  /// One control period: `now_ns` (CLOCK_REALTIME, the time chunk steps are
  /// scheduled in) and the measured state in; the command out. Return false
  /// to end run().
  virtual bool on_cycle(const RobotSample& sample, int64_t now_ns, JointCommand& command) noexcept = 0;
};

class RobotBackend {
 public:
  virtual ~RobotBackend() = default;
  virtual const char* name() const noexcept = 0;
  /// The state before control starts.
  virtual RobotSample read() = 0;
  /// Runs the control loop until the handler returns false or stop() is
  /// called; returns normally, throws pp::Error when the robot cannot be
  /// controlled at all (connection lost).
  virtual void run(CycleHandler& handler) = 0;
  /// Clears a reflex / error state (the robot stopped itself). Returns
  /// whether the robot is ready again.
  virtual bool recover() = 0;
  /// Makes run() return at the next cycle (also when called before run());
  /// any thread.
  virtual void stop() noexcept = 0;
  /// True when run() recovers from reflexes itself (libfranka: recovery must
  /// happen on the control thread); else the service calls recover().
  virtual bool recovers_itself() const noexcept { return false; }
  /// Control period.
  virtual int64_t period_ns() const noexcept = 0;
  /// "Now" in the time chunk steps are scheduled in: CLOCK_REALTIME for a
  /// real robot; a simulated cell's clock (the stamp of its newest state)
  /// for one in simulated time. The chunk checks use it.
  virtual int64_t clock_ns() const noexcept { return wall_ns(); }
  /// A chunk computed from the observation captured at `source_capture_ns`
  /// was decided on: accepted (its plan is queued for the next cycle) or
  /// refused. A simulated cell in simulated time waits for this.
  virtual void on_chunk_decided(int64_t /*source_capture_ns*/) noexcept {}
};

}  // namespace pp::franka_bridge
