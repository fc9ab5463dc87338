#pragma once
/// @file
/// Synthetic samples of every message type, with contents that are a pure
/// function of (type, seq): the loopback demo, the DDS benchmark and the
/// tests publish them, and receivers regenerate the expected sample to check
/// that what arrived is complete and exact (`equal`).
///
/// A Synthetic object owns the buffers the samples point to; a returned
/// reference stays valid until the next call for the same type. Not
/// thread-safe. Buffers grow to the largest size asked for and are reused.

#include <cstdint>
#include <string>
#include <vector>

#include "pp/msgs/types.hpp"

namespace pp::msgs {

struct SyntheticSizes {
  uint32_t image_width = 640, image_height = 480;   ///< CameraFrame (raw RGB8)
  uint16_t views = 2, grid_h = 16, grid_w = 16, token_dim = 384;  ///< PatchFeatures
  pp_msg_TensorDtype dtype = pp_msg_TENSOR_DTYPE_F32;
  bool cls_and_pooled = true;
  uint32_t horizon = 16, action_dim = 8;            ///< ActionChunk
  uint32_t goal_dim = 10;                            ///< vector Goal
};

class Synthetic {
 public:
  Synthetic(std::string source_id, std::string key, SyntheticSizes sizes = {});

  const pp_msg_CameraFrame& camera_frame(uint64_t seq);
  const pp_msg_PatchFeatures& patch_features(uint64_t seq);
  const pp_msg_Goal& goal(uint64_t seq);
  const pp_msg_RobotState& robot_state(uint64_t seq);
  const pp_msg_ActionChunk& action_chunk(uint64_t seq);
  const pp_msg_EmergencyStop& emergency_stop(uint64_t seq);
  const pp_msg_EncoderCommand& encoder_command(uint64_t seq);
  const pp_msg_EncoderStatus& encoder_status(uint64_t seq);
  const pp_msg_ServiceStatus& service_status(uint64_t seq);

  /// The sample of type T for `seq` (dispatches to the functions above).
  template <class T>
  const T& make(uint64_t seq);

  /// PatchFeatures payload size for these sizes.
  size_t features_payload_bytes() const;

 private:
  std::string source_id_, key_;
  SyntheticSizes sizes_;
  pp_msg_CameraFrame frame_{};
  pp_msg_PatchFeatures features_{};
  pp_msg_Goal goal_{};
  pp_msg_RobotState state_{};
  pp_msg_ActionChunk chunk_{};
  pp_msg_EmergencyStop estop_{};
  pp_msg_EncoderCommand command_{};
  pp_msg_EncoderStatus encoder_status_{};
  pp_msg_ServiceStatus service_status_{};
  std::vector<uint8_t> image_, payload_, cls_, pooled_;
  std::vector<int64_t> capture_ns_;
  std::vector<char> view_ids_;  // num_views x sizeof(pp_msg_Id)
  std::vector<float> goal_vec_, actions_;
  std::vector<pp_msg_RateStat> rates_;
  std::vector<pp_msg_LatencyStat> latencies_;
  std::vector<pp_msg_Counter> counters_;
};

/// Field-by-field equality, publish_ns excepted (it is stamped at write).
/// Returns "" when equal, else the first differing field.
std::string diff(const pp_msg_CameraFrame& a, const pp_msg_CameraFrame& b);
std::string diff(const pp_msg_PatchFeatures& a, const pp_msg_PatchFeatures& b);
std::string diff(const pp_msg_Goal& a, const pp_msg_Goal& b);
std::string diff(const pp_msg_RobotState& a, const pp_msg_RobotState& b);
std::string diff(const pp_msg_ActionChunk& a, const pp_msg_ActionChunk& b);
std::string diff(const pp_msg_EmergencyStop& a, const pp_msg_EmergencyStop& b);
std::string diff(const pp_msg_EncoderCommand& a, const pp_msg_EncoderCommand& b);
std::string diff(const pp_msg_EncoderStatus& a, const pp_msg_EncoderStatus& b);
std::string diff(const pp_msg_ServiceStatus& a, const pp_msg_ServiceStatus& b);

}  // namespace pp::msgs
