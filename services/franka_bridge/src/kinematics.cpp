// Panda kinematics: modified DH (Craig) parameters as Franka publishes
// them, fixed-size Eigen (no allocation).

#include "pp/franka_bridge/kinematics.hpp"

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>

namespace pp::franka_bridge {

namespace {

using M4 = Eigen::Matrix4d;

// a_{i-1}, d_i, alpha_{i-1} of joints 1..7, then the flange.
constexpr double kA[8] = {0, 0, 0, 0.0825, -0.0825, 0, 0.088, 0};
constexpr double kD[8] = {0.333, 0, 0.316, 0, 0.384, 0, 0, 0.107};
constexpr double kAlpha[8] = {0, -M_PI / 2, M_PI / 2, M_PI / 2, -M_PI / 2, M_PI / 2, M_PI / 2, 0};
constexpr double kHandZ = 0.1034;  // flange -> Franka Hand TCP
constexpr double kHandYaw = -M_PI / 4;

M4 mdh(double a, double d, double alpha, double theta) {
  const double ca = std::cos(alpha), sa = std::sin(alpha), ct = std::cos(theta), st = std::sin(theta);
  M4 t;
  t << ct, -st, 0, a,       //
      st * ca, ct * ca, -sa, -d * sa,  //
      st * sa, ct * sa, ca, d * ca,    //
      0, 0, 0, 1;
  return t;
}

M4 hand() {
  M4 t = M4::Identity();
  t(0, 0) = std::cos(kHandYaw);
  t(0, 1) = -std::sin(kHandYaw);
  t(1, 0) = std::sin(kHandYaw);
  t(1, 1) = std::cos(kHandYaw);
  t(2, 3) = kHandZ;
  return t;
}

// Frames of joints 1..7 (their z axes are the joint axes) and the TCP.
void frames(const Joints& q, M4 (&joint)[kJoints], M4& tcp) {
  M4 t = M4::Identity();
  for (int i = 0; i < kJoints; ++i) {
    t = t * mdh(kA[i], kD[i], kAlpha[i], q[static_cast<size_t>(i)]);
    joint[i] = t;
  }
  tcp = t * mdh(kA[7], kD[7], kAlpha[7], 0) * hand();
}

Pose to_pose(const M4& m) {
  Pose p;
  Eigen::Map<M4>(p.data()) = m;  // column-major
  return p;
}
M4 to_m4(const Pose& p) { return Eigen::Map<const M4>(p.data()); }

Eigen::Vector3d log_so3(const Eigen::Matrix3d& r) {
  const Eigen::AngleAxisd aa(r);
  return aa.axis() * aa.angle();
}

}  // namespace

RobotLimits panda_limits() noexcept {
  RobotLimits l;
  l.q_min = {-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973};
  l.q_max = {2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973};
  l.dq_max = {2.1750, 2.1750, 2.1750, 2.1750, 2.6100, 2.6100, 2.6100};
  l.ddq_max = {15, 7.5, 10, 12.5, 15, 20, 20};
  l.dddq_max = {7500, 3750, 5000, 6250, 7500, 10000, 10000};
  return l;
}

Joints translation_pinv(const std::array<double, 42>& J, const Vec3& dx, double damping,
                        const std::array<bool, kJoints>* use) noexcept {
  Eigen::Matrix<double, 3, 7> jp;
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < kJoints; ++c) {
      const bool on = use == nullptr || (*use)[static_cast<size_t>(c)];
      jp(r, c) = on ? J[static_cast<size_t>(r * kJoints + c)] : 0.0;
    }
  }
  const Eigen::Matrix3d a = jp * jp.transpose() + damping * damping * Eigen::Matrix3d::Identity();
  const Eigen::Vector3d y = a.ldlt().solve(Eigen::Vector3d(dx[0], dx[1], dx[2]));
  const Eigen::Matrix<double, 7, 1> q = jp.transpose() * y;
  Joints out;
  for (int j = 0; j < kJoints; ++j) out[static_cast<size_t>(j)] = q(j);
  return out;
}

Pose forward_kinematics(const Joints& q) noexcept {
  M4 joint[kJoints], tcp;
  frames(q, joint, tcp);
  return to_pose(tcp);
}

std::array<double, 42> jacobian(const Joints& q) noexcept {
  M4 joint[kJoints], tcp;
  frames(q, joint, tcp);
  const Eigen::Vector3d p = tcp.block<3, 1>(0, 3);
  std::array<double, 42> j{};
  for (int i = 0; i < kJoints; ++i) {
    const Eigen::Vector3d z = joint[i].block<3, 1>(0, 2), o = joint[i].block<3, 1>(0, 3);
    const Eigen::Vector3d v = z.cross(p - o);
    for (int r = 0; r < 3; ++r) {
      j[static_cast<size_t>(r * kJoints + i)] = v(r);
      j[static_cast<size_t>((r + 3) * kJoints + i)] = z(r);
    }
  }
  return j;
}

Vec3 position(const Pose& p) noexcept { return {p[12], p[13], p[14]}; }

Vec3 rotation_vector(const Pose& p) noexcept {
  const Eigen::Vector3d v = log_so3(to_m4(p).block<3, 3>(0, 0));
  return {v(0), v(1), v(2)};
}

Pose pose_from(const Vec3& t, const Vec3& rv) noexcept {
  M4 m = M4::Identity();
  const Eigen::Vector3d r(rv[0], rv[1], rv[2]);
  const double angle = r.norm();
  if (angle > 1e-12) m.block<3, 3>(0, 0) = Eigen::AngleAxisd(angle, r / angle).toRotationMatrix();
  m(0, 3) = t[0];
  m(1, 3) = t[1];
  m(2, 3) = t[2];
  return to_pose(m);
}

Pose compose(const Pose& a, const Pose& b) noexcept { return to_pose(to_m4(a) * to_m4(b)); }

IkResult inverse_kinematics(const Pose& target, const Joints& seed, const RobotLimits& limits,
                            const IkOptions& o) noexcept {
  using V7 = Eigen::Matrix<double, 7, 1>;
  using J67 = Eigen::Matrix<double, 6, 7, Eigen::RowMajor>;
  const M4 goal = to_m4(target);
  V7 q = Eigen::Map<const V7>(seed.data());
  V7 lo = Eigen::Map<const V7>(limits.q_min.data()), hi = Eigen::Map<const V7>(limits.q_max.data());
  const V7 mid = (lo + hi) / 2, range = hi - lo;
  IkResult r;
  for (int it = 0; it < o.max_iterations; ++it) {
    Joints qa;
    Eigen::Map<V7>(qa.data()) = q;
    const M4 cur = to_m4(forward_kinematics(qa));
    Eigen::Matrix<double, 6, 1> e;
    e.head<3>() = goal.block<3, 1>(0, 3) - cur.block<3, 1>(0, 3);
    e.tail<3>() = log_so3(goal.block<3, 3>(0, 0) * cur.block<3, 3>(0, 0).transpose());
    r.position_error_m = e.head<3>().norm();
    r.rotation_error_rad = e.tail<3>().norm();
    r.iterations = it;
    if (r.position_error_m < o.tolerance_m && r.rotation_error_rad < o.tolerance_rad) {
      r.converged = true;
      break;
    }
    const auto ja = jacobian(qa);
    const J67 J = Eigen::Map<const J67>(ja.data());
    const Eigen::Matrix<double, 6, 6> JJt = J * J.transpose() + o.damping * o.damping * Eigen::Matrix<double, 6, 6>::Identity();
    const Eigen::Matrix<double, 7, 6> Jpinv = J.transpose() * JJt.ldlt().solve(Eigen::Matrix<double, 6, 6>::Identity());
    // Null-space motion towards the middle of each joint's range.
    // (Off for the final approach: with damping it would leak into the task.)
    const double gain = r.position_error_m > 0.01 || r.rotation_error_rad > 0.05 ? o.limit_gain : 0.0;
    const V7 grad = -gain * (q - mid).cwiseQuotient(range.cwiseProduct(range)) * 4.0;
    V7 dq = Jpinv * e + (Eigen::Matrix<double, 7, 7>::Identity() - Jpinv * J) * grad;
    const double m = dq.cwiseAbs().maxCoeff();
    if (m > o.max_step_rad) dq *= o.max_step_rad / m;
    q = (q + dq).cwiseMax(lo).cwiseMin(hi);
  }
  Eigen::Map<V7>(r.q.data()) = q;
  return r;
}

}  // namespace pp::franka_bridge
