// The control-thread half of the bridge. Everything here is bounded work on
// fixed-size state: no allocation, no locks, no system calls.

#include "pp/franka_bridge/controller.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>

#include "pp/franka_bridge/kinematics.hpp"

namespace pp::franka_bridge {

namespace {
// The largest TCP speeds towards the upper and the lower face of axis k,
// at position p, from which it still stops at the face with deceleration
// ab: sqrt(2 ab d), and 0 at or beyond the face.
struct FaceCaps {
  double hi, lo;
};
FaceCaps face_caps(const Workspace& W, size_t k, double p, double ab) noexcept {
  const double room_hi = W.max[k] - p, room_lo = p - W.min[k];
  return {room_hi > 0 ? std::sqrt(2 * ab * room_hi) : 0.0, room_lo > 0 ? std::sqrt(2 * ab * room_lo) : 0.0};
}
}  // namespace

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
  std::memcpy(static_cast<void*>(&s), words.data(), sizeof(Snapshot));  // trivially copyable (see the header)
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

// Longer than 80 lines: the receding-horizon hand-over between plans (kept
// steps, blending, interpolation) in one real-time, noexcept pass.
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
// brake to a standstill). By construction: joint velocity, acceleration and
// jerk within limit_scale of the limits; positions inside the joint limits
// (braking distance); the TCP below ee_speed_scale x ee_v_max, slowing
// towards the workspace faces (braking curves), and its acceleration below
// ee_accel_scale x ee_a_max, also while braking.
// Longer than 80 lines: every limit applied to one command in one pass, in
// the order listed above; the real-time path allocates nothing.
void Controller::generate(const Target* target, JointCommand& out) noexcept {
  const double dt = static_cast<double>(cfg_.period_ns) * 1e-9;
  const auto& L = cfg_.limits;
  const double s = cfg_.limit_scale;
  // Desired joint velocity: tracking, capped by the braking distance to each joint limit.
  Joints v_des{}, v_lo{}, v_hi{};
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
    v_hi[j] = std::min(vmax, up > 0 ? std::sqrt(amax * up) : 0.0);
    v_lo[j] = -std::min(vmax, down > 0 ? std::sqrt(amax * down) : 0.0);
    v_des[j] = std::clamp(vd, v_lo[j], v_hi[j]);
  }
  const auto J = jacobian(q_);
  // Cartesian shaping; its corrections can push a joint against its cap,
  // so the two alternate (a few rounds converge: the caps are far apart).
  for (int round = 0; round < 3; ++round) {
    shape_velocity(v_des, J, prev_ee_);
    for (size_t j = 0; j < kJoints; ++j) v_des[j] = std::clamp(v_des[j], v_lo[j], v_hi[j]);
  }
  Joints a_new{}, a_lo{}, a_hi{}, a_brake{};
  for (size_t j = 0; j < kJoints; ++j) {
    const double vmax = s * L.dq_max[j], amax = s * L.ddq_max[j], jmax = s * L.dddq_max[j];
    const double ad = cfg_.velocity_gain * (v_des[j] - v_[j]);
    // Acceleration that can still be ramped to zero (at jmax) before vmax,
    // within the jerk limit of the current acceleration.
    const double a_up = std::sqrt(2 * jmax * std::max(0.0, vmax - v_[j]));
    const double a_dn = -std::sqrt(2 * jmax * std::max(0.0, vmax + v_[j]));
    a_hi[j] = std::min({amax, a_up, a_[j] + jmax * dt});
    a_lo[j] = std::max({-amax, a_dn, a_[j] - jmax * dt});
    if (a_lo[j] > a_hi[j]) a_lo[j] = a_hi[j] = std::clamp(0.0, a_[j] - jmax * dt, a_[j] + jmax * dt);
    a_new[j] = std::clamp(ad, a_lo[j], a_hi[j]);
    a_brake[j] = ad;
    // The Cartesian corrections below may not move a joint so fast towards
    // its limit that it could no longer stop before it at full deceleration
    // (unless the tracker already did; it keeps a wider margin).
    const double up = L.q_max[j] - cfg_.position_margin_rad / 4 - q_[j];
    const double down = q_[j] - (L.q_min[j] + cfg_.position_margin_rad / 4);
    const double v_stop_hi = up > 0 ? std::sqrt(2 * amax * up) : 0.0;
    const double v_stop_lo = down > 0 ? -std::sqrt(2 * amax * down) : 0.0;
    a_hi[j] = std::max(a_new[j], std::min(a_hi[j], (v_stop_hi - v_[j]) / dt));
    a_lo[j] = std::min(a_new[j], std::max(a_lo[j], (v_stop_lo - v_[j]) / dt));
  }
  if (target == nullptr) {
    // Braking: every joint's deceleration scaled by one factor (and the jerk
    // towards it by another), so the joint velocity shrinks along its own
    // direction and the TCP stops on the path it was on. Braking each joint
    // at its own limit instead bends the path: a joint that stops first
    // uncovers another's motion, and the TCP can even speed up and leave
    // the workspace while "decelerating".
    double f = 1.0, t = 1.0;
    for (size_t j = 0; j < kJoints; ++j) {
      const double amax = s * L.ddq_max[j];
      if (std::fabs(a_brake[j]) > amax) f = std::min(f, amax / std::fabs(a_brake[j]));
    }
    for (size_t j = 0; j < kJoints; ++j) {
      const double jmax = s * L.dddq_max[j], step = std::fabs(f * a_brake[j] - a_[j]);
      if (step > jmax * dt) t = std::min(t, jmax * dt / step);
    }
    for (size_t j = 0; j < kJoints; ++j) a_new[j] = std::clamp(a_[j] + t * (f * a_brake[j] - a_[j]), a_lo[j], a_hi[j]);
  }
  limit_tcp(a_new, a_lo, a_hi, J);
  for (size_t j = 0; j < kJoints; ++j) {
    a_[j] = a_new[j];
    v_[j] += a_new[j] * dt;
    q_[j] += v_[j] * dt;
  }
  // Gripper: rate limited to its speed.
  const double g_goal = target != nullptr ? std::clamp(target->gripper, 0.0, L.gripper_max_m) : gripper_;
  const double step = L.gripper_speed_m_s * dt;
  gripper_ += std::clamp(g_goal - gripper_, -step, step);
  out.q = q_;
  out.gripper_width_m = gripper_;
}

void Controller::shape_velocity(Joints& v_des, const std::array<double, 42>& J, const std::array<double, 3>& p) const noexcept {
  const auto& W = cfg_.workspace;
  const double cap = cfg_.ee_speed_scale * cfg_.limits.ee_v_max, ab = cfg_.workspace_braking_m_s2;
  Vec3 u{};
  for (size_t k = 0; k < 3; ++k) {
    for (size_t j = 0; j < kJoints; ++j) u[k] += J[k * kJoints + j] * v_des[j];
  }
  // Near a face the TCP also slows along it, to the speed it could stop
  // from within the distance at the face's braking deceleration (but never
  // below a crawl): sliding fast along a face leaves no room for the
  // velocity terms of the kinematics when the arm brakes or turns.
  double d_min = 1e9;
  for (size_t k = 0; k < 3; ++k) d_min = std::min({d_min, W.max[k] - p[k], p[k] - W.min[k]});
  const double near_cap = std::max(cfg_.workspace_crawl_m_s, std::sqrt(2 * ab * std::max(0.0, d_min)));
  const double speed = std::sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2]), cap_here = std::min(cap, near_cap);
  if (speed > cap_here) {
    for (auto& v : v_des) v *= cap_here / speed;
    for (auto& c : u) c *= cap_here / speed;
  }
  // Towards each face: at most the speed from which the TCP stops at the
  // face; at or beyond a face, nothing outwards.
  Vec3 dx{};
  bool any = false;
  for (size_t k = 0; k < 3; ++k) {
    const FaceCaps c = face_caps(W, k, p[k], ab);
    if (u[k] > c.hi) dx[k] = c.hi - u[k];
    if (u[k] < -c.lo) dx[k] = -c.lo - u[k];
    any = any || dx[k] != 0.0;
  }
  if (!any) return;
  const Joints dq = translation_pinv(J, dx);
  for (size_t j = 0; j < kJoints; ++j) v_des[j] += dq[j];
}

std::array<double, 3> Controller::tcp_velocity_next(const Joints& a) const noexcept {
  const double dt = static_cast<double>(cfg_.period_ns) * 1e-9;
  Joints q;
  for (size_t j = 0; j < kJoints; ++j) q[j] = q_[j] + (v_[j] + a[j] * dt) * dt;
  const auto p = position(forward_kinematics(q));
  std::array<double, 3> v;
  for (size_t k = 0; k < 3; ++k) v[k] = (p[k] - prev_ee_[k]) / dt;
  return v;
}

void Controller::limit_tcp(Joints& a, const Joints& a_lo, const Joints& a_hi, const std::array<double, 42>& J) const noexcept {
  const double dt = static_cast<double>(cfg_.period_ns) * 1e-9;
  const double cap = cfg_.ee_accel_scale * cfg_.limits.ee_a_max, ab = cfg_.workspace_braking_m_s2;
  const double vcap = 0.5 * (1.0 + cfg_.ee_speed_scale) * cfg_.limits.ee_v_max;
  const auto& W = cfg_.workspace;
  // The next command's TCP velocity and acceleration (finite differences
  // over the commands sent, exactly as the last check computes them) are
  // affine in the joint accelerations through J (to O(dt)). Each round
  // computes them with the exact kinematics and asks for the smallest
  // change of the TCP acceleration that (1) brings it radially onto the
  // cap, then (2) keeps the velocity towards each face within its braking
  // curve at the next position (the box has the last word: it is what the
  // arm can hit); the joint change is the least-norm one over the joints
  // still free to move that way (a joint clamped at a bound is left out of
  // the next round: an active set).
  std::array<bool, kJoints> free;
  free.fill(true);
  for (int round = 0; round < 8; ++round) {
    const auto vn = tcp_velocity_next(a);
    std::array<double, 3> acc, want;
    for (size_t k = 0; k < 3; ++k) acc[k] = want[k] = (vn[k] - prev_ee_v_[k]) / dt;
    // Speed: radially back under its cap (the tracker aims below it).
    const double speed = std::sqrt(vn[0] * vn[0] + vn[1] * vn[1] + vn[2] * vn[2]);
    if (speed > vcap) {
      for (size_t k = 0; k < 3; ++k) want[k] += vn[k] * (vcap / speed - 1.0) / dt;
    }
    // Faces first: the velocity towards each face within its braking curve.
    std::array<bool, 3> face{};
    for (size_t k = 0; k < 3; ++k) {
      const double v = vn[k] + (want[k] - acc[k]) * dt;
      const FaceCaps c = face_caps(W, k, prev_ee_[k] + v * dt, ab);
      if (v > c.hi) want[k] += (c.hi - v) / dt, face[k] = true;
      if (v < -c.lo) want[k] += (-c.lo - v) / dt, face[k] = true;
    }
    // Then the acceleration cap, taken from the axes without a face to
    // respect (radially from all only when the faces alone exceed it).
    double n_face = 0, n_free = 0;
    for (size_t k = 0; k < 3; ++k) (face[k] ? n_face : n_free) += want[k] * want[k];
    if (n_face + n_free > cap * cap) {
      if (n_face < cap * cap && n_free > 0) {
        const double f = std::sqrt((cap * cap - n_face) / n_free) * 0.97;
        for (size_t k = 0; k < 3; ++k) if (!face[k]) want[k] *= f;
      } else {
        const double f = 0.97 * cap / std::sqrt(n_face + n_free);
        for (size_t k = 0; k < 3; ++k) want[k] *= f;
      }
    }
    std::array<double, 3> d_acc;
    for (size_t k = 0; k < 3; ++k) d_acc[k] = std::fabs(want[k] - acc[k]) > 1e-9 ? want[k] - acc[k] : 0.0;
    if (d_acc[0] == 0.0 && d_acc[1] == 0.0 && d_acc[2] == 0.0) return;
    // Step along the least-norm change over the free joints until the first
    // one reaches a bound; that joint is fixed, and the rest of the change
    // is asked of the others (up to seven times), rather than clamping a
    // full step, which overshoots and leaves joints at bounds that pull the
    // TCP elsewhere.
    bool clamped = false;
    std::array<double, 3> rest = d_acc;
    for (int pass = 0; pass < kJoints; ++pass) {
      const Joints da = translation_pinv(J, rest, 1e-3, &free);
      double alpha = 1.0;
      int limiting = -1;
      for (size_t j = 0; j < kJoints; ++j) {
        if (!free[j] || da[j] == 0.0) continue;
        const double room = da[j] > 0 ? a_hi[j] - a[j] : a_lo[j] - a[j];
        const double f = std::max(0.0, room / da[j]);
        if (f < alpha) alpha = f, limiting = static_cast<int>(j);
      }
      for (size_t j = 0; j < kJoints; ++j) a[j] = std::clamp(a[j] + alpha * da[j], a_lo[j], a_hi[j]);
      if (limiting < 0) break;
      free[static_cast<size_t>(limiting)] = false;
      clamped = true;
      for (auto& r : rest) r *= 1.0 - alpha;
    }
    if (!clamped && round >= 3) break;
  }
  fall_back_towards_previous(a, a_lo, a_hi);
}

void Controller::fall_back_towards_previous(Joints& a, const Joints& a_lo, const Joints& a_hi) const noexcept {
  // Where the projection could not get there within the joint bounds (every
  // joint at an acceleration or jerk bound), the TCP acceleration may still
  // be above the limit. Then the largest step from the previous joint
  // accelerations (whose command passed the last check; with them
  // unchanged the TCP acceleration moves only through the slow velocity
  // terms) towards `a` that is within the limit and no further out of a
  // face than `a` itself.
  const double dt = static_cast<double>(cfg_.period_ns) * 1e-9, ab = cfg_.workspace_braking_m_s2;
  auto judge = [&](const Joints& x, double& acc, double& out) {
    const auto vn = tcp_velocity_next(x);
    double n2 = 0;
    out = 0;  // how far the velocity is beyond the faces' braking curves
    for (size_t k = 0; k < 3; ++k) {
      n2 += std::pow((vn[k] - prev_ee_v_[k]) / dt, 2);
      const FaceCaps c = face_caps(cfg_.workspace, k, prev_ee_[k] + vn[k] * dt, ab);
      out += std::max(0.0, std::max(vn[k] - c.hi, -c.lo - vn[k]));
    }
    acc = std::sqrt(n2);
  };
  const double hard = 0.99 * cfg_.limits.ee_a_max;
  double acc_a, out_a;
  judge(a, acc_a, out_a);
  if (acc_a <= hard) return;
  const Joints best = a;
  for (double f : {0.75, 0.5, 0.25, 0.0}) {
    Joints x;
    for (size_t j = 0; j < kJoints; ++j) x[j] = std::clamp(a_[j] + f * (best[j] - a_[j]), a_lo[j], a_hi[j]);
    double acc, out;
    judge(x, acc, out);
    if (acc <= hard && out <= out_a + 1e-6) {
      a = x;
      return;
    }
  }
}

// The last check before a command leaves: finite, inside the joint limits,
// velocity / acceleration / jerk (finite differences of the commands sent,
// as the robot evaluates them) within the limits; the TCP inside the
// workspace (within the tolerance, or not further out than the previous
// command), its speed and acceleration (finite differences) within the
// limits. 100 % of every limit.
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
  // 5 um per cycle: the second-order motion the generator's linear
  // shaping does not see; it never moves out on purpose.
  if (out_now > cfg_.workspace_tolerance_m && out_now > out_before + 5e-6) return Check::kWorkspace;
  const std::array<double, 3> v{(p[0] - prev_ee_[0]) / dt, (p[1] - prev_ee_[1]) / dt, (p[2] - prev_ee_[2]) / dt};
  if (std::sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]) > L.ee_v_max) return Check::kTcpSpeed;
  const double ax = (v[0] - prev_ee_v_[0]) / dt, ay = (v[1] - prev_ee_v_[1]) / dt, az = (v[2] - prev_ee_v_[2]) / dt;
  if (std::sqrt(ax * ax + ay * ay + az * az) > L.ee_a_max) return Check::kTcpAccel;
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
  snap_.cycle = counters_.cycles.load(std::memory_order_relaxed);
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

// Longer than 80 lines on purpose: the 1 kHz cycle in its order (robot
// faults and recovery, stops and releases, the next step's target or a
// brake to a hold, the final check of the command), noexcept and
// allocation-free; one function keeps that order reviewable (docs/SAFETY.md).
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
    // A command the generator should never produce (it keeps margins to
    // every limit): brake from the last state sent instead, counted. The
    // braking command passes the same check, every limit included (the
    // generator brakes within the joint and TCP limits and never outwards
    // from the workspace); if even it fails, that is a safety violation,
    // and it is still the gentlest command available (stopping dead would
    // break the acceleration limits for certain).
    auto& counter = chk == Check::kJoint       ? counters_.safety_violations
                    : chk == Check::kWorkspace ? counters_.workspace_stops
                                               : counters_.tcp_limit_stops;
    counter.fetch_add(1, std::memory_order_relaxed);
    q_ = q0;
    v_ = v0;
    a_ = a0;
    gripper_ = g0;
    mode_ = mode_ == BridgeMode::kEmergencyStop ? mode_ : BridgeMode::kDecelerating;
    n_plans_ = 0;
    active_ = -1;
    generate(nullptr, out);
    if (command_safe(out) != Check::kOk) counters_.safety_violations.fetch_add(1, std::memory_order_relaxed);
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
