#pragma once
/// @file
/// TopicTraits of the simulated cell's messages (idl/patch_policy.idl,
/// "simulation"): the robot link between the franka-bridge's SIM_WORLD
/// backend and services/sim_world, the simulation clock, privileged world
/// state, episodes and camera intrinsics. Kept apart from types.hpp: only
/// the simulated cell, its expert and its tools use them.

#include <cstddef>

#include "patch_policy.h"
#include "pp/dds/endpoint.hpp"

namespace pp::msgs {

inline constexpr const char* kSimRobotStateTopic = "pp/sim/robot_state";
inline constexpr const char* kSimJointCommandTopic = "pp/sim/joint_command";
inline constexpr const char* kSimClockTopic = "pp/clock";
inline constexpr const char* kSimWorldStateTopic = "pp/sim/world_state";
inline constexpr const char* kEpisodeEventTopic = "pp/episode";
inline constexpr const char* kEpisodeCommandTopic = "pp/episode_command";
inline constexpr const char* kCameraInfoTopic = "pp/camera_info";

#define PP_SIM_MSGS_DECLARE(T)                \
  size_t size_bytes(const T& s) noexcept;     \
  const char* check(const T& s, bool values = true) noexcept;
PP_SIM_MSGS_DECLARE(pp_msg_SimRobotState)
PP_SIM_MSGS_DECLARE(pp_msg_SimJointCommand)
PP_SIM_MSGS_DECLARE(pp_msg_SimClock)
PP_SIM_MSGS_DECLARE(pp_msg_SimWorldState)
PP_SIM_MSGS_DECLARE(pp_msg_EpisodeEvent)
PP_SIM_MSGS_DECLARE(pp_msg_EpisodeCommand)
PP_SIM_MSGS_DECLARE(pp_msg_CameraInfo)
#undef PP_SIM_MSGS_DECLARE

}  // namespace pp::msgs

#define PP_SIM_MSGS_TRAITS(T, TOPIC, PROFILE)                                                  \
  template <>                                                                                  \
  struct pp::dds::TopicTraits<T> {                                                             \
    static const dds_topic_descriptor_t* descriptor() noexcept { return &T##_desc; }           \
    static constexpr const char* kTopic = TOPIC;                                               \
    static constexpr const char* kProfile = PROFILE;                                           \
    static size_t size_bytes(const T& s) noexcept { return pp::msgs::size_bytes(s); }          \
    static const char* check(const T& s, bool values) noexcept { return pp::msgs::check(s, values); } \
  };
// The robot link is best-effort keep-last (a lost cycle is re-sent by the
// world; a late one is useless), world state and clock reliable, episodes
// and camera info reliable transient-local (a late joiner sees them).
PP_SIM_MSGS_TRAITS(pp_msg_SimRobotState, pp::msgs::kSimRobotStateTopic, "state")
PP_SIM_MSGS_TRAITS(pp_msg_SimJointCommand, pp::msgs::kSimJointCommandTopic, "state")
PP_SIM_MSGS_TRAITS(pp_msg_SimClock, pp::msgs::kSimClockTopic, "features")
PP_SIM_MSGS_TRAITS(pp_msg_SimWorldState, pp::msgs::kSimWorldStateTopic, "features")
PP_SIM_MSGS_TRAITS(pp_msg_EpisodeEvent, pp::msgs::kEpisodeEventTopic, "commands")
PP_SIM_MSGS_TRAITS(pp_msg_EpisodeCommand, pp::msgs::kEpisodeCommandTopic, "commands")
PP_SIM_MSGS_TRAITS(pp_msg_CameraInfo, pp::msgs::kCameraInfoTopic, "status")
#undef PP_SIM_MSGS_TRAITS
