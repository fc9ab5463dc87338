#pragma once
/// @file
/// The bridge's real-time part: chunk scheduling, jerk-limited motion
/// generation at the control rate, the safety check right before each
/// command leaves, and the watchdog states.
///
/// Threads: on_cycle() runs on the control thread and never blocks, locks,
/// logs or allocates (tests/test_franka_bridge.cpp counts allocations over
/// 10,000 cycles). submit(), request_hold(), set_estop() and snapshot() are
/// for one other (non-real-time) thread: plans arrive through a lock-free
/// single-producer queue, state leaves through a seqlock.

#include <array>
#include <atomic>
#include <cstddef>
#include <cstdint>
#include <type_traits>

#include "pp/franka_bridge/robot.hpp"
#include "pp/msgs/chunk_contract.hpp"

namespace pp::franka_bridge {

/// Watchdog / execution state (the order of pp_msg ControlMode).
enum class BridgeMode : uint8_t { kIdle, kHold, kTrajectory, kDecelerating, kEmergencyStop, kFault };
const char* to_string(BridgeMode m) noexcept;

enum class ExecMode : uint8_t {
  kRecedingHorizon,  ///< execute `receding_steps` steps of a chunk, then switch to the newest
  kTemporalEnsemble, ///< ACT: weights exp(-decay * i) over the chunks covering now, i = 0 the oldest
  kAverage,          ///< VQ-BeT: uniform average of the chunks covering now
};

constexpr int kMaxSteps = static_cast<int>(msgs::kChunkMaxSteps);  ///< steps per chunk (the chunk contract)
constexpr int kMaxPlans = 8;   ///< chunks kept for ensembling

/// A chunk in joint space with absolute times: step k at t0 + k dt.
struct Plan {
  uint64_t seq = 0;
  uint32_t epoch = 0;
  int64_t t0_ns = 0, dt_ns = 0;
  int64_t received_ns = 0;  ///< steps due before received + execution margin are dropped
  int steps = 0;
  std::array<Joints, kMaxSteps> q{};
  std::array<double, kMaxSteps> gripper{};
};

struct Workspace {
  std::array<double, 3> min{0.25, -0.35, 0.05}, max{0.75, 0.35, 0.70};  ///< TCP position box, m
};

struct ControllerConfig {
  ExecMode mode = ExecMode::kRecedingHorizon;
  int receding_steps = 8;
  double ensemble_decay = 0.01;
  int64_t margin_ns = 10'000'000;   ///< execution margin
  int64_t period_ns = 1'000'000;
  RobotLimits limits = panda_limits();
  double limit_scale = 0.9;          ///< the generator uses this share of the velocity/acceleration/jerk limits
  double position_margin_rad = 0.05; ///< targets stay this far inside the joint limits
  double ee_speed_scale = 0.8;       ///< the generator keeps the TCP below this share of ee_v_max
  double ee_accel_scale = 0.8;       ///< the generator keeps the TCP acceleration below this share of ee_a_max
  Workspace workspace;
  /// The generator slows the TCP towards each face of the workspace box so
  /// that it could stop at the face with this deceleration (m/s^2): the
  /// speed towards a face d metres away is at most sqrt(2 a d), and zero
  /// at or beyond it (outside the box the TCP may only move back in or
  /// along the faces).
  double workspace_braking_m_s2 = 3.0;
  /// Near a face the TCP speed along it is held to the same braking curve
  /// of the distance to the nearest face, but never below this crawl.
  double workspace_crawl_m_s = 0.1;
  /// The last check stops a command whose TCP is more than this outside the
  /// box and further out than the previous command's.
  double workspace_tolerance_m = 0.005;
  double position_gain = 30.0;       ///< 1/s, target tracking
  double velocity_gain = 60.0;       ///< 1/s
};

/// Hold reasons for request_hold().
enum HoldReason : uint32_t { kHoldDeadline = 1, kHoldLiveliness = 2, kHoldRejected = 4, kHoldOperator = 8 };

/// Monotonic counters, readable from any thread.
struct ControllerCounters {
  std::atomic<uint64_t> cycles{0}, plans_started{0}, plans_replaced{0}, trajectory_ends{0}, hold_requests{0},
      estops{0}, safety_violations{0}, workspace_stops{0}, tcp_limit_stops{0}, faults{0}, queue_full{0};
};

/// State of the latest cycle, for RobotState and ServiceStatus.
struct Snapshot {
  int64_t t_ns = 0;
  Joints q{}, dq{}, tau{}, q_cmd{}, dq_cmd{};
  double gripper_width_m = 0, gripper_cmd_m = 0;
  BridgeMode mode = BridgeMode::kIdle;
  uint64_t error_flags = 0;
  uint64_t active_seq = 0;
  uint32_t active_epoch = 0;
  uint64_t cycle = 0;  ///< control cycles so far (this one included)
};

static_assert(std::is_trivially_copyable_v<Snapshot>, "the seqlock copies Snapshot as words");

class Controller final : public CycleHandler {
 public:
  Controller(const ControllerConfig& config, const RobotSample& initial);

  // ---- non-real-time side ----
  /// Hands a plan to the control thread; false (counted) when the queue is full.
  bool submit(const Plan& plan) noexcept;
  /// Drops every plan and decelerates to a hold (bits of HoldReason).
  void request_hold(uint32_t reasons) noexcept;
  /// Engaged: decelerate, hold, accept no plans until released.
  void set_estop(bool engaged) noexcept;
  /// The latest cycle's state (retries while the control thread writes).
  Snapshot snapshot() const noexcept;
  const ControllerCounters& counters() const noexcept { return counters_; }
  const ControllerConfig& config() const noexcept { return cfg_; }
  /// True while the robot reports an error (the service then calls recover()).
  bool fault() const noexcept { return fault_.load(std::memory_order_relaxed); }

  // ---- control thread ----
  bool on_cycle(const RobotSample& sample, int64_t now_ns, JointCommand& command) noexcept override;
  /// The scheduled position at time t from the plans received so far (the
  /// scheduling math alone, before motion generation; false when no plan
  /// covers t). Control thread only; for tests and diagnostics.
  bool reference(int64_t t_ns, Joints& q) noexcept;
  BridgeMode mode() const noexcept { return mode_; }

 private:
  struct Target {
    Joints q{}, v{};
    double gripper = 0;
    bool valid = false;
  };
  void take_plans(int64_t now_ns) noexcept;
  /// advance: make the scheduling decisions (switch, splice) for t; false:
  /// evaluate the current schedule only (look-ahead).
  Target target_at(int64_t t_ns, bool advance) noexcept;
  bool plan_point(const Plan& p, int64_t t_ns, Joints& q, double& g) const noexcept;
  void generate(const Target* target, JointCommand& out) noexcept;
  /// Cartesian shaping of a desired joint velocity: TCP speed cap and the
  /// braking curves towards the workspace faces (in place).
  void shape_velocity(Joints& v_des, const std::array<double, 42>& J, const std::array<double, 3>& p) const noexcept;
  /// Keeps the next command's TCP acceleration (finite differences over the
  /// commands sent, as the last check computes it) below the generator's
  /// cap and its velocity towards each workspace face within the braking
  /// curve, by the smallest change of the joint accelerations `a` within
  /// [a_lo, a_hi] (in place). Also while braking.
  void limit_tcp(Joints& a, const Joints& a_lo, const Joints& a_hi, const std::array<double, 42>& J) const noexcept;
  /// Where limit_tcp() cannot bring the TCP acceleration under the limit
  /// (every joint at a bound): the largest step from the previous joint
  /// accelerations towards `a` that is within it, no further beyond a
  /// face's braking curve than `a` (in place).
  void fall_back_towards_previous(Joints& a, const Joints& a_lo, const Joints& a_hi) const noexcept;
  /// TCP velocity of the next command with joint accelerations `a`.
  std::array<double, 3> tcp_velocity_next(const Joints& a) const noexcept;
  enum class Check { kOk, kJoint, kWorkspace, kTcpSpeed, kTcpAccel };
  Check command_safe(const JointCommand& c) const noexcept;
  void publish(const RobotSample& s, int64_t now_ns) noexcept;

  ControllerConfig cfg_;
  ControllerCounters counters_;
  // Lock-free single-producer/single-consumer queue of plans.
  static constexpr int kQueue = 8;
  std::array<Plan, kQueue> queue_{};
  std::atomic<uint32_t> q_head_{0}, q_tail_{0};
  std::atomic<uint32_t> hold_request_{0};
  std::atomic<bool> estop_{false}, fault_{false};
  std::atomic<uint64_t> estop_events_{0};
  uint64_t estop_seen_ = 0;

  // control-thread state
  std::array<Plan, kMaxPlans> plans_{};
  int n_plans_ = 0;
  int active_ = -1;                  // receding horizon: the executing plan
  int64_t splice_t_ = 0;             // where the active plan was spliced in
  Joints splice_q_{};
  double splice_g_ = 0;
  BridgeMode mode_ = BridgeMode::kHold;
  Joints q_{}, v_{}, a_{};           // commanded trajectory state
  double gripper_ = 0;
  Joints hold_q_{};
  double hold_g_ = 0;
  Joints prev_q_{}, prev_v_{}, prev_a_{};  // of the last command sent (safety check)
  std::array<double, 3> prev_ee_{}, prev_ee_v_{};

  // seqlock-protected snapshot (control thread writes, any thread reads)
  static constexpr size_t kSnapWords = (sizeof(Snapshot) + 7) / 8;
  mutable std::atomic<uint64_t> snap_seq_{0};
  std::array<std::atomic<uint64_t>, kSnapWords> snap_words_{};
  Snapshot snap_{};  // control thread's staging copy
};

}  // namespace pp::franka_bridge
