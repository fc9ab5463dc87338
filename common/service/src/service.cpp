#include "pp/service/service.hpp"

#include <cstdlib>

#include "pp/msgs/sample.hpp"
#include "pp/util/error.hpp"
#include "pp/util/time.hpp"

namespace pp::service {

dds::ParticipantOptions participant_options(const config::ServiceIdentity& identity, const config::DdsConfig& d) {
  dds::ParticipantOptions po;
  po.domain_id = d.domain_id();
  po.partition = d.partition();
  po.cyclone_config = d.cyclone_config();
  if (!d.security_config().empty()) {
    // An empty cyclone_config means CYCLONEDDS_URI: keep that profile first.
    if (po.cyclone_config.empty()) {
      const char* env = std::getenv("CYCLONEDDS_URI");
      if (env != nullptr) po.cyclone_config = env;
    }
    po.cyclone_config += (po.cyclone_config.empty() ? "" : ",") + d.security_config();
  }
  po.name = identity.service_id();
  po.topic_names = d.topic_names() == config::DdsConfig::ROS2 ? dds::ParticipantOptions::TopicNames::kRos2
                                                               : dds::ParticipantOptions::TopicNames::kDds;
  return po;
}

dds::QosSpec qos(const config::DdsConfig& d, const std::string& name) {
  dds::QosSpec q = dds::profile(name);
  for (int i = 0; i < d.qos_size(); ++i) {
    const auto& o = d.qos(i);
    dds::profile(o.profile());  // unknown names are config errors
    if (o.profile() != name) continue;
    if (o.has_depth()) q.depth = static_cast<int32_t>(o.depth());
    if (o.has_deadline_ms()) q.deadline_ns = static_cast<int64_t>(o.deadline_ms() * 1e6);
    if (o.has_lease_ms()) q.lease_ns = static_cast<int64_t>(o.lease_ms() * 1e6);
  }
  return q;
}

dds::QosSpec qos(const config::DdsConfig& d, const std::string& name, double deadline_ms, double lease_ms) {
  dds::QosSpec q = qos(d, name);
  for (const auto& o : d.qos()) {
    if (o.profile() == name) return q;
  }
  q.deadline_ns = static_cast<int64_t>(deadline_ms * 1e6);
  q.lease_ns = static_cast<int64_t>(lease_ms * 1e6);
  return q;
}

dds::EndpointOptions endpoint_options(const config::DdsConfig& d) {
  dds::EndpointOptions eo;
  eo.max_sample_bytes = d.max_sample_bytes();
  return eo;
}

StatusReport::StatusReport(std::string service_id, std::string kind, std::string cell_id)
    : service_id_(std::move(service_id)), kind_(std::move(kind)), cell_id_(std::move(cell_id)), start_ns_(wall_ns()) {}

void StatusReport::rate(const char* name, double hz) {
  pp_msg_RateStat r{};
  msgs::set_string(r.name, name);
  r.rate_hz = hz;
  rates_.push_back(r);
}

void StatusReport::latency(const char* name, const LatencyWindow& w) {
  pp_msg_LatencyStat l{};
  msgs::set_string(l.name, name);
  const auto s = w.summarize();
  l.count = s.count;
  l.p50_ns = s.p50_ns;
  l.p90_ns = s.p90_ns;
  l.p99_ns = s.p99_ns;
  l.max_ns = s.max_ns;
  latencies_.push_back(l);
}

void StatusReport::counter(const std::string& name, uint64_t value) {
  pp_msg_Counter c{};
  msgs::set_string(c.name, name.substr(0, pp_msg_MAX_ID_LEN));
  c.value = value;
  counters_.push_back(c);
}

dds::Status StatusReport::publish(dds::Writer<pp_msg_ServiceStatus>& writer, pp_msg_ServiceState state,
                                  const std::string& message, int64_t window_ns) {
  pp_msg_ServiceStatus ss{};
  msgs::set_header(ss.header, service_id_, ++seq_, wall_ns());
  msgs::set_string(ss.service_id, service_id_);
  msgs::set_string(ss.service_kind, kind_);
  msgs::set_string(ss.cell_id, cell_id_);
  ss.start_ns = start_ns_;
  ss.window_ns = window_ns;
  ss.state = state;
  msgs::borrow(ss.rates, rates_.data(), rates_.size());
  msgs::borrow(ss.latencies, latencies_.data(), latencies_.size());
  msgs::borrow(ss.counters, counters_.data(), counters_.size());
  const std::string msg = message.substr(0, 1000);
  msgs::set_string(ss.message, msg);
  const dds::Status st = writer.write(ss);
  rates_.clear();
  latencies_.clear();
  counters_.clear();
  return st;
}

}  // namespace pp::service
