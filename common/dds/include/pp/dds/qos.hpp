#pragma once
/// @file
/// Named QoS profiles. Every endpoint of the system is created from one of
/// these, optionally with overrides from the service config; the table of
/// profiles and why each is what it is lives in docs/ARCHITECTURE.md.
///
///  profile   reliability  durability       history      used for
///  frames    best-effort  volatile         keep-last 1  CameraFrame
///  features  reliable     volatile         keep-last 1  PatchFeatures
///  chunks    reliable     volatile         keep-last 1  ActionChunk
///  state     best-effort  volatile         keep-last 1  RobotState
///  commands  reliable     transient-local  keep-last 1  EncoderCommand, Goal, EmergencyStop
///  status    reliable     transient-local  keep-last 1  EncoderStatus, ServiceStatus

#include <dds/dds.h>

#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

namespace pp::dds {

enum class Reliability { kBestEffort, kReliable };
enum class Durability { kVolatile, kTransientLocal };
enum class Liveliness { kAutomatic, kManualByParticipant, kManualByTopic };

/// Everything we set on a reader or writer. Durations in nanoseconds; 0
/// means infinite.
struct QosSpec {
  std::string name;                 ///< profile name, for logs
  Reliability reliability = Reliability::kReliable;
  Durability durability = Durability::kVolatile;
  int32_t depth = 1;                ///< keep-last depth; 0 = keep-all
  int64_t deadline_ns = 0;          ///< expected max period between samples of an instance
  Liveliness liveliness = Liveliness::kAutomatic;
  int64_t lease_ns = 0;             ///< liveliness lease
  int64_t max_blocking_ns = 100'000'000;  ///< reliable write may block this long when the history is full
  /// RESOURCE_LIMITS (0 = unlimited): samples in all, instances (keys), and
  /// samples per instance a reader keeps. What a reader must not grow beyond,
  /// whatever remote writers send; samples over a limit are rejected (and
  /// counted by DDS as SAMPLE_REJECTED), never stored.
  int32_t max_samples = 0;
  int32_t max_instances = 0;
  int32_t max_samples_per_instance = 0;
};

/// The profile called `name`. Throws pp::ConfigError listing the known
/// names when there is none.
QosSpec profile(std::string_view name);

/// Names of all profiles, in table order.
std::vector<std::string> profile_names();

/// A dds_qos_t built from a spec; owns it.
class Qos {
 public:
  explicit Qos(const QosSpec& spec);
  Qos();  ///< empty QoS (defaults)
  ~Qos();
  Qos(const Qos&) = delete;
  Qos& operator=(const Qos&) = delete;
  dds_qos_t* get() const noexcept { return qos_; }

 private:
  dds_qos_t* qos_;
};

/// "reliable/transient-local/keep-last 1/deadline 100 ms", for logs and ppctl.
std::string describe(const QosSpec& spec);

}  // namespace pp::dds
