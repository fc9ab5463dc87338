#include "pp/franka_bridge/sim_world_backend.hpp"

#include <algorithm>
#include <atomic>
#include <cstring>
#include <mutex>

#include "pp/dds/waitset.hpp"
#include "pp/msgs/sample.hpp"
#include "pp/msgs/sim_types.hpp"
#include "pp/util/error.hpp"

namespace pp::franka_bridge {

struct SimWorldBackend::Impl {
  std::string cell, source;
  double wait_ms;
  std::unique_ptr<dds::Reader<pp_msg_SimRobotState>> state_r;
  std::unique_ptr<dds::Writer<pp_msg_SimJointCommand>> cmd_w;
  std::unique_ptr<dds::GuardCondition> guard;
  std::unique_ptr<dds::WaitSet> ws;
  std::atomic<bool> stop{false}, recover{false};
  std::atomic<int64_t> clock{0}, chunk_capture{0};
  // The newest state and the answer sent for it (the service thread re-sends
  // it with a chunk acknowledgement).
  std::mutex mu;
  pp_msg_SimRobotState state{};
  bool have_state = false, fresh = false;
  pp_msg_SimJointCommand last{};
  uint64_t seq = 0;

  void take() {
    state_r->take_each([&](const pp_msg_SimRobotState& s, const dds_sample_info_t&) {
      std::lock_guard<std::mutex> l(mu);
      if (have_state && s.cycle < state.cycle && s.episode_id == state.episode_id) return;  // reordered
      state = s;
      have_state = fresh = true;
      clock.store(s.header.stamp_ns, std::memory_order_relaxed);
    });
  }
  void send(pp_msg_SimJointCommand& c) {
    c.chunk_capture_ns = chunk_capture.load(std::memory_order_relaxed);
    msgs::set_header(c.header, source, ++seq, clock.load(std::memory_order_relaxed));
    cmd_w->write(c);
  }
};

namespace {

RobotSample to_sample(const pp_msg_SimRobotState& s) {
  RobotSample r;
  for (size_t j = 0; j < kJoints; ++j) {
    r.q[j] = s.q_rad[j];
    r.dq[j] = s.dq_rad_s[j];
    r.tau[j] = s.tau_J_Nm[j];
  }
  r.gripper_width_m = s.gripper_width_m;
  r.error_flags = s.error_flags;
  return r;
}

}  // namespace

SimWorldBackend::SimWorldBackend(dds::Participant& p, std::string cell, std::string source,
                                 const dds::EndpointOptions& eo, int64_t period_ns, double wait_ms)
    : impl_(std::make_unique<Impl>()), period_ns_(period_ns) {
  Impl& m = *impl_;
  m.cell = std::move(cell);
  m.source = std::move(source);
  m.wait_ms = wait_ms;
  const std::string c = m.cell;
  m.state_r = std::make_unique<dds::Reader<pp_msg_SimRobotState>>(
      p, dds::profile("state"), eo,
      [c](const pp_msg_SimRobotState& s) { return std::strncmp(s.cell_id, c.c_str(), sizeof(s.cell_id)) == 0; });
  m.cmd_w = std::make_unique<dds::Writer<pp_msg_SimJointCommand>>(p, dds::profile("state"), eo);
  m.guard = std::make_unique<dds::GuardCondition>(p);
  m.ws = std::make_unique<dds::WaitSet>(p);
  m.ws->on_data(*m.state_r, [&m] { m.take(); });
  m.ws->on_guard(*m.guard, [&m] { m.guard->reset(); });
}

SimWorldBackend::~SimWorldBackend() = default;

RobotSample SimWorldBackend::read() {
  Impl& m = *impl_;
  const int64_t deadline = mono_ns() + static_cast<int64_t>(m.wait_ms * 1e6);
  for (;;) {
    {
      std::lock_guard<std::mutex> l(m.mu);
      if (m.have_state) return to_sample(m.state);
    }
    const int64_t left = deadline - mono_ns();
    if (left <= 0 || m.stop) break;
    m.ws->dispatch(std::min<int64_t>(left, 100 * kNsPerMs));
  }
  throw Error("backend SIM_WORLD: no SimRobotState for cell '" + m.cell + "' within " +
              std::to_string(static_cast<int>(m.wait_ms)) + " ms (is pp_sim_world running on this DDS domain and partition?)");
}

void SimWorldBackend::run(CycleHandler& handler) {
  Impl& m = *impl_;
  JointCommand cmd;
  uint64_t answered = 0, answered_episode = 0;
  while (!m.stop.load(std::memory_order_relaxed)) {
    m.ws->dispatch(100 * kNsPerMs);
    pp_msg_SimRobotState s;
    {
      std::lock_guard<std::mutex> l(m.mu);
      if (!m.fresh) continue;
      m.fresh = false;
      s = m.state;
    }
    if (s.cycle == answered && s.episode_id == answered_episode) {
      // The world sent this state again: our answer was lost.
      std::lock_guard<std::mutex> l(m.mu);
      m.send(m.last);
      continue;
    }
    const RobotSample sample = to_sample(s);
    if (!handler.on_cycle(sample, s.header.stamp_ns, cmd)) break;
    pp_msg_SimJointCommand c{};
    msgs::set_string(c.cell_id, m.cell);
    c.cycle = s.cycle;
    for (size_t j = 0; j < kJoints; ++j) c.q_rad[j] = cmd.q[j];
    c.gripper_width_m = cmd.gripper_width_m;
    c.recover = m.recover.exchange(false, std::memory_order_relaxed);
    {
      std::lock_guard<std::mutex> l(m.mu);
      m.last = c;
      m.send(m.last);
    }
    answered = s.cycle;
    answered_episode = s.episode_id;
  }
}

bool SimWorldBackend::recover() {
  impl_->recover.store(true, std::memory_order_relaxed);
  return true;
}

void SimWorldBackend::stop() noexcept {
  impl_->stop.store(true, std::memory_order_relaxed);
  impl_->guard->trigger();
}

int64_t SimWorldBackend::clock_ns() const noexcept {
  const int64_t c = impl_->clock.load(std::memory_order_relaxed);
  return c != 0 ? c : wall_ns();
}

void SimWorldBackend::on_chunk_decided(int64_t source_capture_ns) noexcept {
  Impl& m = *impl_;
  int64_t prev = m.chunk_capture.load(std::memory_order_relaxed);
  while (source_capture_ns > prev && !m.chunk_capture.compare_exchange_weak(prev, source_capture_ns)) {
  }
  std::lock_guard<std::mutex> l(m.mu);
  if (m.last.cycle != 0) m.send(m.last);  // the world waits for this acknowledgement
}

}  // namespace pp::franka_bridge
