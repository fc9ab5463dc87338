#pragma once
/// @file
/// The simulated robot cell: a MuJoCo model of a Franka Panda with its
/// hand on a table, task objects, and the joint-level controller of the
/// real robot. No DDS here: WorldService (service.hpp) puts it on the wire;
/// tests and benchmarks step it directly.
///
/// Control: every control cycle (1 kHz) takes a joint-position command, as
/// the bridge sends the real robot, and applies Franka's joint impedance
/// law: tau = K (q_d - q) + D (dq_d - dq) + c(q, dq) + g(q), where dq_d is
/// the commanded velocity (finite difference of commands), c + g the
/// model's Coriolis and gravity torques (gravity compensated, as on the
/// robot), D = 2 * zeta * sqrt(K * M_jj(q)) from the model's joint-space
/// inertia, torques clipped to the datasheet. Gains: kDefaultStiffness
/// (Franka's default joint impedance). The hand: each finger a position
/// servo on half the commanded width, which moves at 0.1 m/s, force
/// limited to 70 N. The command stream is checked as the robot checks it
/// (position, velocity, acceleration and jerk limits by finite differences):
/// a violation is a reflex, the arm brakes and reports error flags until
/// the world resets it.

#include <array>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "pp/util/rng.hpp"

struct mjModel_;
struct mjData_;

namespace pp::sim_world {

constexpr int kJoints = 7;
using Joints = std::array<double, kJoints>;
using Vec3 = std::array<double, 3>;
using Quat = std::array<double, 4>;  ///< w x y z

/// Franka's default joint impedance (Nm/rad) and the datasheet torque limits.
inline constexpr Joints kDefaultStiffness{3000, 3000, 3000, 2500, 2500, 2000, 2000};
inline constexpr Joints kTorqueLimits{87, 87, 87, 87, 12, 12, 12};
/// The "ready" pose.
inline constexpr Joints kReadyPose{0.0, -0.785398163, 0.0, -2.35619449, 0.0, 1.57079633, 0.785398163};

/// ROBOT_ERROR_RESET of idl/patch_policy.idl: the arm is being reset
/// between episodes.
inline constexpr uint64_t kErrorReset = 128;

struct WorldOptions {
  std::string mjcf_dir;          ///< folder with <task>.xml, cell.xml, panda.xml
  std::string task = "push_cube";
  int64_t period_ns = 1'000'000; ///< control period (a multiple of the model's timestep)
  Joints stiffness = kDefaultStiffness;
  double damping_ratio = 1.0;
  Joints q0 = kReadyPose;
  double gripper0_m = 0.08;
};

struct ArmCommand {
  Joints q{};
  double gripper_width_m = 0.08;
};

struct ArmState {
  Joints q{}, dq{}, tau{};
  double gripper_width_m = 0;
  uint64_t error_flags = 0;
};

struct Pose3 {
  std::string name;
  Vec3 p{};
  Quat q{1, 0, 0, 0};
};

/// What the task's success test sees and the expert may read.
struct TaskState {
  std::vector<Pose3> objects;  ///< cube_a[, cube_b]
  std::vector<Pose3> targets;  ///< target square / platform top
  bool success = false;
};

class Task;

class World {
 public:
  /// Loads <mjcf_dir>/<task>.xml. Throws pp::ConfigError naming the task
  /// (unknown: the known ones) or the file and MuJoCo's message.
  explicit World(const WorldOptions& options);
  ~World();
  World(const World&) = delete;
  World& operator=(const World&) = delete;

  /// New episode: arm at q0, gripper open, objects placed from `seed`.
  void reset(uint64_t seed);
  /// One control cycle with this command. A non-finite command is refused
  /// (the last good one is kept, counted); a limit violation is a reflex;
  /// a physics blow-up (MuJoCo reset the state) sets ROBOT_ERROR_REFLEX
  /// and fault() says what happened. `fresh` false: no new command arrived
  /// this cycle (a lost packet): the last one is applied again, and the
  /// derivative checks span the gap and restart after it, as SimFranka
  /// models the robot. `skipped` > 0: this command follows the previous
  /// one after that many commands the robot never received (also a gap).
  const ArmState& step(const ArmCommand& command, bool fresh = true, uint64_t skipped = 0);
  const ArmState& state() const noexcept { return state_; }
  /// Clears a reflex (the arm holds where it is).
  void recover() noexcept;
  /// Puts the arm at `q` at rest, the command stream restarting there
  /// (tests and tools; an episode starts with reset()).
  void teleport(const Joints& q);

  TaskState task_state() const;
  Vec3 tcp_position() const;
  /// Simulated time since the episode started, control cycles since it started.
  int64_t episode_time_ns() const noexcept { return cycles_ * opt_.period_ns; }
  uint64_t cycles() const noexcept { return cycles_; }
  uint64_t seed() const noexcept { return seed_; }
  const std::string& task() const noexcept { return opt_.task; }
  double episode_limit_s() const noexcept;
  /// Empty when healthy; else why the robot stopped (limit, NaN, blow-up).
  const std::string& fault() const noexcept { return fault_; }

  uint64_t refused_commands() const noexcept { return refused_; }
  uint64_t limit_violations() const noexcept { return violations_; }
  uint64_t blowups() const noexcept { return blowups_; }
  uint64_t missed_commands() const noexcept { return missed_; }

  /// Checks a camera name against the model (throws pp::ConfigError
  /// listing the model's cameras).
  int camera_id(const std::string& name) const;
  std::vector<std::string> camera_names() const;

  const mjModel_* model() const noexcept { return m_; }
  const mjData_* data() const noexcept { return d_; }

  /// Names of the tasks.
  static std::vector<std::string> tasks();

 private:
  void check_command(const ArmCommand& c);
  WorldOptions opt_;
  mjModel_* m_ = nullptr;
  mjData_* d_ = nullptr;
  std::unique_ptr<Task> task_;
  int substeps_ = 1;
  int arm_qpos_[kJoints]{}, arm_dof_[kJoints]{}, finger_qpos_[2]{}, finger_dof_[2]{}, tcp_site_ = -1;
  ArmState state_;
  ArmCommand last_cmd_;
  Joints last_v_{}, last_a_{};
  int cmds_since_reset_ = 0;
  int since_cmd_ = 1;  // cycles since the last fresh command
  int resync_ = 0;     // fresh commands until acceleration and jerk are checked again after a gap
  uint64_t missed_ = 0;
  double grip_target_ = 0.08;
  uint64_t cycles_ = 0, seed_ = 0, refused_ = 0, violations_ = 0, blowups_ = 0;
  int warn_seen_[3]{};
  std::string fault_;
  friend class Task;
};

/// One task: object placement from a seed and the success test, on the
/// simulator's state.
class Task {
 public:
  virtual ~Task() = default;
  virtual void reset(World& w, mjModel_* m, mjData_* d, uint64_t seed) = 0;
  virtual TaskState evaluate(const mjModel_* m, const mjData_* d) const = 0;
  virtual double limit_s() const = 0;
  static std::unique_ptr<Task> make(const std::string& name, const mjModel_* m);
};

/// The seeded numbers of resets: SplitMix64 with the seed spread over its
/// state.
class Rng : public SplitMix64 {
 public:
  explicit Rng(uint64_t seed) : SplitMix64(seed * 0x9E3779B97F4A7C15ull + 0x632BE59BD9B4E019ull) {}
};

}  // namespace pp::sim_world
