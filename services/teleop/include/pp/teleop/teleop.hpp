#pragma once
/// @file
/// The teleoperation state machine: deadman gating, the commanded
/// end-effector target integrated from the velocity command, motion and
/// hold chunks, the gripper, episode start / end. Pure logic: times and
/// robot states are passed in (the service does the I/O; the unit tests
/// drive it directly).
///
/// Engaged (motion commanded) only while the deadman is held, the input
/// device is present and has reported within input_timeout, and a RobotState
/// of the cell arrived within state_timeout. Engaging starts from the
/// measured pose (RobotState.O_T_EE), never from an older target. Leaving
/// the engaged state yields one hold chunk (the current target, constant,
/// hold_ms long) and then nothing: the bridge's trajectory end and chunk
/// deadline hold the robot. The target is only ever integrated while engaged.

#include <array>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "pp/teleop/mapping.hpp"

namespace pp::teleop {

struct TeleopOptions {
  int horizon = 16;
  int64_t dt_ns = 10'000'000;
  int64_t hold_ns = 500'000'000;
  std::array<double, 3> box_min{0.25, -0.35, 0.05}, box_max{0.75, 0.35, 0.70};
  double max_lead_m = 0.05, max_lead_rad = 0.3;
  double gripper_open_m = 0.08, gripper_closed_m = 0.0;
  bool tool_frame = false;           ///< angular velocity about the end effector's axes
  int64_t state_timeout_ns = 500'000'000;
  int64_t input_timeout_ns = 0;      ///< 0: never
  int64_t max_step_ns = 100'000'000; ///< longest integration step (a stalled loop does not jump)
};

TeleopOptions options_from_config(const config::TeleopConfig& cfg);
/// input_timeout_ms of the config, or the kind's default (1000 ms for
/// SPACEMOUSE and KEYBOARD, 0 = never for GAMEPAD).
double input_timeout_ms(const config::TeleopConfig& cfg);

/// A pose: position and rotation matrix (row-major) in the base frame.
struct Pose {
  std::array<double, 3> p{};
  std::array<double, 9> R{1, 0, 0, 0, 1, 0, 0, 0, 1};
};
/// From RobotState.O_T_EE (column-major 4x4).
Pose pose_from_column_major(const double* T) noexcept;
/// Rotation vector (axis x angle, |angle| <= pi) of a rotation matrix.
std::array<double, 3> rotation_vector(const std::array<double, 9>& R) noexcept;

/// A chunk to publish: ACTION_SPACE_EE_ABSOLUTE_POSE rows [x y z rx ry rz gripper].
struct ChunkOut {
  int64_t t0_ns = 0, dt_ns = 0;
  uint32_t epoch = 0;
  uint32_t horizon = 0;
  bool hold = false;
  std::vector<float> payload;
};

enum class Why : uint8_t { kNone, kReleased, kDeviceLost, kInputTimeout, kStateStale };
const char* to_string(Why w) noexcept;

struct TeleopInput {
  bool deadman = false;
  bool device_ok = true;
  Velocity velocity;
  int64_t last_event_ns = 0;  ///< monotonic
};

/// What one update() did.
struct TeleopStep {
  std::optional<ChunkOut> chunk;
  bool engaged = false;           ///< engaged in this update
  Why disengaged = Why::kNone;    ///< left the engaged state, and why
  bool refused = false;           ///< the deadman asked, no fresh RobotState (once per press)
};

class Teleop {
 public:
  explicit Teleop(TeleopOptions options);
  /// A RobotState of the cell: O_T_EE (column-major), gripper width, when
  /// it was received (monotonic).
  void on_state(const double* O_T_EE, double gripper_width_m, int64_t mono_ns) noexcept;
  /// Evaluates the input. `clock_ns`: the chunk clock (wall or simulated);
  /// `mono_ns`: for the timeouts. `tick`: the publishing period is due:
  /// integrate and emit a motion chunk when engaged. Without `tick` only
  /// transitions happen (an engage emits its first chunk, a disengage its
  /// hold chunk, at once).
  TeleopStep update(const TeleopInput& in, int64_t clock_ns, int64_t mono_ns, bool tick);
  /// A gripper button: applied while engaged (returns false, ignored, otherwise).
  bool gripper(Action a) noexcept;

  bool engaged() const noexcept { return engaged_; }
  const Pose& target() const noexcept { return target_; }
  double gripper_command() const noexcept { return gripper_cmd_; }
  bool state_fresh(int64_t mono_ns) const noexcept;
  uint32_t epoch() const noexcept { return epoch_; }

 private:
  ChunkOut chunk(const Velocity& vel, int64_t clock_ns, bool hold) const;
  void integrate(const Velocity& vel, double dt_s) noexcept;

  TeleopOptions opt_;
  bool have_state_ = false;
  Pose measured_;
  double measured_gripper_ = 0;
  int64_t state_ns_ = 0;
  bool engaged_ = false;
  bool need_release_ = false;  // after a stale-state hold or a refusal: press again
  Pose target_;
  double gripper_cmd_ = 0;
  int64_t last_clock_ns_ = 0;
  uint32_t epoch_ = 0;
};

/// Episode buttons -> EpisodeEvents: START when none runs, END (success or
/// failure) of the running one. Other presses are ignored, with a reason.
class EpisodeControl {
 public:
  explicit EpisodeControl(uint64_t first_id) : next_id_(first_id) {}
  struct Event {
    bool start = false, success = false;
    uint64_t episode_id = 0;
    int64_t start_ns = 0, end_ns = 0;
    std::string reason;
  };
  /// `a` is EPISODE_START / _SUCCESS / _FAILURE at `clock_ns`. nullopt (and
  /// `why`) when it does not apply now.
  std::optional<Event> on_action(Action a, int64_t clock_ns, std::string& why);
  bool running() const noexcept { return running_; }
  uint64_t current() const noexcept { return running_ ? next_id_ - 1 : 0; }

 private:
  uint64_t next_id_;
  bool running_ = false;
  int64_t start_ns_ = 0;
};

}  // namespace pp::teleop
