#include "monitor.hpp"

#include <algorithm>
#include <climits>
#include <cstdio>
#include <filesystem>
#include <fstream>

#include "pp/dds/endpoint.hpp"
#include "pp/msgs/names.hpp"
#include "pp/msgs/types.hpp"
#include "pp/util/error.hpp"
#include "pp/util/saturate.hpp"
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

// The stage windows of one cell: all of a run (the summary and the report)
// and the most recent samples (`ppctl top`).
struct StageWindows {
  explicit StageWindows(size_t capacity) {
    for (auto& window : w) window = LatencyWindow(capacity);
  }
  std::array<LatencyWindow, kStages> w;
};

struct TimelineRow {
  int64_t wall_ns;
  uint16_t cell;
  uint8_t stage;
  int64_t value_ns;
};

// `s` as a JSON string body: quotes, backslashes and control characters escaped.
std::string json_escape(const std::string& s) {
  std::string o;
  for (unsigned char c : s) {
    if (c == '"' || c == '\\') {
      o += '\\';
      o += static_cast<char>(c);
    } else if (c < 0x20) {
      char b[8];
      std::snprintf(b, sizeof b, "\\u%04x", c);
      o += b;
    } else {
      o += static_cast<char>(c);
    }
  }
  return o;
}

// `s` as one CSV field: quoted, inner quotes doubled, when it holds a comma, quote or line break.
std::string csv_field(const std::string& s) {
  if (s.find_first_of(",\"\r\n") == std::string::npos) return s;
  std::string o = "\"";
  for (char c : s) o += c == '"' ? std::string("\"\"") : std::string(1, c);
  return o + "\"";
}

std::string ms(int64_t ns) {
  char b[32];
  std::snprintf(b, sizeof b, "%.1f", static_cast<double>(ns) / 1e6);
  return b;
}

}  // namespace

const char* stage_title(Stage s) noexcept {
  switch (s) {
    case Stage::kCaptureToEncode: return "capture -> encode start";
    case Stage::kEncode: return "encode (preprocessed views -> tokens)";
    case Stage::kEncodeToPublish: return "encode end -> features published";
    case Stage::kFeaturesToPolicy: return "features published -> policy start";
    case Stage::kPolicy: return "policy (trunk + head)";
    case Stage::kPolicyToPublish: return "policy end -> chunk published";
    case Stage::kChunkTransit: return "chunk published -> received (monitor)";
    case Stage::kChunkToExecution: return "chunk published -> executing on the robot";
    case Stage::kCaptureToExecution: return "capture -> executing on the robot";
  }
  return "?";
}

const char* stage_key(Stage s) noexcept {
  switch (s) {
    case Stage::kCaptureToEncode: return "capture_to_encode";
    case Stage::kEncode: return "encode";
    case Stage::kEncodeToPublish: return "encode_to_publish";
    case Stage::kFeaturesToPolicy: return "features_to_policy";
    case Stage::kPolicy: return "policy";
    case Stage::kPolicyToPublish: return "policy_to_publish";
    case Stage::kChunkTransit: return "chunk_transit";
    case Stage::kChunkToExecution: return "chunk_to_execution";
    case Stage::kCaptureToExecution: return "capture_to_execution";
  }
  return "?";
}

struct Monitor::Impl {
  struct Cell {
    std::array<FeatureStamps, 512> f{};
    std::array<ChunkStamps, 512> c{};
    uint64_t last_active = 0, features = 0, chunks = 0, executed = 0;
    int robot_mode = -1;
    std::string encoder_id, policy_id;
    StageWindows all{8192}, recent{256};
  };
  std::unique_ptr<dds::Reader<pp_msg_ServiceStatus>> status;
  std::unique_ptr<dds::Reader<pp_msg_PatchFeatures>> features;
  std::unique_ptr<dds::Reader<pp_msg_ActionChunk>> chunks;
  std::unique_ptr<dds::Reader<pp_msg_RobotState>> state;
  std::unique_ptr<dds::WaitSet> ws;
  std::map<std::string, Cell> cells;
  std::vector<std::string> cell_names;  // index -> name, for the timeline
  std::vector<TimelineRow> timeline;
  size_t timeline_max = 0;
  uint64_t timeline_dropped = 0;
  uint64_t f_window = 0, c_window = 0;
  int64_t window_start = mono_ns();

  // At most kMaxCells cells are followed (cell ids come from the network;
  // each costs about 650 kB of windows); samples of further ones are counted.
  static constexpr size_t kMaxCells = 64;
  uint64_t cells_dropped = 0;
  Cell* cell(const std::string& name) {
    auto it = cells.find(name);
    if (it == cells.end()) {
      if (cells.size() >= kMaxCells) {
        ++cells_dropped;
        return nullptr;
      }
      it = cells.emplace(name, Cell{}).first;
      cell_names.push_back(name);
    }
    return &it->second;
  }
  void record(const std::string& name, Cell& c, Stage s, int64_t v) {
    c.all.w[static_cast<size_t>(s)].record(v);
    c.recent.w[static_cast<size_t>(s)].record(v);
    if (timeline_max == 0) return;
    if (timeline.size() >= timeline_max) {
      ++timeline_dropped;
      return;
    }
    const auto idx = std::find(cell_names.begin(), cell_names.end(), name) - cell_names.begin();
    timeline.push_back({wall_ns(), static_cast<uint16_t>(idx), static_cast<uint8_t>(s), v});
  }
};

Monitor::Monitor(dds::Participant& p) : impl_(std::make_unique<Impl>()) {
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
      v.cell = s.cell_id;
      v.state = s.state;
      v.message = s.message;
      v.received_mono_ns = mono_ns();
      v.window_s = static_cast<double>(s.window_ns) / 1e9;
      for (uint32_t i = 0; i < s.counters._length; ++i) v.counters[s.counters._buffer[i].name] = s.counters._buffer[i].value;
      for (uint32_t i = 0; i < s.rates._length; ++i) v.rates[s.rates._buffer[i].name] = s.rates._buffer[i].rate_hz;
      for (uint32_t i = 0; i < s.latencies._length; ++i) {
        const auto& l = s.latencies._buffer[i];
        v.latencies[l.name] = {l.count, l.p50_ns, l.p90_ns, l.p99_ns, l.max_ns};
      }
    });
  });
  m.ws->on_data(*m.features, [this] {
    impl_->features->take_each([this](const pp_msg_PatchFeatures& s, const dds_sample_info_t&) {
      ++n_features_;
      ++impl_->f_window;
      encoder_id_ = s.encoder_id;
      if (s.capture_ns._length == 0) return;
      Impl::Cell* cp = impl_->cell(s.cell_id);
      if (cp == nullptr) return;
      Impl::Cell& c = *cp;
      ++c.features;
      c.encoder_id = s.encoder_id;
      int64_t cap = s.capture_ns._buffer[0];
      for (uint32_t v = 1; v < s.capture_ns._length; ++v) cap = std::min(cap, s.capture_ns._buffer[v]);
      c.f[s.frame_seq % c.f.size()] = {s.frame_seq, cap, s.encode_start_ns, s.encode_end_ns, s.header.publish_ns};
      impl_->record(s.cell_id, c, Stage::kCaptureToEncode, sat_sub(s.encode_start_ns, cap));
      impl_->record(s.cell_id, c, Stage::kEncode, sat_sub(s.encode_end_ns, s.encode_start_ns));
      impl_->record(s.cell_id, c, Stage::kEncodeToPublish, sat_sub(s.header.publish_ns, s.encode_end_ns));
    });
  });
  m.ws->on_data(*m.chunks, [this] {
    impl_->chunks->take_each([this](const pp_msg_ActionChunk& s, const dds_sample_info_t&) {
      ++n_chunks_;
      ++impl_->c_window;
      const int64_t now = wall_ns();
      Impl::Cell* cp = impl_->cell(s.cell_id);
      if (cp == nullptr) return;
      Impl::Cell& c = *cp;
      ++c.chunks;
      c.policy_id = s.policy_id;
      c.c[s.header.seq % c.c.size()] = {s.header.seq, s.source_features_seq, s.source_capture_ns,
                                        s.inference_start_ns, s.inference_end_ns, s.header.publish_ns, now};
      const FeatureStamps& fs = c.f[s.source_features_seq % c.f.size()];
      if (fs.seq == s.source_features_seq) {
        impl_->record(s.cell_id, c, Stage::kFeaturesToPolicy, sat_sub(s.inference_start_ns, fs.publish));
      }
      impl_->record(s.cell_id, c, Stage::kPolicy, sat_sub(s.inference_end_ns, s.inference_start_ns));
      impl_->record(s.cell_id, c, Stage::kPolicyToPublish, sat_sub(s.header.publish_ns, s.inference_end_ns));
      impl_->record(s.cell_id, c, Stage::kChunkTransit, sat_sub(now, s.header.publish_ns));
    });
  });
  m.ws->on_data(*m.state, [this] {
    impl_->state->take_each([this](const pp_msg_RobotState& s, const dds_sample_info_t&) {
      ++n_states_;
      robot_mode_ = s.control_mode;
      for (int j = 0; j < 7; ++j) q_[j] = s.q_rad[j];
      Impl::Cell* cp = impl_->cell(s.cell_id);
      if (cp == nullptr) return;
      Impl::Cell& c = *cp;
      c.robot_mode = s.control_mode;
      if (s.active_chunk_seq != 0 && s.active_chunk_seq != c.last_active) {
        c.last_active = s.active_chunk_seq;
        const ChunkStamps& cs = c.c[s.active_chunk_seq % c.c.size()];
        if (cs.seq == s.active_chunk_seq) {
          ++n_executed_;
          ++c.executed;
          impl_->record(s.cell_id, c, Stage::kChunkToExecution, sat_sub(s.header.stamp_ns, cs.publish));
          impl_->record(s.cell_id, c, Stage::kCaptureToExecution, sat_sub(s.header.stamp_ns, cs.capture));
        }
      }
    });
  });
}

Monitor::~Monitor() = default;

void Monitor::poll(int64_t timeout_ns) { impl_->ws->dispatch(timeout_ns); }

void Monitor::keep_timeline(size_t max_rows) {
  impl_->timeline_max = max_rows;
  impl_->timeline.reserve(std::min<size_t>(max_rows, 1u << 20));
}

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
  for (const auto& [name, c] : m.cells) {
    out += "\nstage (ms)" + std::string(m.cells.size() > 1 ? ", cell " + name : "") +
           std::string(std::max<int>(0, 42 - 10 - (m.cells.size() > 1 ? 7 + static_cast<int>(name.size()) : 0)), ' ') +
           " count      p50      p90      p99      max\n";
    for (int i = 0; i < kStages; ++i) {
      const auto s = c.all.w[static_cast<size_t>(i)].summarize();
      std::snprintf(buf, sizeof buf, "%-42s %7llu %8.2f %8.2f %8.2f %8.2f\n", stage_title(static_cast<Stage>(i)),
                    static_cast<unsigned long long>(s.count), static_cast<double>(s.p50_ns) / 1e6,
                    static_cast<double>(s.p90_ns) / 1e6, static_cast<double>(s.p99_ns) / 1e6,
                    static_cast<double>(s.max_ns) / 1e6);
      out += buf;
    }
  }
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

std::string Monitor::screen(int columns) const {
  const Impl& m = *impl_;
  std::vector<std::string> lines;
  char buf[512];
  const int64_t now = mono_ns();
  std::snprintf(buf, sizeof buf, "Patch Policy  %zu service%s, %zu cell%s   (q or Ctrl-C quits)", services_.size(),
                services_.size() == 1 ? "" : "s", m.cells.size(), m.cells.size() == 1 ? "" : "s");
  lines.emplace_back(buf);
  lines.emplace_back("");
  lines.emplace_back("SERVICE              KIND            CELL       STATE        STATUS AGE");
  for (const auto& [id, s] : services_) {
    const char* state = s.state < 0 ? "-" : pp::msgs::name_of(static_cast<pp_msg_ServiceState>(s.state));
    std::snprintf(buf, sizeof buf, "%-20s %-15s %-10s %-12s %5.1f s%s%s", id.c_str(), s.kind.c_str(), s.cell.c_str(), state,
                  static_cast<double>(now - s.received_mono_ns) / 1e9, s.message.empty() ? "" : "  ", s.message.c_str());
    lines.emplace_back(buf);
    std::string r = "    rates:";
    for (const auto& [n, v] : s.rates) {
      std::snprintf(buf, sizeof buf, " %s %.1f Hz", n.c_str(), v);
      r += buf;
    }
    if (!s.rates.empty()) lines.push_back(r);
    for (const auto& [n, l] : s.latencies) {
      std::snprintf(buf, sizeof buf, "    %-28s p50 %7s  p90 %7s  p99 %7s  max %7s ms  (%llu)", n.c_str(), ms(l.p50_ns).c_str(),
                    ms(l.p90_ns).c_str(), ms(l.p99_ns).c_str(), ms(l.max_ns).c_str(),
                    static_cast<unsigned long long>(l.count));
      lines.emplace_back(buf);
    }
    if (s.kind == "franka_bridge") {  // the chunk-stream watchdogs and what they caused
      auto get = [&](const char* n) {
        auto it = s.counters.find(n);
        return static_cast<unsigned long long>(it == s.counters.end() ? 0 : it->second);
      };
      std::snprintf(buf, sizeof buf,
                    "    watchdogs: chunk deadline missed %llu, chunk writer liveliness lost %llu, hold requests %llu, "
                    "trajectory ends %llu, e-stops %llu, safety violations %llu",
                    get("deadline_missed"), get("liveliness_lost"), get("hold_requests"), get("trajectory_ends"),
                    get("emergency_stops"), get("safety_violations"));
      lines.emplace_back(buf);
    }
    std::string c = "    counters:";
    for (const auto& [n, v] : s.counters) {
      if (v == 0) continue;
      c += " " + n + "=" + std::to_string(v);
    }
    lines.push_back(s.counters.empty() ? "    counters: -" : c);
  }
  for (const auto& [name, c] : m.cells) {
    lines.emplace_back("");
    std::snprintf(buf, sizeof buf, "CELL %s  robot %s  encoder %s  policy %s  features %llu  chunks %llu  executed %llu",
                  name.c_str(), c.robot_mode < 0 ? "-" : pp::msgs::name_of(static_cast<pp_msg_ControlMode>(c.robot_mode)),
                  c.encoder_id.empty() ? "-" : c.encoder_id.c_str(), c.policy_id.empty() ? "-" : c.policy_id.c_str(),
                  static_cast<unsigned long long>(c.features), static_cast<unsigned long long>(c.chunks),
                  static_cast<unsigned long long>(c.executed));
    lines.emplace_back(buf);
    lines.emplace_back("  stage (recent 256, ms)                      count      p50      p90      p99      max");
    for (int i = 0; i < kStages; ++i) {
      const auto s = c.recent.w[static_cast<size_t>(i)].summarize();
      if (s.count == 0) continue;
      std::snprintf(buf, sizeof buf, "  %-42s %7llu %8.2f %8.2f %8.2f %8.2f", stage_title(static_cast<Stage>(i)),
                    static_cast<unsigned long long>(s.count), static_cast<double>(s.p50_ns) / 1e6,
                    static_cast<double>(s.p90_ns) / 1e6, static_cast<double>(s.p99_ns) / 1e6,
                    static_cast<double>(s.max_ns) / 1e6);
      lines.emplace_back(buf);
    }
  }
  std::string out;
  for (auto& l : lines) {
    // Ids and messages come from the network: no control character reaches the terminal.
    for (char& c : l) {
      if (static_cast<unsigned char>(c) < 0x20 || c == 0x7f) c = '?';
    }
    if (columns > 0 && static_cast<int>(l.size()) > columns) l.resize(static_cast<size_t>(columns));
    out += l + "\n";
  }
  return out;
}

void Monitor::write_latency_report(const std::string& dir, double duration_s) const {
  const Impl& m = *impl_;
  std::error_code ec;
  std::filesystem::create_directories(dir, ec);
  if (ec) throw pp::Error(dir + ": cannot create the report folder: " + ec.message());
  const std::string json_path = dir + "/latency.json", csv_path = dir + "/timeline.csv";
  std::ofstream js(json_path);
  if (!js) throw pp::Error(json_path + ": cannot write");
  char buf[512];
  std::snprintf(buf, sizeof buf,
                "{\n  \"duration_s\": %.3f,\n  \"timeline_rows\": %zu,\n  \"timeline_dropped\": %llu,\n  \"cells_dropped\": %llu,\n",
                duration_s, m.timeline.size(), static_cast<unsigned long long>(m.timeline_dropped),
                static_cast<unsigned long long>(m.cells_dropped));
  js << buf << "  \"stages\": [";
  for (int i = 0; i < kStages; ++i) {
    js << (i ? ", " : "") << "{\"key\": \"" << stage_key(static_cast<Stage>(i)) << "\", \"title\": \""
       << stage_title(static_cast<Stage>(i)) << "\"}";
  }
  js << "],\n  \"cells\": {";
  bool first_cell = true;
  for (const auto& [name, c] : m.cells) {
    js << (first_cell ? "\n" : ",\n") << "    \"" << json_escape(name) << "\": {";
    first_cell = false;
    for (int i = 0; i < kStages; ++i) {
      const auto s = c.all.w[static_cast<size_t>(i)].summarize();
      std::snprintf(buf, sizeof buf,
                    "%s\n      \"%s\": {\"count\": %llu, \"p50_ms\": %.3f, \"p90_ms\": %.3f, \"p99_ms\": %.3f, "
                    "\"max_ms\": %.3f, \"mean_ms\": %.3f}",
                    i ? "," : "", stage_key(static_cast<Stage>(i)), static_cast<unsigned long long>(s.count),
                    static_cast<double>(s.p50_ns) / 1e6, static_cast<double>(s.p90_ns) / 1e6,
                    static_cast<double>(s.p99_ns) / 1e6, static_cast<double>(s.max_ns) / 1e6, s.mean_ns / 1e6);
      js << buf;
    }
    js << "\n    }";
  }
  js << "\n  }\n}\n";
  if (!js.flush()) throw pp::Error(json_path + ": write failed");
  std::ofstream csv(csv_path);
  if (!csv) throw pp::Error(csv_path + ": cannot write");
  csv << "t_s,cell,stage,ms\n";
  const int64_t t0 = m.timeline.empty() ? 0 : m.timeline.front().wall_ns;
  for (const auto& r : m.timeline) {
    std::snprintf(buf, sizeof buf, "%.6f,%s,%s,%.4f\n", static_cast<double>(r.wall_ns - t0) / 1e9,
                  csv_field(m.cell_names[r.cell]).c_str(), stage_key(static_cast<Stage>(r.stage)),
                  static_cast<double>(r.value_ns) / 1e6);
    csv << buf;
  }
  if (!csv.flush()) throw pp::Error(csv_path + ": write failed");
}

}  // namespace pp::launch
