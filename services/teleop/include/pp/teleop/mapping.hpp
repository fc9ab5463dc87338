#pragma once
/// @file
/// Input events -> a velocity command, the deadman and button actions.
/// Pure logic (no I/O, times passed in): the unit tests feed it events.

#include <array>
#include <bitset>
#include <cstdint>
#include <vector>

#include "pp/teleop/evdev.hpp"
#include "teleop.pb.h"

namespace pp::teleop {

using Action = config::TeleopButton::Action;

struct AxisBinding {
  Code code;
  int target = 0;  ///< 0..2 linear x y z, 3..5 angular x y z
  double scale = 1;
  double raw_min = -1, raw_max = 1;  ///< ABS: the raw range; REL: raw_max = full deflection
  bool has_range = false;            ///< raw_min / raw_max configured (else device or table: apply_ranges)
  bool one_sided = false;
  double flat = 0;                   ///< ABS: the device's flat (dead band), raw units
};

struct ButtonBinding {
  Code code;
  Action action = config::TeleopButton::DEADMAN;
};

struct MappingOptions {
  std::vector<AxisBinding> axes;
  std::vector<ButtonBinding> buttons;
  double dead_zone = 0.1;
  double max_linear_m_s = 0.15, max_angular_rad_s = 0.5;
  int64_t rel_timeout_ns = 100'000'000;
};

/// The mapping of a config: its axes and buttons, or the kind's defaults
/// (docs/TELEOP.md) where the config lists none. Throws pp::ConfigError on
/// an unknown code name or an axis bound to a code that is no axis or key.
MappingOptions mapping_from_config(const config::TeleopConfig& cfg);
/// The kind's default bindings (the tables of docs/TELEOP.md).
void default_bindings(DeviceKind kind, std::vector<AxisBinding>& axes, std::vector<ButtonBinding>& buttons);
/// Sets the raw ranges of the bindings without a configured one: EV_ABS
/// from the device (EVIOCGABS, and its flat), else from the kind's table
/// (SpaceMouse +-350, sticks -32768..32767, triggers 0..255, hats +-1);
/// EV_REL +-350. mapping_from_config() applies the table.
void apply_ranges(MappingOptions& m, DeviceKind kind, const Capabilities& caps);

struct Velocity {
  std::array<double, 3> v{};  ///< m/s, base frame
  std::array<double, 3> w{};  ///< rad/s
  bool zero() const noexcept { return v == std::array<double, 3>{} && w == std::array<double, 3>{}; }
};

/// Normalises a raw axis value to [-1, 1] ([0, 1] one-sided), then applies
/// the dead zone (values inside -> 0, the rest rescaled to start at 0).
double normalise(const AxisBinding& b, int32_t raw, double dead_zone) noexcept;

class Mapper {
 public:
  explicit Mapper(MappingOptions options);
  /// One event received at monotonic time `now_ns`. Buttons pressed (value 1,
  /// not auto-repeat) append their actions to `pressed` (the deadman too).
  /// SYN_DROPPED (the kernel's buffer overran) resets everything until the
  /// next SYN_REPORT.
  void feed(const input_event& e, int64_t now_ns, std::vector<Action>& pressed);
  /// Everything released and centred (device lost or reopened).
  void reset() noexcept;
  /// A deadman input is held.
  bool deadman() const noexcept;
  /// The velocity command now (EV_REL axes silent for rel_timeout count as 0).
  Velocity velocity(int64_t now_ns) const noexcept;
  /// Monotonic time of the last event (0: none since reset).
  int64_t last_event_ns() const noexcept { return last_event_ns_; }
  const MappingOptions& options() const noexcept { return opt_; }

 private:
  MappingOptions opt_;
  std::bitset<KEY_CNT> held_;
  std::vector<int32_t> raw_;       // per axis binding
  std::vector<int64_t> raw_ns_;    // when it was last reported
  bool dropping_ = false;
  int64_t last_event_ns_ = 0;
};

}  // namespace pp::teleop
