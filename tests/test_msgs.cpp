// pp::msgs: the topic registry, sample checks, enum names, the chunk
// contract (no DDS traffic).

#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <string>
#include <vector>

#include "pp/dds/discovery.hpp"
#include "pp/dds/participant.hpp"
#include "pp/dds/qos.hpp"
#include "pp/msgs/chunk_contract.hpp"
#include "pp/msgs/names.hpp"
#include "pp/msgs/registry.hpp"
#include "pp/msgs/sample.hpp"
#include "pp/msgs/synthetic.hpp"
#include "pp/msgs/types.hpp"

namespace {

using pp::msgs::Synthetic;

TEST(Registry, EveryTopicHasItsTypeAndProfile) {
  ASSERT_EQ(pp::msgs::topics().size(), 9u);
  for (const auto& t : pp::msgs::topics()) {
    EXPECT_NO_THROW(pp::dds::profile(t.profile)) << t.topic;
    EXPECT_EQ(pp::msgs::find_topic(t.topic), &t);
  }
  EXPECT_EQ(pp::msgs::find_topic("PatchFeatures")->topic, std::string("pp/patch_features"));
  EXPECT_EQ(pp::msgs::find_topic("pp/nope"), nullptr);
}

TEST(Checks, SyntheticSamplesAreWellFormedAndDamageIsFound) {
  Synthetic s("x", "k");
  EXPECT_EQ(pp::msgs::check(s.camera_frame(1)), nullptr);
  EXPECT_EQ(pp::msgs::check(s.patch_features(1)), nullptr);
  EXPECT_EQ(pp::msgs::check(s.goal(1)), nullptr);
  EXPECT_EQ(pp::msgs::check(s.robot_state(1)), nullptr);
  EXPECT_EQ(pp::msgs::check(s.action_chunk(1)), nullptr);
  EXPECT_EQ(pp::msgs::check(s.emergency_stop(1)), nullptr);
  EXPECT_EQ(pp::msgs::check(s.encoder_command(1)), nullptr);
  EXPECT_EQ(pp::msgs::check(s.encoder_status(1)), nullptr);
  EXPECT_EQ(pp::msgs::check(s.service_status(1)), nullptr);

  pp_msg_PatchFeatures f = s.patch_features(2);
  f.grid_w = 15;
  EXPECT_STREQ(pp::msgs::check(f), "payload bytes != num_views*grid_h*grid_w*token_dim*sizeof(dtype)");
  f = s.patch_features(2);
  f.capture_ns._length = 1;
  EXPECT_STREQ(pp::msgs::check(f), "capture_ns must hold num_views stamps");
  f = s.patch_features(2);
  float inf = INFINITY;
  std::vector<uint8_t> payload(f.payload._buffer, f.payload._buffer + f.payload._length);
  std::memcpy(payload.data() + 400, &inf, 4);
  pp::msgs::borrow(f.payload, payload.data(), payload.size());
  EXPECT_STREQ(pp::msgs::check(f), "payload holds NaN or Inf");
  EXPECT_EQ(pp::msgs::check(f, false), nullptr) << "shape-only check ignores values";

  pp_msg_CameraFrame c = s.camera_frame(3);
  c.encoding = pp_msg_IMAGE_ENCODING_JPEG;
  EXPECT_STREQ(pp::msgs::check(c), "jpeg image: data does not start with a JPEG SOI marker");
  pp_msg_RobotState st = s.robot_state(3);
  st.q_rad[2] = NAN;
  EXPECT_STREQ(pp::msgs::check(st), "joint, pose or gripper values hold NaN or Inf");
  pp_msg_EncoderCommand cmd = s.encoder_command(1);  // odd seq: swap
  cmd.model_dir[0] = '\0';
  EXPECT_STREQ(pp::msgs::check(cmd), "swap command without model_dir");
}

// Robot modes and service states print as words (issue 21), never numbers.
TEST(Names, EveryEnumValueHasAWordAndUnknownValuesSaySo) {
  using pp::msgs::name_of;
  EXPECT_STREQ(name_of(pp_msg_CONTROL_MODE_DECELERATING), "decelerating");
  EXPECT_STREQ(name_of(pp_msg_CONTROL_MODE_EMERGENCY_STOP), "emergency stop");
  for (int v = pp_msg_CONTROL_MODE_IDLE; v <= pp_msg_CONTROL_MODE_FAULT; ++v)
    EXPECT_STRNE(name_of(static_cast<pp_msg_ControlMode>(v)), "unknown") << v;
  for (int v = pp_msg_SERVICE_STATE_STARTING; v <= pp_msg_SERVICE_STATE_FAULT; ++v)
    EXPECT_STRNE(name_of(static_cast<pp_msg_ServiceState>(v)), "unknown") << v;
  for (int v = pp_msg_ENCODER_STATE_STARTING; v <= pp_msg_ENCODER_STATE_FAILED; ++v)
    EXPECT_STRNE(name_of(static_cast<pp_msg_EncoderState>(v)), "unknown") << v;
  for (int v = pp_msg_COMMAND_RESULT_NONE; v <= pp_msg_COMMAND_RESULT_FAILED; ++v)
    EXPECT_STRNE(name_of(static_cast<pp_msg_CommandResult>(v)), "unknown") << v;
  for (int v = pp_msg_ACTION_SPACE_EE_DELTA_POSE; v <= pp_msg_ACTION_SPACE_JOINT_VELOCITY; ++v)
    EXPECT_STRNE(name_of(static_cast<pp_msg_ActionSpace>(v)), "unknown") << v;
  Synthetic s("x", "k");
  pp_msg_RobotState st = s.robot_state(1);
  st.control_mode = pp_msg_CONTROL_MODE_DECELERATING;
  const std::string line = pp::msgs::find_topic("RobotState")->summary(&st);
  EXPECT_NE(line.find("robot decelerating"), std::string::npos) << line;
}

// Type mismatches are found under either naming: the DDS names and the
// ROS 2 ones ("rt/pp/x" of "pp::msg::dds_::X_"); the ROS 2 name of a type
// on its own topic is no conflict.
TEST(Registry, TypeConflictsUnderBothNamings) {
  using Naming = pp::dds::ParticipantOptions::TopicNames;
  EXPECT_EQ(pp::dds::wire_topic_name("pp/robot_state", Naming::kRos2), "rt/pp/robot_state");
  EXPECT_EQ(pp::dds::wire_type_name("pp::msg::RobotState", Naming::kRos2), "pp::msg::dds_::RobotState_");
  EXPECT_EQ(pp::dds::wire_type_name("pp::msg::RobotState", Naming::kDds), "pp::msg::RobotState");
  pp::dds::DiscoverySnapshot snap;
  auto endpoint = [](const char* topic, const char* type) {
    pp::dds::EndpointInfo e;
    e.topic = topic;
    e.type = type;
    e.guid = "g";
    e.is_writer = true;
    return e;
  };
  snap.endpoints.push_back(endpoint("pp/robot_state", "pp::msg::RobotState"));
  snap.endpoints.push_back(endpoint("rt/pp/robot_state", "pp::msg::dds_::RobotState_"));
  EXPECT_TRUE(pp::msgs::type_conflicts(snap).empty());
  snap.endpoints.push_back(endpoint("rt/pp/robot_state", "pp::msg::dds_::PatchFeatures_"));
  snap.endpoints.push_back(endpoint("pp/robot_state", "pp::msg::dds_::RobotState_"));
  const auto c = pp::msgs::type_conflicts(snap);
  ASSERT_EQ(c.size(), 2u);
  EXPECT_NE(c[0].find("expected type pp::msg::dds_::RobotState_, got pp::msg::dds_::PatchFeatures_"), std::string::npos) << c[0];
  EXPECT_NE(c[1].find("expected type pp::msg::RobotState, got pp::msg::dds_::RobotState_"), std::string::npos) << c[1];
}

// The chunk contract: the one definition the policy-trunk and the bridge's
// gate both use.
TEST(ChunkContract, LayoutPerSpaceStepsAndPeriod) {
  using pp::msgs::chunk_shape_error;
  EXPECT_EQ(pp::msgs::chunk_action_dim(pp_msg_ACTION_SPACE_EE_ABSOLUTE_POSE), 7u);
  EXPECT_EQ(pp::msgs::chunk_action_dim(pp_msg_ACTION_SPACE_EE_DELTA_POSE), 7u);
  EXPECT_EQ(pp::msgs::chunk_action_dim(pp_msg_ACTION_SPACE_JOINT_POSITION), 8u);
  EXPECT_EQ(pp::msgs::chunk_action_dim(pp_msg_ACTION_SPACE_JOINT_VELOCITY), 8u);
  EXPECT_EQ(pp::msgs::chunk_action_dim(static_cast<pp_msg_ActionSpace>(9)), 0u);
  EXPECT_EQ(chunk_shape_error(pp_msg_ACTION_SPACE_JOINT_POSITION, 64, 8, 1'000'000), "");
  EXPECT_EQ(chunk_shape_error(pp_msg_ACTION_SPACE_EE_ABSOLUTE_POSE, 1, 7, 1'000'000'000), "");
  EXPECT_EQ(chunk_shape_error(pp_msg_ACTION_SPACE_EE_ABSOLUTE_POSE, 10, 8, 100'000'000),
            "action_dim 8, expected 7 for ee absolute pose");
  EXPECT_EQ(chunk_shape_error(pp_msg_ACTION_SPACE_JOINT_POSITION, 65, 8, 100'000'000), "horizon 65, expected 1..64");
  EXPECT_EQ(chunk_shape_error(pp_msg_ACTION_SPACE_JOINT_POSITION, 0, 8, 100'000'000), "horizon 0, expected 1..64");
  EXPECT_EQ(chunk_shape_error(pp_msg_ACTION_SPACE_JOINT_POSITION, 10, 8, 999'999), "dt 999999 ns, expected 1 ms .. 1 s");
  EXPECT_EQ(chunk_shape_error(pp_msg_ACTION_SPACE_JOINT_POSITION, 10, 8, 1'000'000'001),
            "dt 1000000001 ns, expected 1 ms .. 1 s");
  EXPECT_EQ(chunk_shape_error(static_cast<pp_msg_ActionSpace>(9), 10, 8, 100'000'000), "action space 9 is unknown");
}
}  // namespace
