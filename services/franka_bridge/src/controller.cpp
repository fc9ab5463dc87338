// The control-thread half of the bridge. Everything here is bounded work on
// fixed-size state: no allocation, no locks, no system calls.

#include "pp/franka_bridge/controller.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>

#include "pp/franka_bridge/kinematics.hpp"

namespace pp::franka_bridge {

const char* to_string(BridgeMode m) noexcept {
  switch (m) {
    case BridgeMode::kIdle: return "idle";
    case BridgeMode::kHold: return "hold";
    case BridgeMode::kTrajectory: return "trajectory";
    case BridgeMode::kDecelerating: return "decelerating";
    case BridgeMode::kEmergencyStop: return "emergency_stop";
    case BridgeMode::kFault: return "fault";
  }
  return "?";
}

Controller::Controller(const ControllerConfig& config, const RobotSample& initial) : cfg_(config) {
  q_ = prev_q_ = hold_q_ = initial.q;
  v_ = a_ = prev_v_ = prev_a_ = Joints{};
  gripper_ = hold_g_ = initial.gripper_width_m;
  prev_ee_ = position(forward_kinematics(q_));
  mode_ = BridgeMode::kHold;
  snap_.q = snap_.q_cmd = initial.q;
  snap_.gripper_width_m = snap_.gripper_cmd_m = initial.gripper_width_m;
  snap_.mode = mode_;
  std::array<uint64_t, kSnapWords> words{};
  std::memcpy(words.data(), &snap_, sizeof(Snapshot));
  for (size_t i = 0; i < kSnapWords; ++i) snap_words_[i].store(words[i], std::memory_order_relaxed);
}

// ---------------------------------------------------------------- non-RT side

bool Controller::submit(const Plan& plan) noexcept {
  const uint32_t tail = q_tail_.load(std::memory_order_relaxed);
  if (tail - q_head_.load(std::memory_order_acquire) >= kQueue) {
    counters_.queue_full.fetch_add(1, std::memory_order_relaxed);
    return false;
  }
  queue_[tail % kQueue] = plan;
  q_tail_.store(tail + 1, std::memory_order_release);
  return true;
}

void Controller::request_hold(uint32_t reasons) noexcept {
  hold_request_.fetch_or(reasons, std::memory_order_release);
}

void Controller::set_estop(bool engaged) noexcept {
  // Engagements are counted, so one that is released before the next cycle
  // still stops the robot.
  if (engaged) estop_events_.fetch_add(1, std::memory_order_acq_rel);
  estop_.store(engaged, std::memory_order_release);
}

Snapshot Controller::snapshot() const noexcept {
  // Seqlock: the words are atomics (relaxed), so a torn read is detected by
  // the sequence check and never a data race.
  std::array<uint64_t, kSnapWords> words;
  for (;;) {
    const uint64_t a = snap_seq_.load(std::memory_order_acquire);
    if (a & 1u) continue;
    for (size_t i = 0; i < kSnapWords; ++i) words[i] = snap_words_[i].load(std::memory_order_relaxed);
    std::atomic_thread_fence(std::memory_order_acquire);
    if (snap_seq_.load(std::memory_order_relaxed) == a) break;
  }
  Snapshot s;
  std::memcpy(&s, words.data(), sizeof(Snapshot));
  return s;
}

// ------------------------------------------------------------------ RT side

void Controller::take_plans(int64_t now_ns) noexcept {
  uint32_t head = q_head_.load(std::memory_order_relaxed);
  const uint32_t tail = q_tail_.load(std::memory_order_acquire);
  for (; head != tail; ++head) {
    const Plan& p = queue_[head % kQueue];
    if (mode_ == BridgeMode::kEmergencyStop || mode_ == BridgeMode::kFault) continue;  // dropped
    // A new epoch (policy reset or switch) retires everything older.
    if (n_plans_ > 0 && p.epoch != plans_[static_cast<size_t>(n_plans_ - 1)].epoch) {
      n_plans_ = 0;
      active_ = -1;
    }
    if (n_plans_ == kMaxPlans) {  // full: drop the oldest plan that is not executing
      const int victim = active_ == 0 ? 1 : 0;
      std::copy(plans_.begin() + victim + 1, plans_.end(), plans_.begin() + victim);
      --n_plans_;
      if (active_ > victim) --active_;
    }
    plans_[static_cast<size_t>(n_plans_++)] = p;
  }
  q_head_.store(head, std::memory_order_release);
  (void)now_ns;
}

// Position of plan p at time t (linear between steps), for steps not
// dropped. False before its first kept step or after its last.
bool Controller::plan_point(const Plan& p, int64_t t, Joints& q, double& g) const noexcept {
  if (p.steps <= 0 || p.dt_ns <= 0) return false;
  const int64_t first_ok = p.received_ns + cfg_.margin_ns;
  int k0 = 0;
  while (k0 < p.steps && p.t0_ns + k0 * p.dt_ns < first_ok) ++k0;
  if (k0 >= p.steps) return false;
  const int64_t tk0 = p.t0_ns + k0 * p.dt_ns, tlast = p.t0_ns + (p.steps - 1) * p.dt_ns;
  if (t < tk0 || t > tlast) return false;
  const double s = static_cast<double>(t - p.t0_ns) / static_cast<double>(p.dt_ns);
  const int k = std::min(p.steps - 2, static_cast<int>(std::floor(s)));
  if (p.steps == 1 || k < 0) {
    q = p.q[static_cast<size_t>(p.steps - 1)];
    g = p.gripper[static_cast<size_t>(p.steps - 1)];
    return true;
  }
  const double f = std::clamp(s - k, 0.0, 1.0);
  for (int j = 0; j < kJoints; ++j) {
    q[static_cast<size_t>(j)] = (1 - f) * p.q[static_cast<size_t>(k)][static_cast<size_t>(j)] +
                                f * p.q[static_cast<size_t>(k + 1)][static_cast<size_t>(j)];
  }
  g = (1 - f) * p.gripper[static_cast<size_t>(k)] + f * p.gripper[static_cast<size_t>(k + 1)];
  return true;
}

Controller::Target Controller::target_at(int64_t t, bool advance) noexcept {
  Target tg;
  if (n_plans_ == 0) return tg;
  auto first_kept = [&](const Plan& p, int64_t& tk, int& k0) {
    k0 = 0;
    while (k0 < p.steps && p.t0_ns + k0 * p.dt_ns < p.received_ns + cfg_.margin_ns) ++k0;
    tk = p.t0_ns + k0 * p.dt_ns;
    return k0 < p.steps;
  };
  if (cfg_.mode == ExecMode::kRecedingHorizon) {
    const int newest = n_plans_ - 1;
    // Switch to the newest plan once the active one has run its k steps (or
    // ran out); the new plan is spliced in from where the command is now.
    bool switch_now = advance && active_ < 0;
    if (advance && !switch_now && newest != active_) {
      const Plan& a = plans_[static_cast<size_t>(active_)];
      switch_now = t >= a.t0_ns + static_cast<int64_t>(cfg_.receding_steps) * a.dt_ns ||
                   t > a.t0_ns + (a.steps - 1) * a.dt_ns;
    }
    if (switch_now && newest != active_) {
      int64_t tk;
      int k0;
      if (first_kept(plans_[static_cast<size_t>(newest)], tk, k0)) {
        if (active_ >= 0) counters_.plans_replaced.fetch_add(1, std::memory_order_relaxed);
        active_ = newest;
        splice_t_ = t;
        splice_q_ = q_;
        splice_g_ = gripper_;
        counters_.plans_started.fetch_add(1, std::memory_order_relaxed);
        // plans older than the active one are no longer needed
        if (active_ > 0) {
          std::copy(plans_.begin() + active_, plans_.begin() + n_plans_, plans_.begin());
          n_plans_ -= active_;
          active_ = 0;
        }
      }
    }
    if (active_ < 0) return tg;
    const Plan& p = plans_[static_cast<size_t>(active_)];
    int64_t tk;
    int k0;
    if (!first_kept(p, tk, k0)) return tg;
    if (t < tk) {  // splice: from the command at the switch to the first kept step
      const double f = tk > splice_t_ ? static_cast<double>(t - splice_t_) / static_cast<double>(tk - splice_t_) : 1.0;
      for (size_t j = 0; j < kJoints; ++j) tg.q[j] = (1 - f) * splice_q_[j] + f * p.q[static_cast<size_t>(k0)][j];
      tg.gripper = (1 - f) * splice_g_ + f * p.gripper[static_cast<size_t>(k0)];
      tg.valid = true;
      return tg;
    }
    tg.valid = plan_point(p, t, tg.q, tg.gripper);
    return tg;
  }
  // Ensembles: every plan covering t, weighted (oldest first).
  double wsum = 0;
  Joints acc{};
  double gacc = 0;
  int idx = 0;
  for (int i = 0; i < n_plans_; ++i) {
    Joints q;
    double g;
    if (!plan_point(plans_[static_cast<size_t>(i)], t, q, g)) continue;
    const double w = cfg_.mode == ExecMode::kTemporalEnsemble ? std::exp(-cfg_.ensemble_decay * idx) : 1.0;
    ++idx;
    for (size_t j = 0; j < kJoints; ++j) acc[j] += w * q[j];
    gacc += w * g;
    wsum += w;
  }
  if (wsum > 0) {
    for (size_t j = 0; j < kJoints; ++j) tg.q[j] = acc[j] / wsum;
    tg.gripper = gacc / wsum;
    tg.valid = true;
    return tg;
  }
  // Nothing covers t yet: splice towards the newest plan's first kept step.
  const Plan& p = plans_[static_cast<size_t>(n_plans_ - 1)];
  int64_t tk;
  int k0;
  if (first_kept(p, tk, k0) && t < tk) {
    if (advance && splice_t_ < p.received_ns) {
      splice_t_ = t;
      splice_q_ = q_;
      splice_g_ = gripper_;
    }
    const double f = tk > splice_t_ ? static_cast<double>(t - splice_t_) / static_cast<double>(tk - splice_t_) : 1.0;
    for (size_t j = 0; j < kJoints; ++j) tg.q[j] = (1 - f) * splice_q_[j] + f * p.q[static_cast<size_t>(k0)][j];
    tg.gripper = (1 - f) * splice_g_ + f * p.gripper[static_cast<size_t>(k0)];
    tg.valid = true;
  }
  return tg;
}

// One jerk-limited step of the commanded trajectory towards `target` (null:
// brake to a standstill). Velocity, acceleration and jerk stay within
// limit_scale of the limits by construction; positions stay inside the
// joint limits (braking distance); the TCP speed stays below
// ee_speed_scale x ee_v_max.
void Controller::generate(const Target* target, JointCommand& out) noexcept {
  const double dt = static_cast<double>(cfg_.period_ns) * 1e-9;
  const auto& L = cfg_.limits;
  const double s = cfg_.limit_scale;
  Joints v_des{};
  for (size_t j = 0; j < kJoints; ++j) {
    const double vmax = s * L.dq_max[j], amax = s * L.ddq_max[j];
    double vd = 0;
    if (target != nullptr) {
      const double lo = L.q_min[j] + cfg_.position_margin_rad, hi = L.q_max[j] - cfg_.position_margin_rad;
      const double p = std::clamp(target->q[j], lo, hi);
      vd = target->v[j] + cfg_.position_gain * (p - q_[j]);
    }
    // Braking distance to the joint limits at half the acceleration.
    const double up = L.q_max[j] - cfg_.position_margin_rad / 2 - q_[j];
    const double down = q_[j] - (L.q_min[j] + cfg_.position_margin_rad / 2);
    const double cap_up = up > 0 ? std::sqrt(amax * up) : 0.0, cap_down = down > 0 ? std::sqrt(amax * down) : 0.0;
    v_des[j] = std::clamp(vd, -std::min(vmax, cap_down), std::min(vmax, cap_up));
  }
  // TCP speed: scale the desired joint velocity down if the TCP would be too fast.
  {
    const auto J = jacobian(q_);
    double vx = 0, vy = 0, vz = 0;
    for (size_t j = 0; j < kJoints; ++j) {
      vx += J[0 * kJoints + j] * v_des[j];
      vy += J[1 * kJoints + j] * v_des[j];
      vz += J[2 * kJoints + j] * v_des[j];
    }
    const double speed = std::sqrt(vx * vx + vy * vy + vz * vz), cap = cfg_.ee_speed_scale * L.ee_v_max;
    if (speed > cap) {
      for (auto& v : v_des) v *= cap / speed;
    }
  }
  for (size_t j = 0; j < kJoints; ++j) {
    const double vmax = s * L.dq_max[j], amax = s * L.ddq_max[j], jmax = s * L.dddq_max[j];
    double ad = cfg_.velocity_gain * (v_des[j] - v_[j]);
    // Acceleration that can still be ramped to zero (at jmax) before vmax.
    const double a_up = std::sqrt(2 * jmax * std::max(0.0, vmax - v_[j]));
    const double a_lo = -std::sqrt(2 * jmax * std::max(0.0, vmax + v_[j]));
    ad = std::clamp(ad, std::max(-amax, a_lo), std::min(amax, a_up));
    const double a_new = a_[j] + std::clamp(ad - a_[j], -jmax * dt, jmax * dt);
    const double v_new = v_[j] + a_new * dt;
    a_[j] = a_new;
    v_[j] = v_new;
    q_[j] += v_new * dt;
  }
  // Gripper: rate limited to its speed.
  const double g_goal = target != nullptr ? std::clamp(target->gripper, 0.0, L.gripper_max_m) : gripper_;
  const double step = L.gripper_speed_m_s * dt;
  gripper_ += std::clamp(g_goal - gripper_, -step, step);
  out.q = q_;
  out.gripper_width_m = gripper_;
}

// The last check before a command leaves: finite, inside the joint limits,
// velocity / acceleration / jerk (finite differences of the commands sent,
// as the robot evaluates them) within the limits, TCP inside the workspace
// (or not moving further out) and below the TCP speed limit.
Controller::Check Controller::command_safe(const JointCommand& c) const noexcept {
  const double dt = static_cast<double>(cfg_.period_ns) * 1e-9;
  const auto& L = cfg_.limits;
  constexpr double kTol = 1e-9;
  for (size_t j = 0; j < kJoints; ++j) {
    const double q = c.q[j];
    if (!std::isfinite(q) || q < L.q_min[j] || q > L.q_max[j]) return Check::kJoint;
    const double v = (q - prev_q_[j]) / dt, a = (v - prev_v_[j]) / dt, jk = (a - prev_a_[j]) / dt;
    if (std::fabs(v) > L.dq_max[j] + kTol || std::fabs(a) > L.ddq_max[j] * (1 + 1e-6) ||
        std::fabs(jk) > L.dddq_max[j] * (1 + 1e-6)) {
      return Check::kJoint;
    }
  }
  if (!std::isfinite(c.gripper_width_m) || c.gripper_width_m < -1e-9 || c.gripper_width_m > L.gripper_max_m + 1e-9) {
    return Check::kJoint;
  }
  const auto p = position(forward_kinematics(c.q));
  const auto& W = cfg_.workspace;
  double out_now = 0, out_before = 0;
  for (size_t k = 0; k < 3; ++k) {
    out_now += std::max(0.0, std::max(W.min[k] - p[k], p[k] - W.max[k]));
    out_before += std::max(0.0, std::max(W.min[k] - prev_ee_[k], prev_ee_[k] - W.max[k]));
  }
  if (out_now > cfg_.workspace_tolerance_m && out_now > out_before + 1e-9) return Check::kWorkspace;
  const std::array<double, 3> v{(p[0] - prev_ee_[0]) / dt, (p[1] - prev_ee_[1]) / dt, (p[2] - prev_ee_[2]) / dt};
  if (std::sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]) > L.ee_v_max) return Check::kWorkspace;
  const double ax = (v[0] - prev_ee_v_[0]) / dt, ay = (v[1] - prev_ee_v_[1]) / dt, az = (v[2] - prev_ee_v_[2]) / dt;
  if (std::sqrt(ax * ax + ay * ay + az * az) > L.ee_a_max) return Check::kWorkspace;
  return Check::kOk;
}

bool Controller::reference(int64_t t, Joints& q) noexcept {
  take_plans(t);
  const Target tg = target_at(t, true);
  q = tg.q;
  return tg.valid;
}

void Controller::publish(const RobotSample& s, int64_t now_ns) noexcept {
  snap_.t_ns = now_ns;
  snap_.q = s.q;
  snap_.dq = s.dq;
  snap_.tau = s.tau;
  snap_.gripper_width_m = s.gripper_width_m;
  snap_.error_flags = s.error_flags;
  snap_.q_cmd = prev_q_;
  snap_.dq_cmd = prev_v_;
  snap_.gripper_cmd_m = gripper_;
  snap_.mode = mode_;
  const bool running = mode_ == BridgeMode::kTrajectory && n_plans_ > 0;
  const Plan* p = running ? &plans_[static_cast<size_t>(active_ >= 0 ? active_ : n_plans_ - 1)] : nullptr;
  snap_.active_seq = p != nullptr ? p->seq : 0;
  snap_.active_epoch = p != nullptr ? p->epoch : 0;
  std::array<uint64_t, kSnapWords> words{};
  std::memcpy(words.data(), &snap_, sizeof(Snapshot));
  snap_seq_.fetch_add(1, std::memory_order_relaxed);  // odd: writing
  std::atomic_thread_fence(std::memory_order_release);
  for (size_t i = 0; i < kSnapWords; ++i) snap_words_[i].store(words[i], std::memory_order_relaxed);
  snap_seq_.fetch_add(1, std::memory_order_release);  // even: done
}

bool Controller::on_cycle(const RobotSample& s, int64_t now_ns, JointCommand& out) noexcept {
  counters_.cycles.fetch_add(1, std::memory_order_relaxed);
  take_plans(now_ns);

  // Robot error: it stopped itself. Follow the measured state until the
  // service recovers it; then hold there.
  if (s.error_flags != 0) {
    if (mode_ != BridgeMode::kFault) counters_.faults.fetch_add(1, std::memory_order_relaxed);
    mode_ = BridgeMode::kFault;
    fault_.store(true, std::memory_order_relaxed);
    n_plans_ = 0;
    active_ = -1;
    q_ = prev_q_ = hold_q_ = s.q;
    v_ = a_ = prev_v_ = prev_a_ = Joints{};
    prev_ee_ = position(forward_kinematics(q_));
    prev_ee_v_ = {0, 0, 0};
    out.q = q_;
    out.gripper_width_m = gripper_;
    publish(s, now_ns);
    return true;
  }
  if (mode_ == BridgeMode::kFault) {
    // Recovered: start over from where the robot is now (it may have moved
    // during recovery), holding there.
    fault_.store(false, std::memory_order_relaxed);
    mode_ = BridgeMode::kHold;
    q_ = prev_q_ = hold_q_ = s.q;
    v_ = a_ = prev_v_ = prev_a_ = Joints{};
    gripper_ = hold_g_ = s.gripper_width_m;
    prev_ee_ = position(forward_kinematics(q_));
    prev_ee_v_ = {0, 0, 0};
  }

  const uint64_t events = estop_events_.load(std::memory_order_acquire);
  const bool estop = estop_.load(std::memory_order_acquire) || events != estop_seen_;
  estop_seen_ = events;
  if (estop && mode_ != BridgeMode::kEmergencyStop) {
    counters_.estops.fetch_add(1, std::memory_order_relaxed);
    mode_ = BridgeMode::kEmergencyStop;
    n_plans_ = 0;
    active_ = -1;
  } else if (!estop && mode_ == BridgeMode::kEmergencyStop) {
    mode_ = BridgeMode::kDecelerating;  // released: brake out (if still moving), then hold
  }
  if (const uint32_t why = hold_request_.exchange(0, std::memory_order_acq_rel); why != 0) {
    counters_.hold_requests.fetch_add(1, std::memory_order_relaxed);
    n_plans_ = 0;
    active_ = -1;
    if (mode_ == BridgeMode::kTrajectory) mode_ = BridgeMode::kDecelerating;
  }
  if (n_plans_ > 0 && (mode_ == BridgeMode::kHold || mode_ == BridgeMode::kDecelerating)) {
    mode_ = BridgeMode::kTrajectory;
  }

  // The command computed now is executed one period from now.
  const int64_t t = now_ns + cfg_.period_ns;
  Target tg;
  if (mode_ == BridgeMode::kTrajectory) {
    tg = target_at(t, true);
    if (tg.valid) {
      // Look-ahead for the velocity feed-forward: the same schedule, no switching.
      Target next = target_at(t + cfg_.period_ns, false);
      const double inv = 1e9 / static_cast<double>(cfg_.period_ns);
      for (size_t j = 0; j < kJoints; ++j) tg.v[j] = next.valid ? (next.q[j] - tg.q[j]) * inv : 0.0;
    } else {
      // No valid chunk covers the next step: brake to a hold, this cycle.
      counters_.trajectory_ends.fetch_add(1, std::memory_order_relaxed);
      mode_ = BridgeMode::kDecelerating;
      n_plans_ = 0;
      active_ = -1;
    }
  }
  const Joints q0 = q_, v0 = v_, a0 = a_;
  const double g0 = gripper_;
  if (mode_ == BridgeMode::kTrajectory) {
    generate(&tg, out);
  } else if (mode_ == BridgeMode::kHold) {
    Target hold;
    hold.q = hold_q_;
    hold.gripper = hold_g_;
    generate(&hold, out);
  } else {
    generate(nullptr, out);  // decelerating / emergency stop
    bool still = true;
    for (size_t j = 0; j < kJoints; ++j) still = still && std::fabs(v_[j]) < 1e-4 && std::fabs(a_[j]) < 1e-2;
    if (still && mode_ == BridgeMode::kDecelerating) {
      mode_ = BridgeMode::kHold;
      hold_q_ = q_;
      hold_g_ = gripper_;
    }
  }
  if (const Check chk = command_safe(out); chk != Check::kOk) {
    // The TCP leaving the workspace (or too fast): brake. A joint-level
    // failure is never expected (the generator keeps margins); if it
    // happens, brake from the last safe state too. Braking is accepted on
    // the joint check alone: stopping is always the safe direction.
    (chk == Check::kJoint ? counters_.safety_violations : counters_.workspace_stops)
        .fetch_add(1, std::memory_order_relaxed);
    q_ = q0;
    v_ = v0;
    a_ = a0;
    gripper_ = g0;
    mode_ = mode_ == BridgeMode::kEmergencyStop ? mode_ : BridgeMode::kDecelerating;
    n_plans_ = 0;
    active_ = -1;
    generate(nullptr, out);
    if (command_safe(out) == Check::kJoint) {
      // Last resort: brake from the state of the last command sent. That
      // state passed this check, and braking from it stays within the
      // limits by construction; a command that stopped dead instead would
      // itself break the acceleration limit.
      q_ = prev_q_;
      v_ = prev_v_;
      a_ = prev_a_;
      gripper_ = g0;
      generate(nullptr, out);
    }
  }
  for (size_t j = 0; j < kJoints; ++j) {
    const double dt = static_cast<double>(cfg_.period_ns) * 1e-9;
    const double v = (out.q[j] - prev_q_[j]) / dt;
    prev_a_[j] = (v - prev_v_[j]) / dt;
    prev_v_[j] = v;
    prev_q_[j] = out.q[j];
  }
  const auto ee = position(forward_kinematics(out.q));
  const double inv_dt = 1e9 / static_cast<double>(cfg_.period_ns);
  for (size_t k = 0; k < 3; ++k) prev_ee_v_[k] = (ee[k] - prev_ee_[k]) * inv_dt;
  prev_ee_ = ee;
  publish(s, now_ns);
  return true;
}

}  // namespace pp::franka_bridge
