#include "pp/dds/discovery.hpp"

#include <cstdio>
#include <map>
#include <vector>

#include "pp/dds/waitset.hpp"
#include "pp/util/time.hpp"

namespace pp::dds {

std::string guid_to_string(const dds_guid_t& guid) {
  char buf[40];
  const uint8_t* v = guid.v;
  std::snprintf(buf, sizeof(buf), "%02x%02x%02x%02x:%02x%02x%02x%02x:%02x%02x%02x%02x:%02x%02x%02x%02x", v[0], v[1],
                v[2], v[3], v[4], v[5], v[6], v[7], v[8], v[9], v[10], v[11], v[12], v[13], v[14], v[15]);
  return buf;
}

Discovery::Discovery(Participant& participant)
    : participant_(participant),
      participants_(check(dds_create_reader(participant.handle(), DDS_BUILTIN_TOPIC_DCPSPARTICIPANT, nullptr, nullptr),
                          "creating DCPSParticipant reader")),
      publications_(check(dds_create_reader(participant.handle(), DDS_BUILTIN_TOPIC_DCPSPUBLICATION, nullptr, nullptr),
                          "creating DCPSPublication reader")),
      subscriptions_(check(dds_create_reader(participant.handle(), DDS_BUILTIN_TOPIC_DCPSSUBSCRIPTION, nullptr,
                                             nullptr),
                           "creating DCPSSubscription reader")) {}

namespace {

std::string qos_text(const dds_qos_t* qos, std::string* partitions) {
  std::string out;
  if (qos == nullptr) return out;
  dds_reliability_kind_t rel;
  dds_duration_t blocking;
  if (dds_qget_reliability(qos, &rel, &blocking)) out += rel == DDS_RELIABILITY_RELIABLE ? "reliable" : "best-effort";
  dds_durability_kind_t dur;
  if (dds_qget_durability(qos, &dur)) {
    out += '/';
    out += dur == DDS_DURABILITY_VOLATILE ? "volatile" : dur == DDS_DURABILITY_TRANSIENT_LOCAL ? "transient-local" : "durable";
  }
  uint32_t n = 0;
  char** ps = nullptr;
  if (partitions != nullptr && dds_qget_partition(qos, &n, &ps)) {
    for (uint32_t i = 0; i < n; ++i) {
      if (!partitions->empty()) *partitions += ',';
      *partitions += ps[i];
      dds_free(ps[i]);
    }
    dds_free(ps);
  }
  return out;
}

// Reads (does not take) every sample of a built-in reader, however many.
template <class S, class F>
void read_all(dds_entity_t reader, F&& fn) {
  for (size_t cap = 64;; cap *= 2) {
    std::vector<void*> samples(cap, nullptr);
    std::vector<dds_sample_info_t> infos(cap);
    const int n = dds_read(reader, samples.data(), infos.data(), cap, static_cast<uint32_t>(cap));
    if (n <= 0) return;
    if (static_cast<size_t>(n) == cap) {  // maybe more: retry with room to spare
      dds_return_loan(reader, samples.data(), n);
      continue;
    }
    for (int i = 0; i < n; ++i) {
      if (infos[i].valid_data && infos[i].instance_state == DDS_IST_ALIVE) fn(*static_cast<const S*>(samples[i]));
    }
    dds_return_loan(reader, samples.data(), n);
    return;
  }
}

}  // namespace

DiscoverySnapshot Discovery::collect(int64_t quiet_ns, int64_t max_ns) {
  const int64_t start = mono_ns();
  int64_t last_new = start;
  {
    // Wake on every new discovery sample until it goes quiet.
    dds_entity_t ws = check(dds_create_waitset(participant_.handle()), "creating discovery waitset");
    std::vector<dds_entity_t> conds;
    for (dds_entity_t r : {participants_.handle(), publications_.handle(), subscriptions_.handle()}) {
      dds_entity_t c = check(dds_create_readcondition(r, DDS_NOT_READ_SAMPLE_STATE), "creating discovery read condition");
      conds.push_back(c);
      check(dds_waitset_attach(ws, c, 0), "attaching discovery read condition");
    }
    for (;;) {
      int64_t now = mono_ns();
      int64_t until = std::min(last_new + quiet_ns, start + max_ns);
      if (now >= until) break;
      dds_attach_t xs[3];
      dds_return_t n = dds_waitset_wait(ws, xs, 3, until - now);
      if (n < 0) break;
      if (n > 0) {
        last_new = mono_ns();
        // Mark as read so the read conditions stop triggering.
        for (dds_entity_t r : {participants_.handle(), publications_.handle(), subscriptions_.handle()}) {
          void* samples[64];
          dds_sample_info_t infos[64];
          samples[0] = nullptr;
          int k = dds_read_mask(r, samples, infos, 64, 64, DDS_NOT_READ_SAMPLE_STATE);
          if (k > 0) dds_return_loan(r, samples, k);
        }
      }
    }
    for (dds_entity_t c : conds) dds_delete(c);
    dds_delete(ws);
  }

  DiscoverySnapshot snap;
  read_all<dds_builtintopic_participant_t>(participants_.handle(), [&](const dds_builtintopic_participant_t& p) {
    ParticipantInfo info;
    info.guid = guid_to_string(p.key);
    void* ud = nullptr;
    size_t sz = 0;
    if (p.qos != nullptr && dds_qget_userdata(p.qos, &ud, &sz) && ud != nullptr) {
      info.user_data.assign(static_cast<const char*>(ud), sz);
      dds_free(ud);
    }
    snap.participants.push_back(std::move(info));
  });
  auto endpoints = [&](dds_entity_t reader, bool is_writer) {
    read_all<dds_builtintopic_endpoint_t>(reader, [&](const dds_builtintopic_endpoint_t& e) {
      EndpointInfo info;
      info.guid = guid_to_string(e.key);
      info.participant_guid = guid_to_string(e.participant_key);
      info.topic = e.topic_name ? e.topic_name : "";
      info.type = e.type_name ? e.type_name : "";
      info.qos = qos_text(e.qos, &info.partitions);
      info.is_writer = is_writer;
      snap.endpoints.push_back(std::move(info));
    });
  };
  endpoints(publications_.handle(), true);
  endpoints(subscriptions_.handle(), false);
  return snap;
}

}  // namespace pp::dds
