// Sizes and checks of the simulated cell's messages (pp/msgs/sim_types.hpp).

#include <cmath>
#include <cstring>

#include "pp/msgs/sim_types.hpp"

namespace pp::msgs {

namespace {

template <size_t N>
bool id_ok(const char (&s)[N]) {
  return std::memchr(s, '\0', N) != nullptr && s[0] != '\0';
}

bool finite(const double* v, size_t n) {
  for (size_t i = 0; i < n; ++i) {
    if (!std::isfinite(v[i])) return false;
  }
  return true;
}

bool poses_ok(const dds_sequence_pp_msg_ObjectPose& s) {
  for (uint32_t i = 0; i < s._length; ++i) {
    const auto& p = s._buffer[i];
    if (!finite(p.position_m, 3) || !finite(p.quaternion_wxyz, 4)) return false;
  }
  return true;
}

}  // namespace

size_t size_bytes(const pp_msg_SimRobotState& s) noexcept { return sizeof(s); }
const char* check(const pp_msg_SimRobotState& s, bool values) noexcept {
  if (!id_ok(s.cell_id)) return "cell_id is empty";
  if (s.cycle == 0) return "cycle must be >= 1";
  if (values && (!finite(s.q_rad, 7) || !finite(s.dq_rad_s, 7) || !finite(s.tau_J_Nm, 7) ||
                 !std::isfinite(s.gripper_width_m)))
    return "joint or gripper values hold NaN or Inf";
  return nullptr;
}

size_t size_bytes(const pp_msg_SimJointCommand& s) noexcept { return sizeof(s); }
const char* check(const pp_msg_SimJointCommand& s, bool values) noexcept {
  if (!id_ok(s.cell_id)) return "cell_id is empty";
  if (s.cycle == 0) return "cycle must be >= 1";
  if (values && (!finite(s.q_rad, 7) || !std::isfinite(s.gripper_width_m))) return "command holds NaN or Inf";
  return nullptr;
}

size_t size_bytes(const pp_msg_SimClock& s) noexcept { return sizeof(s); }
const char* check(const pp_msg_SimClock& s, bool) noexcept {
  if (!id_ok(s.world_id)) return "world_id is empty";
  if (s.now_ns <= 0) return "now_ns must be > 0";
  return nullptr;
}

size_t size_bytes(const pp_msg_SimWorldState& s) noexcept {
  return sizeof(s) + (size_t{s.objects._length} + s.targets._length) * sizeof(pp_msg_ObjectPose);
}
const char* check(const pp_msg_SimWorldState& s, bool values) noexcept {
  if (!id_ok(s.cell_id)) return "cell_id is empty";
  if (!id_ok(s.task)) return "task is empty";
  if (s.objects._length > pp_msg_MAX_SIM_OBJECTS || s.targets._length > pp_msg_MAX_SIM_OBJECTS)
    return "more objects or targets than MAX_SIM_OBJECTS";
  for (uint32_t i = 0; i < s.objects._length; ++i) {
    if (!id_ok(s.objects._buffer[i].name)) return "an object has no name";
  }
  if (values && (!finite(s.tcp_position_m, 3) || !std::isfinite(s.gripper_width_m) || !poses_ok(s.objects) ||
                 !poses_ok(s.targets)))
    return "poses hold NaN or Inf";
  return nullptr;
}

size_t size_bytes(const pp_msg_EpisodeEvent& s) noexcept { return sizeof(s); }
const char* check(const pp_msg_EpisodeEvent& s, bool) noexcept {
  if (!id_ok(s.cell_id)) return "cell_id is empty";
  if (s.kind < pp_msg_EPISODE_EVENT_START || s.kind > pp_msg_EPISODE_EVENT_END) return "kind: unknown enum value";
  if (std::memchr(s.reason, '\0', sizeof(s.reason)) == nullptr) return "reason is not terminated";
  return nullptr;
}

size_t size_bytes(const pp_msg_EpisodeCommand& s) noexcept { return sizeof(s); }
const char* check(const pp_msg_EpisodeCommand& s, bool) noexcept {
  if (!id_ok(s.cell_id)) return "cell_id is empty";
  if (s.kind < pp_msg_EPISODE_COMMAND_RESET || s.kind > pp_msg_EPISODE_COMMAND_STOP) return "kind: unknown enum value";
  if (std::memchr(s.task, '\0', sizeof(s.task)) == nullptr) return "task is not terminated";
  return nullptr;
}

size_t size_bytes(const pp_msg_CameraInfo& s) noexcept { return sizeof(s); }
const char* check(const pp_msg_CameraInfo& s, bool values) noexcept {
  if (!id_ok(s.camera_id)) return "camera_id is empty";
  if (s.width == 0 || s.height == 0) return "width and height must be > 0";
  if (values && (!std::isfinite(s.fx) || !std::isfinite(s.fy) || !std::isfinite(s.cx) || !std::isfinite(s.cy) ||
                 !finite(s.T_base_camera, 16)))
    return "intrinsics or pose hold NaN or Inf";
  return nullptr;
}

}  // namespace pp::msgs
