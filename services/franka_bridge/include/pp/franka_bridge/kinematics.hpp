#pragma once
/// @file
/// Franka Panda kinematics from the public (modified, Craig) DH parameters:
/// forward kinematics to the flange and the Franka Hand's TCP, the geometric
/// Jacobian, and damped-least-squares IK with joint-limit avoidance.
/// Poses are 4x4 homogeneous transforms, column-major (as RobotState.O_T_EE).
/// No allocation; all functions are real-time safe.

#include <array>

#include "pp/franka_bridge/robot.hpp"

namespace pp::franka_bridge {

using Pose = std::array<double, 16>;  ///< column-major 4x4
using Vec3 = std::array<double, 3>;

/// TCP pose (flange + Franka Hand: 0.1034 m along z, -45 degrees about z).
Pose forward_kinematics(const Joints& q) noexcept;
/// 6x7 geometric Jacobian of the TCP in the base frame, row-major
/// [vx vy vz wx wy wz] x joints.
std::array<double, 42> jacobian(const Joints& q) noexcept;

Vec3 position(const Pose& p) noexcept;
/// The smallest joint vector (damped least squares, `damping` = lambda)
/// whose TCP translation through `J` (rows 0..2 of jacobian()) is `dx`:
/// J_p^T (J_p J_p^T + lambda^2 I)^-1 dx. Used to remove a Cartesian
/// component from a joint velocity or acceleration.
/// Joints whose `use` is false get no share (their columns are left out).
Joints translation_pinv(const std::array<double, 42>& J, const Vec3& dx, double damping = 0.01,
                        const std::array<bool, kJoints>* use = nullptr) noexcept;
/// Rotation vector (axis * angle) of a pose's rotation.
Vec3 rotation_vector(const Pose& p) noexcept;
/// The pose with position `t` and rotation `rotvec`.
Pose pose_from(const Vec3& t, const Vec3& rotvec) noexcept;
/// a * b.
Pose compose(const Pose& a, const Pose& b) noexcept;

struct IkOptions {
  int max_iterations = 200;
  double damping = 0.01;          ///< lambda of the damped least squares
  double tolerance_m = 1e-4;      ///< position error to stop at
  double tolerance_rad = 1e-3;    ///< orientation error to stop at
  double limit_gain = 0.5;        ///< null-space pull away from joint limits
  double max_step_rad = 0.2;      ///< per iteration
};
struct IkResult {
  Joints q{};
  bool converged = false;
  double position_error_m = 0, rotation_error_rad = 0;
  int iterations = 0;
};
/// Joint positions reaching `target` from `seed`, inside the joint limits.
IkResult inverse_kinematics(const Pose& target, const Joints& seed, const RobotLimits& limits,
                            const IkOptions& options = {}) noexcept;

}  // namespace pp::franka_bridge
