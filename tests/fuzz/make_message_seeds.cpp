// Writes the seed corpus of pp_fuzz_messages: one file per topic holding the
// topic's index (registry order) and the CDR of a well-formed synthetic
// sample, and variants that reach the checks' and the gate's error paths.
//   pp_fuzz_make_message_seeds OUT_DIR      (tools/fuzz.sh seeds)
#include <dds/ddsi/ddsi_cdrstream.h>

#include <climits>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <string>
#include <vector>

#include "pp/msgs/registry.hpp"
#include "pp/msgs/sample.hpp"
#include "pp/msgs/synthetic.hpp"

namespace {

void write_seed(const std::string& dir, const std::string& name, size_t topic_index, const void* sample) {
  const auto& t = pp::msgs::topics()[topic_index];
  dds_ostream_t os;
  const uint32_t xcdr = dds_stream_minimum_xcdr_version(t.descriptor->m_ops);
  dds_ostream_init(&os, 0, xcdr);
  dds_stream_write(&os, static_cast<const char*>(sample), t.descriptor->m_ops);
  std::ofstream f(dir + "/" + name, std::ios::binary);
  const char index = static_cast<char>(topic_index);
  f.write(&index, 1);
  f.write(reinterpret_cast<const char*>(os.m_buffer), os.m_index);
  dds_ostream_fini(&os);
}

size_t index_of(const char* type_name) {
  const auto& ts = pp::msgs::topics();
  for (size_t i = 0; i < ts.size(); ++i)
    if (std::strcmp(ts[i].type_name, type_name) == 0) return i;
  std::fprintf(stderr, "no topic of type %s\n", type_name);
  std::exit(2);
}

}  // namespace

int main(int argc, char** argv) {
  if (argc != 2) {
    std::fprintf(stderr, "usage: %s OUT_DIR\n", argv[0]);
    return 2;
  }
  const std::string dir = argv[1];
  pp::msgs::SyntheticSizes small;
  small.image_width = 8;
  small.image_height = 6;
  small.grid_h = small.grid_w = 2;
  small.token_dim = 4;
  small.horizon = 4;
  pp::msgs::Synthetic s("fuzz", "cell0", small);
  write_seed(dir, "camera_frame", index_of("pp::msg::CameraFrame"), &s.camera_frame(1));
  write_seed(dir, "patch_features", index_of("pp::msg::PatchFeatures"), &s.patch_features(1));
  write_seed(dir, "goal", index_of("pp::msg::Goal"), &s.goal(1));
  write_seed(dir, "robot_state", index_of("pp::msg::RobotState"), &s.robot_state(1));
  write_seed(dir, "action_chunk", index_of("pp::msg::ActionChunk"), &s.action_chunk(1));
  write_seed(dir, "emergency_stop", index_of("pp::msg::EmergencyStop"), &s.emergency_stop(1));
  write_seed(dir, "encoder_command", index_of("pp::msg::EncoderCommand"), &s.encoder_command(1));
  write_seed(dir, "encoder_status", index_of("pp::msg::EncoderStatus"), &s.encoder_status(1));
  write_seed(dir, "service_status", index_of("pp::msg::ServiceStatus"), &s.service_status(1));
  // Regressions (issue 20): stamps whose differences overflow int64 in the summaries.
  pp_msg_PatchFeatures f = s.patch_features(2);
  f.encode_start_ns = INT64_MIN;
  f.encode_end_ns = INT64_MAX;
  write_seed(dir, "regress_features_stamp_overflow", index_of("pp::msg::PatchFeatures"), &f);
  pp_msg_ActionChunk c = s.action_chunk(2);
  c.t0_ns = INT64_MAX;
  c.source_capture_ns = INT64_MIN;
  write_seed(dir, "regress_chunk_stamp_overflow", index_of("pp::msg::ActionChunk"), &c);
  c = s.action_chunk(3);
  c.dt_ns = INT64_MAX;
  write_seed(dir, "chunk_huge_dt", index_of("pp::msg::ActionChunk"), &c);
  // Chunks the gate accepts and plans (joint positions near the home pose the
  // fuzz target's snapshot holds; end-effector poses in front of the robot,
  // hand down), so mutations start from the planning paths.
  const double home[7] = {0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785};
  std::vector<float> joints, poses, deltas;
  for (uint32_t k = 0; k < small.horizon; ++k) {
    for (double q : home) joints.push_back(static_cast<float>(q + 0.01 * k));
    joints.push_back(0.04f);
    for (float v : {0.45f + 0.01f * static_cast<float>(k), 0.0f, 0.3f, 3.14159f, 0.0f, 0.0f, 0.04f}) poses.push_back(v);
    for (float v : {0.005f, 0.0f, -0.002f, 0.0f, 0.0f, 0.01f, 0.04f}) deltas.push_back(v);
  }
  c = s.action_chunk(4);
  c.t0_ns = c.source_capture_ns + 20'000'000;
  pp::msgs::borrow(c.payload, joints.data(), joints.size());
  write_seed(dir, "chunk_joint_position_accepted", index_of("pp::msg::ActionChunk"), &c);
  c.action_space = pp_msg_ACTION_SPACE_EE_ABSOLUTE_POSE;
  c.action_dim = 7;
  pp::msgs::borrow(c.payload, poses.data(), poses.size());
  write_seed(dir, "chunk_ee_absolute_pose", index_of("pp::msg::ActionChunk"), &c);
  c.action_space = pp_msg_ACTION_SPACE_EE_DELTA_POSE;
  pp::msgs::borrow(c.payload, deltas.data(), deltas.size());
  write_seed(dir, "chunk_ee_delta_pose", index_of("pp::msg::ActionChunk"), &c);
  // Regression: a chunk stamped at the end of the clock's range; the gate's
  // bounds around now overflowed (found by fuzzing, issue 20).
  c.action_space = pp_msg_ACTION_SPACE_JOINT_POSITION;
  c.action_dim = 8;
  pp::msgs::borrow(c.payload, joints.data(), joints.size());
  c.source_capture_ns = INT64_MAX - 1000;
  c.t0_ns = INT64_MAX - 10;
  write_seed(dir, "regress_gate_clock_end", index_of("pp::msg::ActionChunk"), &c);
  return 0;
}
