#include "pp/franka_bridge/sim_franka.hpp"

#include <time.h>

#include <algorithm>
#include <cmath>

#include "patch_policy.h"
#include "pp/util/time.hpp"

namespace pp::franka_bridge {

SimFranka::SimFranka(const SimOptions& o) : opt_(o) {
  state_.q = o.q0;
  state_.gripper_width_m = o.gripper0_m;
  last_cmd_ = o.q0;
  now_ns_ = o.start_ns != 0 ? o.start_ns : wall_ns();
}

bool SimFranka::recover() {
  recover_request_.store(true, std::memory_order_release);
  return true;
}

const RobotSample& SimFranka::step(const JointCommand& c) noexcept {
  ++cycles_;
  now_ns_ += opt_.period_ns;
  const double dt = static_cast<double>(opt_.period_ns) * 1e-9;
  if (recover_request_.exchange(false, std::memory_order_acq_rel)) {
    state_.error_flags = 0;
    last_cmd_ = state_.q;
    last_v_ = last_a_ = Joints{};
    since_cmd_ = 1;
  }
  if (reflex_.exchange(false, std::memory_order_acq_rel)) state_.error_flags |= pp_msg_ROBOT_ERROR_REFLEX;
  if (state_.error_flags != 0) {  // stopped: commands are ignored until recovered
    state_.dq = Joints{};
    return state_;
  }
  if (int d = drop_.load(std::memory_order_relaxed); d > 0) {
    drop_.store(d - 1, std::memory_order_relaxed);
    dropped_.fetch_add(1, std::memory_order_relaxed);
    ++since_cmd_;
    resync_ = 3;
    for (size_t j = 0; j < kJoints; ++j) state_.q[j] += state_.dq[j] * dt;  // extrapolate
    return state_;
  }
  // The robot's own check of the command stream (finite differences over
  // the cycles since the last command it received).
  static const RobotLimits L = panda_limits();
  const double h = dt * since_cmd_;
  uint64_t bad = 0;
  Joints v{}, a{};
  for (size_t j = 0; j < kJoints; ++j) {
    const double q = c.q[j];
    if (!std::isfinite(q) || q < L.q_min[j] || q > L.q_max[j]) bad |= pp_msg_ROBOT_ERROR_JOINT_POSITION_LIMIT;
    v[j] = (q - last_cmd_[j]) / h;
    a[j] = (v[j] - last_v_[j]) / h;
    const double jk = (a[j] - last_a_[j]) / h;
    if (!(std::fabs(v[j]) <= L.dq_max[j] * 1.0001)) bad |= pp_msg_ROBOT_ERROR_JOINT_VELOCITY_LIMIT;
    // After lost packets the derivative estimates restart: acceleration and
    // jerk are checked again from the fourth command on.
    if (resync_ == 0 && (!(std::fabs(a[j]) <= L.ddq_max[j] * 1.0001) || !(std::fabs(jk) <= L.dddq_max[j] * 1.0001))) {
      bad |= pp_msg_ROBOT_ERROR_JOINT_ACCELERATION_LIMIT;
    }
  }
  since_cmd_ = 1;
  if (resync_ > 0 && drop_.load(std::memory_order_relaxed) == 0) --resync_;
  if (bad != 0) {
    violations_.fetch_add(1, std::memory_order_relaxed);
    last_violation_ = bad;
    state_.error_flags |= bad;
    state_.dq = Joints{};
    return state_;
  }
  for (size_t j = 0; j < kJoints; ++j) {
    state_.dq[j] = (c.q[j] - state_.q[j]) / dt;
    state_.q[j] = c.q[j];
    state_.tau[j] = 0.0;
  }
  last_cmd_ = c.q;
  last_v_ = v;
  last_a_ = a;
  const double g = std::clamp(c.gripper_width_m, 0.0, L.gripper_max_m), step = L.gripper_speed_m_s * dt;
  state_.gripper_width_m += std::clamp(g - state_.gripper_width_m, -step, step);
  return state_;
}

void SimFranka::run(CycleHandler& handler) {
  // stop_ is not cleared here: a stop() that came before run() still counts.
  JointCommand cmd;
  cmd.q = state_.q;
  cmd.gripper_width_m = state_.gripper_width_m;
  timespec next;
  clock_gettime(CLOCK_MONOTONIC, &next);
  while (!stop_.load(std::memory_order_relaxed)) {
    if (opt_.realtime) {
      next.tv_nsec += static_cast<long>(opt_.period_ns);
      while (next.tv_nsec >= 1'000'000'000L) {
        next.tv_nsec -= 1'000'000'000L;
        ++next.tv_sec;
      }
      clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &next, nullptr);
    }
    const int64_t now = opt_.realtime ? wall_ns() : now_ns_;
    if (!handler.on_cycle(state_, now, cmd)) break;
    step(cmd);
    if (opt_.realtime) now_ns_ = wall_ns();
  }
}

}  // namespace pp::franka_bridge
