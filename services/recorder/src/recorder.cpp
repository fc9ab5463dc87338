#include "pp/recorder/recorder.hpp"

#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cstdio>
#include <cstring>
#include <map>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "pp/dds/endpoint.hpp"
#include "pp/dds/waitset.hpp"
#include "pp/h5/h5.hpp"
#include "pp/log/log.hpp"
#include "pp/msgs/sim_types.hpp"
#include "pp/msgs/types.hpp"
#include "pp/recorder/dataset.hpp"
#include "pp/util/error.hpp"
#include "pp/util/time.hpp"

namespace pp::recorder {

namespace {

const char* space_name(int s) {
  switch (s) {
    case pp_msg_ACTION_SPACE_EE_DELTA_POSE: return "ee_delta_pose";
    case pp_msg_ACTION_SPACE_EE_ABSOLUTE_POSE: return "ee_absolute_pose";
    case pp_msg_ACTION_SPACE_JOINT_POSITION: return "joint_position";
    case pp_msg_ACTION_SPACE_JOINT_VELOCITY: return "joint_velocity";
    default: return "unknown";
  }
}

bool same(const char* a, const std::string& b, size_t n) { return std::strncmp(a, b.c_str(), n) == 0; }

}  // namespace

struct Recorder::Impl {
  RecorderOptions o;
  std::unique_ptr<dds::Participant> participant;
  std::unique_ptr<dds::Reader<pp_msg_CameraFrame>> frame_r;
  std::unique_ptr<dds::Reader<pp_msg_CameraInfo>> info_r;
  std::unique_ptr<dds::Reader<pp_msg_RobotState>> state_r;
  std::unique_ptr<dds::Reader<pp_msg_ActionChunk>> chunk_r;
  std::unique_ptr<dds::Reader<pp_msg_EpisodeEvent>> event_r;
  std::unique_ptr<dds::Reader<pp_msg_SimClock>> clock_r;
  std::unique_ptr<dds::GuardCondition> stop_guard;
  std::atomic<bool> stop{false};
  CellDescription cell;
  nlohmann::json cams = nlohmann::json::object();
  std::unique_ptr<Dataset> dataset;
  Aligner aligner;
  // The episode being recorded.
  bool recording = false;
  int demo = -1;
  pp_msg_EpisodeEvent start{};
  std::unique_ptr<EpisodeWriter> writer;
  bool end_pending = false;
  pp_msg_EpisodeEvent end{};
  int64_t end_deadline = 0;
  std::string frame_problem;
  std::vector<int64_t> stamps;  // sample stamps of the episode
  RecorderSummary sum;
  uint64_t bytes_at_tick = 0, frames_at_tick = 0;
  int64_t t_start = 0, last_tick = 0, last_line = 0;
  bool tty = false;
  std::string fatal;  // a write failed inside a DDS callback (they must not throw)

  template <typename F>
  void guarded(F&& fn) noexcept {
    if (!fatal.empty()) return;
    try {
      fn();
    } catch (const std::exception& e) {
      fatal = e.what();
    }
  }

  explicit Impl(const RecorderOptions& opt) : o(opt), aligner(opt.cameras, opt.align) {}

  int camera_index(const char* id) const {
    std::string s(id);
    const std::string pre = o.cell_id + "/";
    const std::string name = s.rfind(pre, 0) == 0 ? s.substr(pre.size()) : s;
    for (size_t i = 0; i < o.cameras.size(); ++i) {
      if (o.cameras[i] == name || o.cameras[i] == s) return static_cast<int>(i);
    }
    return -1;
  }

  void on_frame(const pp_msg_CameraFrame& f) {
    const int c = camera_index(f.camera_id);
    if (c < 0 || !recording) return;
    Frame fr;
    fr.capture_ns = f.capture_ns;
    fr.width = f.width;
    fr.height = f.height;
    const size_t n = size_t{f.width} * f.height * 3;
    if (f.encoding == pp_msg_IMAGE_ENCODING_JPEG) {
      cv::Mat m = cv::imdecode(cv::Mat(1, static_cast<int>(f.data._length), CV_8UC1, f.data._buffer), cv::IMREAD_COLOR);
      if (m.empty() || static_cast<uint32_t>(m.cols) != f.width || static_cast<uint32_t>(m.rows) != f.height) {
        frame_problem = std::string("camera ") + f.camera_id + ": JPEG frame does not decode to " + std::to_string(f.width) +
                        "x" + std::to_string(f.height) + ": dropped";
        return;
      }
      cv::cvtColor(m, m, cv::COLOR_BGR2RGB);
      fr.rgb.assign(m.data, m.data + n);
    } else {
      if (f.data._length != n) {
        frame_problem = std::string("camera ") + f.camera_id + ": raw frame of " + std::to_string(f.data._length) +
                        " bytes, expected " + std::to_string(n) + " for " + std::to_string(f.width) + "x" +
                        std::to_string(f.height) + "x3: dropped";
        return;
      }
      fr.rgb.assign(f.data._buffer, f.data._buffer + n);
      if (f.encoding == pp_msg_IMAGE_ENCODING_RAW_BGR8) {
        for (size_t i = 0; i < n; i += 3) std::swap(fr.rgb[i], fr.rgb[i + 2]);
      }
    }
    ++sum.frames;
    aligner.add_frame(static_cast<size_t>(c), std::move(fr));
  }

  void on_state(const pp_msg_RobotState& s) {
    if (!recording) return;
    State st;
    st.stamp_ns = s.header.stamp_ns;
    std::memcpy(st.q, s.q_rad, sizeof st.q);
    std::memcpy(st.dq, s.dq_rad_s, sizeof st.dq);
    std::memcpy(st.O_T_EE, s.O_T_EE, sizeof st.O_T_EE);
    st.gripper_width_m = s.gripper_width_m;
    st.active_chunk_seq = s.active_chunk_seq;
    aligner.add_state(st);
  }

  void on_chunk(const pp_msg_ActionChunk& c) {
    Chunk ch;
    ch.seq = c.header.seq;
    ch.t0_ns = c.t0_ns;
    ch.dt_ns = c.dt_ns;
    ch.horizon = c.horizon;
    ch.dim = c.action_dim;
    ch.space = c.action_space;
    ch.source_id = c.header.source_id;
    ch.policy_id = c.policy_id;
    ch.payload.assign(c.payload._buffer, c.payload._buffer + c.payload._length);
    aligner.add_chunk(std::move(ch));
  }

  void on_info(const pp_msg_CameraInfo& ci) {
    const int c = camera_index(ci.camera_id);
    if (c < 0) return;
    std::vector<double> T(ci.T_base_camera, ci.T_base_camera + 16);
    cams[o.cameras[static_cast<size_t>(c)]] = {{"camera_id", std::string(ci.camera_id)},
                                               {"width", ci.width},
                                               {"height", ci.height},
                                               {"fx", ci.fx},
                                               {"fy", ci.fy},
                                               {"cx", ci.cx},
                                               {"cy", ci.cy},
                                               {"T_base_camera", T},
                                               {"on_hand", static_cast<bool>(ci.on_hand)}};
    cell.cameras_json = cams.dump();
  }

  void write_samples(bool flush, int64_t end_ns) {
    if (!writer) return;
    aligner.poll(
        [&](const Sample& s) {
          writer->append(s);
          stamps.push_back(s.t_ns);
        },
        flush, end_ns);
  }

  // The episode ends: write it, or set it aside with the reason.
  void finish_episode() {
    end_pending = false;
    recording = false;
    if (!writer) return;
    write_samples(true, end.end_ns);
    if (aligner.first_capture_ns() == 0 && writer->samples() == 0) {
      // Nothing of it reached us: an episode that ended before the recorder
      // joined (a late joiner receives the past events), or one without cameras.
      writer.reset();
      dataset->drop(demo);
      spdlog::info("episode {} (seed {}): no frame received, not recorded", start.episode_id, start.seed);
      return;
    }
    std::string reject;
    if (aligner.camera_stopped()) {
      reject = *aligner.camera_stopped();
    } else if (aligner.first_capture_ns() == 0) {
      reject = "no frame of camera " + o.cameras[0] + " during the episode";
    } else if (aligner.first_capture_ns() > start.start_ns + o.align.camera_timeout_ns) {
      reject = "the recording began " + std::to_string((aligner.first_capture_ns() - start.start_ns) / 1000000) +
               " ms after the episode's start (joined mid-episode)";
    } else if (writer->samples() == 0) {
      reject = "no aligned sample (no RobotState or chunk matched the frames)";
    }
    const auto chunks = aligner.used_chunks();
    EpisodeMeta m;
    m.task = start.task;
    m.seed = start.seed;
    m.episode_id = start.episode_id;
    m.success = end.success;
    m.reason = end.reason;
    m.start_ns = start.start_ns;
    m.end_ns = end.end_ns;
    if (!chunks.empty()) {
      m.producer = chunks[0]->source_id;
      m.policy_id = chunks[0]->policy_id;
      m.action_space = space_name(chunks[0]->space);
    }
    const int64_t n = writer->samples();
    const AlignCounters& k = aligner.counters();
    // The sample period: the median spacing (a skipped candidate makes one gap longer).
    std::vector<int64_t> gaps;
    for (size_t i = 1; i < stamps.size(); ++i) gaps.push_back(stamps[i] - stamps[i - 1]);
    std::sort(gaps.begin(), gaps.end());
    m.action_dt_s = gaps.empty() ? 0.0 : static_cast<double>(gaps[gaps.size() / 2]) * 1e-9;
    if (cell.sample_rate_hz == 0 && m.action_dt_s > 0 && reject.empty()) cell.sample_rate_hz = 1.0 / m.action_dt_s;
    writer->finish(m, chunks);  // throws on a write failure
    sum.bytes += writer->bytes();
    writer.reset();
    if (!reject.empty()) {
      dataset->discard(demo, reject);
      ++sum.discarded;
      spdlog::error("episode {} (seed {}) discarded -> {}/discarded/demo_{}.hdf5: {}", start.episode_id, start.seed,
                    dataset->dir(), demo, reject);
      return;
    }
    dataset->describe(cell);
    dataset->commit(demo, n);
    ++sum.finished;
    sum.samples += n;
    line();
    std::printf("demo_%d: episode %llu seed %llu %s, %lld samples (late %llu, unsynced %llu, no state %llu, no chunk %llu)\n",
                demo, static_cast<unsigned long long>(start.episode_id), static_cast<unsigned long long>(start.seed),
                end.success ? "success" : (std::string("failure: ") + end.reason).c_str(), static_cast<long long>(n),
                static_cast<unsigned long long>(k.late), static_cast<unsigned long long>(k.no_sync),
                static_cast<unsigned long long>(k.no_state), static_cast<unsigned long long>(k.no_chunk));
    std::fflush(stdout);
  }

  void begin_episode(const pp_msg_EpisodeEvent& e) {
    start = e;
    demo = dataset->next_index();
    aligner.begin(e.start_ns);
    frame_problem.clear();
    stamps.clear();
    if (cell.env_name.empty()) cell.env_name = e.task;
    writer = std::make_unique<EpisodeWriter>(dataset->partial_path(demo), demo, o.cameras, o.gzip);
    recording = true;
  }

  void on_event(const pp_msg_EpisodeEvent& e) {
    if (e.kind == pp_msg_EPISODE_EVENT_START) {
      if (end_pending) finish_episode();
      if (recording && writer) {
        // A START without the END of the running episode (the world restarted).
        end = start;
        end.success = false;
        end.end_ns = aligner.now_ns();
        std::snprintf(end.reason, sizeof end.reason, "no END event (a new episode started)");
        write_samples(true, end.end_ns);
        writer->finish({}, {});
        writer.reset();
        dataset->discard(demo, "no END event before the next episode's START");
        ++sum.discarded;
      }
      begin_episode(e);
    } else if (recording && e.episode_id == start.episode_id) {
      end = e;
      end_pending = true;  // frames on other topics may still be on their way
      end_deadline = mono_ns() + 300 * kNsPerMs;
    }
  }

  void line() {
    if (o.progress && tty) std::printf("\r\033[K");
  }

  void progress(bool force) {
    const int64_t now = mono_ns();
    if (!o.progress || (!force && now - last_tick < kNsPerS)) return;
    const double dt = static_cast<double>(now - last_tick) * 1e-9;
    const uint64_t bytes = sum.bytes + (writer ? writer->bytes() : 0);
    const double fps = static_cast<double>(sum.frames - frames_at_tick) / std::max(dt, 1e-3);
    const double mbs = static_cast<double>(bytes - bytes_at_tick) / std::max(dt, 1e-3) / 1e6;
    last_tick = now;
    frames_at_tick = sum.frames;
    bytes_at_tick = bytes;
    char b[512];
    if (recording && writer) {
      std::snprintf(b, sizeof b, "recording demo_%d (episode %llu, seed %llu): %lld samples, %.1f MB | finished %lld, discarded %lld | %.0f frames/s, %.1f MB/s",
                    demo, static_cast<unsigned long long>(start.episode_id), static_cast<unsigned long long>(start.seed),
                    static_cast<long long>(writer->samples()), static_cast<double>(writer->bytes()) / 1e6,
                    static_cast<long long>(sum.finished), static_cast<long long>(sum.discarded), fps, mbs);
    } else {
      std::snprintf(b, sizeof b, "waiting for an episode to start (cell %s) | finished %lld, discarded %lld",
                    o.cell_id.c_str(), static_cast<long long>(sum.finished), static_cast<long long>(sum.discarded));
    }
    if (tty) {
      std::printf("\r\033[K%s", b);
    } else if (now - last_line >= 5 * kNsPerS || force) {
      std::printf("%s\n", b);
      last_line = now;
    }
    std::fflush(stdout);
  }
};

Recorder::Recorder(const RecorderOptions& opt) : impl_(std::make_unique<Impl>(opt)) {
  Impl& m = *impl_;
  if (opt.cameras.empty()) throw ConfigError("cameras: expected at least one camera name (the first is the sample clock)");
  if (opt.gzip < 0 || opt.gzip > 9) throw ConfigError("gzip: expected 0..9, got " + std::to_string(opt.gzip));
  m.cell.cell_id = opt.cell_id;
  m.cell.cameras = opt.cameras;
  m.dataset = std::make_unique<Dataset>(opt.out_dir, m.cell);
  m.participant = std::make_unique<dds::Participant>(opt.dds);
  const std::string cell = opt.cell_id;
  dds::QosSpec fq = dds::profile("frames");
  fq.depth = 64;  // a burst of frames while an episode is written
  m.frame_r = std::make_unique<dds::Reader<pp_msg_CameraFrame>>(*m.participant, fq);
  m.info_r = std::make_unique<dds::Reader<pp_msg_CameraInfo>>(*m.participant, dds::profile("status"));
  dds::QosSpec sq = dds::profile("state");
  sq.depth = 256;
  m.state_r = std::make_unique<dds::Reader<pp_msg_RobotState>>(
      *m.participant, sq, dds::EndpointOptions{},
      [cell](const pp_msg_RobotState& s) { return same(s.cell_id, cell, sizeof s.cell_id); });
  dds::QosSpec cq = dds::profile("chunks");
  cq.depth = 64;
  m.chunk_r = std::make_unique<dds::Reader<pp_msg_ActionChunk>>(
      *m.participant, cq, dds::EndpointOptions{},
      [cell](const pp_msg_ActionChunk& c) { return same(c.cell_id, cell, sizeof c.cell_id); });
  dds::QosSpec eq = dds::profile("commands");
  eq.depth = 64;
  m.event_r = std::make_unique<dds::Reader<pp_msg_EpisodeEvent>>(
      *m.participant, eq, dds::EndpointOptions{},
      [cell](const pp_msg_EpisodeEvent& e) { return same(e.cell_id, cell, sizeof e.cell_id); });
  m.clock_r = std::make_unique<dds::Reader<pp_msg_SimClock>>(*m.participant, dds::profile("features"));
  m.stop_guard = std::make_unique<dds::GuardCondition>(*m.participant);
  m.tty = isatty(STDOUT_FILENO) != 0;
}

Recorder::~Recorder() = default;

void Recorder::stop() noexcept {
  impl_->stop = true;
  if (impl_->stop_guard) impl_->stop_guard->trigger();
}

RecorderSummary Recorder::run() {
  Impl& m = *impl_;
  m.t_start = m.last_tick = mono_ns();
  std::printf("pp_record: cell %s, cameras", m.o.cell_id.c_str());
  for (const auto& c : m.o.cameras) std::printf(" %s", c.c_str());
  std::printf(" -> %s (%zu episodes there, dataset id %s)\n", m.dataset->index_path().c_str(), m.dataset->episodes(),
              m.dataset->dataset_id().c_str());
  std::fflush(stdout);
  dds::WaitSet ws(*m.participant);
  ws.on_data(*m.event_r, [&] {
    m.event_r->take_each([&](const pp_msg_EpisodeEvent& e, const dds_sample_info_t&) { m.guarded([&] { m.on_event(e); }); });
  });
  ws.on_data(*m.frame_r, [&] {
    m.frame_r->take_each([&](const pp_msg_CameraFrame& f, const dds_sample_info_t&) { m.guarded([&] { m.on_frame(f); }); });
  });
  ws.on_data(*m.state_r, [&] {
    m.state_r->take_each([&](const pp_msg_RobotState& s, const dds_sample_info_t&) { m.guarded([&] { m.on_state(s); }); });
  });
  ws.on_data(*m.chunk_r, [&] {
    m.chunk_r->take_each([&](const pp_msg_ActionChunk& c, const dds_sample_info_t&) { m.guarded([&] { m.on_chunk(c); }); });
  });
  ws.on_data(*m.info_r, [&] {
    m.info_r->take_each([&](const pp_msg_CameraInfo& ci, const dds_sample_info_t&) { m.guarded([&] { m.on_info(ci); }); });
  });
  ws.on_data(*m.clock_r, [&] {
    m.clock_r->take_each([&](const pp_msg_SimClock&, const dds_sample_info_t&) { m.cell.env_type = "pp_sim_world"; });
  });
  ws.on_guard(*m.stop_guard, [&] { m.stop_guard->reset(); });
  std::string last_problem;
  try {
    while (!m.stop) {
      ws.dispatch(50 * kNsPerMs);
      if (!m.fatal.empty()) throw Error(m.fatal);
      if (m.recording) m.write_samples(false, INT64_MAX);
      if (m.end_pending && mono_ns() >= m.end_deadline) m.finish_episode();
      if (!m.frame_problem.empty() && m.frame_problem != last_problem) {
        m.line();
        spdlog::warn("{}", m.frame_problem);
        last_problem = m.frame_problem;
      }
      m.progress(false);
      if (m.o.episodes > 0 && m.sum.finished >= m.o.episodes) break;
    }
  } catch (const Error& e) {
    m.sum.error = e.what();
    m.line();
    spdlog::error("recording stopped: {}", e.what());
    if (m.writer) {
      m.writer.reset();
      m.dataset->drop(m.demo);
      ++m.sum.lost;
      spdlog::error("episode {} lost (its partial file was removed); the {} finished episodes in {} stay valid",
                    m.start.episode_id, m.dataset->episodes(), m.dataset->index_path());
    }
  }
  if (m.writer) {
    // Stopped mid-episode: the episode is incomplete; kept aside, not linked.
    ++m.sum.lost;
    m.line();
    try {
      m.writer->finish({}, m.aligner.used_chunks());
      m.writer.reset();
      m.dataset->discard(m.demo, "the recorder was stopped during the episode");
      spdlog::warn("stopped during episode {}: kept as {}/discarded/demo_{}.hdf5, not linked", m.start.episode_id,
                   m.dataset->dir(), m.demo);
    } catch (const Error& e) {
      m.writer.reset();
      m.dataset->drop(m.demo);
      spdlog::warn("stopped during episode {}: not recorded ({})", m.start.episode_id, e.what());
    }
  }
  m.progress(true);
  if (m.tty && m.o.progress) std::printf("\n");
  m.sum.wall_s = static_cast<double>(mono_ns() - m.t_start) * 1e-9;
  return m.sum;
}

}  // namespace pp::recorder
