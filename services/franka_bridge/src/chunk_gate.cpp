#include "pp/franka_bridge/chunk_gate.hpp"

#include <algorithm>
#include <climits>
#include <cmath>
#include <cstdint>

#include "pp/franka_bridge/kinematics.hpp"
#include "pp/msgs/chunk_contract.hpp"
#include "pp/util/saturate.hpp"

namespace pp::franka_bridge {

const char* to_string(Rejection r) noexcept {
  switch (r) {
    case Rejection::kNone: return "accepted";
    case Rejection::kShape: return "shape";
    case Rejection::kNonFinite: return "non_finite";
    case Rejection::kRange: return "range";
    case Rejection::kStale: return "stale";
    case Rejection::kFuture: return "future";
    case Rejection::kPolicy: return "policy";
    case Rejection::kEpoch: return "epoch";
    case Rejection::kOrder: return "order";
    case Rejection::kIk: return "ik";
    case Rejection::kProducer: return "producer";
    case Rejection::kCount: break;
  }
  return "?";
}

void ChunkGate::reset() noexcept {
  if (cfg_.takeover_needs_operator) {
    restart_pending_ = true;  // the holder may start over; nobody else gets the lock
  } else {
    source_.clear();
  }
  last_seq_ = 0;
  last_capture_ns_ = 0;
  last_accept_ns_ = 0;
  epoch_ = 0;
}

namespace {
constexpr double kWorkspaceTolerance = 0.01;          // m, on the final joint targets
constexpr int64_t kProducerQuietNs = 1'000'000'000;   // before another producer is accepted

// Bounds around now saturate at the ends of int64 (pp::sat_add: now is our
// clock, but a chunk's stamps may be anything; found by tests/fuzz, messages target).

// R(rotvec) * R(pose), positions untouched.
Pose rotate(const Pose& p, const Vec3& rv) {
  const Pose r = pose_from({0, 0, 0}, rv);
  Pose out = compose(r, p);
  out[12] = p[12];
  out[13] = p[13];
  out[14] = p[14];
  return out;
}
}  // namespace

// Longer than 80 lines on purpose: the admission rules of a chunk, in the
// order they are applied (docs/SAFETY.md), one return per rule, so a safety
// review reads the whole gate in one place.
Rejection ChunkGate::admit(const pp_msg_ActionChunk& c, const Snapshot& now, int64_t now_ns, Plan& plan,
                           std::string& why) {
  auto reject = [&](Rejection r, std::string w) {
    ++counts_[static_cast<size_t>(r)];
    why = std::move(w);
    return r;
  };
  const std::string src = c.header.source_id;
  if (!cfg_.expected_policy_id.empty() && cfg_.expected_policy_id != c.policy_id) {
    return reject(Rejection::kPolicy, "policy '" + std::string(c.policy_id) + "', expected '" +
                                          cfg_.expected_policy_id + "'");
  }
  if (!cfg_.allowed_sources.empty() &&
      std::find(cfg_.allowed_sources.begin(), cfg_.allowed_sources.end(), src) == cfg_.allowed_sources.end()) {
    return reject(Rejection::kProducer, "producer '" + src + "' is not one of producer_source_ids");
  }
  // Ordering per producer. One producer at a time: another one is accepted
  // once the current one has been quiet for kProducerQuietNs (or after
  // reset(): liveliness lost), or with takeover_needs_operator only after
  // unlock_producer(). A producer that restarted counts from 1 again, or at
  // least sends newer captures than before.
  bool restart = source_.empty() || unlocked_;
  if (!restart && src != source_) {
    if (cfg_.takeover_needs_operator) {
      return reject(Rejection::kProducer, "chunk from producer '" + src + "' while '" + source_ +
                                              "' holds the lock (a takeover needs an operator: engage and release "
                                              "the emergency stop)");
    }
    if (now_ns - last_accept_ns_ < kProducerQuietNs) {
      return reject(Rejection::kOrder, "chunk from producer '" + src + "' while '" + source_ + "' is active");
    }
    restart = true;
  } else if (!restart && restart_pending_) {
    restart = true;
  } else if (!restart && c.header.seq <= last_seq_) {
    if (c.header.seq != 1 && c.source_capture_ns <= last_capture_ns_) {
      return reject(Rejection::kOrder, "chunk " + std::to_string(c.header.seq) + " after " + std::to_string(last_seq_));
    }
    restart = true;
  }
  if (!restart && c.epoch < epoch_) {
    return reject(Rejection::kEpoch, "epoch " + std::to_string(c.epoch) + " < current " + std::to_string(epoch_));
  }
  // Shape: the chunk contract (pp/msgs/chunk_contract.hpp).
  if (const std::string bad = msgs::chunk_shape_error(c.action_space, c.horizon, c.action_dim, c.dt_ns); !bad.empty()) {
    return reject(Rejection::kShape, bad);
  }
  const bool ee = c.action_space == pp_msg_ACTION_SPACE_EE_DELTA_POSE || c.action_space == pp_msg_ACTION_SPACE_EE_ABSOLUTE_POSE;
  const uint32_t dim = c.action_dim;
  if (c.payload._length != c.horizon * c.action_dim) {
    return reject(Rejection::kShape, "payload of " + std::to_string(c.payload._length) + " values, expected horizon x action_dim = " +
                                         std::to_string(c.horizon * c.action_dim));
  }
  const float* a = c.payload._buffer;
  for (uint32_t i = 0; i < c.payload._length; ++i) {
    if (!std::isfinite(a[i])) return reject(Rejection::kNonFinite, "payload[" + std::to_string(i) + "] is not finite");
  }
  // Time: fresh, not from the future, something left to execute. (Bounds
  // are applied to now, never by subtracting untrusted stamps.)
  const int64_t latest = sat_add(now_ns, cfg_.max_future_ns);
  if (c.source_capture_ns > latest || c.t0_ns > latest) {
    return reject(Rejection::kFuture, std::string(c.source_capture_ns > latest ? "source capture" : "t0") +
                                          " more than " + std::to_string(cfg_.max_future_ns / 1'000'000) +
                                          " ms in the future (clocks not synchronised?)");
  }
  if (c.source_capture_ns < sat_add(now_ns, -cfg_.max_age_ns)) {
    const int64_t age = now_ns - std::max(c.source_capture_ns, sat_add(now_ns, -int64_t{1'000'000'000'000'000}));
    return reject(Rejection::kStale, "source capture " + std::to_string(age / 1'000'000) + " ms old, max " +
                                         std::to_string(cfg_.max_age_ns / 1'000'000) + " ms");
  }
  const int64_t t_last = sat_add(c.t0_ns, static_cast<int64_t>(c.horizon - 1) * c.dt_ns);
  if (t_last < sat_add(now_ns, cfg_.margin_ns)) {
    return reject(Rejection::kStale, "every step is due before now + execution margin");
  }

  const auto& L = cfg_.limits;
  const auto& W = cfg_.workspace;
  plan.seq = c.header.seq;
  plan.epoch = c.epoch;
  plan.t0_ns = c.t0_ns;
  plan.dt_ns = c.dt_ns;
  plan.received_ns = now_ns;
  plan.steps = static_cast<int>(c.horizon);
  const double dt = static_cast<double>(c.dt_ns) * 1e-9;
  Joints seed = now.q_cmd;
  Pose pose = forward_kinematics(now.q_cmd);
  for (uint32_t k = 0; k < c.horizon; ++k) {
    const float* s = a + k * dim;
    Joints& q = plan.q[k];
    const double grip = static_cast<double>(ee ? s[6] : s[7]);
    plan.gripper[k] = std::clamp(grip, 0.0, L.gripper_max_m);
    switch (c.action_space) {
      case pp_msg_ACTION_SPACE_JOINT_POSITION:
        for (size_t j = 0; j < kJoints; ++j) {
          if (s[j] < L.q_min[j] - 0.2 || s[j] > L.q_max[j] + 0.2) {
            return reject(Rejection::kRange, "step " + std::to_string(k) + ": joint " + std::to_string(j + 1) + " target " +
                                                 std::to_string(s[j]) + " rad outside the joint range");
          }
          q[j] = std::clamp(static_cast<double>(s[j]), L.q_min[j] + cfg_.position_margin_rad,
                            L.q_max[j] - cfg_.position_margin_rad);
        }
        break;
      case pp_msg_ACTION_SPACE_JOINT_VELOCITY:
        for (size_t j = 0; j < kJoints; ++j) {
          if (std::fabs(s[j]) > L.dq_max[j]) {
            return reject(Rejection::kRange, "step " + std::to_string(k) + ": joint " + std::to_string(j + 1) +
                                                 " velocity " + std::to_string(s[j]) + " rad/s beyond the limit");
          }
          q[j] = std::clamp((k == 0 ? seed[j] : plan.q[k - 1][j]) + static_cast<double>(s[j]) * dt,
                            L.q_min[j] + cfg_.position_margin_rad, L.q_max[j] - cfg_.position_margin_rad);
        }
        break;
      default: {  // end-effector targets through IK
        Pose target;
        if (c.action_space == pp_msg_ACTION_SPACE_EE_DELTA_POSE) {
          const double tn = std::sqrt(double(s[0]) * s[0] + double(s[1]) * s[1] + double(s[2]) * s[2]);
          const double rn = std::sqrt(double(s[3]) * s[3] + double(s[4]) * s[4] + double(s[5]) * s[5]);
          if (tn > cfg_.max_step_translation_m || rn > cfg_.max_step_rotation_rad) {
            return reject(Rejection::kRange, "step " + std::to_string(k) + ": delta of " + std::to_string(tn) + " m / " +
                                                 std::to_string(rn) + " rad, max " +
                                                 std::to_string(cfg_.max_step_translation_m) + " m / " +
                                                 std::to_string(cfg_.max_step_rotation_rad) + " rad per step");
          }
          target = rotate(pose, {s[3], s[4], s[5]});
          target[12] += s[0];
          target[13] += s[1];
          target[14] += s[2];
        } else {
          const double rn = std::sqrt(double(s[3]) * s[3] + double(s[4]) * s[4] + double(s[5]) * s[5]);
          // A rotation vector of norm in (pi, 2 pi] is a valid orientation
          // (the same as norm 2 pi - |r| about -r): a policy trained on a
          // hand pointing down (norm pi) emits norms just above pi about half
          // the time. Longer ones, or positions 2 m out, are not poses.
          if (rn > 2 * M_PI + 1e-3 || std::fabs(s[0]) > 2 || std::fabs(s[1]) > 2 || std::fabs(s[2]) > 2) {
            return reject(Rejection::kRange, "step " + std::to_string(k) + ": pose out of any reach");
          }
          target = pose_from({s[0], s[1], s[2]}, {s[3], s[4], s[5]});
        }
        for (size_t i = 0; i < 3; ++i) target[12 + i] = std::clamp(target[12 + i], W.min[i], W.max[i]);  // workspace
        const IkResult ik = inverse_kinematics(target, seed, L);
        if (ik.position_error_m > 0.005 || ik.rotation_error_rad > 0.05) {
          return reject(Rejection::kIk, "step " + std::to_string(k) + ": IK left " + std::to_string(ik.position_error_m) +
                                            " m / " + std::to_string(ik.rotation_error_rad) + " rad of the target at (" +
                                            std::to_string(target[12]) + ", " + std::to_string(target[13]) + ", " +
                                            std::to_string(target[14]) + ") m");
        }
        for (size_t j = 0; j < kJoints; ++j) {
          q[j] = std::clamp(ik.q[j], L.q_min[j] + cfg_.position_margin_rad, L.q_max[j] - cfg_.position_margin_rad);
        }
        pose = target;
      }
    }
    // Every target, whatever the action space, keeps the TCP in the
    // workspace (checked on the final, clamped joint target).
    {
      const Vec3 p = position(forward_kinematics(q));
      for (size_t i = 0; i < 3; ++i) {
        if (p[i] < W.min[i] - kWorkspaceTolerance || p[i] > W.max[i] + kWorkspaceTolerance) {
          return reject(Rejection::kRange, "step " + std::to_string(k) + ": the target puts the TCP at (" +
                                               std::to_string(p[0]) + ", " + std::to_string(p[1]) + ", " +
                                               std::to_string(p[2]) + ") m, outside the workspace");
        }
      }
    }
    seed = q;
  }
  source_ = src;
  last_seq_ = c.header.seq;
  last_capture_ns_ = c.source_capture_ns;
  last_accept_ns_ = now_ns;
  epoch_ = c.epoch;
  unlocked_ = restart_pending_ = false;
  ++counts_[0];
  why.clear();
  return Rejection::kNone;
}

}  // namespace pp::franka_bridge
