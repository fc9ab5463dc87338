#include "pp/teleop/teleop.hpp"

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>

namespace pp::teleop {

namespace {

using Mat3 = Eigen::Matrix<double, 3, 3, Eigen::RowMajor>;

Mat3 mat(const std::array<double, 9>& R) { return Eigen::Map<const Mat3>(R.data()); }
std::array<double, 9> arr(const Mat3& m) {
  std::array<double, 9> a;
  Eigen::Map<Mat3>(a.data()) = m;
  return a;
}
Mat3 exp_so3(const Eigen::Vector3d& rv) {
  const double n = rv.norm();
  if (n < 1e-12) return Mat3::Identity();
  return Eigen::AngleAxisd(n, rv / n).toRotationMatrix();
}

}  // namespace

const char* to_string(Why w) noexcept {
  switch (w) {
    case Why::kNone: return "none";
    case Why::kReleased: return "deadman released";
    case Why::kDeviceLost: return "input device lost";
    case Why::kInputTimeout: return "no input event within input_timeout_ms";
    case Why::kStateStale: return "no RobotState within state_timeout_ms";
  }
  return "?";
}

double input_timeout_ms(const config::TeleopConfig& cfg) {
  if (cfg.has_input_timeout_ms()) return cfg.input_timeout_ms();
  return cfg.kind() == config::TeleopConfig::GAMEPAD ? 0.0 : 1000.0;
}

TeleopOptions options_from_config(const config::TeleopConfig& cfg) {
  TeleopOptions o;
  o.horizon = static_cast<int>(cfg.horizon());
  o.dt_ns = static_cast<int64_t>(cfg.dt_ms() * 1e6);
  o.hold_ns = static_cast<int64_t>(cfg.hold_ms() * 1e6);
  const auto& w = cfg.workspace();
  o.box_min = {w.x_min_m(), w.y_min_m(), w.z_min_m()};
  o.box_max = {w.x_max_m(), w.y_max_m(), w.z_max_m()};
  o.max_lead_m = cfg.max_lead_m();
  o.max_lead_rad = cfg.max_lead_rad();
  o.gripper_open_m = cfg.gripper_open_m();
  o.gripper_closed_m = cfg.gripper_closed_m();
  o.tool_frame = cfg.rotation_frame() == config::TeleopConfig::TOOL;
  o.state_timeout_ns = static_cast<int64_t>(cfg.state_timeout_ms() * 1e6);
  o.input_timeout_ns = static_cast<int64_t>(input_timeout_ms(cfg) * 1e6);
  o.max_step_ns = std::max<int64_t>(o.dt_ns, static_cast<int64_t>(2e9 / cfg.rate_hz()));
  return o;
}

Pose pose_from_column_major(const double* T) noexcept {
  Pose p;
  for (size_t r = 0; r < 3; ++r) {
    for (size_t c = 0; c < 3; ++c) p.R[r * 3 + c] = T[c * 4 + r];
    p.p[r] = T[12 + r];
  }
  // Re-orthonormalise (the wire carries doubles of an FK, but trust nothing).
  const Eigen::Quaterniond q(mat(p.R));
  p.R = arr(q.normalized().toRotationMatrix());
  return p;
}

std::array<double, 3> rotation_vector(const std::array<double, 9>& R) noexcept {
  const Eigen::AngleAxisd aa{Mat3(mat(R))};
  const Eigen::Vector3d v = aa.axis() * aa.angle();
  return {v[0], v[1], v[2]};
}

Teleop::Teleop(TeleopOptions options) : opt_(options) {}

void Teleop::on_state(const double* O_T_EE, double gripper_width_m, int64_t mono_ns) noexcept {
  measured_ = pose_from_column_major(O_T_EE);
  measured_gripper_ = gripper_width_m;
  state_ns_ = mono_ns;
  have_state_ = true;
}

bool Teleop::state_fresh(int64_t mono_ns) const noexcept {
  return have_state_ && mono_ns - state_ns_ <= opt_.state_timeout_ns;
}

bool Teleop::gripper(Action a) noexcept {
  if (!engaged_) return false;
  switch (a) {
    case config::TeleopButton::GRIPPER_TOGGLE:
      gripper_cmd_ = gripper_cmd_ > 0.5 * (opt_.gripper_open_m + opt_.gripper_closed_m) ? opt_.gripper_closed_m
                                                                                         : opt_.gripper_open_m;
      return true;
    case config::TeleopButton::GRIPPER_OPEN: gripper_cmd_ = opt_.gripper_open_m; return true;
    case config::TeleopButton::GRIPPER_CLOSE: gripper_cmd_ = opt_.gripper_closed_m; return true;
    default: return false;
  }
}

void Teleop::integrate(const Velocity& vel, double dt_s) noexcept {
  Eigen::Vector3d p(target_.p.data());
  const Eigen::Vector3d m(measured_.p.data());
  p += Eigen::Vector3d(vel.v.data()) * dt_s;
  for (int i = 0; i < 3; ++i) p[i] = std::clamp(p[i], opt_.box_min[static_cast<size_t>(i)], opt_.box_max[static_cast<size_t>(i)]);
  // The target leads the measured pose by at most max_lead.
  const Eigen::Vector3d d = p - m;
  if (d.norm() > opt_.max_lead_m) p = m + d * (opt_.max_lead_m / d.norm());
  target_.p = {p[0], p[1], p[2]};

  const Eigen::Vector3d w(vel.w.data());
  Mat3 R = mat(target_.R);
  R = opt_.tool_frame ? Mat3(R * exp_so3(w * dt_s)) : Mat3(exp_so3(w * dt_s) * R);
  const Mat3 Rm = mat(measured_.R);
  const Eigen::AngleAxisd err{Mat3(R * Rm.transpose())};
  if (err.angle() > opt_.max_lead_rad) R = Eigen::AngleAxisd(opt_.max_lead_rad, err.axis()).toRotationMatrix() * Rm;
  // Keep it a rotation (no drift over thousands of steps).
  target_.R = arr(Eigen::Quaterniond(R).normalized().toRotationMatrix());
}

ChunkOut Teleop::chunk(const Velocity& vel, int64_t clock_ns, bool hold) const {
  ChunkOut c;
  c.t0_ns = clock_ns;
  c.epoch = epoch_;
  c.hold = hold;
  if (hold) {
    c.horizon = 11;
    c.dt_ns = std::max<int64_t>(1'000'000, opt_.hold_ns / 10);
  } else {
    c.horizon = static_cast<uint32_t>(opt_.horizon);
    c.dt_ns = opt_.dt_ns;
  }
  c.payload.resize(size_t{c.horizon} * 7);
  const Eigen::Vector3d p0(target_.p.data()), v(vel.v.data()), w(vel.w.data());
  const Mat3 R0 = mat(target_.R);
  for (uint32_t k = 0; k < c.horizon; ++k) {
    const double t = hold ? 0.0 : static_cast<double>(k) * static_cast<double>(c.dt_ns) * 1e-9;
    Eigen::Vector3d p = p0 + v * t;
    for (int i = 0; i < 3; ++i) p[i] = std::clamp(p[i], opt_.box_min[static_cast<size_t>(i)], opt_.box_max[static_cast<size_t>(i)]);
    const Mat3 R = opt_.tool_frame ? Mat3(R0 * exp_so3(w * t)) : Mat3(exp_so3(w * t) * R0);
    const auto rv = rotation_vector(arr(R));
    float* row = &c.payload[size_t{k} * 7];
    for (int i = 0; i < 3; ++i) {
      row[i] = static_cast<float>(p[i]);
      row[3 + i] = static_cast<float>(rv[static_cast<size_t>(i)]);
    }
    row[6] = static_cast<float>(gripper_cmd_);
  }
  return c;
}

TeleopStep Teleop::update(const TeleopInput& in, int64_t clock_ns, int64_t mono_ns, bool tick) {
  TeleopStep out;
  Why why = Why::kNone;
  if (!in.device_ok) {
    why = Why::kDeviceLost;
  } else if (!in.deadman) {
    why = Why::kReleased;
  } else if (opt_.input_timeout_ns > 0 && mono_ns - in.last_event_ns > opt_.input_timeout_ns) {
    why = Why::kInputTimeout;
  }
  const bool fresh = state_fresh(mono_ns);
  if (!in.deadman) need_release_ = false;

  if (engaged_) {
    if (why == Why::kNone && !fresh) why = Why::kStateStale;
    if (why != Why::kNone) {
      // Hold at the commanded target (a new epoch: the bridge drops the
      // motion chunks at once), then publish nothing.
      engaged_ = false;
      ++epoch_;
      out.chunk = chunk(Velocity{}, clock_ns, true);
      out.disengaged = why;
      if (why == Why::kStateStale) need_release_ = true;
      return out;
    }
    if (tick) {
      const int64_t step = std::clamp<int64_t>(clock_ns - last_clock_ns_, 0, opt_.max_step_ns);
      last_clock_ns_ = clock_ns;
      integrate(in.velocity, static_cast<double>(step) * 1e-9);
      out.chunk = chunk(in.velocity, clock_ns, false);
    }
    return out;
  }
  if (why != Why::kNone || need_release_) return out;
  if (!fresh) {
    need_release_ = true;  // refused: the operator presses again
    out.refused = true;
    return out;
  }
  // Engage from the measured pose.
  engaged_ = true;
  ++epoch_;
  target_ = measured_;
  gripper_cmd_ = measured_gripper_ > 0.5 * (opt_.gripper_open_m + opt_.gripper_closed_m) ? opt_.gripper_open_m
                                                                                          : opt_.gripper_closed_m;
  last_clock_ns_ = clock_ns;
  out.engaged = true;
  out.chunk = chunk(in.velocity, clock_ns, false);
  return out;
}

std::optional<EpisodeControl::Event> EpisodeControl::on_action(Action a, int64_t clock_ns, std::string& why) {
  Event e;
  switch (a) {
    case config::TeleopButton::EPISODE_START:
      if (running_) {
        why = "episode " + std::to_string(next_id_ - 1) + " is running: end it (success or failure) first";
        return std::nullopt;
      }
      running_ = true;
      start_ns_ = clock_ns;
      e.start = true;
      e.episode_id = next_id_++;
      e.start_ns = clock_ns;
      e.reason = "operator";
      return e;
    case config::TeleopButton::EPISODE_SUCCESS:
    case config::TeleopButton::EPISODE_FAILURE:
      if (!running_) {
        why = "no episode is running: start one first";
        return std::nullopt;
      }
      running_ = false;
      e.success = a == config::TeleopButton::EPISODE_SUCCESS;
      e.episode_id = next_id_ - 1;
      e.start_ns = start_ns_;
      e.end_ns = clock_ns;
      e.reason = e.success ? "success" : "failure: operator";
      return e;
    default:
      why = "not an episode action";
      return std::nullopt;
  }
}

}  // namespace pp::teleop
