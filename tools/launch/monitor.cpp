#include "monitor.hpp"

#include <array>
#include <cstdio>
#include <memory>

#include "pp/dds/endpoint.hpp"
#include "pp/msgs/names.hpp"
#include "pp/msgs/types.hpp"
#include "pp/util/time.hpp"

namespace pp::launch {

namespace {
const char* mode_name(int m) {
  switch (m) {
    case pp_msg_CONTROL_MODE_IDLE: return "IDLE";
    case pp_msg_CONTROL_MODE_HOLD: return "HOLD";
    case pp_msg_CONTROL_MODE_TRAJECTORY: return "TRAJECTORY";
    case pp_msg_CONTROL_MODE_DECELERATING: return "DECELERATING";
    case pp_msg_CONTROL_MODE_EMERGENCY_STOP: return "E-STOP";
    case pp_msg_CONTROL_MODE_FAULT: return "FAULT";
  }
  return "-";
}

struct FeatureStamps {
  uint64_t seq = 0;
  int64_t capture = 0, enc_start = 0, enc_end = 0, publish = 0;
};
struct ChunkStamps {
  uint64_t seq = 0, features_seq = 0;
  int64_t capture = 0, inf_start = 0, inf_end = 0, publish = 0, received = 0;
};
}  // namespace

struct Monitor::Impl {
  std::unique_ptr<dds::Reader<pp_msg_ServiceStatus>> status;
  std::unique_ptr<dds::Reader<pp_msg_PatchFeatures>> features;
  std::unique_ptr<dds::Reader<pp_msg_ActionChunk>> chunks;
  std::unique_ptr<dds::Reader<pp_msg_RobotState>> state;
  std::unique_ptr<dds::WaitSet> ws;
  std::array<FeatureStamps, 512> f{};
  std::array<ChunkStamps, 512> c{};
  uint64_t last_active = 0;
  // stages
  LatencyWindow capture_to_encode{8192}, encode{8192}, encode_to_publish{8192}, features_to_policy{8192},
      policy{8192}, policy_to_publish{8192}, chunk_transit{8192}, chunk_to_execution{8192}, capture_to_execution{8192};
  uint64_t f_window = 0, c_window = 0;
  int64_t window_start = mono_ns();
};

Monitor::Monitor(dds::Participant& p) : impl_(new Impl) {
  Impl& m = *impl_;
  dds::QosSpec deep = dds::profile("features");
  deep.depth = 64;
  m.status = std::make_unique<dds::Reader<pp_msg_ServiceStatus>>(p);
  m.features = std::make_unique<dds::Reader<pp_msg_PatchFeatures>>(p, deep);
  dds::QosSpec cq = dds::profile("chunks");
  cq.depth = 64;
  m.chunks = std::make_unique<dds::Reader<pp_msg_ActionChunk>>(p, cq);
  m.state = std::make_unique<dds::Reader<pp_msg_RobotState>>(p);
  m.ws = std::make_unique<dds::WaitSet>(p);
  m.ws->on_data(*m.status, [this] {
    impl_->status->take_each([this](const pp_msg_ServiceStatus& s, const dds_sample_info_t&) {
      ServiceView& v = services_[s.service_id];
      v.kind = s.service_kind;
      v.state = s.state;
      v.message = s.message;
      for (uint32_t i = 0; i < s.counters._length; ++i) v.counters[s.counters._buffer[i].name] = s.counters._buffer[i].value;
      for (uint32_t i = 0; i < s.rates._length; ++i) v.rates[s.rates._buffer[i].name] = s.rates._buffer[i].rate_hz;
    });
  });
  m.ws->on_data(*m.features, [this] {
    impl_->features->take_each([this](const pp_msg_PatchFeatures& s, const dds_sample_info_t&) {
      ++n_features_;
      ++impl_->f_window;
      encoder_id_ = s.encoder_id;
      int64_t cap = s.capture_ns._buffer[0];
      for (uint32_t v = 1; v < s.capture_ns._length; ++v) cap = std::min(cap, s.capture_ns._buffer[v]);
      impl_->f[s.frame_seq % impl_->f.size()] = {s.frame_seq, cap, s.encode_start_ns, s.encode_end_ns, s.header.publish_ns};
      impl_->capture_to_encode.record(s.encode_start_ns - cap);
      impl_->encode.record(s.encode_end_ns - s.encode_start_ns);
      impl_->encode_to_publish.record(s.header.publish_ns - s.encode_end_ns);
    });
  });
  m.ws->on_data(*m.chunks, [this] {
    impl_->chunks->take_each([this](const pp_msg_ActionChunk& s, const dds_sample_info_t&) {
      ++n_chunks_;
      ++impl_->c_window;
      const int64_t now = wall_ns();
      impl_->c[s.header.seq % impl_->c.size()] = {s.header.seq, s.source_features_seq, s.source_capture_ns,
                                                  s.inference_start_ns, s.inference_end_ns, s.header.publish_ns, now};
      const FeatureStamps& fs = impl_->f[s.source_features_seq % impl_->f.size()];
      if (fs.seq == s.source_features_seq) impl_->features_to_policy.record(s.inference_start_ns - fs.publish);
      impl_->policy.record(s.inference_end_ns - s.inference_start_ns);
      impl_->policy_to_publish.record(s.header.publish_ns - s.inference_end_ns);
      impl_->chunk_transit.record(now - s.header.publish_ns);
    });
  });
  m.ws->on_data(*m.state, [this] {
    impl_->state->take_each([this](const pp_msg_RobotState& s, const dds_sample_info_t&) {
      ++n_states_;
      robot_mode_ = s.control_mode;
      for (int j = 0; j < 7; ++j) q_[j] = s.q_rad[j];
      if (s.active_chunk_seq != 0 && s.active_chunk_seq != impl_->last_active) {
        impl_->last_active = s.active_chunk_seq;
        const ChunkStamps& cs = impl_->c[s.active_chunk_seq % impl_->c.size()];
        if (cs.seq == s.active_chunk_seq) {
          ++n_executed_;
          impl_->chunk_to_execution.record(s.header.stamp_ns - cs.publish);
          impl_->capture_to_execution.record(s.header.stamp_ns - cs.capture);
        }
      }
    });
  });
}

Monitor::~Monitor() { delete impl_; }

void Monitor::poll(int64_t timeout_ns) { impl_->ws->dispatch(timeout_ns); }

uint64_t Monitor::counter(const std::string& kind, const std::string& name) const {
  uint64_t v = 0;
  for (const auto& [id, s] : services_) {
    if (s.kind != kind) continue;
    auto it = s.counters.find(name);
    if (it != s.counters.end()) v += it->second;
  }
  return v;
}

std::string Monitor::line(double t_s) {
  Impl& m = *impl_;
  const double w = static_cast<double>(mono_ns() - m.window_start) / 1e9;
  char buf[512];
  uint64_t rejected = 0;
  for (const auto& [id, s] : services_) {
    if (s.kind != "franka_bridge") continue;
    for (const auto& [n, v] : s.counters) {
      if (n.rfind("chunks_rejected_", 0) == 0) rejected += v;
    }
  }
  std::snprintf(buf, sizeof buf,
                "t=%5.1fs | features %5.1f Hz (%s) | chunks %5.1f Hz | robot %-12s q1 %+.3f | executed %llu | "
                "rejected %llu | holds %llu",
                t_s, w > 0 ? static_cast<double>(m.f_window) / w : 0.0, encoder_id_.c_str(),
                w > 0 ? static_cast<double>(m.c_window) / w : 0.0, mode_name(robot_mode_), q_[0],
                static_cast<unsigned long long>(n_executed_), static_cast<unsigned long long>(rejected),
                static_cast<unsigned long long>(counter("franka_bridge", "trajectory_ends") +
                                                counter("franka_bridge", "hold_requests")));
  m.f_window = m.c_window = 0;
  m.window_start = mono_ns();
  return buf;
}

std::string Monitor::summary(double duration_s) const {
  const Impl& m = *impl_;
  if (!(duration_s > 0)) duration_s = 1e-9;
  std::string out;
  char buf[256];
  std::snprintf(buf, sizeof buf, "\nrates over %.1f s: PatchFeatures %.1f Hz, ActionChunk %.1f Hz, RobotState %.1f Hz\n",
                duration_s, static_cast<double>(n_features_) / duration_s, static_cast<double>(n_chunks_) / duration_s,
                static_cast<double>(n_states_) / duration_s);
  out += buf;
  out += "\nstage (ms)                                   count      p50      p90      p99      max\n";
  auto row = [&](const char* name, const LatencyWindow& w) {
    const auto s = w.summarize();
    std::snprintf(buf, sizeof buf, "%-42s %7llu %8.2f %8.2f %8.2f %8.2f\n", name, static_cast<unsigned long long>(s.count),
                  static_cast<double>(s.p50_ns) / 1e6, static_cast<double>(s.p90_ns) / 1e6,
                  static_cast<double>(s.p99_ns) / 1e6, static_cast<double>(s.max_ns) / 1e6);
    out += buf;
  };
  row("capture -> encode start", m.capture_to_encode);
  row("encode (preprocessed views -> tokens)", m.encode);
  row("encode end -> features published", m.encode_to_publish);
  row("features published -> policy start", m.features_to_policy);
  row("policy (trunk + head)", m.policy);
  row("policy end -> chunk published", m.policy_to_publish);
  row("chunk published -> received (monitor)", m.chunk_transit);
  row("chunk published -> executing on the robot", m.chunk_to_execution);
  row("capture -> executing on the robot", m.capture_to_execution);
  out += "\nservices:\n";
  for (const auto& [id, s] : services_) {
    std::snprintf(buf, sizeof buf, "  %s (%s) %s%s%s\n", id.c_str(), s.kind.c_str(),
                  s.state < 0 ? "no status yet" : pp::msgs::name_of(static_cast<pp_msg_ServiceState>(s.state)),
                  s.message.empty() ? "" : ": ", s.message.c_str());
    out += buf;
    std::string counters = "   ";
    for (const auto& [n, v] : s.counters) {
      if (v == 0) continue;
      counters += " " + n + "=" + std::to_string(v);
    }
    out += counters + "\n";
  }
  return out;
}

}  // namespace pp::launch
