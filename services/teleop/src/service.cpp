#include "pp/teleop/service.hpp"

#include <poll.h>
#include <sys/eventfd.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <cstring>

#include "pp/dds/endpoint.hpp"
#include "pp/dds/participant.hpp"
#include "pp/log/log.hpp"
#include "pp/msgs/sample.hpp"
#include "pp/msgs/sim_types.hpp"
#include "pp/msgs/types.hpp"
#include "pp/service/service.hpp"
#include "pp/teleop/evdev.hpp"
#include "pp/teleop/mapping.hpp"
#include "pp/teleop/teleop.hpp"
#include "pp/util/error.hpp"
#include "pp/util/stats.hpp"
#include "pp/util/time.hpp"

namespace pp::teleop {

namespace {

bool regular_file(const std::string& path) {
  struct stat st{};
  return ::stat(path.c_str(), &st) == 0 && S_ISREG(st.st_mode);
}

std::string xyz(const Pose& p) {
  char b[64];
  std::snprintf(b, sizeof b, "(%.3f, %.3f, %.3f) m", p.p[0], p.p[1], p.p[2]);
  return b;
}

}  // namespace

struct TeleopService::Impl {
  struct Source {
    std::string path;
    bool primary = false;
    std::unique_ptr<EventDevice> dev;  // null while lost
    bool up = false;                   // opened at start, or delivered events since reopening
    bool final_eof = false;            // a regular file ended: never reopened
    int64_t next_reopen_ns = 0;
  };

  config::TeleopConfig cfg;
  std::vector<Source> sources;
  std::unique_ptr<Mapper> mapper;
  std::unique_ptr<Teleop> teleop;
  EpisodeControl episodes;
  std::unique_ptr<dds::Participant> participant;
  std::unique_ptr<dds::Reader<pp_msg_RobotState>> state_r;
  std::unique_ptr<dds::Reader<pp_msg_SimClock>> clock_r;
  std::unique_ptr<dds::Writer<pp_msg_ActionChunk>> chunk_w;
  std::unique_ptr<dds::Writer<pp_msg_EpisodeEvent>> episode_w;
  std::unique_ptr<dds::Writer<pp_msg_ServiceStatus>> status_w;
  int stop_fd = -1;
  std::atomic<bool> stop{false};
  service::StatusReport report;
  uint64_t seq = 0, seq_episode = 0, chunks = 0, hold_chunks = 0, engagements = 0, refusals = 0, input_events = 0,
           device_losses = 0, episodes_started = 0, episodes_ended = 0, states = 0, chunk_write_failures = 0;
  int64_t sim_now_ns = 0;
  int exit_code = 0;
  std::string last_problem;
  RateMeter rate;
  std::vector<input_event> events;
  std::vector<Action> actions;

  explicit Impl(const config::TeleopConfig& c)
      : cfg(c), episodes(c.first_episode_id()), report(c.identity().service_id(), "teleop", c.identity().cell_id()) {}
  ~Impl() {
    if (stop_fd >= 0) ::close(stop_fd);
  }

  int64_t clock_now() const { return cfg.use_sim_time() && sim_now_ns != 0 ? sim_now_ns : wall_ns(); }
  const std::string& cell() const { return cfg.identity().cell_id(); }

  void problem(std::string p) {
    spdlog::warn("{}", p);
    last_problem = std::move(p);
  }

  void publish(const ChunkOut& c) {
    msgs::ChunkFields f;
    f.source_id = cfg.identity().service_id();
    f.cell_id = cell();
    f.policy_id = cfg.policy_id();
    f.seq = ++seq;
    f.epoch = c.epoch;
    f.t0_ns = c.t0_ns;
    f.dt_ns = c.dt_ns;
    f.horizon = c.horizon;
    f.action_dim = 7;
    f.space = pp_msg_ACTION_SPACE_EE_ABSOLUTE_POSE;
    pp_msg_ActionChunk m = msgs::make_chunk(f, const_cast<float*>(c.payload.data()), c.payload.size());
    if (chunk_w->write(m) == dds::Status::kOk) {
      ++chunks;
      if (c.hold) ++hold_chunks;
      rate.tick(mono_ns());
    } else {
      ++chunk_write_failures;
    }
  }

  void episode_event(const EpisodeControl::Event& ev) {
    pp_msg_EpisodeEvent e{};
    msgs::set_header(e.header, cfg.identity().service_id(), ++seq_episode, clock_now());
    msgs::set_string(e.cell_id, cell());
    msgs::set_string(e.task, cfg.task().substr(0, pp_msg_MAX_ID_LEN));
    e.episode_id = ev.episode_id;
    e.seed = 0;
    e.kind = ev.start ? pp_msg_EPISODE_EVENT_START : pp_msg_EPISODE_EVENT_END;
    e.success = ev.success;
    e.start_ns = ev.start_ns;
    e.end_ns = ev.end_ns;
    msgs::set_string(e.reason, ev.reason.substr(0, 255));
    episode_w->write(e);
    if (ev.start) {
      ++episodes_started;
      spdlog::info("episode {} START", ev.episode_id);
    } else {
      ++episodes_ended;
      spdlog::info("episode {} END: {} ({:.1f} s)", ev.episode_id, ev.success ? "success" : "failure",
                   static_cast<double>(ev.end_ns - ev.start_ns) * 1e-9);
    }
  }

  void open_source(Source& s, bool at_start) {
    s.dev = std::make_unique<EventDevice>(s.path, cfg.grab());
    s.up = at_start;
    if (at_start) spdlog::info("input {}: {}", s.primary ? "device" : "aux device", s.dev->describe());
  }

  void lose(Source& s, const std::string& what, int64_t now) {
    const bool announce = s.up;
    s.up = false;
    s.final_eof = regular_file(s.path);
    s.dev.reset();
    mapper->reset();  // every button released, every axis centred
    s.next_reopen_ns = now + static_cast<int64_t>(cfg.reopen_period_ms() * 1e6);
    if (!announce && !s.final_eof) {
      spdlog::debug("input device {}: {} (again)", s.path, what);
      return;
    }
    ++device_losses;
    std::string next = s.final_eof ? "the file ended; it is not read again"
                       : cfg.reopen_period_ms() > 0
                           ? "reopening it every " + std::to_string(static_cast<int>(cfg.reopen_period_ms())) + " ms"
                           : "exiting (reopen_period_ms: 0)";
    problem("input device " + s.path + ": " + what + ": holding the robot, " + next);
    if (cfg.reopen_period_ms() <= 0 && !s.final_eof) {
      exit_code = 1;
      stop = true;
    }
  }

  void read_source(Source& s, int64_t now) {
    events.clear();
    const EventDevice::Result r = s.dev->read(events);
    for (const auto& e : events) {
      if (!s.primary && (e.type == EV_REL || e.type == EV_ABS)) continue;  // aux devices: keys and buttons only
      if (e.type != EV_SYN && !s.up) {
        s.up = true;
        spdlog::info("input device {} is back: {}", s.path, s.dev->describe());
      }
      ++input_events;
      mapper->feed(e, now, actions);
    }
    if (r == EventDevice::Result::kEof) {
      lose(s, s.dev->is_char_device() ? "end of file" : "EOF (the writer closed it or the file ended)", now);
    } else if (r == EventDevice::Result::kError) {
      const int e = s.dev->error();
      lose(s, std::string("read failed: ") + std::strerror(e) + (e == ENODEV ? " (unplugged?)" : ""), now);
    }
  }

  void handle_actions() {
    for (Action a : actions) {
      switch (a) {
        case config::TeleopButton::DEADMAN: break;  // a state, read by update()
        case config::TeleopButton::GRIPPER_TOGGLE:
        case config::TeleopButton::GRIPPER_OPEN:
        case config::TeleopButton::GRIPPER_CLOSE:
          if (teleop->gripper(a)) {
            spdlog::info("gripper: {:.3f} m", teleop->gripper_command());
          } else {
            spdlog::info("gripper button ignored: hold the deadman");
          }
          break;
        default: {
          std::string why;
          if (auto ev = episodes.on_action(a, clock_now(), why)) {
            episode_event(*ev);
          } else {
            spdlog::warn("episode button ignored: {}", why);
          }
        }
      }
    }
    actions.clear();
  }

  // Present: open, and delivering (a reopened device counts once it sends
  // an event; a FIFO reopens without a writer).
  bool devices_ok() const {
    for (const auto& s : sources) {
      if (!s.dev || !s.up) return false;
    }
    return true;
  }

  void evaluate(int64_t now, bool tick) {
    TeleopInput in;
    in.deadman = mapper->deadman();
    in.device_ok = devices_ok();
    in.velocity = mapper->velocity(now);
    in.last_event_ns = mapper->last_event_ns();
    const TeleopStep st = teleop->update(in, clock_now(), now, tick);
    if (st.engaged) {
      ++engagements;
      spdlog::info("deadman pressed: engaged at the measured pose {}", xyz(teleop->target()));
    }
    if (st.refused) {
      ++refusals;
      problem("deadman pressed, but no RobotState of cell '" + cell() + "' for " +
              std::to_string(static_cast<int>(cfg.state_timeout_ms())) +
              " ms: not engaging (is the franka-bridge running on this domain and partition?); release and press again");
    }
    if (st.disengaged != Why::kNone) {
      spdlog::info("{}: hold chunk at {}, chunks stop", to_string(st.disengaged), xyz(teleop->target()));
    }
    if (st.chunk) publish(*st.chunk);
  }

  void take_dds(int64_t now) {
    state_r->take_each([&](const pp_msg_RobotState& s, const dds_sample_info_t&) {
      ++states;
      teleop->on_state(s.O_T_EE, s.gripper_width_m, now);
    });
    if (clock_r) {
      clock_r->take_each([&](const pp_msg_SimClock& c, const dds_sample_info_t&) { sim_now_ns = c.now_ns; });
    }
  }

  void publish_status(int64_t now, int64_t window_ns) {
    report.rate("chunks_out", rate.take(now).hz);
    report.counter("chunks", chunks);
    report.counter("hold_chunks", hold_chunks);
    report.counter("engagements", engagements);
    report.counter("engage_refused", refusals);
    report.counter("engaged", teleop->engaged() ? 1 : 0);
    report.counter("input_events", input_events);
    report.counter("device_losses", device_losses);
    report.counter("devices_present", devices_ok() ? 1 : 0);
    report.counter("robot_states", states);
    report.counter("robot_state_fresh", teleop->state_fresh(now) ? 1 : 0);
    report.counter("episodes_started", episodes_started);
    report.counter("episodes_ended", episodes_ended);
    report.counter("chunk_write_failures", chunk_write_failures);
    std::string msg = last_problem;
    last_problem.clear();
    pp_msg_ServiceState state = pp_msg_SERVICE_STATE_RUNNING;
    if (!devices_ok()) {
      state = pp_msg_SERVICE_STATE_DEGRADED;
      if (msg.empty()) msg = "input device lost";
    } else if (!teleop->state_fresh(now)) {
      state = pp_msg_SERVICE_STATE_DEGRADED;
      if (msg.empty()) msg = "no RobotState of cell " + cell();
    }
    report.publish(*status_w, state, msg, window_ns);
  }
};

TeleopService::TeleopService(const config::TeleopConfig& cfg) : impl_(std::make_unique<Impl>(cfg)) {
  Impl& m = *impl_;
  if (cfg.gripper_closed_m() > cfg.gripper_open_m()) throw ConfigError("gripper_closed_m exceeds gripper_open_m");
  const auto& w = cfg.workspace();
  if (!(w.x_min_m() < w.x_max_m() && w.y_min_m() < w.y_max_m() && w.z_min_m() < w.z_max_m())) {
    throw ConfigError("workspace: every min must be below its max");
  }
  MappingOptions mo = mapping_from_config(cfg);
  // Input devices first: a missing or wrong device is the likeliest error.
  m.sources.push_back({cfg.device(), true, nullptr, false, false, 0});
  for (const auto& a : cfg.aux_device()) m.sources.push_back({a, false, nullptr, false, false, 0});
  for (auto& s : m.sources) m.open_source(s, true);
  const EventDevice& primary = *m.sources.front().dev;
  if (primary.is_char_device() && cfg.check_device_kind()) {
    const std::string why = check_kind(primary.caps(), cfg.kind());
    if (!why.empty()) {
      throw Error("input device " + primary.describe() + " is not a " + to_string(cfg.kind()) + ": " + why +
                  " (set `kind`, pick another /dev/input/by-id/ entry, or check_device_kind: false)");
    }
  }
  if (primary.is_char_device()) {
    std::string missing;
    for (const auto& b : mo.buttons) {
      bool anywhere = false;
      for (const auto& s : m.sources) anywhere = anywhere || !s.dev->is_char_device() || s.dev->caps().has(b.code);
      if (!anywhere) missing += " " + code_name(b.code);
    }
    if (!missing.empty()) spdlog::warn("no input device has the bound buttons/keys:{}", missing);
  }
  apply_ranges(mo, cfg.kind(), primary.caps());
  m.mapper = std::make_unique<Mapper>(mo);
  m.teleop = std::make_unique<Teleop>(options_from_config(cfg));

  m.stop_fd = ::eventfd(0, EFD_NONBLOCK | EFD_CLOEXEC);
  if (m.stop_fd < 0) throw Error(std::string("eventfd: ") + std::strerror(errno));
  m.participant = std::make_unique<dds::Participant>(service::participant_options(cfg.identity(), cfg.dds()));
  const dds::EndpointOptions eo = service::endpoint_options(cfg.dds());
  const std::string cell = cfg.identity().cell_id();
  m.state_r = std::make_unique<dds::Reader<pp_msg_RobotState>>(
      *m.participant, service::qos(cfg.dds(), "state"), eo,
      [cell](const pp_msg_RobotState& s) { return std::strncmp(s.cell_id, cell.c_str(), sizeof(s.cell_id)) == 0; });
  if (cfg.use_sim_time()) {
    m.clock_r = std::make_unique<dds::Reader<pp_msg_SimClock>>(*m.participant, service::qos(cfg.dds(), "features"), eo);
  }
  const dds::QosSpec cq = service::qos(cfg.dds(), "chunks", cfg.chunk_deadline_ms(), cfg.chunk_lease_ms());
  m.chunk_w = std::make_unique<dds::Writer<pp_msg_ActionChunk>>(*m.participant, cq, eo);
  dds::QosSpec eq = service::qos(cfg.dds(), "commands");
  eq.depth = 64;  // as the simulated world's: a recorder sees every start and end
  m.episode_w = std::make_unique<dds::Writer<pp_msg_EpisodeEvent>>(*m.participant, eq, eo);
  m.status_w = std::make_unique<dds::Writer<pp_msg_ServiceStatus>>(*m.participant);
  const double timeout = input_timeout_ms(cfg);
  spdlog::info("teleop for cell {}: {} at {:.0f} Hz, chunks {} x {:.0f} ms, max {:.2f} m/s {:.2f} rad/s, dead zone {:.2f}, "
               "input timeout {}",
               cell, to_string(cfg.kind()), cfg.rate_hz(), cfg.horizon(), cfg.dt_ms(), cfg.max_linear_speed_m_s(),
               cfg.max_angular_speed_rad_s(), cfg.dead_zone(),
               timeout > 0 ? std::to_string(static_cast<int>(timeout)) + " ms" : std::string("off"));
  std::string dm;
  for (const auto& b : mo.buttons) {
    if (b.action == config::TeleopButton::DEADMAN) dm += (dm.empty() ? "" : " or ") + code_name(b.code);
  }
  spdlog::info("deadman: hold {} to move", dm);
}

TeleopService::~TeleopService() = default;

void TeleopService::stop() noexcept {
  impl_->stop = true;
  if (impl_->stop_fd >= 0) {
    const uint64_t one = 1;
    [[maybe_unused]] const ssize_t n = ::write(impl_->stop_fd, &one, sizeof one);
  }
}

int TeleopService::run() {
  Impl& m = *impl_;
  const int64_t period = static_cast<int64_t>(1e9 / m.cfg.rate_hz());
  const int64_t status_period = static_cast<int64_t>(m.cfg.status_period_s() * 1e9);
  int64_t next_tick = mono_ns() + period;
  int64_t next_status = mono_ns();
  std::vector<pollfd> fds;
  std::vector<size_t> which;
  while (!m.stop) {
    int64_t now = mono_ns();
    int64_t wake = std::min(next_tick, next_status);
    fds.clear();
    which.clear();
    fds.push_back({m.stop_fd, POLLIN, 0});
    for (size_t i = 0; i < m.sources.size(); ++i) {
      auto& s = m.sources[i];
      if (s.dev) {
        fds.push_back({s.dev->fd(), POLLIN, 0});
        which.push_back(i);
      } else if (!s.final_eof && m.cfg.reopen_period_ms() > 0) {
        wake = std::min(wake, s.next_reopen_ns);
      }
    }
    const int64_t wait = std::max<int64_t>(0, wake - now);
    const timespec ts{static_cast<time_t>(wait / kNsPerS), static_cast<long>(wait % kNsPerS)};
    const int n = ::ppoll(fds.data(), fds.size(), &ts, nullptr);
    if (n < 0 && errno != EINTR) throw Error(std::string("ppoll: ") + std::strerror(errno));
    now = mono_ns();
    if (m.stop) break;
    for (size_t k = 1; n > 0 && k < fds.size(); ++k) {
      if (fds[k].revents != 0) m.read_source(m.sources[which[k - 1]], now);
    }
    // Lost devices: try again.
    for (auto& s : m.sources) {
      if (s.dev || s.final_eof || m.cfg.reopen_period_ms() <= 0 || now < s.next_reopen_ns) continue;
      try {
        m.open_source(s, false);
        spdlog::debug("input device {} reopened", s.path);
      } catch (const Error& e) {
        s.next_reopen_ns = now + static_cast<int64_t>(m.cfg.reopen_period_ms() * 1e6);
        spdlog::debug("{}", e.what());
      }
    }
    m.take_dds(now);
    m.handle_actions();
    const bool tick = now >= next_tick;
    if (tick) next_tick = std::max(next_tick + period, now + period / 2);
    m.evaluate(now, tick);
    if (now >= next_status) {
      next_status = now + status_period;
      m.publish_status(now, status_period);
    }
  }
  // Stopping: hold where the target is; end a running episode.
  const int64_t now = mono_ns();
  if (m.teleop->engaged()) {
    TeleopInput none;
    none.deadman = false;
    const TeleopStep st = m.teleop->update(none, m.clock_now(), now, false);
    if (st.chunk) m.publish(*st.chunk);
    spdlog::info("stopping: hold chunk at {}", xyz(m.teleop->target()));
  }
  if (m.episodes.running()) {
    std::string why;
    if (auto ev = m.episodes.on_action(config::TeleopButton::EPISODE_FAILURE, m.clock_now(), why)) {
      ev->reason = "failure: teleop stopped";
      m.episode_event(*ev);
    }
  }
  spdlog::info("stopping: {} chunks ({} holds), {} engagements, {} episodes", m.chunks, m.hold_chunks, m.engagements,
               m.episodes_started);
  return m.exit_code;
}

}  // namespace pp::teleop
