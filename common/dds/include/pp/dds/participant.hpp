#pragma once
/// @file
/// Domain participant and the entities every endpoint hangs off.

#include <dds/dds.h>

#include <cstdint>
#include <map>
#include <mutex>
#include <string>

namespace pp::dds {

struct ParticipantOptions {
  /// DDS domain id, 0..232. Tests each use their own.
  uint32_t domain_id = 0;
  /// Cyclone configuration: a file path, a file:// URI or inline XML. Empty:
  /// Cyclone's own lookup (the CYCLONEDDS_URI environment variable).
  std::string cyclone_config;
  /// Partition of every publisher and subscriber created through this
  /// participant. Empty: the default partition.
  std::string partition;
  /// Shown by `ppctl list` (carried in the participant's USER_DATA together
  /// with host and pid).
  std::string name;
  /// How topics and types are named on the wire. kDds: "pp/patch_features"
  /// of type "pp::msg::PatchFeatures". kRos2: ROS 2's conventions, so that
  /// a ROS 2 node can subscribe: "rt/pp/patch_features" of type
  /// "pp::msg::dds_::PatchFeatures_" (docs/DEPLOY.md has the table). Every
  /// process of a system must use the same naming.
  enum class TopicNames { kDds, kRos2 } topic_names = TopicNames::kDds;
};

/// The wire name of topic `name` under `naming` ("rt/" + name for kRos2).
std::string wire_topic_name(const std::string& name, ParticipantOptions::TopicNames naming);
/// The wire type name of IDL type `type_name` ("pp::msg::X") under `naming`
/// ("pp::msg::dds_::X_" for kRos2, as rosidl names the types of package pp).
std::string wire_type_name(const std::string& type_name, ParticipantOptions::TopicNames naming);

/// A DDS domain participant with one publisher and one subscriber in the
/// configured partition. Creating the first participant of a domain in a
/// process creates the domain with `cyclone_config`; later participants of
/// the same domain must use the same config (else DdsError: one process,
/// one configuration per domain).
///
/// Thread-safety: all members may be called from any thread.
class Participant {
 public:
  /// Throws DdsError when the domain or participant cannot be created (the
  /// message names the domain and the config), pp::ConfigError when the
  /// config file does not exist.
  explicit Participant(const ParticipantOptions& options);
  ~Participant();
  Participant(const Participant&) = delete;
  Participant& operator=(const Participant&) = delete;

  dds_entity_t handle() const noexcept { return participant_; }
  dds_entity_t publisher() const noexcept { return publisher_; }
  dds_entity_t subscriber() const noexcept { return subscriber_; }
  const ParticipantOptions& options() const noexcept { return options_; }

  /// The topic `name` of type `descriptor`, created on first use and shared
  /// by all endpoints of this participant. Throws DdsError (e.g. the name is
  /// already used with another type).
  dds_entity_t topic(const dds_topic_descriptor_t* descriptor, const std::string& name);
  /// A new topic entity `name` of this participant that no other endpoint
  /// shares (the caller owns and deletes it): Cyclone's content filters are
  /// set on a topic entity, so a filtered reader needs its own. Same checks
  /// and errors as topic().
  dds_entity_t private_topic(const dds_topic_descriptor_t* descriptor, const std::string& name);

 private:
  ParticipantOptions options_;
  dds_entity_t participant_ = 0;
  dds_entity_t publisher_ = 0;
  dds_entity_t subscriber_ = 0;
  std::mutex mutex_;
  std::map<std::string, std::pair<const dds_topic_descriptor_t*, dds_entity_t>> topics_;
};

/// Resolves a path, file:// URI or inline XML to what dds_create_domain
/// takes; throws pp::ConfigError naming the path if the file is missing.
std::string resolve_cyclone_config(const std::string& config);

}  // namespace pp::dds
