#pragma once
/// @file
/// The real robot through libfranka (compiled only when libfranka is found:
/// CMake option PP_LIBFRANKA). Written against libfranka's documented API
/// (franka::Robot::control with a joint-position callback at 1 kHz,
/// franka::Gripper, automaticErrorRecovery); it cannot be built or tested
/// on machines without libfranka and a robot, including CI; see
/// docs/SAFETY.md.

#include <memory>
#include <string>

#include "pp/franka_bridge/robot.hpp"

namespace pp::franka_bridge {

std::unique_ptr<RobotBackend> make_libfranka_backend(const std::string& robot_ip);

}  // namespace pp::franka_bridge
