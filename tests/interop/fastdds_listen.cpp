// pp_fastdds_listen: the acceptance check that idl/ is plain, portable IDL.
// Subscribes to every topic of the system with eProsima Fast DDS, using types
// generated from idl/patch_policy.idl by fastddsgen, while a Cyclone DDS
// process (pp_test_peer publish-loop) publishes; checks each received sample
// field by field against the deterministic synthetic sample of the same seq.
//
//   pp_fastdds_listen --domain N --partition P [--timeout-s 30]
//
// Loopback only: UDPv4 on 127.0.0.1, unicast discovery (as the Cyclone
// loopback profile). Exit 0 once every topic delivered a correct sample.

#include <fastdds/dds/domain/DomainParticipant.hpp>
#include <fastdds/dds/domain/DomainParticipantFactory.hpp>
#include <fastdds/dds/subscriber/DataReader.hpp>
#include <fastdds/dds/subscriber/SampleInfo.hpp>
#include <fastdds/dds/subscriber/Subscriber.hpp>
#include <fastdds/dds/subscriber/qos/DataReaderQos.hpp>
#include <fastdds/dds/topic/Topic.hpp>
#include <fastdds/rtps/transport/UDPv4TransportDescriptor.h>
#include <fastrtps/utils/IPLocator.h>

#include <atomic>
#include <chrono>
#include <cstdio>
#include <cstring>
#include <functional>
#include <map>
#include <memory>
#include <string>
#include <thread>

#include "fastdds_types/patch_policyPubSubTypes.h"
#include "pp/msgs/synthetic.hpp"
#include "pp/util/args.hpp"
#include "pp/util/checksum.hpp"

namespace fd = eprosima::fastdds::dds;
namespace fm = pp::msg;  // Fast DDS types (C++ classes); Cyclone's are pp_msg_* C structs

namespace {

template <class V, class S>
bool same_bytes(const V& vec, const S& seq) {
  return vec.size() == seq._length && (vec.empty() || std::memcmp(vec.data(), seq._buffer, seq._length * sizeof(*seq._buffer)) == 0);
}

// Compares a Fast DDS sample with the Cyclone-side synthetic one; "" if equal.
std::string compare(const fm::CameraFrame& r, const pp_msg_CameraFrame& e) {
  if (r.camera_id() != e.camera_id || r.width() != e.width || r.height() != e.height) return "camera_id/width/height";
  if (!same_bytes(r.data(), e.data)) return "data";
  return "";
}
std::string compare(const fm::PatchFeatures& r, const pp_msg_PatchFeatures& e) {
  if (r.cell_id() != e.cell_id || r.frame_seq() != e.frame_seq || r.num_views() != e.num_views || r.grid_h() != e.grid_h ||
      r.grid_w() != e.grid_w || r.token_dim() != e.token_dim || r.encoder_fingerprint() != e.encoder_fingerprint)
    return "shape/ids";
  if (!same_bytes(r.capture_ns(), e.capture_ns)) return "capture_ns";
  if (r.view_ids().size() != e.view_ids._length || r.view_ids()[0] != e.view_ids._buffer[0]) return "view_ids";
  if (!same_bytes(r.payload(), e.payload) || !same_bytes(r.cls(), e.cls)) return "payload/cls";
  return "";
}
std::string compare(const fm::Goal& r, const pp_msg_Goal& e) {
  if (r.goal_id() != e.goal_id || static_cast<int>(r.kind()) != static_cast<int>(e.kind)) return "goal_id/kind";
  if (!same_bytes(r.vector(), e.vector)) return "vector";
  return "";
}
std::string compare(const fm::RobotState& r, const pp_msg_RobotState& e) {
  for (int j = 0; j < 7; ++j) {
    if (r.q_rad()[j] != e.q_rad[j] || r.tau_J_Nm()[j] != e.tau_J_Nm[j]) return "q_rad/tau_J_Nm";
  }
  if (r.O_T_EE()[12] != e.O_T_EE[12] || r.gripper_width_m() != e.gripper_width_m) return "O_T_EE/gripper";
  if (static_cast<int>(r.control_mode()) != static_cast<int>(e.control_mode) || r.active_chunk_seq() != e.active_chunk_seq)
    return "control_mode/active_chunk_seq";
  if (r.control_cycle() != e.control_cycle) return "control_cycle";
  return "";
}
std::string compare(const fm::ActionChunk& r, const pp_msg_ActionChunk& e) {
  if (r.policy_id() != e.policy_id || r.epoch() != e.epoch || r.t0_ns() != e.t0_ns || r.dt_ns() != e.dt_ns ||
      r.horizon() != e.horizon || r.action_dim() != e.action_dim)
    return "ids/timing/shape";
  if (!same_bytes(r.payload(), e.payload)) return "payload";
  return "";
}
std::string compare(const fm::EmergencyStop& r, const pp_msg_EmergencyStop& e) {
  return (r.engaged() == e.engaged && r.reason() == e.reason) ? "" : "engaged/reason";
}
std::string compare(const fm::EncoderCommand& r, const pp_msg_EncoderCommand& e) {
  return (r.command_id() == e.command_id && r.model_dir() == e.model_dir &&
          static_cast<int>(r.kind()) == static_cast<int>(e.kind))
             ? ""
             : "command_id/kind/model_dir";
}
std::string compare(const fm::EncoderStatus& r, const pp_msg_EncoderStatus& e) {
  return (r.encoder_fingerprint() == e.encoder_fingerprint && r.message() == e.message && r.load_ns() == e.load_ns)
             ? ""
             : "fingerprint/message/load_ns";
}
std::string compare(const fm::ServiceStatus& r, const pp_msg_ServiceStatus& e) {
  if (r.rates().size() != e.rates._length || r.rates()[0].name() != e.rates._buffer[0].name ||
      r.rates()[0].rate_hz() != e.rates._buffer[0].rate_hz)
    return "rates";
  if (r.latencies()[0].p50_ns() != e.latencies._buffer[0].p50_ns || r.counters()[0].value() != e.counters._buffer[0].value)
    return "latencies/counters";
  return "";
}

struct Slot {
  uint64_t ok = 0, bad = 0;
  std::string first_bad;
};

class AnyListener : public fd::DataReaderListener {
 public:
  explicit AnyListener(std::function<void(fd::DataReader*)> fn) : fn_(std::move(fn)) {}
  void on_data_available(fd::DataReader* r) override { fn_(r); }

 private:
  std::function<void(fd::DataReader*)> fn_;
};

std::mutex g_mutex;
std::map<std::string, Slot> g_slots;

template <class T, class PubSub, class C>
void subscribe(fd::DomainParticipant* p, fd::Subscriber* sub, const char* topic_name,
               const C& (pp::msgs::Synthetic::*make)(uint64_t), std::vector<std::unique_ptr<fd::DataReaderListener>>& keep) {
  fd::TypeSupport type(new PubSub());
  type.register_type(p);
  fd::Topic* topic = p->create_topic(topic_name, type.get_type_name(), fd::TOPIC_QOS_DEFAULT);
  if (topic == nullptr) throw std::runtime_error(std::string("create_topic ") + topic_name);
  fd::DataReaderQos rq = fd::DATAREADER_QOS_DEFAULT;
  rq.reliability().kind = fd::BEST_EFFORT_RELIABILITY_QOS;  // matches reliable and best-effort writers
  rq.durability().kind = fd::VOLATILE_DURABILITY_QOS;
  rq.history().kind = fd::KEEP_LAST_HISTORY_QOS;
  rq.history().depth = 1;
  const std::string name = topic_name;
  auto listener = std::make_unique<AnyListener>([name, make](fd::DataReader* r) {
    thread_local pp::msgs::SyntheticSizes sizes = [] {
      pp::msgs::SyntheticSizes s;
      s.views = 1;  // as pp_test_peer publish-loop
      return s;
    }();
    thread_local pp::msgs::Synthetic expected("peer", "k0", sizes);
    T sample;
    fd::SampleInfo info;
    while (r->take_next_sample(&sample, &info) == ReturnCode_t::RETCODE_OK) {
      if (!info.valid_data) continue;
      std::string why = compare(sample, (expected.*make)(sample.header().seq()));
      if (sample.header().source_id() != "peer") why = "header.source_id";
      std::lock_guard<std::mutex> lock(g_mutex);
      Slot& s = g_slots[name];
      if (why.empty()) {
        ++s.ok;
      } else {
        ++s.bad;
        if (s.first_bad.empty()) s.first_bad = why;
      }
    }
  });
  if (sub->create_datareader(topic, rq, listener.get()) == nullptr) throw std::runtime_error("create_datareader");
  keep.push_back(std::move(listener));
}

}  // namespace

int main(int argc, char** argv) {
  try {
    pp::Args args(argc, argv, {"domain", "partition", "timeout-s"}, {});
    const int domain = static_cast<int>(args.get_int("domain", 0));
    const double timeout_s = args.get_double("timeout-s", 30);

    fd::DomainParticipantQos pq = fd::PARTICIPANT_QOS_DEFAULT;
    pq.name("fastdds-listen");
    pq.transport().use_builtin_transports = false;
    auto udp = std::make_shared<eprosima::fastdds::rtps::UDPv4TransportDescriptor>();
    udp->interfaceWhiteList.push_back("127.0.0.1");
    pq.transport().user_transports.push_back(udp);
    pq.wire_protocol().builtin.avoid_builtin_multicast = true;
    eprosima::fastrtps::rtps::Locator_t peer;
    eprosima::fastrtps::rtps::IPLocator::setIPv4(peer, 127, 0, 0, 1);
    pq.wire_protocol().builtin.initialPeersList.push_back(peer);
    // Cyclone's loopback profile gives participants indices up to 60.
    pq.wire_protocol().builtin.discovery_config.leaseDuration_announcementperiod = {0, 200'000'000};
    pq.wire_protocol().builtin.initialPeersList.clear();
    for (int id = 0; id <= 60; ++id) {
      eprosima::fastrtps::rtps::Locator_t l;
      eprosima::fastrtps::rtps::IPLocator::setIPv4(l, 127, 0, 0, 1);
      l.port = static_cast<uint32_t>(7400 + 250 * domain + 10 + 2 * id);  // RTPS metatraffic unicast port
      pq.wire_protocol().builtin.initialPeersList.push_back(l);
    }
    eprosima::fastrtps::rtps::Locator_t meta;
    eprosima::fastrtps::rtps::IPLocator::setIPv4(meta, 127, 0, 0, 1);
    pq.wire_protocol().builtin.metatrafficUnicastLocatorList.push_back(meta);
    pq.wire_protocol().default_unicast_locator_list.push_back(meta);

    auto* factory = fd::DomainParticipantFactory::get_instance();
    fd::DomainParticipant* p = factory->create_participant(domain, pq);
    if (p == nullptr) throw std::runtime_error("create_participant");
    fd::SubscriberQos sq = fd::SUBSCRIBER_QOS_DEFAULT;
    if (args.has("partition")) sq.partition().push_back(args.get("partition").c_str());
    fd::Subscriber* sub = p->create_subscriber(sq);

    std::vector<std::unique_ptr<fd::DataReaderListener>> keep;
    using S = pp::msgs::Synthetic;
    subscribe<fm::CameraFrame, fm::CameraFramePubSubType>(p, sub, "pp/camera_frame", &S::camera_frame, keep);
    subscribe<fm::PatchFeatures, fm::PatchFeaturesPubSubType>(p, sub, "pp/patch_features", &S::patch_features, keep);
    subscribe<fm::Goal, fm::GoalPubSubType>(p, sub, "pp/goal", &S::goal, keep);
    subscribe<fm::RobotState, fm::RobotStatePubSubType>(p, sub, "pp/robot_state", &S::robot_state, keep);
    subscribe<fm::ActionChunk, fm::ActionChunkPubSubType>(p, sub, "pp/action_chunk", &S::action_chunk, keep);
    subscribe<fm::EmergencyStop, fm::EmergencyStopPubSubType>(p, sub, "pp/emergency_stop", &S::emergency_stop, keep);
    subscribe<fm::EncoderCommand, fm::EncoderCommandPubSubType>(p, sub, "pp/encoder_command", &S::encoder_command, keep);
    subscribe<fm::EncoderStatus, fm::EncoderStatusPubSubType>(p, sub, "pp/encoder_status", &S::encoder_status, keep);
    subscribe<fm::ServiceStatus, fm::ServiceStatusPubSubType>(p, sub, "pp/service_status", &S::service_status, keep);

    const auto end = std::chrono::steady_clock::now() + std::chrono::duration<double>(timeout_s);
    bool all = false;
    while (!all && std::chrono::steady_clock::now() < end) {
      std::this_thread::sleep_for(std::chrono::milliseconds(100));  // the listeners do the work
      std::lock_guard<std::mutex> lock(g_mutex);
      all = g_slots.size() == 9;
      for (const auto& [n, s] : g_slots) all = all && s.ok >= 3;
    }
    int rc = all ? 0 : 1;
    {
      std::lock_guard<std::mutex> lock(g_mutex);
      for (const char* t : {"pp/camera_frame", "pp/patch_features", "pp/goal", "pp/robot_state", "pp/action_chunk",
                            "pp/emergency_stop", "pp/encoder_command", "pp/encoder_status", "pp/service_status"}) {
        const Slot& s = g_slots[t];
        std::printf("%-20s ok=%llu bad=%llu%s%s\n", t, static_cast<unsigned long long>(s.ok),
                    static_cast<unsigned long long>(s.bad), s.bad ? " first bad field: " : "", s.first_bad.c_str());
        if (s.bad) rc = 1;
      }
    }
    std::printf("%s\n", rc == 0 ? "FASTDDS INTEROP OK" : "FASTDDS INTEROP FAILED");
    std::fflush(stdout);
    p->delete_contained_entities();
    factory->delete_participant(p);
    return rc;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "pp_fastdds_listen: %s\n", e.what());
    return 2;
  }
}
