#pragma once
/// @file
/// What an ActionChunk must be for the franka-bridge to execute it: the
/// action layout of each action space, the most steps a chunk may hold and
/// the range of its step period. One definition for the producers (the
/// policy-trunk checks a checkpoint against it at load) and the consumer
/// (the bridge's chunk gate refuses chunks outside it).

#include <cstdint>
#include <string>

#include "pp/msgs/types.hpp"

namespace pp::msgs {

/// Steps per chunk, at most (the bridge's plan holds this many).
inline constexpr uint32_t kChunkMaxSteps = 64;
/// Step period bounds, ns: 1 ms (the control period) .. 1 s.
inline constexpr int64_t kChunkMinDtNs = 1'000'000;
inline constexpr int64_t kChunkMaxDtNs = 1'000'000'000;

/// Values per step in `space`: 7 for the end-effector spaces (x, y, z in m,
/// rotation vector in rad, gripper width in m), 8 for the joint spaces (7
/// joints, gripper width); 0 for a value outside the enum.
constexpr uint32_t chunk_action_dim(pp_msg_ActionSpace space) noexcept {
  switch (space) {
    case pp_msg_ACTION_SPACE_EE_DELTA_POSE:
    case pp_msg_ACTION_SPACE_EE_ABSOLUTE_POSE: return 7;
    case pp_msg_ACTION_SPACE_JOINT_POSITION:
    case pp_msg_ACTION_SPACE_JOINT_VELOCITY: return 8;
  }
  return 0;
}

/// "" when chunks of this shape are executable, else what is wrong, with the
/// expected and the actual value ("horizon 65, expected 1..64").
std::string chunk_shape_error(pp_msg_ActionSpace space, uint32_t horizon, uint32_t action_dim, int64_t dt_ns);

}  // namespace pp::msgs
