#include "pp/sim_world/world.hpp"

#include <mujoco/mujoco.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>

#include "pp/util/error.hpp"

namespace pp::sim_world {

namespace {

// Franka's datasheet, the same values the bridge plans within.
constexpr Joints kQMin{-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973};
constexpr Joints kQMax{2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973};
constexpr Joints kDqMax{2.1750, 2.1750, 2.1750, 2.1750, 2.6100, 2.6100, 2.6100};
constexpr Joints kDdqMax{15, 7.5, 10, 12.5, 15, 20, 20};
constexpr Joints kDddqMax{7500, 3750, 5000, 6250, 7500, 10000, 10000};
constexpr double kGripperSpeed = 0.1;  // m/s
constexpr double kGripperMax = 0.08;
// ROBOT_ERROR_* of idl/patch_policy.idl
constexpr uint64_t kErrPosition = 1, kErrVelocity = 2, kErrAcceleration = 4, kErrReflex = 32;

int id_of(const mjModel* m, mjtObj type, const char* name, const std::string& file) {
  const int id = mj_name2id(m, type, name);
  if (id < 0) throw ConfigError(file + ": the model has no " + mju_type2Str(type) + " '" + name + "'");
  return id;
}

}  // namespace

std::vector<std::string> World::tasks() { return {"push_cube", "pick_place", "stack"}; }

World::World(const WorldOptions& o) : opt_(o) {
  const auto known = tasks();
  if (std::find(known.begin(), known.end(), o.task) == known.end()) {
    throw ConfigError("task: unknown task '" + o.task + "' (known: push_cube, pick_place, stack)");
  }
  const std::string file = (std::filesystem::path(o.mjcf_dir) / (o.task + ".xml")).string();
  if (!std::filesystem::exists(file)) throw ConfigError("mjcf_dir: " + file + " does not exist");
  char err[1024] = "";
  m_ = mj_loadXML(file.c_str(), nullptr, err, sizeof(err));
  if (m_ == nullptr) throw ConfigError("MJCF " + file + ": " + err);
  d_ = mj_makeData(m_);
  const double ts = m_->opt.timestep;
  const double per = static_cast<double>(o.period_ns) * 1e-9;
  substeps_ = static_cast<int>(std::lround(per / ts));
  if (substeps_ < 1 || std::fabs(substeps_ * ts - per) > 1e-9) {
    throw ConfigError("MJCF " + file + ": option timestep " + std::to_string(ts) +
                      " s does not divide the control period " + std::to_string(per) + " s");
  }
  for (int j = 0; j < kJoints; ++j) {
    const std::string n = "joint" + std::to_string(j + 1);
    const int jid = id_of(m_, mjOBJ_JOINT, n.c_str(), file);
    arm_qpos_[j] = m_->jnt_qposadr[jid];
    arm_dof_[j] = m_->jnt_dofadr[jid];
  }
  const char* fingers[2] = {"finger_left", "finger_right"};
  for (int f = 0; f < 2; ++f) {
    const int jid = id_of(m_, mjOBJ_JOINT, fingers[f], file);
    finger_qpos_[f] = m_->jnt_qposadr[jid];
    finger_dof_[f] = m_->jnt_dofadr[jid];
    id_of(m_, mjOBJ_ACTUATOR, fingers[f], file);
  }
  if (m_->nu != 2) throw ConfigError("MJCF " + file + ": expected the 2 finger actuators, got " + std::to_string(m_->nu));
  tcp_site_ = id_of(m_, mjOBJ_SITE, "tcp", file);
  task_ = Task::make(o.task, m_);
  reset(0);
}

World::~World() {
  if (d_ != nullptr) mj_deleteData(d_);
  if (m_ != nullptr) mj_deleteModel(m_);
}

double World::episode_limit_s() const noexcept { return task_->limit_s(); }

void World::reset(uint64_t seed) {
  seed_ = seed;
  mj_resetData(m_, d_);
  for (int j = 0; j < kJoints; ++j) d_->qpos[arm_qpos_[j]] = opt_.q0[static_cast<size_t>(j)];
  const double g = std::clamp(opt_.gripper0_m, 0.0, kGripperMax);
  for (int f = 0; f < 2; ++f) d_->qpos[finger_qpos_[f]] = g / 2;
  task_->reset(*this, m_, d_, seed);
  mj_forward(m_, d_);
  state_ = ArmState{};
  for (int j = 0; j < kJoints; ++j) state_.q[static_cast<size_t>(j)] = d_->qpos[arm_qpos_[j]];
  state_.gripper_width_m = g;
  last_cmd_.q = state_.q;
  last_cmd_.gripper_width_m = g;
  grip_target_ = g;
  last_v_ = last_a_ = Joints{};
  cmds_since_reset_ = 0;
  since_cmd_ = 1;
  resync_ = 0;
  cycles_ = 0;
  fault_.clear();
  for (int w = 0; w < 3; ++w) warn_seen_[w] = d_->warning[mjWARN_BADQPOS + w].number;
}

void World::teleport(const Joints& q) {
  for (int j = 0; j < kJoints; ++j) {
    d_->qpos[arm_qpos_[j]] = q[static_cast<size_t>(j)];
    d_->qvel[arm_dof_[j]] = 0;
  }
  mj_forward(m_, d_);
  state_.q = q;
  state_.dq = Joints{};
  last_cmd_.q = q;
  last_v_ = last_a_ = Joints{};
  cmds_since_reset_ = 0;
}

void World::recover() noexcept {
  state_.error_flags = 0;
  fault_.clear();
  for (int j = 0; j < kJoints; ++j) last_cmd_.q[static_cast<size_t>(j)] = d_->qpos[arm_qpos_[j]];
  last_v_ = last_a_ = Joints{};
  cmds_since_reset_ = 0;
}

void World::check_command(const ArmCommand& c) {
  const double h = static_cast<double>(opt_.period_ns) * 1e-9 * since_cmd_;
  // After lost commands the derivative estimates restart: acceleration and
  // jerk are checked again from the fourth command on (as SimFranka).
  if (since_cmd_ > 1) resync_ = 3;
  since_cmd_ = 1;
  uint64_t bad = 0;
  Joints v{}, a{};
  size_t worst = 0;
  for (size_t j = 0; j < kJoints; ++j) {
    if (c.q[j] < kQMin[j] || c.q[j] > kQMax[j]) bad |= kErrPosition, worst = j;
    v[j] = (c.q[j] - last_cmd_.q[j]) / h;
    a[j] = (v[j] - last_v_[j]) / h;
    const double jerk = (a[j] - last_a_[j]) / h;
    if (std::fabs(v[j]) > kDqMax[j] * 1.0001) bad |= kErrVelocity, worst = j;
    // Derivatives need history: acceleration from the 2nd command after a
    // reset, jerk from the 3rd.
    if (resync_ == 0 && cmds_since_reset_ >= 2 && std::fabs(a[j]) > kDdqMax[j] * 1.0001) bad |= kErrAcceleration, worst = j;
    if (resync_ == 0 && cmds_since_reset_ >= 3 && std::fabs(jerk) > kDddqMax[j] * 1.0001) bad |= kErrAcceleration, worst = j;
  }
  if (bad != 0) {
    ++violations_;
    state_.error_flags |= bad;
    fault_ = "command of cycle " + std::to_string(cycles_) + " exceeds the limits of joint " + std::to_string(worst + 1) +
             " (q " + std::to_string(c.q[worst]) + " rad, v " + std::to_string(v[worst]) + " rad/s, a " +
             std::to_string(a[worst]) + " rad/s^2)";
    return;
  }
  last_v_ = v;
  last_a_ = a;
  last_cmd_ = c;
  ++cmds_since_reset_;
  if (resync_ > 0) --resync_;
}

const ArmState& World::step(const ArmCommand& command, bool fresh, uint64_t skipped) {
  ++cycles_;
  if (fresh && skipped > 0) {
    missed_ += skipped;
    since_cmd_ = std::max<int>(since_cmd_, static_cast<int>(std::min<uint64_t>(skipped, 1000)) + 1);
  }
  bool finite = std::isfinite(command.gripper_width_m);
  for (double q : command.q) finite = finite && std::isfinite(q);
  if (!fresh) {
    ++missed_;
    ++since_cmd_;
  } else if (!finite) {
    ++refused_;
  } else if (state_.error_flags == 0) {
    check_command(command);
  }
  const double dt = static_cast<double>(opt_.period_ns) * 1e-9;
  const bool stopped = state_.error_flags != 0;
  // Commanded velocity (zero while stopped: the arm brakes where it is).
  Joints qd = last_cmd_.q, dqd = stopped ? Joints{} : last_v_;
  if (stopped) {
    for (int j = 0; j < kJoints; ++j) qd[static_cast<size_t>(j)] = d_->qpos[arm_qpos_[j]];
  }
  const double gw = std::clamp(stopped ? grip_target_ : last_cmd_.gripper_width_m, 0.0, kGripperMax);
  grip_target_ += std::clamp(gw - grip_target_, -kGripperSpeed * dt, kGripperSpeed * dt);
  for (int s = 0; s < substeps_; ++s) {
    mj_step1(m_, d_);
    for (int j = 0; j < kJoints; ++j) {
      const size_t J = static_cast<size_t>(j);
      const int dof = arm_dof_[j];
      const double mjj = d_->qM[m_->dof_Madr[dof]];
      const double k = opt_.stiffness[J], damp = 2 * opt_.damping_ratio * std::sqrt(k * mjj);
      double tau = k * (qd[J] - d_->qpos[arm_qpos_[j]]) + damp * (dqd[J] - d_->qvel[dof]) + d_->qfrc_bias[dof];
      tau = std::clamp(tau, -kTorqueLimits[J], kTorqueLimits[J]);
      d_->qfrc_applied[dof] = tau;
      state_.tau[J] = tau;
    }
    for (int f = 0; f < 2; ++f) {
      d_->ctrl[f] = grip_target_ / 2;
      d_->qfrc_applied[finger_dof_[f]] = d_->qfrc_bias[finger_dof_[f]];  // the hand's own weight
    }
    mj_step2(m_, d_);
  }
  // MuJoCo resets the state itself when the integration blows up (bad
  // qpos / qvel / qacc warnings); report that as a reflex.
  for (int w = 0; w < 3; ++w) {
    if (d_->warning[mjWARN_BADQPOS + w].number != warn_seen_[w]) {
      warn_seen_[w] = d_->warning[mjWARN_BADQPOS + w].number;
      ++blowups_;
      state_.error_flags |= kErrReflex;
      fault_ = std::string("physics blow-up at cycle ") + std::to_string(cycles_) + " (MuJoCo: " +
               (w == 0 ? "bad qpos" : w == 1 ? "bad qvel" : "bad qacc") + ", DOF " +
               std::to_string(d_->warning[mjWARN_BADQPOS + w].lastinfo) + "); the state was reset";
    }
  }
  for (int j = 0; j < kJoints; ++j) {
    state_.q[static_cast<size_t>(j)] = d_->qpos[arm_qpos_[j]];
    state_.dq[static_cast<size_t>(j)] = d_->qvel[arm_dof_[j]];
  }
  state_.gripper_width_m = d_->qpos[finger_qpos_[0]] + d_->qpos[finger_qpos_[1]];
  return state_;
}

TaskState World::task_state() const { return task_->evaluate(m_, d_); }

Vec3 World::tcp_position() const {
  const double* p = d_->site_xpos + 3 * tcp_site_;
  return {p[0], p[1], p[2]};
}

int World::camera_id(const std::string& name) const {
  const int id = mj_name2id(m_, mjOBJ_CAMERA, name.c_str());
  if (id < 0) {
    std::string known;
    for (const auto& n : camera_names()) known += (known.empty() ? "" : ", ") + n;
    throw ConfigError("camera '" + name + "': the model has no such camera (cameras: " + known + ")");
  }
  return id;
}

std::vector<std::string> World::camera_names() const {
  std::vector<std::string> out;
  for (int i = 0; i < m_->ncam; ++i) out.emplace_back(mj_id2name(m_, mjOBJ_CAMERA, i));
  return out;
}

}  // namespace pp::sim_world
