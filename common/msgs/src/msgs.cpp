#include <cmath>
#include <cstdio>
#include <cstring>
#include <sstream>

#include "pp/msgs/chunk_contract.hpp"
#include "pp/msgs/names.hpp"
#include "pp/msgs/registry.hpp"
#include "pp/msgs/sample.hpp"
#include "pp/msgs/types.hpp"
#include "pp/util/time.hpp"

namespace pp::msgs {

namespace {

bool empty(const char* s) { return s[0] == '\0'; }

template <size_t N>
bool terminated(const char (&s)[N]) {
  return std::memchr(s, '\0', N) != nullptr;
}

template <class Seq>
size_t seq_bytes(const Seq& seq) {
  return size_t{seq._length} * sizeof(*seq._buffer);
}

// Exponent bits all ones = Inf or NaN; written branch-free so it vectorises.
// Byte-wise loads: a received buffer need not be 4-byte aligned. These scans
// run on every received PatchFeatures payload (up to MBs), so they are built
// for AVX-512 and AVX2 too and the best one is picked at load time (ifunc):
// 4x faster than the SSE2 baseline on the development machine.
// ThreadSanitizer cannot run ifunc resolvers (they run before its runtime is
// set up), so a TSan build uses the baseline loop.
#if defined(__SANITIZE_THREAD__)
#define PP_SIMD_CLONES
#elif defined(__has_feature)
#if __has_feature(thread_sanitizer)
#define PP_SIMD_CLONES
#endif
#endif
#ifndef PP_SIMD_CLONES
#define PP_SIMD_CLONES __attribute__((target_clones("avx512f", "avx2", "default")))
#endif
PP_SIMD_CLONES bool all_finite_f32(const uint8_t* bytes, size_t n) {
  uint32_t bad = 0;
  for (size_t i = 0; i < n; ++i) {
    uint32_t b;
    std::memcpy(&b, bytes + 4 * i, 4);
    bad |= static_cast<uint32_t>((b & 0x7f800000u) == 0x7f800000u);
  }
  return bad == 0;
}

bool all_finite(const float* v, size_t n) { return all_finite_f32(reinterpret_cast<const uint8_t*>(v), n); }

bool all_finite(const double* v, size_t n) {
  for (size_t i = 0; i < n; ++i) {
    if (!std::isfinite(v[i])) return false;
  }
  return true;
}

PP_SIMD_CLONES bool all_finite_f16(const uint8_t* bytes, size_t n) {
  uint32_t bad = 0;
  for (size_t i = 0; i < n; ++i) {
    uint16_t h;
    std::memcpy(&h, bytes + 2 * i, 2);
    bad |= static_cast<uint32_t>((h & 0x7c00u) == 0x7c00u);
  }
  return bad == 0;
}

bool finite_tensor(const dds_sequence_octet& seq, pp_msg_TensorDtype dtype) {
  if (dtype == pp_msg_TENSOR_DTYPE_F32) return all_finite_f32(seq._buffer, seq._length / 4);
  return all_finite_f16(seq._buffer, seq._length / 2);
}

bool image_ok(pp_msg_ImageEncoding enc, uint32_t w, uint32_t h, const dds_sequence_octet& data, const char** why) {
  if (w == 0 || h == 0) return (*why = "image width and height must be > 0"), false;
  switch (enc) {
    case pp_msg_IMAGE_ENCODING_RAW_RGB8:
    case pp_msg_IMAGE_ENCODING_RAW_BGR8:
      if (uint64_t{data._length} != uint64_t{w} * h * 3) return (*why = "raw image: bytes != width*height*3"), false;
      return true;
    case pp_msg_IMAGE_ENCODING_JPEG:
      if (data._length < 4 || data._buffer[0] != 0xFF || data._buffer[1] != 0xD8)
        return (*why = "jpeg image: data does not start with a JPEG SOI marker"), false;
      return true;
  }
  return (*why = "image encoding: unknown enum value"), false;
}

}  // namespace

size_t dtype_size(pp_msg_TensorDtype dtype) noexcept {
  switch (dtype) {
    case pp_msg_TENSOR_DTYPE_F32: return 4;
    case pp_msg_TENSOR_DTYPE_F16: return 2;
  }
  return 0;
}

void set_header(pp_msg_MessageHeader& h, std::string_view source_id, uint64_t seq, int64_t stamp_ns) noexcept {
  set_string(h.source_id, source_id);
  h.seq = seq;
  h.stamp_ns = stamp_ns;
  h.publish_ns = wall_ns();
}

pp_msg_ActionChunk make_chunk(const ChunkFields& f, float* payload, size_t n) noexcept {
  pp_msg_ActionChunk c{};
  set_header(c.header, f.source_id, f.seq, f.t0_ns);
  set_string(c.cell_id, f.cell_id);
  set_string(c.policy_id, f.policy_id);
  c.epoch = f.epoch;
  c.source_capture_ns = c.t0_ns = f.t0_ns;
  c.dt_ns = f.dt_ns;
  c.horizon = f.horizon;
  c.action_dim = f.action_dim;
  c.action_space = f.space;
  borrow(c.payload, payload, n);
  return c;
}

// ------------------------------------------------------------- CameraFrame
size_t size_bytes(const pp_msg_CameraFrame& s) noexcept { return sizeof(s) + seq_bytes(s.data); }
const char* check(const pp_msg_CameraFrame& s, bool /*values: none to check*/) noexcept {
  if (!terminated(s.camera_id) || empty(s.camera_id)) return "camera_id is empty";
  const char* why = nullptr;
  if (!image_ok(s.encoding, s.width, s.height, s.data, &why)) return why;
  return nullptr;
}

// ----------------------------------------------------------- PatchFeatures
size_t size_bytes(const pp_msg_PatchFeatures& s) noexcept {
  return sizeof(s) + seq_bytes(s.capture_ns) + seq_bytes(s.view_ids) + seq_bytes(s.cls) + seq_bytes(s.pooled) +
         seq_bytes(s.payload);
}
const char* check(const pp_msg_PatchFeatures& s, bool values) noexcept {
  if (!terminated(s.cell_id) || empty(s.cell_id)) return "cell_id is empty";
  if (s.num_views == 0 || s.num_views > pp_msg_MAX_VIEWS) return "num_views must be 1..MAX_VIEWS";
  if (s.capture_ns._length != s.num_views) return "capture_ns must hold num_views stamps";
  if (s.view_ids._length != 0 && s.view_ids._length != s.num_views) return "view_ids must be empty or hold num_views ids";
  if (s.grid_h == 0 || s.grid_w == 0 || s.token_dim == 0) return "grid_h, grid_w and token_dim must be > 0";
  const size_t es = dtype_size(s.dtype);
  if (es == 0) return "dtype: unknown enum value";
  const uint64_t expect = uint64_t{s.num_views} * s.grid_h * s.grid_w * s.token_dim * es;
  if (s.payload._length != expect) return "payload bytes != num_views*grid_h*grid_w*token_dim*sizeof(dtype)";
  const uint64_t vec = uint64_t{s.num_views} * s.token_dim * es;
  if (s.cls._length != 0 && s.cls._length != vec) return "cls bytes != num_views*token_dim*sizeof(dtype)";
  if (s.pooled._length != 0 && s.pooled._length != vec) return "pooled bytes != num_views*token_dim*sizeof(dtype)";
  if (s.encode_end_ns < s.encode_start_ns) return "encode_end_ns < encode_start_ns";
  if (values && !finite_tensor(s.payload, s.dtype)) return "payload holds NaN or Inf";
  if (values && (!finite_tensor(s.cls, s.dtype) || !finite_tensor(s.pooled, s.dtype)))
    return "cls or pooled holds NaN or Inf";
  return nullptr;
}

// -------------------------------------------------------------------- Goal
size_t size_bytes(const pp_msg_Goal& s) noexcept { return sizeof(s) + seq_bytes(s.image) + seq_bytes(s.vector); }
const char* check(const pp_msg_Goal& s, bool values) noexcept {
  if (!terminated(s.cell_id) || empty(s.cell_id)) return "cell_id is empty";
  const char* why = nullptr;
  switch (s.kind) {
    case pp_msg_GOAL_KIND_NONE: return nullptr;
    case pp_msg_GOAL_KIND_IMAGE:
      if (!image_ok(s.encoding, s.width, s.height, s.image, &why)) return why;
      return nullptr;
    case pp_msg_GOAL_KIND_VECTOR:
      if (s.vector._length == 0) return "vector goal is empty";
      if (values && !all_finite(s.vector._buffer, s.vector._length)) return "vector goal holds NaN or Inf";
      return nullptr;
  }
  return "kind: unknown enum value";
}

// -------------------------------------------------------------- RobotState
size_t size_bytes(const pp_msg_RobotState& s) noexcept { return sizeof(s); }
const char* check(const pp_msg_RobotState& s, bool values) noexcept {
  if (!terminated(s.cell_id) || empty(s.cell_id)) return "cell_id is empty";
  if (values && (!all_finite(s.q_rad, 7) || !all_finite(s.dq_rad_s, 7) || !all_finite(s.q_cmd_rad, 7) ||
      !all_finite(s.tau_J_Nm, 7) || !all_finite(s.O_T_EE, 16) || !std::isfinite(s.gripper_width_m)))
    return "joint, pose or gripper values hold NaN or Inf";
  if (s.control_mode < pp_msg_CONTROL_MODE_IDLE || s.control_mode > pp_msg_CONTROL_MODE_FAULT)
    return "control_mode: unknown enum value";
  return nullptr;
}

// ------------------------------------------------------------- ActionChunk
std::string chunk_shape_error(pp_msg_ActionSpace space, uint32_t horizon, uint32_t action_dim, int64_t dt_ns) {
  const uint32_t dim = chunk_action_dim(space);
  if (dim == 0) return "action space " + std::to_string(static_cast<int>(space)) + " is unknown";
  if (action_dim != dim) {
    return "action_dim " + std::to_string(action_dim) + ", expected " + std::to_string(dim) + " for " + name_of(space);
  }
  if (horizon < 1 || horizon > kChunkMaxSteps) {
    return "horizon " + std::to_string(horizon) + ", expected 1.." + std::to_string(kChunkMaxSteps);
  }
  if (dt_ns < kChunkMinDtNs || dt_ns > kChunkMaxDtNs) return "dt " + std::to_string(dt_ns) + " ns, expected 1 ms .. 1 s";
  return "";
}


size_t size_bytes(const pp_msg_ActionChunk& s) noexcept { return sizeof(s) + seq_bytes(s.payload); }
const char* check(const pp_msg_ActionChunk& s, bool values) noexcept {
  if (!terminated(s.cell_id) || empty(s.cell_id)) return "cell_id is empty";
  if (!terminated(s.policy_id) || empty(s.policy_id)) return "policy_id is empty";
  if (s.horizon == 0 || s.action_dim == 0) return "horizon and action_dim must be > 0";
  if (uint64_t{s.payload._length} != uint64_t{s.horizon} * s.action_dim) return "payload length != horizon*action_dim";
  if (s.dt_ns <= 0) return "dt_ns must be > 0";
  if (s.action_space < pp_msg_ACTION_SPACE_EE_DELTA_POSE || s.action_space > pp_msg_ACTION_SPACE_JOINT_VELOCITY)
    return "action_space: unknown enum value";
  if (values && !all_finite(s.payload._buffer, s.payload._length)) return "payload holds NaN or Inf";
  return nullptr;
}

// ----------------------------------------------------------- EmergencyStop
size_t size_bytes(const pp_msg_EmergencyStop& s) noexcept { return sizeof(s); }
const char* check(const pp_msg_EmergencyStop& s, bool /*values: none to check*/) noexcept {
  if (!terminated(s.cell_id) || empty(s.cell_id)) return "cell_id is empty";
  if (!terminated(s.reason)) return "reason is not terminated";
  return nullptr;
}

// ---------------------------------------------------------- EncoderCommand
size_t size_bytes(const pp_msg_EncoderCommand& s) noexcept { return sizeof(s); }
const char* check(const pp_msg_EncoderCommand& s, bool /*values: none to check*/) noexcept {
  if (!terminated(s.target_service_id) || empty(s.target_service_id)) return "target_service_id is empty";
  if (s.kind < pp_msg_ENCODER_COMMAND_SWAP || s.kind > pp_msg_ENCODER_COMMAND_REPORT) return "kind: unknown enum value";
  if (s.kind == pp_msg_ENCODER_COMMAND_SWAP && (!terminated(s.model_dir) || empty(s.model_dir)))
    return "swap command without model_dir";
  if (dtype_size(s.output_dtype) == 0) return "output_dtype: unknown enum value";
  return nullptr;
}

// ----------------------------------------------------------- EncoderStatus
size_t size_bytes(const pp_msg_EncoderStatus& s) noexcept { return sizeof(s); }
const char* check(const pp_msg_EncoderStatus& s, bool /*values: none to check*/) noexcept {
  if (!terminated(s.service_id) || empty(s.service_id)) return "service_id is empty";
  if (s.state < pp_msg_ENCODER_STATE_STARTING || s.state > pp_msg_ENCODER_STATE_FAILED) return "state: unknown enum value";
  if (s.last_result < pp_msg_COMMAND_RESULT_NONE || s.last_result > pp_msg_COMMAND_RESULT_FAILED)
    return "last_result: unknown enum value";
  return nullptr;
}

// ----------------------------------------------------------- ServiceStatus
size_t size_bytes(const pp_msg_ServiceStatus& s) noexcept {
  return sizeof(s) + seq_bytes(s.rates) + seq_bytes(s.latencies) + seq_bytes(s.counters);
}
const char* check(const pp_msg_ServiceStatus& s, bool /*values: none to check*/) noexcept {
  if (!terminated(s.service_id) || empty(s.service_id)) return "service_id is empty";
  if (s.state < pp_msg_SERVICE_STATE_STARTING || s.state > pp_msg_SERVICE_STATE_FAULT) return "state: unknown enum value";
  return nullptr;
}

// ------------------------------------------------------------- enum words

const char* name_of(pp_msg_ControlMode m) noexcept {
  switch (m) {
    case pp_msg_CONTROL_MODE_IDLE: return "idle";
    case pp_msg_CONTROL_MODE_HOLD: return "holding";
    case pp_msg_CONTROL_MODE_TRAJECTORY: return "executing";
    case pp_msg_CONTROL_MODE_DECELERATING: return "decelerating";
    case pp_msg_CONTROL_MODE_EMERGENCY_STOP: return "emergency stop";
    case pp_msg_CONTROL_MODE_FAULT: return "fault";
  }
  return "unknown";
}
const char* name_of(pp_msg_ServiceState s) noexcept {
  switch (s) {
    case pp_msg_SERVICE_STATE_STARTING: return "starting";
    case pp_msg_SERVICE_STATE_RUNNING: return "running";
    case pp_msg_SERVICE_STATE_DEGRADED: return "degraded";
    case pp_msg_SERVICE_STATE_HOLDING: return "holding";
    case pp_msg_SERVICE_STATE_STOPPING: return "stopping";
    case pp_msg_SERVICE_STATE_FAULT: return "fault";
  }
  return "unknown";
}
const char* name_of(pp_msg_EncoderState s) noexcept {
  switch (s) {
    case pp_msg_ENCODER_STATE_STARTING: return "starting";
    case pp_msg_ENCODER_STATE_SERVING: return "serving";
    case pp_msg_ENCODER_STATE_LOADING: return "loading";
    case pp_msg_ENCODER_STATE_WARMING: return "warming";
    case pp_msg_ENCODER_STATE_FAILED: return "failed";
  }
  return "unknown";
}
const char* name_of(pp_msg_CommandResult r) noexcept {
  switch (r) {
    case pp_msg_COMMAND_RESULT_NONE: return "none";
    case pp_msg_COMMAND_RESULT_ACCEPTED: return "accepted";
    case pp_msg_COMMAND_RESULT_SUCCEEDED: return "succeeded";
    case pp_msg_COMMAND_RESULT_REJECTED: return "rejected";
    case pp_msg_COMMAND_RESULT_FAILED: return "failed";
  }
  return "unknown";
}
const char* name_of(pp_msg_ActionSpace a) noexcept {
  switch (a) {
    case pp_msg_ACTION_SPACE_EE_DELTA_POSE: return "ee delta pose";
    case pp_msg_ACTION_SPACE_EE_ABSOLUTE_POSE: return "ee absolute pose";
    case pp_msg_ACTION_SPACE_JOINT_POSITION: return "joint position";
    case pp_msg_ACTION_SPACE_JOINT_VELOCITY: return "joint velocity";
  }
  return "unknown";
}

// ---------------------------------------------------------------- registry

namespace {

const char* encoding_name(pp_msg_ImageEncoding e) {
  switch (e) {
    case pp_msg_IMAGE_ENCODING_RAW_RGB8: return "rgb8";
    case pp_msg_IMAGE_ENCODING_RAW_BGR8: return "bgr8";
    case pp_msg_IMAGE_ENCODING_JPEG: return "jpeg";
  }
  return "?";
}

// a - b in microseconds as text; "overflow" where the difference does not
// fit (stamps come from the network: any int64 pair is possible).
std::string diff_us(int64_t a, int64_t b) {
  int64_t d = 0;
  if (__builtin_sub_overflow(a, b, &d)) return "overflow";
  return std::to_string(d / 1000);
}

std::string head(const pp_msg_MessageHeader& h, const char* key_name, const char* key) {
  std::ostringstream os;
  os << key_name << '=' << key << " seq=" << h.seq << " src=" << h.source_id;
  return os.str();
}

std::string summary_of(const pp_msg_CameraFrame& s) {
  std::ostringstream os;
  os << head(s.header, "camera", s.camera_id) << ' ' << s.width << 'x' << s.height << ' ' << encoding_name(s.encoding)
     << ' ' << s.data._length << " B";
  return os.str();
}
std::string summary_of(const pp_msg_PatchFeatures& s) {
  std::ostringstream os;
  os << head(s.header, "cell", s.cell_id) << " frame=" << s.frame_seq << " encoder=" << s.encoder_id << " fp=" << std::hex
     << s.encoder_fingerprint << std::dec << ' ' << s.num_views << 'x' << s.grid_h << 'x' << s.grid_w << 'x'
     << s.token_dim << (s.dtype == pp_msg_TENSOR_DTYPE_F16 ? " f16" : " f32") << " encode="
     << diff_us(s.encode_end_ns, s.encode_start_ns) << " us" << (s.cls._length ? " +cls" : "")
     << (s.pooled._length ? " +pooled" : "");
  return os.str();
}
std::string summary_of(const pp_msg_Goal& s) {
  std::ostringstream os;
  os << head(s.header, "cell", s.cell_id) << " goal=" << s.goal_id;
  if (s.kind == pp_msg_GOAL_KIND_IMAGE) os << " image " << s.width << 'x' << s.height << ' ' << encoding_name(s.encoding);
  if (s.kind == pp_msg_GOAL_KIND_VECTOR) os << " vector[" << s.vector._length << ']';
  if (s.kind == pp_msg_GOAL_KIND_NONE) os << " none";
  return os.str();
}
std::string summary_of(const pp_msg_RobotState& s) {
  std::ostringstream os;
  os.precision(3);
  os << head(s.header, "cell", s.cell_id) << " robot " << name_of(s.control_mode) << " q=[";
  for (int i = 0; i < 7; ++i) os << (i ? " " : "") << s.q_rad[i];
  os << "] ee=[" << s.O_T_EE[12] << ' ' << s.O_T_EE[13] << ' ' << s.O_T_EE[14] << "] gripper=" << s.gripper_width_m
     << " errors=0x" << std::hex << s.error_flags;
  return os.str();
}
std::string summary_of(const pp_msg_ActionChunk& s) {
  std::ostringstream os;
  os << head(s.header, "cell", s.cell_id) << " policy=" << s.policy_id << " epoch=" << s.epoch
     << " features=" << s.source_features_seq << ' ' << s.horizon << 'x' << s.action_dim
     << " space=" << name_of(s.action_space) << " dt=" << s.dt_ns / 1000 << " us t0-capture="
     << diff_us(s.t0_ns, s.source_capture_ns) << " us";
  return os.str();
}
std::string summary_of(const pp_msg_EmergencyStop& s) {
  return head(s.header, "cell", s.cell_id) + (s.engaged ? " ENGAGED" : " released") + " reason=" + s.reason;
}
std::string summary_of(const pp_msg_EncoderCommand& s) {
  std::ostringstream os;
  static const char* kinds[] = {"swap", "cancel", "report"};
  os << head(s.header, "target", s.target_service_id) << " command=" << s.command_id << ' '
     << (s.kind <= pp_msg_ENCODER_COMMAND_REPORT ? kinds[s.kind] : "?") << " model_dir=" << s.model_dir;
  return os.str();
}
std::string summary_of(const pp_msg_EncoderStatus& s) {
  std::ostringstream os;
  os << head(s.header, "service", s.service_id) << ' ' << name_of(s.state)
     << " encoder=" << s.encoder_id << " fp=" << std::hex << s.encoder_fingerprint << std::dec
     << " last_command=" << s.last_command_id << ' ' << s.message;
  return os.str();
}
std::string summary_of(const pp_msg_ServiceStatus& s) {
  std::ostringstream os;
  os << head(s.header, "service", s.service_id) << ' ' << s.service_kind << ' ' << name_of(s.state);
  os.precision(1);
  os << std::fixed;
  for (uint32_t i = 0; i < s.rates._length; ++i) os << ' ' << s.rates._buffer[i].name << '=' << s.rates._buffer[i].rate_hz << "Hz";
  for (uint32_t i = 0; i < s.latencies._length; ++i) {
    const auto& l = s.latencies._buffer[i];
    os << ' ' << l.name << " p50=" << static_cast<double>(l.p50_ns) / 1e3 << "us p99=" << static_cast<double>(l.p99_ns) / 1e3 << "us";
  }
  for (uint32_t i = 0; i < s.counters._length; ++i) os << ' ' << s.counters._buffer[i].name << '=' << s.counters._buffer[i].value;
  if (s.message[0]) os << " \"" << s.message << '"';
  return os.str();
}

template <class T>
TopicInfo info_for(const char* key_field_getter(const void*)) {
  return TopicInfo{
      dds::TopicTraits<T>::kTopic,
      dds::TopicTraits<T>::descriptor()->m_typename,
      dds::TopicTraits<T>::kProfile,
      dds::TopicTraits<T>::descriptor(),
      [](const void* p) { return size_bytes(*static_cast<const T*>(p)); },
      [](const void* p) { return check(*static_cast<const T*>(p), true); },
      [](const void* p) { return summary_of(*static_cast<const T*>(p)); },
      key_field_getter,
  };
}

}  // namespace

const std::vector<TopicInfo>& topics() {
  static const std::vector<TopicInfo> t = {
      info_for<pp_msg_CameraFrame>([](const void* p) -> const char* { return static_cast<const pp_msg_CameraFrame*>(p)->camera_id; }),
      info_for<pp_msg_PatchFeatures>([](const void* p) -> const char* { return static_cast<const pp_msg_PatchFeatures*>(p)->cell_id; }),
      info_for<pp_msg_Goal>([](const void* p) -> const char* { return static_cast<const pp_msg_Goal*>(p)->cell_id; }),
      info_for<pp_msg_RobotState>([](const void* p) -> const char* { return static_cast<const pp_msg_RobotState*>(p)->cell_id; }),
      info_for<pp_msg_ActionChunk>([](const void* p) -> const char* { return static_cast<const pp_msg_ActionChunk*>(p)->cell_id; }),
      info_for<pp_msg_EmergencyStop>([](const void* p) -> const char* { return static_cast<const pp_msg_EmergencyStop*>(p)->cell_id; }),
      info_for<pp_msg_EncoderCommand>([](const void* p) -> const char* { return static_cast<const pp_msg_EncoderCommand*>(p)->target_service_id; }),
      info_for<pp_msg_EncoderStatus>([](const void* p) -> const char* { return static_cast<const pp_msg_EncoderStatus*>(p)->service_id; }),
      info_for<pp_msg_ServiceStatus>([](const void* p) -> const char* { return static_cast<const pp_msg_ServiceStatus*>(p)->service_id; }),
  };
  return t;
}

const TopicInfo* find_topic(std::string_view name) {
  for (const auto& t : topics()) {
    if (name == t.topic) return &t;
    std::string_view type = t.type_name;
    auto pos = type.rfind("::");
    if (pos != std::string_view::npos && name == type.substr(pos + 2)) return &t;
  }
  return nullptr;
}

std::vector<std::string> type_conflicts(const pp::dds::DiscoverySnapshot& snapshot) {
  std::vector<std::string> out;
  using Naming = pp::dds::ParticipantOptions::TopicNames;
  for (const auto& e : snapshot.endpoints) {
    // Our topics under either naming (ROS 2: "rt/pp/x" of type "pp::msg::dds_::X_").
    for (const auto& t : topics()) {
      for (Naming n : {Naming::kDds, Naming::kRos2}) {
        if (e.topic != pp::dds::wire_topic_name(t.topic, n)) continue;
        const std::string expected = pp::dds::wire_type_name(t.type_name, n);
        if (e.type != expected) {
          out.push_back(std::string(e.is_writer ? "writer " : "reader ") + e.guid + " on topic '" + e.topic +
                        "': expected type " + expected + ", got " + e.type);
        }
      }
    }
  }
  return out;
}

std::string topic_names() {
  std::string out;
  for (const auto& t : topics()) out += std::string(out.empty() ? "" : ", ") + t.topic;
  return out;
}

}  // namespace pp::msgs
