#include "pp/franka_bridge/service.hpp"

#include <pthread.h>
#include <sched.h>
#include <sys/mman.h>

#include <algorithm>

#include <atomic>
#include <cerrno>
#include <cmath>
#include <cstring>
#include <thread>

#include "pp/dds/waitset.hpp"
#include "pp/franka_bridge/chunk_gate.hpp"
#include "pp/franka_bridge/controller.hpp"
#include "pp/franka_bridge/estop_latch.hpp"
#include "pp/franka_bridge/kinematics.hpp"
#include "pp/franka_bridge/sim_franka.hpp"
#include "pp/franka_bridge/sim_world_backend.hpp"
#include "pp/log/log.hpp"
#include "pp/msgs/sample.hpp"
#include "pp/msgs/types.hpp"
#include "pp/service/service.hpp"
#include "pp/util/error.hpp"
#include "pp/util/time.hpp"

#ifdef PP_HAVE_LIBFRANKA
#include "pp/franka_bridge/libfranka_backend.hpp"
#endif

namespace pp::franka_bridge {

namespace {

// History of the chunk reader: far more than arrive between two takes at
// any sane rate (the policy publishes at 10-30 Hz).
constexpr int32_t kChunkReaderSamples = 32;
constexpr int32_t kChunkReaderInstances = 8;

pp_msg_ControlMode wire_mode(BridgeMode m) {
  switch (m) {
    case BridgeMode::kIdle: return pp_msg_CONTROL_MODE_IDLE;
    case BridgeMode::kHold: return pp_msg_CONTROL_MODE_HOLD;
    case BridgeMode::kTrajectory: return pp_msg_CONTROL_MODE_TRAJECTORY;
    case BridgeMode::kDecelerating: return pp_msg_CONTROL_MODE_DECELERATING;
    case BridgeMode::kEmergencyStop: return pp_msg_CONTROL_MODE_EMERGENCY_STOP;
    case BridgeMode::kFault: return pp_msg_CONTROL_MODE_FAULT;
  }
  return pp_msg_CONTROL_MODE_IDLE;
}

// SCHED_FIFO (and CPU pinning) for the calling thread; empty or why not.
std::string make_realtime(const config::RealTime& rt) {
  std::string problems;
  if (rt.sched_fifo()) {
    sched_param p{};
    p.sched_priority = static_cast<int>(rt.priority());
    if (const int e = pthread_setschedparam(pthread_self(), SCHED_FIFO, &p); e != 0) {
      problems += "SCHED_FIFO priority " + std::to_string(rt.priority()) + " denied (" + std::strerror(e) +
                  "; needs CAP_SYS_NICE or an rtprio limit, see docs/SAFETY.md)";
    }
  }
  if (rt.cpu() >= 0) {
    cpu_set_t set;
    CPU_ZERO(&set);
    CPU_SET(rt.cpu(), &set);
    if (const int e = pthread_setaffinity_np(pthread_self(), sizeof(set), &set); e != 0) {
      problems += std::string(problems.empty() ? "" : "; ") + "pinning to CPU " + std::to_string(rt.cpu()) +
                  " failed (" + std::strerror(e) + ")";
    }
  }
  return problems;
}


}  // namespace

struct BridgeService::Impl {
  config::FrankaBridgeConfig cfg;
  // The participant outlives the backend (SIM_WORLD's endpoints are its).
  std::unique_ptr<dds::Participant> participant;
  std::unique_ptr<RobotBackend> backend;
  std::unique_ptr<Controller> controller;
  std::unique_ptr<ChunkGate> gate;
  std::unique_ptr<dds::Reader<pp_msg_ActionChunk>> chunk_reader;
  std::unique_ptr<dds::Reader<pp_msg_EmergencyStop>> estop_reader;
  std::unique_ptr<dds::Writer<pp_msg_RobotState>> state_writer;
  std::unique_ptr<dds::Writer<pp_msg_ServiceStatus>> status_writer;
  std::unique_ptr<dds::GuardCondition> stop_guard;
  std::atomic<bool> stop{false};
  std::atomic<bool> control_failed{false};
  std::string control_error;
  service::StatusReport report;
  uint64_t state_seq = 0, deadline_events = 0, liveliness_events = 0, recoveries = 0;
  uint64_t last_deadline_total = 0;
  // Chunk outcomes decided here (the gate counts its own; the reader counts
  // other cells, malformed and oversized samples): with them every chunk
  // DDS delivers is counted exactly once.
  uint64_t chunks_accepted = 0, chunks_rejected_estop = 0, chunks_rejected_handoff = 0;
  // The writer whose chunks are executing (publication handle), 0: none.
  dds_instance_handle_t producer = 0;
  bool estop_engaged = false;
  std::unique_ptr<EstopLatch> estop;
  std::string last_problem, rt_report;
  Plan plan;  // reused: the gate fills it, submit() copies it
  RateMeter rate_chunks;
  LatencyWindow lat_chunk_age{1024};

  explicit Impl(const config::FrankaBridgeConfig& c)
      : cfg(c), report(c.identity().service_id(), "franka_bridge", c.identity().cell_id()) {}

  void problem(std::string p) {
    static log::RateLimiter limit(5 * kNsPerS);
    if (limit.admit(mono_ns())) spdlog::warn("{}", p);
    last_problem = std::move(p);
  }

  // One EmergencyStop sample of this cell, through the latch (who may release).
  void on_estop(const pp_msg_EmergencyStop& e) {
    const std::string src = e.header.source_id;
    const auto outcome = estop->apply(src, e.engaged);
    using O = EstopLatch::Outcome;
    switch (outcome) {
      case O::kEngaged: spdlog::warn("emergency stop ENGAGED by '{}': {}", src, e.reason); break;
      case O::kHoldAdded: spdlog::warn("emergency stop also engaged by '{}': {}", src, e.reason); break;
      case O::kReleased: spdlog::warn("emergency stop released by '{}': {}", src, e.reason); break;
      case O::kStillHeld:
        spdlog::warn("emergency stop: '{}' released its hold; still held by {}", src, holders_text());
        break;
      case O::kRefused:
        problem("emergency stop release from '" + src + "' refused: held by " + holders_text() +
                " (only a holder, or an override operator in estop_override_source_ids, may release)");
        break;
      case O::kOverridden: {
        std::string lifted;
        for (const auto& h : estop->overridden()) lifted += (lifted.empty() ? "'" : ", '") + h + "'";
        spdlog::warn("emergency stop OVERRIDDEN by operator '{}' (lifted the holds of {}): {}", src, lifted, e.reason);
        break;
      }
      case O::kNotEngaged: break;
    }
    if (estop->engaged() != estop_engaged) {
      estop_engaged = estop->engaged();
      controller->set_estop(estop_engaged);
      // Releasing the stop is the operator's action that lets another
      // producer take over (producer_takeover: OPERATOR): a release by one
      // of operator_source_ids (any source when none are configured).
      const auto& ops = cfg.operator_source_ids();
      if (!estop_engaged && (ops.empty() || std::find(ops.begin(), ops.end(), src) != ops.end())) {
        gate->unlock_producer();
        spdlog::warn("producer lock released by '{}': the next producer may take over", src);
      }
    }
  }
  std::string holders_text() const {
    std::string t;
    for (const auto& h : estop->holders()) t += (t.empty() ? "'" : ", '") + h + "'";
    return t;
  }

  // Chunks of other cells never get here: the reader's content filter drops
  // them inside DDS (counted as chunks_rejected_other_cell).
  void on_chunk(const pp_msg_ActionChunk& c, const dds_sample_info_t& info) {
    // Whatever the outcome, the backend hears of it after it is final (a
    // simulated cell in simulated time waits for the decision).
    struct Decided {
      RobotBackend& b;
      int64_t capture;
      ~Decided() { b.on_chunk_decided(capture); }
    } decided{*backend, c.source_capture_ns};
    const int64_t now = backend->clock_ns();
    rate_chunks.tick(mono_ns());
    if (estop_engaged) {
      ++chunks_rejected_estop;
      problem("chunk " + std::to_string(c.header.seq) + " rejected: emergency stop engaged");
      return;
    }
    std::string why;
    const Rejection r = gate->admit(c, controller->snapshot(), now, plan, why);
    if (r != Rejection::kNone) {
      problem(std::string("rejected chunk ") + std::to_string(c.header.seq) + " (" + to_string(r) + "): " + why);
      return;
    }
    if (!controller->submit(plan)) {
      ++chunks_rejected_handoff;
      problem("chunk " + std::to_string(c.header.seq) + " rejected: the control thread's queue is full");
      return;
    }
    ++chunks_accepted;
    producer = info.publication_handle;
    lat_chunk_age.record(now - c.source_capture_ns);  // accepted: a bounded age
  }

  // Liveliness is per writer: only the loss of the writer whose chunks are
  // executing holds this cell (another cell's producer may come and go).
  // Changes can coalesce between two reads, so "no writer alive at all"
  // also counts when a producer was active.
  void on_liveliness(const dds::ReaderEvents& ev) {
    const bool lost = ev.not_alive_change > 0 || ev.alive_change < 0;
    if (!lost || producer == 0) return;
    if (ev.liveliness_last_writer != producer && ev.alive_writers > 0) return;
    producer = 0;
    ++liveliness_events;
    controller->request_hold(kHoldLiveliness);
    gate->reset();  // a restarted policy starts its sequence over
    problem("chunk producer lost liveliness: holding");
  }

  void publish_state() {
    const Snapshot s = controller->snapshot();
    pp_msg_RobotState st{};
    msgs::set_header(st.header, cfg.identity().service_id(), ++state_seq, s.t_ns != 0 ? s.t_ns : wall_ns());
    msgs::set_string(st.cell_id, cfg.identity().cell_id());
    for (size_t j = 0; j < kJoints; ++j) {
      st.q_rad[j] = s.q[j];
      st.dq_rad_s[j] = s.dq[j];
      st.q_cmd_rad[j] = s.q_cmd[j];
      st.tau_J_Nm[j] = s.tau[j];
    }
    const Pose p = forward_kinematics(s.q);
    for (size_t k = 0; k < 16; ++k) st.O_T_EE[k] = p[k];
    st.gripper_width_m = s.gripper_width_m;
    st.control_mode = wire_mode(s.mode);
    st.error_flags = s.error_flags;
    st.active_chunk_seq = s.active_seq;
    st.control_cycle = s.cycle;
    state_writer->write(st);
  }

  void publish_status(int64_t window_ns) {
    auto& r = report;
    const auto& k = controller->counters();
    const Snapshot s = controller->snapshot();
    r.rate("chunks_in", rate_chunks.take(mono_ns()).hz);
    r.latency("chunk_age_at_arrival", lat_chunk_age);
    // Outcomes: every chunk delivered by DDS is counted under exactly one.
    r.counter("chunks_accepted", chunks_accepted);
    for (int i = 1; i < static_cast<int>(Rejection::kCount); ++i) {
      r.counter(std::string("chunks_rejected_") + to_string(static_cast<Rejection>(i)), gate->rejected(static_cast<Rejection>(i)));
    }
    r.counter("chunks_rejected_invalid_on_wire", chunk_reader->counters().invalid + chunk_reader->counters().too_large);
    r.counter("chunks_rejected_other_cell", chunk_reader->counters().filtered);
    r.counter("chunks_rejected_estop", chunks_rejected_estop);
    r.counter("chunks_rejected_handoff_full", chunks_rejected_handoff);
    // DDS-level events on the chunk reader, not outcomes: samples DDS
    // reported lost, and samples refused at the resource limits (the
    // instance limit refuses disposes of foreign keys; see the reader).
    {
      const auto [lost, over] = chunk_reader->samples_lost_rejected();
      r.counter("chunk_samples_lost", lost);
      r.counter("chunk_samples_over_limits", over);
    }
    r.counter("cycles", k.cycles);
    r.counter("plans_started", k.plans_started);
    r.counter("trajectory_ends", k.trajectory_ends);
    r.counter("hold_requests", k.hold_requests);
    r.counter("deadline_missed", deadline_events);
    r.counter("liveliness_lost", liveliness_events);
    r.counter("emergency_stops", k.estops);
    r.counter("estop_releases_refused", estop->releases_refused());
    r.counter("estop_overrides", estop->overrides());
    r.counter("safety_violations", k.safety_violations);
    r.counter("workspace_stops", k.workspace_stops);
    r.counter("tcp_limit_stops", k.tcp_limit_stops);
    r.counter("robot_faults", k.faults);
    r.counter("recoveries", recoveries);
    r.counter("handoff_full", k.queue_full);
    std::string msg = last_problem;
    last_problem.clear();
    pp_msg_ServiceState state = pp_msg_SERVICE_STATE_RUNNING;
    if (s.mode == BridgeMode::kFault) {
      state = pp_msg_SERVICE_STATE_FAULT;
    } else if (s.mode != BridgeMode::kTrajectory) {
      state = pp_msg_SERVICE_STATE_HOLDING;
      if (msg.empty()) msg = std::string("robot ") + to_string(s.mode) + (estop_engaged ? " (emergency stop engaged)" : "");
    } else if (!msg.empty()) {
      state = pp_msg_SERVICE_STATE_DEGRADED;
    }
    if (!rt_report.empty() && msg.empty()) msg = rt_report;
    r.publish(*status_writer, state, msg, window_ns);
  }
};

// Longer than 80 lines: start-up in its order (real-time resources, the
// backend, DDS endpoints with their filters and listeners, the watchdog),
// each failing loudly with what to fix.
BridgeService::BridgeService(const config::FrankaBridgeConfig& cfg) : impl_(std::make_unique<Impl>(cfg)) {
  Impl& m = *impl_;
  const auto& rt = cfg.realtime();
  // Real-time resources first: a denied request is loud, and fatal when required.
  if (rt.lock_memory() && mlockall(MCL_CURRENT | MCL_FUTURE) != 0) {
    const std::string e = std::string("mlockall denied (") + std::strerror(errno) +
                          "; raise the memlock limit, see docs/SAFETY.md)";
    if (rt.required()) throw ConfigError("realtime.lock_memory: " + e);
    spdlog::warn("REAL-TIME DEGRADED: {}", e);
    m.rt_report = e;
  }
  if (rt.sched_fifo() || rt.cpu() >= 0) {
    std::string probe;
    std::thread([&] { probe = make_realtime(rt); }).join();
    if (!probe.empty()) {
      if (rt.required()) throw ConfigError("realtime: " + probe);
      spdlog::warn("REAL-TIME DEGRADED: {}", probe);
      m.rt_report = probe;
    }
  }
  const int64_t period = static_cast<int64_t>(std::llround(1e9 / cfg.control_rate_hz()));
  m.participant = std::make_unique<dds::Participant>(service::participant_options(cfg.identity(), cfg.dds()));
  const dds::EndpointOptions eo = service::endpoint_options(cfg.dds());
  if (cfg.backend() == config::FrankaBridgeConfig::SIM) {
    SimOptions so;
    so.period_ns = period;
    so.realtime = true;
    m.backend = std::make_unique<SimFranka>(so);
  } else if (cfg.backend() == config::FrankaBridgeConfig::SIM_WORLD) {
    m.backend = std::make_unique<SimWorldBackend>(*m.participant, cfg.identity().cell_id(), cfg.identity().service_id(),
                                                  eo, period, cfg.sim_world_wait_ms());
  } else {
#ifdef PP_HAVE_LIBFRANKA
    if (cfg.robot_ip().empty()) throw ConfigError("robot_ip: required with backend LIBFRANKA");
    m.backend = make_libfranka_backend(cfg.robot_ip());
#else
    throw ConfigError(
        "backend: LIBFRANKA, but this build has no libfranka (install libfranka and configure with "
        "-DPP_LIBFRANKA=ON); use backend: SIM");
#endif
  }
  ControllerConfig cc;
  cc.mode = cfg.mode() == config::FrankaBridgeConfig::TEMPORAL_ENSEMBLE ? ExecMode::kTemporalEnsemble
            : cfg.mode() == config::FrankaBridgeConfig::AVERAGE          ? ExecMode::kAverage
                                                                        : ExecMode::kRecedingHorizon;
  cc.receding_steps = static_cast<int>(cfg.receding_steps());
  cc.ensemble_decay = cfg.ensemble_decay();
  cc.margin_ns = static_cast<int64_t>(cfg.execution_margin_ms() * 1e6);
  cc.period_ns = period;
  const auto& w = cfg.workspace();
  if (w.x_min_m() >= w.x_max_m() || w.y_min_m() >= w.y_max_m() || w.z_min_m() >= w.z_max_m()) {
    throw ConfigError("workspace: every min must be below its max");
  }
  cc.workspace.min = {w.x_min_m(), w.y_min_m(), w.z_min_m()};
  cc.workspace.max = {w.x_max_m(), w.y_max_m(), w.z_max_m()};
  m.controller = std::make_unique<Controller>(cc, m.backend->read());
  GateConfig gc;
  gc.expected_policy_id = cfg.expected_policy_id();
  gc.allowed_sources.assign(cfg.producer_source_ids().begin(), cfg.producer_source_ids().end());
  gc.takeover_needs_operator = cfg.producer_takeover() == config::FrankaBridgeConfig::OPERATOR;
  gc.max_age_ns = static_cast<int64_t>(cfg.max_chunk_age_ms() * 1e6);
  gc.margin_ns = cc.margin_ns;
  gc.workspace = cc.workspace;
  m.gate = std::make_unique<ChunkGate>(gc);
  m.estop = std::make_unique<EstopLatch>(
      std::vector<std::string>(m.cfg.estop_override_source_ids().begin(), m.cfg.estop_override_source_ids().end()));

  // The watchdog's deadline and lease on the chunk stream (a dds.qos
  // override for "chunks" wins).
  dds::QosSpec cq = service::qos(cfg.dds(), "chunks", cfg.chunk_deadline_ms(), cfg.chunk_lease_ms());
  // Per-cell isolation and bounded memory: a content filter keeps other
  // cells' chunks out of the reader (no instance, no deadline, no history of
  // theirs), and resource limits bound what the reader may hold whatever
  // remote writers send. Cyclone filters data samples only: a dispose of a
  // foreign key (no data) still creates an instance, hence the instance
  // limit (a few: this cell's instance, and room for such keys until they
  // are taken and dropped).
  // Best-effort: a reliable reader at a resource limit rejects a sample,
  // and Cyclone then holds back everything after it from that writer (and
  // the delivery queue it shares) until it is delivered, so one writer of
  // foreign disposes stalled every chunk and the emergency stop in tests.
  // A late retransmission of a chunk is useless anyway (chunks are
  // stamped; the next one supersedes it); a lost one is covered by the
  // receding horizon and, if chunks stop, the deadline. Keep-last: at most
  // kChunkReaderSamples between two takes.
  cq.reliability = dds::Reliability::kBestEffort;
  cq.depth = kChunkReaderSamples;
  cq.max_instances = kChunkReaderInstances;
  cq.max_samples_per_instance = kChunkReaderSamples;
  const std::string cell = cfg.identity().cell_id();
  m.chunk_reader = std::make_unique<dds::Reader<pp_msg_ActionChunk>>(
      *m.participant, cq, eo, [cell](const pp_msg_ActionChunk& c) {
        return std::strncmp(c.cell_id, cell.c_str(), sizeof(c.cell_id)) == 0;
      });
  // EmergencyStop is keyed by cell only: with the profile's keep-last 1 a
  // holder's engage could be replaced by another source's release before it
  // is taken (and a restart would see one writer's sample of several). A
  // deep history keeps every source's samples in order for EstopLatch.
  dds::QosSpec estop_qos = service::qos(cfg.dds(), "commands");
  estop_qos.depth = std::max<int32_t>(estop_qos.depth, 256);
  m.estop_reader = std::make_unique<dds::Reader<pp_msg_EmergencyStop>>(*m.participant, estop_qos, eo);
  m.state_writer = std::make_unique<dds::Writer<pp_msg_RobotState>>(*m.participant, service::qos(cfg.dds(), "state"), eo);
  m.status_writer = std::make_unique<dds::Writer<pp_msg_ServiceStatus>>(*m.participant);
  m.stop_guard = std::make_unique<dds::GuardCondition>(*m.participant);
  spdlog::info("{} at {:.0f} Hz, {} mode, chunk deadline {:.0f} ms, lease {:.0f} ms", m.backend->name(),
               cfg.control_rate_hz(), config::FrankaBridgeConfig::ExecutionMode_Name(cfg.mode()),
               static_cast<double>(cq.deadline_ns) / 1e6, static_cast<double>(cq.lease_ns) / 1e6);
}

BridgeService::~BridgeService() = default;

void BridgeService::stop() noexcept {
  impl_->stop = true;
  if (impl_->stop_guard) impl_->stop_guard->trigger();
}

// Longer than 80 lines: the control thread and the service loop that feeds
// it, side by side, so their hand-over is read in one place.
int BridgeService::run() {
  Impl& m = *impl_;
  // The control thread: real-time settings, then the backend's loop.
  std::thread control([&] {
    if (m.cfg.realtime().sched_fifo() || m.cfg.realtime().cpu() >= 0) make_realtime(m.cfg.realtime());
    try {
      m.backend->run(*m.controller);
    } catch (const std::exception& e) {
      m.control_error = e.what();
      m.control_failed = true;
      m.stop_guard->trigger();
    }
  });
  // Whatever happens on this thread, the control thread is stopped and
  // joined before run() returns or throws.
  struct JoinControl {
    Impl& m;
    std::thread& t;
    ~JoinControl() {
      m.backend->stop();
      if (t.joinable()) t.join();
    }
  } join_control{m, control};
  dds::WaitSet ws(*m.participant);
  ws.on_data(*m.chunk_reader, [&] {
    m.chunk_reader->take_each([&](const pp_msg_ActionChunk& c, const dds_sample_info_t& info) { m.on_chunk(c, info); });
  });
  // The deadline is per instance, and the filtered reader holds this cell's
  // instance only: another cell's stream cannot miss it.
  ws.on_status(m.chunk_reader->handle(), DDS_REQUESTED_DEADLINE_MISSED_STATUS | DDS_LIVELINESS_CHANGED_STATUS,
               [&](uint32_t changed) {
                 const auto ev = m.chunk_reader->events();
                 if ((changed & DDS_REQUESTED_DEADLINE_MISSED_STATUS) != 0 && ev.deadline_missed_total > m.last_deadline_total) {
                   m.last_deadline_total = ev.deadline_missed_total;
                   ++m.deadline_events;
                   m.controller->request_hold(kHoldDeadline);
                   m.problem("chunk deadline missed: holding");
                 }
                 if ((changed & DDS_LIVELINESS_CHANGED_STATUS) != 0) m.on_liveliness(ev);
               });
  ws.on_data(*m.estop_reader, [&] {
    m.estop_reader->take_each([&](const pp_msg_EmergencyStop& e, const dds_sample_info_t&) {
      if (m.cfg.identity().cell_id() != e.cell_id) return;
      m.on_estop(e);
    });
  });
  ws.on_guard(*m.stop_guard, [&] { m.stop_guard->reset(); });
  const int64_t state_period = static_cast<int64_t>(1e9 / m.cfg.state_rate_hz());
  const int64_t status_period = static_cast<int64_t>(m.cfg.status_period_s() * 1e9);
  int64_t next_state = mono_ns(), next_status = mono_ns() + status_period, fault_since = 0;
  while (!m.stop && !m.control_failed) {
    const int64_t now = mono_ns();
    ws.dispatch(std::max<int64_t>(1, std::min(next_state, next_status) - now));
    const int64_t t = mono_ns();
    if (t >= next_state) {
      next_state += state_period;
      if (next_state < t) next_state = t + state_period;
      m.publish_state();
    }
    if (t >= next_status) {
      next_status += status_period;
      if (next_status < t) next_status = t + status_period;
      m.publish_status(status_period);
    }
    // A reflex stopped the robot: recover after a pause, then hold.
    if (m.controller->fault() && !m.backend->recovers_itself()) {
      if (fault_since == 0) fault_since = t;
      if (t - fault_since > 500 * kNsPerMs && m.backend->recover()) {
        ++m.recoveries;
        fault_since = 0;
        spdlog::warn("robot error recovered; holding");
      }
    } else {
      fault_since = 0;
    }
  }
  m.backend->stop();
  control.join();
  if (m.control_failed) {
    spdlog::error("control loop failed: {}", m.control_error);
    return 1;
  }
  spdlog::info("stopping: {} chunks accepted, {} cycles, {} safety violations", m.gate->accepted(),
               m.controller->counters().cycles.load(), m.controller->counters().safety_violations.load());
  return 0;
}

}  // namespace pp::franka_bridge
