#include <fstream>
#include <map>
#include <memory>
#include <mutex>
#include <sstream>
#include <unistd.h>

#include "pp/dds/error.hpp"
#include "pp/dds/participant.hpp"
#include "pp/dds/qos.hpp"
#include "pp/util/error.hpp"

namespace pp::dds {

// ------------------------------------------------------------------ errors

DdsError::DdsError(const std::string& context, dds_return_t code)
    : pp::Error(context + ": " + dds_strretcode(code) + " (dds_return_t " + std::to_string(code) + ")"),
      code_(code) {}

dds_return_t check(dds_return_t rc, const std::string& context) {
  if (rc < 0) throw DdsError(context, rc);
  return rc;
}

const char* to_string(Status s) noexcept {
  switch (s) {
    case Status::kOk: return "ok";
    case Status::kTimeout: return "timeout";
    case Status::kTooLarge: return "too large";
    case Status::kInvalid: return "invalid";
    case Status::kError: return "error";
  }
  return "?";
}

// --------------------------------------------------------------------- QoS

namespace {

struct NamedProfile {
  const char* name;
  Reliability reliability;
  Durability durability;
};

constexpr NamedProfile kProfiles[] = {
    {"frames", Reliability::kBestEffort, Durability::kVolatile},
    {"features", Reliability::kReliable, Durability::kVolatile},
    {"chunks", Reliability::kReliable, Durability::kVolatile},
    {"state", Reliability::kBestEffort, Durability::kVolatile},
    {"commands", Reliability::kReliable, Durability::kTransientLocal},
    {"status", Reliability::kReliable, Durability::kTransientLocal},
};

}  // namespace

QosSpec profile(std::string_view name) {
  for (const auto& p : kProfiles) {
    if (name == p.name) {
      QosSpec spec;
      spec.name = p.name;
      spec.reliability = p.reliability;
      spec.durability = p.durability;
      spec.depth = 1;
      return spec;
    }
  }
  std::string known;
  for (const auto& p : kProfiles) known += std::string(known.empty() ? "" : ", ") + p.name;
  throw ConfigError("QoS profile: expected one of " + known + "; got '" + std::string(name) + "'");
}

std::vector<std::string> profile_names() {
  std::vector<std::string> names;
  for (const auto& p : kProfiles) names.emplace_back(p.name);
  return names;
}

Qos::Qos() : qos_(dds_create_qos()) {}

Qos::Qos(const QosSpec& spec) : qos_(dds_create_qos()) {
  auto dur = [](int64_t ns) { return ns > 0 ? dds_duration_t{ns} : DDS_INFINITY; };
  dds_qset_reliability(qos_,
                       spec.reliability == Reliability::kReliable ? DDS_RELIABILITY_RELIABLE
                                                                  : DDS_RELIABILITY_BEST_EFFORT,
                       spec.max_blocking_ns);
  dds_qset_durability(qos_, spec.durability == Durability::kTransientLocal ? DDS_DURABILITY_TRANSIENT_LOCAL
                                                                           : DDS_DURABILITY_VOLATILE);
  if (spec.depth > 0) {
    dds_qset_history(qos_, DDS_HISTORY_KEEP_LAST, spec.depth);
  } else {
    dds_qset_history(qos_, DDS_HISTORY_KEEP_ALL, DDS_LENGTH_UNLIMITED);
  }
  if (spec.durability == Durability::kTransientLocal) {
    dds_qset_durability_service(qos_, 0, spec.depth > 0 ? DDS_HISTORY_KEEP_LAST : DDS_HISTORY_KEEP_ALL,
                                spec.depth > 0 ? spec.depth : DDS_LENGTH_UNLIMITED, DDS_LENGTH_UNLIMITED,
                                DDS_LENGTH_UNLIMITED, DDS_LENGTH_UNLIMITED);
  }
  dds_qset_deadline(qos_, dur(spec.deadline_ns));
  dds_liveliness_kind_t kind = DDS_LIVELINESS_AUTOMATIC;
  if (spec.liveliness == Liveliness::kManualByParticipant) kind = DDS_LIVELINESS_MANUAL_BY_PARTICIPANT;
  if (spec.liveliness == Liveliness::kManualByTopic) kind = DDS_LIVELINESS_MANUAL_BY_TOPIC;
  dds_qset_liveliness(qos_, kind, dur(spec.lease_ns));
  if (spec.max_samples > 0 || spec.max_instances > 0 || spec.max_samples_per_instance > 0) {
    auto lim = [](int32_t n) { return n > 0 ? n : DDS_LENGTH_UNLIMITED; };
    dds_qset_resource_limits(qos_, lim(spec.max_samples), lim(spec.max_instances), lim(spec.max_samples_per_instance));
  }
}

Qos::~Qos() { dds_delete_qos(qos_); }

std::string describe(const QosSpec& spec) {
  std::ostringstream os;
  os << (spec.reliability == Reliability::kReliable ? "reliable" : "best-effort") << '/'
     << (spec.durability == Durability::kTransientLocal ? "transient-local" : "volatile") << '/';
  if (spec.depth > 0) {
    os << "keep-last " << spec.depth;
  } else {
    os << "keep-all";
  }
  if (spec.deadline_ns > 0) os << "/deadline " << spec.deadline_ns / 1'000'000 << " ms";
  if (spec.lease_ns > 0) os << "/lease " << spec.lease_ns / 1'000'000 << " ms";
  if (spec.max_samples > 0 || spec.max_instances > 0 || spec.max_samples_per_instance > 0) {
    auto n = [](int32_t v) { return v > 0 ? std::to_string(v) : std::string("unlimited"); };
    os << "/limits " << n(spec.max_samples) << " samples, " << n(spec.max_instances) << " instances, "
       << n(spec.max_samples_per_instance) << " per instance";
  }
  return os.str();
}

// ------------------------------------------------------------- participant

std::string resolve_cyclone_config(const std::string& config) {
  if (config.empty()) return {};
  auto first = config.find_first_not_of(" \t\r\n");
  if (first != std::string::npos && config[first] == '<') return config;  // inline XML
  // A comma-separated list of files, applied in order (e.g. the network
  // profile, then an identity's DDS Security fragment: deploy/secure/).
  std::string out;
  size_t pos = 0;
  for (;;) {
    const size_t comma = config.find(',', pos);
    std::string path = config.substr(pos, comma == std::string::npos ? std::string::npos : comma - pos);
    if (path.rfind("file://", 0) == 0) path = path.substr(7);
    std::ifstream f(path);
    if (path.empty() || !f) throw ConfigError("Cyclone DDS config '" + path + "': file not found or unreadable");
    out += (out.empty() ? "file://" : ",file://") + path;
    if (comma == std::string::npos) break;
    pos = comma + 1;
  }
  return out;
}

namespace {

// One Cyclone configuration per domain per process; reference-counted.
struct DomainEntry {
  std::string config;
  dds_entity_t domain = 0;
  int users = 0;
};
std::mutex g_domains_mutex;
std::map<uint32_t, DomainEntry>& domains() {
  static std::map<uint32_t, DomainEntry> d;
  return d;
}

void acquire_domain(uint32_t id, const std::string& config) {
  std::lock_guard<std::mutex> lock(g_domains_mutex);
  auto& entry = domains()[id];
  if (entry.users > 0) {
    if (entry.config != config) {
      throw DdsError("domain " + std::to_string(id) + " already exists in this process with config '" +
                         entry.config + "', cannot use '" + config + "'",
                     DDS_RETCODE_PRECONDITION_NOT_MET);
    }
    ++entry.users;
    return;
  }
  if (!config.empty()) {
    entry.domain = check(dds_create_domain(id, config.c_str()),
                         "creating DDS domain " + std::to_string(id) + " with config '" + config + "'");
  }
  entry.config = config;
  entry.users = 1;
}

void release_domain(uint32_t id) {
  std::lock_guard<std::mutex> lock(g_domains_mutex);
  auto it = domains().find(id);
  if (it == domains().end()) return;
  if (--it->second.users == 0) {
    if (it->second.domain > 0) dds_delete(it->second.domain);
    domains().erase(it);
  }
}

}  // namespace

Participant::Participant(const ParticipantOptions& options) : options_(options) {
  if (options.domain_id > 232) {
    throw ConfigError("DDS domain id: expected 0..232, got " + std::to_string(options.domain_id));
  }
  const std::string config = resolve_cyclone_config(options.cyclone_config);
  acquire_domain(options.domain_id, config);
  try {
    Qos qos;
    char host[256] = {0};
    gethostname(host, sizeof(host) - 1);
    std::string user_data = "name=" + (options.name.empty() ? std::string("?") : options.name) +
                            " host=" + host + " pid=" + std::to_string(getpid());
    dds_qset_userdata(qos.get(), user_data.data(), user_data.size());
    if (!options.name.empty()) dds_qset_entity_name(qos.get(), options.name.c_str());
    participant_ = check(dds_create_participant(options.domain_id, qos.get(), nullptr),
                         "creating DDS participant on domain " + std::to_string(options.domain_id));
    Qos group;
    if (!options.partition.empty()) dds_qset_partition1(group.get(), options.partition.c_str());
    publisher_ = check(dds_create_publisher(participant_, group.get(), nullptr),
                       "creating publisher in partition '" + options.partition + "'");
    subscriber_ = check(dds_create_subscriber(participant_, group.get(), nullptr),
                        "creating subscriber in partition '" + options.partition + "'");
  } catch (...) {
    if (participant_ > 0) dds_delete(participant_);
    release_domain(options.domain_id);
    throw;
  }
}

Participant::~Participant() {
  dds_delete(participant_);
  release_domain(options_.domain_id);
}

std::string wire_topic_name(const std::string& name, ParticipantOptions::TopicNames naming) {
  return naming == ParticipantOptions::TopicNames::kRos2 ? "rt/" + name : name;
}

std::string wire_type_name(const std::string& type_name, ParticipantOptions::TopicNames naming) {
  if (naming != ParticipantOptions::TopicNames::kRos2) return type_name;
  const auto k = type_name.rfind("::");
  if (k == std::string::npos) return type_name + "_";
  return type_name.substr(0, k) + "::dds_::" + type_name.substr(k + 2) + "_";
}

namespace {

// The descriptor of `d` under `naming`: `d` itself, or a copy (kept for the
// life of the process, as Cyclone's topics refer to it) that differs only in
// m_typename. The type's layout, key and XTypes information are unchanged.
const dds_topic_descriptor_t* named_descriptor(const dds_topic_descriptor_t* d, ParticipantOptions::TopicNames naming) {
  if (naming == ParticipantOptions::TopicNames::kDds) return d;
  struct Copy {
    Copy(const dds_topic_descriptor_t* d, std::string name)
        : type_name(std::move(name)),
          descriptor{d->m_size, d->m_align,  d->m_flagset, d->m_nkeys,          type_name.c_str(),
                     d->m_keys, d->m_nops,   d->m_ops,     d->m_meta,           d->type_information,
                     d->type_mapping, d->restrict_data_representation} {}
    const std::string type_name;
    const dds_topic_descriptor_t descriptor;
  };
  static std::mutex mutex;
  static std::map<const dds_topic_descriptor_t*, std::unique_ptr<Copy>> copies;
  std::lock_guard<std::mutex> lock(mutex);
  auto& c = copies[d];
  if (!c) c = std::make_unique<Copy>(d, wire_type_name(d->m_typename, naming));
  return &c->descriptor;
}

}  // namespace

dds_entity_t Participant::topic(const dds_topic_descriptor_t* descriptor, const std::string& logical_name) {
  std::lock_guard<std::mutex> lock(mutex_);
  const std::string name = wire_topic_name(logical_name, options_.topic_names);
  auto it = topics_.find(name);
  if (it != topics_.end()) {
    if (it->second.first != descriptor) {
      throw DdsError("topic '" + name + "' is already used in this participant with type " +
                         it->second.first->m_typename + ", cannot use it with type " + descriptor->m_typename,
                     DDS_RETCODE_PRECONDITION_NOT_MET);
    }
    return it->second.second;
  }
  const dds_topic_descriptor_t* wire = named_descriptor(descriptor, options_.topic_names);
  dds_entity_t t = check(dds_create_topic(participant_, wire, name.c_str(), nullptr, nullptr),
                         "creating topic '" + name + "' of type " + wire->m_typename);
  topics_.emplace(name, std::make_pair(descriptor, t));
  return t;
}

dds_entity_t Participant::private_topic(const dds_topic_descriptor_t* descriptor, const std::string& logical_name) {
  (void)topic(descriptor, logical_name);  // the same name-type check as every other endpoint
  const std::string name = wire_topic_name(logical_name, options_.topic_names);
  const dds_topic_descriptor_t* wire = named_descriptor(descriptor, options_.topic_names);
  return check(dds_create_topic(participant_, wire, name.c_str(), nullptr, nullptr),
               "creating a private topic entity '" + name + "' of type " + wire->m_typename);
}

}  // namespace pp::dds
