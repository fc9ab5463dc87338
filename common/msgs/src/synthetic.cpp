#include "pp/msgs/synthetic.hpp"

#include <cmath>
#include <cstring>

#include "pp/msgs/sample.hpp"
#include "pp/util/time.hpp"

namespace pp::msgs {

namespace {

uint64_t splitmix(uint64_t& x) {
  uint64_t z = (x += 0x9e3779b97f4a7c15ull);
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
  return z ^ (z >> 31);
}

// Fills `n` bytes with a stream determined by (seed, salt).
void fill_bytes(uint8_t* p, size_t n, uint64_t seed, uint64_t salt) {
  uint64_t state = seed * 0x100000001b3ull ^ salt;
  size_t i = 0;
  for (; i + 8 <= n; i += 8) {
    uint64_t v = splitmix(state);
    std::memcpy(p + i, &v, 8);
  }
  uint64_t v = splitmix(state);
  for (; i < n; ++i, v >>= 8) p[i] = static_cast<uint8_t>(v);
}

// Finite values of the dtype in [-2, 2): f32 from the top 24 bits, f16 by bit pattern.
void fill_tensor(std::vector<uint8_t>& buf, size_t count, pp_msg_TensorDtype dtype, uint64_t seed, uint64_t salt) {
  uint64_t state = seed * 0x100000001b3ull ^ salt;
  if (dtype == pp_msg_TENSOR_DTYPE_F32) {
    buf.resize(count * 4);
    for (size_t i = 0; i < count; ++i) {
      float f = static_cast<float>(static_cast<double>(splitmix(state) >> 40) / 16777216.0 * 4.0 - 2.0);
      std::memcpy(buf.data() + 4 * i, &f, 4);
    }
  } else {
    buf.resize(count * 2);
    for (size_t i = 0; i < count; ++i) {
      // sign | exponent 0..15 (|x| < 2) | mantissa
      uint64_t r = splitmix(state);
      uint16_t h = static_cast<uint16_t>(((r & 1u) << 15) | (((r >> 1) % 16u) << 10) | ((r >> 8) & 0x3ffu));
      std::memcpy(buf.data() + 2 * i, &h, 2);
    }
  }
}

double unit(uint64_t seq, uint64_t salt) {
  uint64_t s = seq ^ (salt * 0x9e3779b97f4a7c15ull);
  return static_cast<double>(splitmix(s) >> 11) / 9007199254740992.0;  // [0, 1)
}

int64_t stamp_for(uint64_t seq) { return int64_t{1'700'000'000} * kNsPerS + static_cast<int64_t>(seq) * 33'333'333; }

}  // namespace

Synthetic::Synthetic(std::string source_id, std::string key, SyntheticSizes sizes)
    : source_id_(std::move(source_id)), key_(std::move(key)), sizes_(sizes) {}

size_t Synthetic::features_payload_bytes() const {
  return size_t{sizes_.views} * sizes_.grid_h * sizes_.grid_w * sizes_.token_dim * dtype_size(sizes_.dtype);
}

const pp_msg_CameraFrame& Synthetic::camera_frame(uint64_t seq) {
  auto& s = frame_;
  set_header(s.header, source_id_, seq, stamp_for(seq));
  set_string(s.camera_id, key_);
  s.capture_ns = stamp_for(seq) - 1000;
  s.width = sizes_.image_width;
  s.height = sizes_.image_height;
  s.encoding = pp_msg_IMAGE_ENCODING_RAW_RGB8;
  image_.resize(size_t{s.width} * s.height * 3);
  fill_bytes(image_.data(), image_.size(), seq, 1);
  borrow(s.data, image_.data(), image_.size());
  return s;
}

const pp_msg_PatchFeatures& Synthetic::patch_features(uint64_t seq) {
  auto& s = features_;
  set_header(s.header, source_id_, seq, stamp_for(seq));
  set_string(s.cell_id, key_);
  s.frame_seq = seq * 3;
  capture_ns_.resize(sizes_.views);
  view_ids_.assign(size_t{sizes_.views} * sizeof(pp_msg_Id), '\0');
  auto* ids = reinterpret_cast<pp_msg_Id*>(view_ids_.data());
  for (size_t v = 0; v < sizes_.views; ++v) {
    capture_ns_[v] = stamp_for(seq) - static_cast<int64_t>(v) * 1000;
    set_string(ids[v], "cam" + std::to_string(v));
  }
  borrow(s.capture_ns, capture_ns_.data(), capture_ns_.size());
  borrow(s.view_ids, ids, sizes_.views);
  s.encode_start_ns = stamp_for(seq) + 100;
  s.encode_end_ns = stamp_for(seq) + 5'000'100;
  set_string(s.encoder_id, "dinov2-small");
  s.encoder_fingerprint = 0x5eed0000c0ffeeull;
  s.num_views = sizes_.views;
  s.grid_h = sizes_.grid_h;
  s.grid_w = sizes_.grid_w;
  s.token_dim = sizes_.token_dim;
  s.dtype = sizes_.dtype;
  const size_t tokens = size_t{sizes_.views} * sizes_.grid_h * sizes_.grid_w * sizes_.token_dim;
  fill_tensor(payload_, tokens, sizes_.dtype, seq, 2);
  borrow(s.payload, payload_.data(), payload_.size());
  if (sizes_.cls_and_pooled) {
    fill_tensor(cls_, size_t{sizes_.views} * sizes_.token_dim, sizes_.dtype, seq, 3);
    fill_tensor(pooled_, size_t{sizes_.views} * sizes_.token_dim, sizes_.dtype, seq, 4);
    borrow(s.cls, cls_.data(), cls_.size());
    borrow(s.pooled, pooled_.data(), pooled_.size());
  } else {
    borrow(s.cls, cls_.data(), 0);
    borrow(s.pooled, pooled_.data(), 0);
  }
  return s;
}

const pp_msg_Goal& Synthetic::goal(uint64_t seq) {
  auto& s = goal_;
  set_header(s.header, source_id_, seq, stamp_for(seq));
  set_string(s.cell_id, key_);
  s.goal_id = seq;
  s.kind = pp_msg_GOAL_KIND_VECTOR;
  s.width = s.height = 0;
  s.encoding = pp_msg_IMAGE_ENCODING_RAW_RGB8;
  borrow(s.image, image_.data(), 0);
  goal_vec_.resize(sizes_.goal_dim);
  for (size_t i = 0; i < goal_vec_.size(); ++i) goal_vec_[i] = static_cast<float>(unit(seq, 100 + i));
  borrow(s.vector, goal_vec_.data(), goal_vec_.size());
  return s;
}

const pp_msg_RobotState& Synthetic::robot_state(uint64_t seq) {
  auto& s = state_;
  set_header(s.header, source_id_, seq, stamp_for(seq));
  set_string(s.cell_id, key_);
  for (int j = 0; j < 7; ++j) {
    s.q_rad[j] = unit(seq, 10 + j) - 0.5;
    s.dq_rad_s[j] = unit(seq, 20 + j) * 0.1;
    s.q_cmd_rad[j] = s.q_rad[j] + 1e-4;
    s.tau_J_Nm[j] = unit(seq, 30 + j) * 10.0;
  }
  for (int k = 0; k < 16; ++k) s.O_T_EE[k] = (k % 5 == 0) ? 1.0 : 0.0;
  s.O_T_EE[12] = 0.4 + 0.1 * unit(seq, 40);
  s.O_T_EE[13] = 0.1 * unit(seq, 41);
  s.O_T_EE[14] = 0.3 + 0.1 * unit(seq, 42);
  s.gripper_width_m = 0.08 * unit(seq, 43);
  s.control_mode = pp_msg_CONTROL_MODE_TRAJECTORY;
  s.error_flags = 0;
  s.active_chunk_seq = seq / 10;
  s.control_cycle = seq * 10;
  return s;
}

const pp_msg_ActionChunk& Synthetic::action_chunk(uint64_t seq) {
  auto& s = chunk_;
  set_header(s.header, source_id_, seq, stamp_for(seq));
  set_string(s.cell_id, key_);
  set_string(s.policy_id, "vqbet-demo");
  s.epoch = 1;
  s.source_features_seq = seq * 3;
  s.source_capture_ns = stamp_for(seq) - 20'000'000;
  s.encoder_fingerprint = 0x5eed0000c0ffeeull;
  s.inference_start_ns = stamp_for(seq) - 8'000'000;
  s.inference_end_ns = stamp_for(seq) - 1'000'000;
  s.t0_ns = stamp_for(seq);
  s.dt_ns = 100'000'000;
  s.horizon = sizes_.horizon;
  s.action_dim = sizes_.action_dim;
  s.action_space = pp_msg_ACTION_SPACE_JOINT_POSITION;
  actions_.resize(size_t{s.horizon} * s.action_dim);
  for (size_t i = 0; i < actions_.size(); ++i) actions_[i] = static_cast<float>(unit(seq, 200 + i) - 0.5);
  borrow(s.payload, actions_.data(), actions_.size());
  return s;
}

const pp_msg_EmergencyStop& Synthetic::emergency_stop(uint64_t seq) {
  auto& s = estop_;
  set_header(s.header, source_id_, seq, stamp_for(seq));
  set_string(s.cell_id, key_);
  s.engaged = false;
  set_string(s.reason, "released by operator " + std::to_string(seq));
  return s;
}

const pp_msg_EncoderCommand& Synthetic::encoder_command(uint64_t seq) {
  auto& s = command_;
  set_header(s.header, source_id_, seq, stamp_for(seq));
  set_string(s.target_service_id, key_);
  s.command_id = seq;
  s.kind = seq % 2 ? pp_msg_ENCODER_COMMAND_SWAP : pp_msg_ENCODER_COMMAND_REPORT;
  set_string(s.model_dir, "/models/dinov2-small-" + std::to_string(seq));
  set_string(s.encoder_config, "");
  s.output_dtype = pp_msg_TENSOR_DTYPE_F16;
  return s;
}

const pp_msg_EncoderStatus& Synthetic::encoder_status(uint64_t seq) {
  auto& s = encoder_status_;
  set_header(s.header, source_id_, seq, stamp_for(seq));
  set_string(s.service_id, key_);
  s.state = pp_msg_ENCODER_STATE_SERVING;
  set_string(s.encoder_id, "dinov2-small");
  s.encoder_fingerprint = 0x5eed0000c0ffeeull + seq;
  set_string(s.model_dir, "/models/dinov2-small");
  set_string(s.pending_encoder_id, "");
  s.last_command_id = seq;
  s.last_result = pp_msg_COMMAND_RESULT_SUCCEEDED;
  set_string(s.message, "swapped in " + std::to_string(seq) + " ms");
  s.load_ns = 1'000'000 * static_cast<int64_t>(seq);
  s.warm_ns = 2'000'000;
  s.switched_ns = stamp_for(seq);
  return s;
}

const pp_msg_ServiceStatus& Synthetic::service_status(uint64_t seq) {
  auto& s = service_status_;
  set_header(s.header, source_id_, seq, stamp_for(seq));
  set_string(s.service_id, key_);
  set_string(s.service_kind, "camera_encoder");
  set_string(s.cell_id, "cell0");
  s.state = pp_msg_SERVICE_STATE_RUNNING;
  s.start_ns = stamp_for(0);
  s.window_ns = kNsPerS;
  rates_.assign(2, pp_msg_RateStat{});
  set_string(rates_[0].name, "frames_in");
  rates_[0].rate_hz = 30.0 + unit(seq, 300);
  set_string(rates_[1].name, "features_out");
  rates_[1].rate_hz = 30.0 - unit(seq, 301);
  latencies_.assign(1, pp_msg_LatencyStat{});
  set_string(latencies_[0].name, "encode");
  latencies_[0].count = 30;
  latencies_[0].p50_ns = 4'000'000 + static_cast<int64_t>(seq);
  latencies_[0].p90_ns = 5'000'000;
  latencies_[0].p99_ns = 6'000'000;
  latencies_[0].max_ns = 7'000'000;
  counters_.assign(1, pp_msg_Counter{});
  set_string(counters_[0].name, "frames_dropped");
  counters_[0].value = seq;
  borrow(s.rates, rates_.data(), rates_.size());
  borrow(s.latencies, latencies_.data(), latencies_.size());
  borrow(s.counters, counters_.data(), counters_.size());
  set_string(s.message, "");
  return s;
}

template <> const pp_msg_CameraFrame& Synthetic::make(uint64_t seq) { return camera_frame(seq); }
template <> const pp_msg_PatchFeatures& Synthetic::make(uint64_t seq) { return patch_features(seq); }
template <> const pp_msg_Goal& Synthetic::make(uint64_t seq) { return goal(seq); }
template <> const pp_msg_RobotState& Synthetic::make(uint64_t seq) { return robot_state(seq); }
template <> const pp_msg_ActionChunk& Synthetic::make(uint64_t seq) { return action_chunk(seq); }
template <> const pp_msg_EmergencyStop& Synthetic::make(uint64_t seq) { return emergency_stop(seq); }
template <> const pp_msg_EncoderCommand& Synthetic::make(uint64_t seq) { return encoder_command(seq); }
template <> const pp_msg_EncoderStatus& Synthetic::make(uint64_t seq) { return encoder_status(seq); }
template <> const pp_msg_ServiceStatus& Synthetic::make(uint64_t seq) { return service_status(seq); }

// -------------------------------------------------------------------- diff

namespace {

#define PP_CMP(field)                                          \
  if (!(a.field == b.field)) return std::string(#field);
#define PP_CMP_STR(field)                                      \
  if (std::strcmp(a.field, b.field) != 0) return std::string(#field);
#define PP_CMP_ARR(field)                                      \
  if (std::memcmp(a.field, b.field, sizeof(a.field)) != 0) return std::string(#field);
#define PP_CMP_SEQ(field)                                                                   \
  if (a.field._length != b.field._length ||                                                 \
      (a.field._length &&                                                                   \
       std::memcmp(a.field._buffer, b.field._buffer, a.field._length * sizeof(*a.field._buffer)) != 0)) \
    return std::string(#field);

// Sequence of structs or ids: element-wise with `same(x, y)`, since bytes
// after a string's terminator are unspecified.
template <class Seq, class Same>
bool seq_equal(const Seq& a, const Seq& b, Same&& same) {
  if (a._length != b._length) return false;
  for (uint32_t i = 0; i < a._length; ++i) {
    if (!same(a._buffer[i], b._buffer[i])) return false;
  }
  return true;
}
#define PP_CMP_SEQ_BY(field, same) \
  if (!seq_equal(a.field, b.field, same)) return std::string(#field);

bool same_id(const pp_msg_Id& x, const pp_msg_Id& y) { return std::strcmp(x, y) == 0; }
bool same_rate(const pp_msg_RateStat& x, const pp_msg_RateStat& y) {
  return std::strcmp(x.name, y.name) == 0 && x.rate_hz == y.rate_hz;
}
bool same_latency(const pp_msg_LatencyStat& x, const pp_msg_LatencyStat& y) {
  return std::strcmp(x.name, y.name) == 0 && x.count == y.count && x.p50_ns == y.p50_ns && x.p90_ns == y.p90_ns &&
         x.p99_ns == y.p99_ns && x.max_ns == y.max_ns;
}
bool same_counter(const pp_msg_Counter& x, const pp_msg_Counter& y) {
  return std::strcmp(x.name, y.name) == 0 && x.value == y.value;
}

std::string header_diff(const pp_msg_MessageHeader& a, const pp_msg_MessageHeader& b) {
  PP_CMP_STR(source_id)
  PP_CMP(seq)
  PP_CMP(stamp_ns)
  return {};
}

}  // namespace

#define PP_HEADER \
  if (auto d = header_diff(a.header, b.header); !d.empty()) return "header." + d;

std::string diff(const pp_msg_CameraFrame& a, const pp_msg_CameraFrame& b) {
  PP_HEADER PP_CMP_STR(camera_id) PP_CMP(capture_ns) PP_CMP(width) PP_CMP(height) PP_CMP(encoding) PP_CMP_SEQ(data)
  return {};
}
std::string diff(const pp_msg_PatchFeatures& a, const pp_msg_PatchFeatures& b) {
  PP_HEADER PP_CMP_STR(cell_id) PP_CMP(frame_seq) PP_CMP_SEQ(capture_ns) PP_CMP_SEQ_BY(view_ids, same_id) PP_CMP(encode_start_ns)
  PP_CMP(encode_end_ns) PP_CMP_STR(encoder_id) PP_CMP(encoder_fingerprint) PP_CMP(num_views) PP_CMP(grid_h)
  PP_CMP(grid_w) PP_CMP(token_dim) PP_CMP(dtype) PP_CMP_SEQ(cls) PP_CMP_SEQ(pooled) PP_CMP_SEQ(payload)
  return {};
}
std::string diff(const pp_msg_Goal& a, const pp_msg_Goal& b) {
  PP_HEADER PP_CMP_STR(cell_id) PP_CMP(goal_id) PP_CMP(kind) PP_CMP(width) PP_CMP(height) PP_CMP(encoding)
  PP_CMP_SEQ(image) PP_CMP_SEQ(vector)
  return {};
}
std::string diff(const pp_msg_RobotState& a, const pp_msg_RobotState& b) {
  PP_HEADER PP_CMP_STR(cell_id) PP_CMP_ARR(q_rad) PP_CMP_ARR(dq_rad_s) PP_CMP_ARR(q_cmd_rad) PP_CMP_ARR(tau_J_Nm)
  PP_CMP_ARR(O_T_EE) PP_CMP(gripper_width_m) PP_CMP(control_mode) PP_CMP(error_flags) PP_CMP(active_chunk_seq) PP_CMP(control_cycle)
  return {};
}
std::string diff(const pp_msg_ActionChunk& a, const pp_msg_ActionChunk& b) {
  PP_HEADER PP_CMP_STR(cell_id) PP_CMP_STR(policy_id) PP_CMP(epoch) PP_CMP(source_features_seq)
  PP_CMP(source_capture_ns) PP_CMP(encoder_fingerprint) PP_CMP(inference_start_ns) PP_CMP(inference_end_ns)
  PP_CMP(t0_ns) PP_CMP(dt_ns) PP_CMP(horizon) PP_CMP(action_dim) PP_CMP(action_space) PP_CMP_SEQ(payload)
  return {};
}
std::string diff(const pp_msg_EmergencyStop& a, const pp_msg_EmergencyStop& b) {
  PP_HEADER PP_CMP_STR(cell_id) PP_CMP(engaged) PP_CMP_STR(reason)
  return {};
}
std::string diff(const pp_msg_EncoderCommand& a, const pp_msg_EncoderCommand& b) {
  PP_HEADER PP_CMP_STR(target_service_id) PP_CMP(command_id) PP_CMP(kind) PP_CMP_STR(model_dir)
  PP_CMP_STR(encoder_config) PP_CMP(output_dtype)
  return {};
}
std::string diff(const pp_msg_EncoderStatus& a, const pp_msg_EncoderStatus& b) {
  PP_HEADER PP_CMP_STR(service_id) PP_CMP(state) PP_CMP_STR(encoder_id) PP_CMP(encoder_fingerprint)
  PP_CMP_STR(model_dir) PP_CMP_STR(pending_encoder_id) PP_CMP(last_command_id) PP_CMP(last_result)
  PP_CMP_STR(message) PP_CMP(load_ns) PP_CMP(warm_ns) PP_CMP(switched_ns)
  return {};
}
std::string diff(const pp_msg_ServiceStatus& a, const pp_msg_ServiceStatus& b) {
  PP_HEADER PP_CMP_STR(service_id) PP_CMP_STR(service_kind) PP_CMP_STR(cell_id) PP_CMP(state) PP_CMP(start_ns)
  PP_CMP(window_ns) PP_CMP_SEQ_BY(rates, same_rate) PP_CMP_SEQ_BY(latencies, same_latency)
  PP_CMP_SEQ_BY(counters, same_counter) PP_CMP_STR(message)
  return {};
}

}  // namespace pp::msgs
