#include "pp/sim_world/service.hpp"

#include <mujoco/mujoco.h>
#include <time.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstring>
#include <cstdio>
#include <opencv2/imgproc.hpp>
#include <opencv2/videoio.hpp>
#include <vector>

#include "pp/dds/endpoint.hpp"
#include "pp/dds/participant.hpp"
#include "pp/dds/waitset.hpp"
#include "pp/log/log.hpp"
#include "pp/msgs/sample.hpp"
#include "pp/msgs/sim_types.hpp"
#include "pp/msgs/types.hpp"
#include "pp/service/service.hpp"
#include "pp/sim_world/renderer.hpp"
#include "pp/sim_world/world.hpp"
#include "pp/util/error.hpp"
#include "pp/util/stats.hpp"
#include "pp/util/time.hpp"

namespace pp::sim_world {

const char* default_mjcf_dir() noexcept { return PP_SIM_MJCF_DIR; }

namespace {

constexpr int64_t kPeriodNs = 1'000'000;  // the robot's 1 kHz

struct View {
  std::string camera_id;
  std::vector<uint8_t> rgb;
};

enum class Wait { kOk, kStopped, kTimeout };

}  // namespace

struct WorldService::Impl {
  config::SimWorldConfig cfg;
  WorldOptions wopt;
  std::unique_ptr<World> world;
  std::unique_ptr<Renderer> renderer;
  std::vector<View> views;
  std::unique_ptr<dds::Participant> participant;
  std::unique_ptr<dds::Writer<pp_msg_SimRobotState>> state_w;
  std::unique_ptr<dds::Writer<pp_msg_CameraFrame>> frame_w;
  std::unique_ptr<dds::Writer<pp_msg_CameraInfo>> info_w;
  std::unique_ptr<dds::Writer<pp_msg_SimWorldState>> world_w;
  std::unique_ptr<dds::Writer<pp_msg_SimClock>> clock_w;
  std::unique_ptr<dds::Writer<pp_msg_EpisodeEvent>> episode_w;
  std::unique_ptr<dds::Writer<pp_msg_ServiceStatus>> status_w;
  std::unique_ptr<dds::Reader<pp_msg_SimJointCommand>> cmd_r;
  std::unique_ptr<dds::Reader<pp_msg_EpisodeCommand>> epcmd_r;
  std::unique_ptr<dds::GuardCondition> stop_guard;
  std::unique_ptr<dds::WaitSet> ws;
  std::atomic<bool> stop{false};
  service::StatusReport report;
  std::unique_ptr<cv::VideoWriter> video;
  FILE* traj = nullptr;
  uint64_t episode_cycle = 0;

  // the link
  ArmCommand cmd;
  bool cmd_recover = false;
  uint64_t cmd_cycle = 0;       // newest cycle the bridge answered
  uint64_t applied_cycle = 0;   // the command cycle physics last stepped with
  int64_t chunk_capture = 0;    // newest chunk the bridge decided on (its source capture)
  uint64_t cycle = 0;           // control cycles since start (the clock)
  int64_t epoch_ns = 0;
  uint64_t seq_state = 0, seq_frame = 0, seq_world = 0, seq_clock = 0, seq_episode = 0, seq_info = 0;
  // episodes
  uint64_t episode_id = 0, next_seed = 0, episodes_done = 0, successes = 0;
  int64_t episode_start_ns = 0, success_since_ns = -1;
  bool pending_reset = false, pending_stop = false, consumers_seen = false;
  uint64_t reset_seed = 0;
  std::string reset_task;
  // counters
  uint64_t resends = 0, link_timeouts = 0, chunk_timeouts = 0, late_commands = 0, observations = 0;
  uint64_t observation_resends = 0;
  RateMeter rate_cycles;
  LatencyWindow lat_render{256}, lat_step{4096};
  int64_t next_status = 0;
  std::string last_problem;

  explicit Impl(const config::SimWorldConfig& c)
      : cfg(c), report(c.identity().service_id(), "sim_world", c.identity().cell_id()) {}
  ~Impl() {
    if (traj != nullptr) std::fclose(traj);
  }

  int64_t sim_now() const {
    return cfg.time() == config::SimWorldConfig::REALTIME ? wall_ns() : epoch_ns + static_cast<int64_t>(cycle) * kPeriodNs;
  }
  bool simulated() const { return cfg.time() == config::SimWorldConfig::SIMULATED; }
  const std::string& cell() const { return cfg.identity().cell_id(); }
  const std::string& sid() const { return cfg.identity().service_id(); }

  void make_world(const std::string& task) {
    wopt.task = task;
    renderer.reset();
    world = std::make_unique<World>(wopt);
    if (cfg.cameras_size() > 0) {
      std::vector<CameraSpec> specs;
      for (const auto& c : cfg.cameras()) specs.push_back({c.name(), static_cast<int>(c.width()), static_cast<int>(c.height())});
      renderer = std::make_unique<Renderer>(*world, specs, cfg.shadows());
    }
  }

  void on_command(const pp_msg_SimJointCommand& c) {
    chunk_capture = std::max(chunk_capture, c.chunk_capture_ns);
    if (c.cycle < cmd_cycle) return;  // an old one, re-sent
    if (c.cycle > cycle + 1) {
      ++late_commands;  // answers a cycle not sent yet: ignore
      return;
    }
    cmd_cycle = c.cycle;
    for (size_t j = 0; j < kJoints; ++j) cmd.q[j] = c.q_rad[j];
    cmd.gripper_width_m = c.gripper_width_m;
    cmd_recover = cmd_recover || c.recover;
  }

  void on_episode_command(const pp_msg_EpisodeCommand& c) {
    if (cell() != c.cell_id) return;
    if (c.kind == pp_msg_EPISODE_COMMAND_STOP) {
      pending_stop = true;
      return;
    }
    pending_reset = true;
    reset_seed = c.seed;
    reset_task = c.task;
  }

  void problem(std::string p) {
    static log::RateLimiter limit(5 * kNsPerS);
    if (limit.admit(mono_ns())) spdlog::warn("{}", p);
    last_problem = std::move(p);
  }

  void publish_state(uint64_t flags) {
    const ArmState& s = world->state();
    pp_msg_SimRobotState st{};
    msgs::set_header(st.header, sid(), ++seq_state, sim_now());
    msgs::set_string(st.cell_id, cell());
    st.cycle = cycle + 1;  // cycles on the wire count from 1
    st.episode_id = episode_id;
    for (size_t j = 0; j < kJoints; ++j) {
      st.q_rad[j] = s.q[j];
      st.dq_rad_s[j] = s.dq[j];
      st.tau_J_Nm[j] = s.tau[j];
    }
    st.gripper_width_m = s.gripper_width_m;
    st.error_flags = s.error_flags | flags;
    state_w->write(st);
  }

  void maybe_status() {
    const int64_t t = mono_ns();
    if (t < next_status) return;
    const int64_t period = static_cast<int64_t>(cfg.status_period_s() * 1e9);
    next_status = t + period;
    report.rate("cycles", rate_cycles.take(t).hz);
    report.latency("render", lat_render);
    report.latency("physics_step", lat_step);
    report.counter("episodes", episodes_done);
    report.counter("successes", successes);
    report.counter("cycles", cycle);
    report.counter("observations", observations);
    report.counter("link_resends", resends);
    report.counter("link_timeouts", link_timeouts);
    report.counter("chunk_wait_timeouts", chunk_timeouts);
    report.counter("observation_resends", observation_resends);
    report.counter("commands_refused_non_finite", world->refused_commands());
    report.counter("limit_violations", world->limit_violations());
    report.counter("physics_blowups", world->blowups());
    report.counter("commands_missed", world->missed_commands());
    report.publish(*status_w, last_problem.empty() ? pp_msg_SERVICE_STATE_RUNNING : pp_msg_SERVICE_STATE_DEGRADED,
                   last_problem, period);
  }

  // Dispatches DDS until `done()` or the wall-clock timeout; `resend` runs
  // every resend_ns without progress.
  template <class Done, class Resend>
  Wait wait(Done done, int64_t timeout_ns, int64_t resend_ns, Resend resend) {
    const int64_t start = mono_ns();
    int64_t next_resend = start + resend_ns;
    while (!done()) {
      if (stop) return Wait::kStopped;
      const int64_t t = mono_ns();
      if (t - start >= timeout_ns) return Wait::kTimeout;
      if (t >= next_resend) {
        resend();
        next_resend = t + resend_ns;
      }
      ws->dispatch(std::max<int64_t>(1000, std::min(next_resend, start + timeout_ns) - t));
      maybe_status();
    }
    return Wait::kOk;
  }

  // One control cycle: the state goes out, the command of this cycle comes
  // back (simulated time) or the newest one is used (real time), physics
  // steps. Returns false when the bridge stayed silent (simulated time).
  bool cycle_once(uint64_t flags, const ArmCommand* hold = nullptr) {
    publish_state(flags);
    if (simulated()) {
      const uint64_t want = cycle + 1;
      const Wait w = wait([&] { return cmd_cycle >= want; }, static_cast<int64_t>(cfg.link_timeout_ms() * 1e6),
                          static_cast<int64_t>(cfg.link_resend_ms() * 1e6), [&] {
                            ++resends;
                            publish_state(flags);
                          });
      if (w == Wait::kStopped) return false;
      if (w == Wait::kTimeout) {
        ++link_timeouts;
        problem("no command from the franka-bridge for cycle " + std::to_string(want) + " within " +
                std::to_string(static_cast<int>(cfg.link_timeout_ms())) + " ms (is pp_franka_bridge running with "
                "backend SIM_WORLD on cell " + cell() + "?)");
        return false;
      }
    } else {
      ws->dispatch(0);
    }
    if (cmd_recover) {
      cmd_recover = false;
      if (world->state().error_flags != 0) world->recover();
    }
    const int64_t t0 = mono_ns();
    // Real time: a cycle without a new command is a lost packet.
    // A command whose cycle is not the one after the last applied follows
    // lost ones (its predecessor never arrived, or the bridge missed a state).
    const bool fresh = hold != nullptr || cmd_cycle > applied_cycle;
    const uint64_t skipped = hold == nullptr && fresh && applied_cycle != 0 ? cmd_cycle - applied_cycle - 1 : 0;
    applied_cycle = cmd_cycle;
    world->step(hold != nullptr ? *hold : cmd, fresh, skipped);
    lat_step.record(mono_ns() - t0);
    if (traj != nullptr && hold == nullptr) {
      const ArmState& s = world->state();
      std::fprintf(traj, "c %llu %llu", static_cast<unsigned long long>(episode_id),
                   static_cast<unsigned long long>(episode_cycle++));
      for (double q : s.q) std::fprintf(traj, " %.17g", q);
      std::fprintf(traj, " %.17g\n", s.gripper_width_m);
    }
    rate_cycles.tick(mono_ns());
    ++cycle;
    return true;
  }

  void publish_camera_info() {
    if (!renderer) return;
    for (size_t v = 0; v < renderer->views(); ++v) {
      pp_msg_CameraInfo ci{};
      msgs::set_header(ci.header, sid(), ++seq_info, sim_now());
      msgs::set_string(ci.camera_id, views[v].camera_id);
      ci.width = static_cast<uint32_t>(renderer->view(v).width);
      ci.height = static_cast<uint32_t>(renderer->view(v).height);
      const Intrinsics k = renderer->intrinsics(v);
      ci.fx = k.fx, ci.fy = k.fy, ci.cx = k.cx, ci.cy = k.cy;
      const auto T = renderer->pose(v);
      std::copy(T.begin(), T.end(), ci.T_base_camera);
      ci.on_hand = renderer->on_hand(v);
      info_w->write(ci);
    }
  }

  // The last rendering of view v as a CameraFrame captured at `now`.
  void publish_frame(size_t v, int64_t now) {
    pp_msg_CameraFrame f{};
    msgs::set_header(f.header, sid(), ++seq_frame, now);
    msgs::set_string(f.camera_id, views[v].camera_id);
    f.capture_ns = now;
    f.width = static_cast<uint32_t>(renderer->view(v).width);
    f.height = static_cast<uint32_t>(renderer->view(v).height);
    f.encoding = pp_msg_IMAGE_ENCODING_RAW_RGB8;
    msgs::borrow(f.data, views[v].rgb.data(), views[v].rgb.size());
    frame_w->write(f);
  }

  // One observation: frames of every view, the world state, the clock.
  // `repeat`: the same observation again (the views as last rendered, the
  // same stamp), for a consumer that missed it.
  void observe(const TaskState& ts, bool repeat = false) {
    if (!repeat) ++observations;
    if (traj != nullptr && !repeat) {
      std::fprintf(traj, "o %llu %llu", static_cast<unsigned long long>(episode_id),
                   static_cast<unsigned long long>(episode_cycle));
      for (const auto& o : ts.objects) {
        for (double v : o.p) std::fprintf(traj, " %.17g", v);
        for (double v : o.q) std::fprintf(traj, " %.17g", v);
      }
      std::fprintf(traj, " %d\n", ts.success ? 1 : 0);
    }
    const int64_t now = sim_now();
    if (renderer) {
      for (size_t v = 0; v < renderer->views(); ++v) {
        if (!repeat) {
          const int64_t t0 = mono_ns();
          renderer->render(v, views[v].rgb.data());
          lat_render.record(mono_ns() - t0);
        }
        publish_frame(v, now);
      }
      if (video && !repeat) {
        const auto& s = renderer->view(0);
        cv::Mat rgb(s.height, s.width, CV_8UC3, views[0].rgb.data()), bgr;
        cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
        video->write(bgr);
      }
    }
    pp_msg_SimWorldState w{};
    msgs::set_header(w.header, sid(), ++seq_world, now);
    msgs::set_string(w.cell_id, cell());
    msgs::set_string(w.task, world->task());
    w.episode_id = episode_id;
    w.seed = world->seed();
    w.cycle = cycle;
    const Vec3 tcp = world->tcp_position();
    std::copy(tcp.begin(), tcp.end(), w.tcp_position_m);
    w.gripper_width_m = world->state().gripper_width_m;
    std::vector<pp_msg_ObjectPose> objs(ts.objects.size()), tgts(ts.targets.size());
    auto fill = [](pp_msg_ObjectPose& o, const Pose3& p) {
      msgs::set_string(o.name, p.name);
      std::copy(p.p.begin(), p.p.end(), o.position_m);
      std::copy(p.q.begin(), p.q.end(), o.quaternion_wxyz);
    };
    for (size_t i = 0; i < objs.size(); ++i) fill(objs[i], ts.objects[i]);
    for (size_t i = 0; i < tgts.size(); ++i) fill(tgts[i], ts.targets[i]);
    msgs::borrow(w.objects, objs.data(), objs.size());
    msgs::borrow(w.targets, tgts.data(), tgts.size());
    w.success = ts.success;
    world_w->write(w);
    pp_msg_SimClock c{};
    msgs::set_header(c.header, sid(), ++seq_clock, now);
    msgs::set_string(c.world_id, sid());
    c.now_ns = now;
    c.realtime = !simulated();
    clock_w->write(c);
  }

  void episode_event(pp_msg_EpisodeEventKind kind, bool success, const std::string& reason) {
    pp_msg_EpisodeEvent e{};
    msgs::set_header(e.header, sid(), ++seq_episode, sim_now());
    msgs::set_string(e.cell_id, cell());
    msgs::set_string(e.task, world->task());
    e.episode_id = episode_id;
    e.seed = world->seed();
    e.kind = kind;
    e.success = success;
    e.start_ns = episode_start_ns;
    e.end_ns = kind == pp_msg_EPISODE_EVENT_END ? sim_now() : 0;
    msgs::set_string(e.reason, reason.substr(0, 255));
    episode_w->write(e);
  }

  // Simulated time: an observation nobody receives would never be answered.
  // Before the first one, wait (the world is idle meanwhile) until a
  // consumer of observations is matched, a reader of the camera frames (the
  // camera-encoder) or of the world state (a privileged producer), then give
  // its side 200 ms to match back.
  bool consumers_ready() {
    if (consumers_seen) return true;
    int64_t next_note = mono_ns() + 5 * kNsPerS;
    while ((frame_w->matched_readers() == 0 && world_w->matched_readers() == 0) ||
           frame_w->matched_readers() < cfg.min_frame_readers()) {
      if (stop) return false;
      ws->dispatch(50 * kNsPerMs);
      maybe_status();
      if (mono_ns() > next_note) {
        spdlog::info("waiting for a reader of pp/camera_frame or pp/sim/world_state (and {} of pp/camera_frame) before the first observation",
                     cfg.min_frame_readers());
        next_note = mono_ns() + 30 * kNsPerS;
      }
    }
    const int64_t until = mono_ns() + 200 * kNsPerMs;
    while (mono_ns() < until && !stop) ws->dispatch(until - mono_ns());
    consumers_seen = true;
    return !stop;
  }

  // Runs one episode to its end; returns false when the service must stop.
  // Longer than 80 lines: one episode's lifecycle (reset, events, stepping
  // with the clock, success or timeout, the end event) in order.
  bool run_episode(uint64_t seed) {
    ++episode_id;
    world->reset(seed);
    // The arm was moved: it reports "resetting" while the bridge follows it.
    // Its commands are ignored meanwhile: the arm holds the reset pose.
    ArmCommand hold;
    hold.q = world->state().q;
    hold.gripper_width_m = world->state().gripper_width_m;
    // A bridge that is not (yet) there is waited for.
    for (uint32_t i = 0; i < cfg.reset_cycles();) {
      if (cycle_once(kErrorReset, &hold)) ++i;
      else if (stop) return false;
    }
    world->recover();
    // One clean cycle: the bridge sees the arm ready and holds.
    while (!cycle_once(0)) {
      if (stop) return false;
    }
    episode_start_ns = sim_now();
    episode_cycle = 0;
    success_since_ns = -1;
    spdlog::info("episode {}: task {} seed {}", episode_id, world->task(), seed);
    episode_event(pp_msg_EPISODE_EVENT_START, false, "start");
    publish_camera_info();
    const uint64_t obs_every =
        std::max<uint64_t>(1, static_cast<uint64_t>(std::llround(1e9 / cfg.observation_rate_hz() / kPeriodNs)));
    const double limit_s = cfg.max_episode_s() > 0 ? cfg.max_episode_s() : world->episode_limit_s();
    const int64_t hold_ns = static_cast<int64_t>(cfg.success_hold_s() * 1e9);
    timespec next;
    clock_gettime(CLOCK_MONOTONIC, &next);
    std::string reason;
    bool success = false;
    for (uint64_t k = 0;; ++k) {
      if (stop) return false;
      if (pending_reset || pending_stop) {
        reason = "ended by an EpisodeCommand";
        break;
      }
      if (k % obs_every == 0) {
        const TaskState ts = world->task_state();
        const int64_t now = sim_now();
        if (ts.success && success_since_ns < 0) success_since_ns = now;
        if (!ts.success) success_since_ns = -1;
        if (success_since_ns >= 0 && now - success_since_ns >= hold_ns) {
          success = true;
          reason = "success";
          break;
        }
        if (static_cast<double>(now - episode_start_ns) * 1e-9 >= limit_s) {
          reason = "timeout after " + std::to_string(static_cast<int>(limit_s)) + " s";
          break;
        }
        if (!world->fault().empty()) {
          reason = "robot stopped: " + world->fault();
          break;
        }
        if (simulated() && cfg.wait_for_chunks() && !consumers_ready()) return false;
        observe(ts);
        if (simulated() && cfg.wait_for_chunks()) {
          // The observation again (same stamp) while nothing answers it.
          const bool resend = cfg.observation_resend_ms() > 0;
          const Wait w = wait([&] { return chunk_capture >= now; }, static_cast<int64_t>(cfg.chunk_wait_timeout_ms() * 1e6),
                              static_cast<int64_t>((resend ? cfg.observation_resend_ms() : cfg.chunk_wait_timeout_ms()) * 1e6),
                              [&] {
                                if (!resend) return;
                                ++observation_resends;
                                spdlog::info("no chunk computed from the observation at cycle {} yet: publishing it again", cycle);
                                observe(ts, true);
                              });
          if (w == Wait::kStopped) return false;
          if (w == Wait::kTimeout) {
            ++chunk_timeouts;
            reason = "no chunk computed from the observation at cycle " + std::to_string(cycle) + " reached the bridge within " +
                     std::to_string(static_cast<int>(cfg.chunk_wait_timeout_ms())) + " ms";
            problem(reason);
            break;
          }
        }
      }
      if (!simulated()) {
        next.tv_nsec += kPeriodNs;
        while (next.tv_nsec >= 1'000'000'000L) next.tv_nsec -= 1'000'000'000L, ++next.tv_sec;
        clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &next, nullptr);
      }
      if (!cycle_once(0)) {
        reason = "the franka-bridge stopped answering";
        if (stop) return false;
        break;
      }
      maybe_status();
    }
    ++episodes_done;
    if (success) ++successes;
    spdlog::info("episode {} ({} seed {}): {} after {:.2f} s", episode_id, world->task(), world->seed(),
                 success ? "SUCCESS" : "failure: " + reason, static_cast<double>(sim_now() - episode_start_ns) * 1e-9);
    episode_event(pp_msg_EPISODE_EVENT_END, success, reason);
    if (traj != nullptr) {
      std::fprintf(traj, "e %llu %d %s\n", static_cast<unsigned long long>(episode_id), success ? 1 : 0, reason.c_str());
      std::fflush(traj);
    }
    return true;
  }
};

WorldService::WorldService(const config::SimWorldConfig& cfg) : impl_(std::make_unique<Impl>(cfg)) {
  Impl& m = *impl_;
  m.wopt.mjcf_dir = cfg.mjcf_dir().empty() ? default_mjcf_dir() : cfg.mjcf_dir();
  m.wopt.period_ns = kPeriodNs;
  for (size_t j = 0; j < kJoints; ++j) m.wopt.stiffness[j] = kDefaultStiffness[j] * cfg.stiffness_scale();
  m.make_world(cfg.task());
  for (const auto& c : cfg.cameras()) {
    View v;
    v.camera_id = c.camera_id().empty() ? cfg.identity().cell_id() + "/" + c.name() : c.camera_id();
    if (v.camera_id.size() > pp_msg_MAX_ID_LEN) throw ConfigError("cameras.camera_id: '" + v.camera_id + "' is longer than 63");
    v.rgb.resize(size_t{c.width()} * c.height() * 3);
    m.views.push_back(std::move(v));
  }
  m.next_seed = cfg.first_seed();
  m.participant = std::make_unique<dds::Participant>(service::participant_options(cfg.identity(), cfg.dds()));
  const dds::EndpointOptions eo = service::endpoint_options(cfg.dds());
  m.state_w = std::make_unique<dds::Writer<pp_msg_SimRobotState>>(*m.participant, service::qos(cfg.dds(), "state"), eo);
  m.frame_w = std::make_unique<dds::Writer<pp_msg_CameraFrame>>(*m.participant, service::qos(cfg.dds(), "frames"), eo);
  m.info_w = std::make_unique<dds::Writer<pp_msg_CameraInfo>>(*m.participant, service::qos(cfg.dds(), "status"), eo);
  m.world_w = std::make_unique<dds::Writer<pp_msg_SimWorldState>>(*m.participant, service::qos(cfg.dds(), "features"), eo);
  m.clock_w = std::make_unique<dds::Writer<pp_msg_SimClock>>(*m.participant, service::qos(cfg.dds(), "features"), eo);
  dds::QosSpec eq = service::qos(cfg.dds(), "commands");
  eq.depth = 64;  // a recorder or evaluator sees every start and end
  m.episode_w = std::make_unique<dds::Writer<pp_msg_EpisodeEvent>>(*m.participant, eq, eo);
  m.status_w = std::make_unique<dds::Writer<pp_msg_ServiceStatus>>(*m.participant);
  const std::string cell = cfg.identity().cell_id();
  m.cmd_r = std::make_unique<dds::Reader<pp_msg_SimJointCommand>>(
      *m.participant, service::qos(cfg.dds(), "state"), eo,
      [cell](const pp_msg_SimJointCommand& c) { return std::strncmp(c.cell_id, cell.c_str(), sizeof(c.cell_id)) == 0; });
  m.epcmd_r = std::make_unique<dds::Reader<pp_msg_EpisodeCommand>>(*m.participant, service::qos(cfg.dds(), "commands"), eo);
  m.stop_guard = std::make_unique<dds::GuardCondition>(*m.participant);
  m.ws = std::make_unique<dds::WaitSet>(*m.participant);
  m.ws->on_data(*m.cmd_r, [&m] {
    m.cmd_r->take_each([&m](const pp_msg_SimJointCommand& c, const dds_sample_info_t&) { m.on_command(c); });
  });
  m.ws->on_data(*m.epcmd_r, [&m] {
    m.epcmd_r->take_each([&m](const pp_msg_EpisodeCommand& c, const dds_sample_info_t&) { m.on_episode_command(c); });
  });
  m.ws->on_guard(*m.stop_guard, [&m] { m.stop_guard->reset(); });
  if (!cfg.video_path().empty()) {
    if (cfg.cameras_size() == 0) throw ConfigError("video_path: needs at least one camera");
    const auto& c = cfg.cameras(0);
    m.video = std::make_unique<cv::VideoWriter>(cfg.video_path(), cv::VideoWriter::fourcc('m', 'p', '4', 'v'),
                                                cfg.observation_rate_hz(), cv::Size(static_cast<int>(c.width()),
                                                                                     static_cast<int>(c.height())));
    if (!m.video->isOpened()) throw ConfigError("video_path: OpenCV cannot write " + cfg.video_path());
  }
  if (!cfg.trajectory_log().empty()) {
    m.traj = std::fopen(cfg.trajectory_log().c_str(), "w");
    if (m.traj == nullptr) throw ConfigError("trajectory_log: cannot write " + cfg.trajectory_log());
  }
  m.epoch_ns = wall_ns();
  m.cmd.q = m.world->state().q;
  m.cmd.gripper_width_m = m.world->state().gripper_width_m;
  spdlog::info("sim world: task {}, {} time, {} camera(s), observations at {:.1f} Hz, MJCF {}", cfg.task(),
               config::SimWorldConfig::TimeMode_Name(cfg.time()), cfg.cameras_size(), cfg.observation_rate_hz(),
               m.wopt.mjcf_dir);
}

WorldService::~WorldService() = default;

void WorldService::stop() noexcept {
  impl_->stop = true;
  if (impl_->stop_guard) impl_->stop_guard->trigger();
}

int WorldService::run() {
  Impl& m = *impl_;
  bool idle = false;
  while (!m.stop) {
    if (m.cfg.episodes() > 0 && m.episodes_done >= m.cfg.episodes()) break;
    if (m.pending_stop) {
      m.pending_stop = false;
      idle = true;
    }
    if (m.pending_reset) {
      m.pending_reset = false;
      idle = false;
      if (!m.reset_task.empty() && m.reset_task != m.world->task()) {
        try {
          m.make_world(m.reset_task);
        } catch (const Error& e) {
          m.problem(std::string("EpisodeCommand refused: ") + e.what());
          idle = true;
          continue;
        }
      }
      m.next_seed = m.reset_seed;
    }
    if (idle) {
      m.ws->dispatch(100 * kNsPerMs);
      m.maybe_status();
      continue;
    }
    if (!m.run_episode(m.next_seed++)) break;
  }
  m.maybe_status();
  if (m.video) m.video->release();
  if (m.traj != nullptr) std::fclose(m.traj);
  m.traj = nullptr;
  spdlog::info("stopping: {} episodes, {} successes, {} cycles, {} limit violations, {} blow-ups", m.episodes_done,
               m.successes, m.cycle, m.world->limit_violations(), m.world->blowups());
  return 0;
}

}  // namespace pp::sim_world
