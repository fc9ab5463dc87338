#include "pp/sim_expert/service.hpp"

#include <atomic>
#include <cmath>
#include <cstring>

#include "pp/dds/endpoint.hpp"
#include "pp/dds/participant.hpp"
#include "pp/dds/waitset.hpp"
#include "pp/log/log.hpp"
#include "pp/msgs/sample.hpp"
#include "pp/msgs/sim_types.hpp"
#include "pp/msgs/types.hpp"
#include "pp/service/service.hpp"
#include "pp/sim_expert/expert.hpp"
#include "pp/util/error.hpp"
#include "pp/util/stats.hpp"
#include "pp/util/time.hpp"

namespace pp::sim_expert {

struct ExpertService::Impl {
  config::SimExpertConfig cfg;
  std::unique_ptr<Expert> expert;
  std::unique_ptr<dds::Participant> participant;
  std::unique_ptr<dds::Reader<pp_msg_SimWorldState>> world_r;
  std::unique_ptr<dds::Writer<pp_msg_ActionChunk>> chunk_w;
  std::unique_ptr<dds::Writer<pp_msg_ServiceStatus>> status_w;
  std::unique_ptr<dds::GuardCondition> stop_guard;
  std::atomic<bool> stop{false};
  service::StatusReport report;
  uint64_t seq = 0, chunks = 0, failed = 0;
  std::vector<float> payload;
  std::string last_problem, last_phase;
  RateMeter rate;

  explicit Impl(const config::SimExpertConfig& c)
      : cfg(c), report(c.identity().service_id(), "sim_expert", c.identity().cell_id()) {}

  void on_world(const pp_msg_SimWorldState& w) {
    Observation ob;
    ob.task = w.task;
    ob.episode_id = w.episode_id;
    ob.seed = w.seed;
    ob.stamp_ns = w.header.stamp_ns;
    ob.tcp = {w.tcp_position_m[0], w.tcp_position_m[1], w.tcp_position_m[2]};
    ob.gripper_width_m = w.gripper_width_m;
    for (uint32_t i = 0; i < w.objects._length; ++i) {
      const auto& o = w.objects._buffer[i];
      const double* q = o.quaternion_wxyz;
      const double yaw = std::atan2(2 * (q[0] * q[3] + q[1] * q[2]), 1 - 2 * (q[2] * q[2] + q[3] * q[3]));
      ob.objects.push_back({{o.position_m[0], o.position_m[1], o.position_m[2]}, yaw});
    }
    for (uint32_t i = 0; i < w.targets._length; ++i) {
      const auto& t = w.targets._buffer[i];
      ob.targets.push_back({t.position_m[0], t.position_m[1], t.position_m[2]});
    }
    const std::vector<Action>* plan = nullptr;
    try {
      plan = &expert->plan(ob);
    } catch (const Error& e) {
      ++failed;
      last_problem = e.what();
      spdlog::warn("{}", e.what());
      return;
    }
    if (last_phase != expert->phase()) {
      last_phase = expert->phase();
      spdlog::debug("episode {}: {}", w.episode_id, last_phase);
    }
    spdlog::trace("episode {} t {:.2f}: tcp {:.4f} {:.4f} {:.4f} gripper {:.4f}, first step {:.4f} {:.4f} {:.4f}", w.episode_id,
                  static_cast<double>(w.cycle) * 1e-3, ob.tcp[0], ob.tcp[1], ob.tcp[2], ob.gripper_width_m, (*plan)[1][0],
                  (*plan)[1][1], (*plan)[1][2]);
    payload.resize(plan->size() * 7);
    for (size_t k = 0; k < plan->size(); ++k) std::memcpy(&payload[k * 7], (*plan)[k].data(), 7 * sizeof(float));
    msgs::ChunkFields f;
    f.source_id = cfg.identity().service_id();
    f.cell_id = cfg.identity().cell_id();
    f.policy_id = cfg.policy_id();
    f.seq = ++seq;
    f.epoch = static_cast<uint32_t>(w.episode_id);
    f.t0_ns = w.header.stamp_ns;
    f.dt_ns = static_cast<int64_t>(cfg.dt_ms() * 1e6);
    f.horizon = static_cast<uint32_t>(plan->size());
    f.action_dim = 7;
    f.space = pp_msg_ACTION_SPACE_EE_ABSOLUTE_POSE;
    pp_msg_ActionChunk c = msgs::make_chunk(f, payload.data(), payload.size());
    c.source_features_seq = w.header.seq;
    if (chunk_w->write(c) == dds::Status::kOk) ++chunks;
    rate.tick(mono_ns());
  }
};

ExpertService::ExpertService(const config::SimExpertConfig& cfg) : impl_(std::make_unique<Impl>(cfg)) {
  Impl& m = *impl_;
  ExpertOptions o;
  o.horizon = static_cast<int>(cfg.horizon());
  o.dt_ns = static_cast<int64_t>(cfg.dt_ms() * 1e6);
  o.speed_m_s = cfg.speed_m_s();
  o.noise_m = cfg.noise_m();
  o.noise_tau_s = cfg.noise_tau_s();
  o.noise_seed = cfg.noise_seed();
  m.expert = std::make_unique<Expert>(o);
  m.participant = std::make_unique<dds::Participant>(service::participant_options(cfg.identity(), cfg.dds()));
  const dds::EndpointOptions eo = service::endpoint_options(cfg.dds());
  const std::string cell = cfg.identity().cell_id();
  m.world_r = std::make_unique<dds::Reader<pp_msg_SimWorldState>>(
      *m.participant, service::qos(cfg.dds(), "features"), eo,
      [cell](const pp_msg_SimWorldState& w) { return std::strncmp(w.cell_id, cell.c_str(), sizeof(w.cell_id)) == 0; });
  const dds::QosSpec cq = service::qos(cfg.dds(), "chunks", cfg.chunk_deadline_ms(), cfg.chunk_lease_ms());
  m.chunk_w = std::make_unique<dds::Writer<pp_msg_ActionChunk>>(*m.participant, cq, eo);
  m.status_w = std::make_unique<dds::Writer<pp_msg_ServiceStatus>>(*m.participant);
  m.stop_guard = std::make_unique<dds::GuardCondition>(*m.participant);
  spdlog::info("scripted expert for cell {}: horizon {} x {:.0f} ms, {:.2f} m/s, noise {:.1f} mm (tau {:.2f} s)", cell,
               cfg.horizon(), cfg.dt_ms(), cfg.speed_m_s(), cfg.noise_m() * 1e3, cfg.noise_tau_s());
}

ExpertService::~ExpertService() = default;

void ExpertService::stop() noexcept {
  impl_->stop = true;
  if (impl_->stop_guard) impl_->stop_guard->trigger();
}

int ExpertService::run() {
  Impl& m = *impl_;
  dds::WaitSet ws(*m.participant);
  ws.on_data(*m.world_r, [&] {
    m.world_r->take_each([&](const pp_msg_SimWorldState& w, const dds_sample_info_t&) { m.on_world(w); });
  });
  ws.on_guard(*m.stop_guard, [&] { m.stop_guard->reset(); });
  const int64_t period = static_cast<int64_t>(m.cfg.status_period_s() * 1e9);
  int64_t next_status = mono_ns() + period;
  while (!m.stop) {
    ws.dispatch(std::max<int64_t>(1, next_status - mono_ns()));
    if (mono_ns() >= next_status) {
      next_status = mono_ns() + period;
      m.report.rate("chunks_out", m.rate.take(mono_ns()).hz);
      m.report.counter("chunks", m.chunks);
      m.report.counter("observations_refused", m.failed);
      m.report.publish(*m.status_w, m.last_problem.empty() ? pp_msg_SERVICE_STATE_RUNNING : pp_msg_SERVICE_STATE_DEGRADED,
                       m.last_problem, period);
    }
  }
  spdlog::info("stopping: {} chunks", m.chunks);
  return 0;
}

}  // namespace pp::sim_expert
