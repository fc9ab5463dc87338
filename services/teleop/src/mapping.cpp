#include "pp/teleop/mapping.hpp"

#include <algorithm>
#include <cmath>

#include "pp/util/error.hpp"

namespace pp::teleop {

namespace {

using C = config::TeleopConfig;
using B = config::TeleopButton;
enum : int { kVX, kVY, kVZ, kWX, kWY, kWZ };

AxisBinding axis(uint16_t type, uint16_t code, int target, double scale) {
  AxisBinding a;
  a.code = {type, code};
  a.target = target;
  a.scale = scale;
  return a;
}

// The kind's raw range of an EV_ABS code when neither config nor device says.
void table_range(DeviceKind kind, uint16_t code, double& lo, double& hi) {
  if (code >= ABS_HAT0X && code <= ABS_HAT3Y) {
    lo = -1;
    hi = 1;
  } else if (kind == C::SPACEMOUSE) {
    lo = -350;
    hi = 350;
  } else if (kind == C::GAMEPAD && (code == ABS_Z || code == ABS_RZ || code == ABS_GAS || code == ABS_BRAKE)) {
    lo = 0;  // triggers
    hi = 255;
  } else {
    lo = -32768;
    hi = 32767;
  }
}

}  // namespace

void default_bindings(DeviceKind kind, std::vector<AxisBinding>& axes, std::vector<ButtonBinding>& buttons) {
  axes.clear();
  buttons.clear();
  auto button = [&](uint16_t code, Action a) { buttons.push_back({{EV_KEY, code}, a}); };
  switch (kind) {
    case C::SPACEMOUSE:
      // Device axes: x right, y towards the user, z down (rotations about
      // them); the operator faces the robot's +x (stands behind it): push
      // the cap away -> +x, left -> +y, lift -> +z.
      for (uint16_t t : {uint16_t{EV_REL}, uint16_t{EV_ABS}}) {
        axes.push_back(axis(t, 1, kVX, -1));  // REL_Y / ABS_Y
        axes.push_back(axis(t, 0, kVY, -1));  // REL_X / ABS_X
        axes.push_back(axis(t, 2, kVZ, -1));  // REL_Z / ABS_Z
        axes.push_back(axis(t, 4, kWX, -1));  // REL_RY / ABS_RY
        axes.push_back(axis(t, 3, kWY, -1));  // REL_RX / ABS_RX
        axes.push_back(axis(t, 5, kWZ, -1));  // REL_RZ / ABS_RZ
      }
      button(BTN_0, B::DEADMAN);
      button(BTN_1, B::GRIPPER_TOGGLE);
      break;
    case C::GAMEPAD:
      axes.push_back(axis(EV_ABS, ABS_Y, kVX, -1));   // left stick up -> +x
      axes.push_back(axis(EV_ABS, ABS_X, kVY, -1));   // left stick left -> +y
      axes.push_back(axis(EV_ABS, ABS_RY, kVZ, -1));  // right stick up -> +z
      axes.push_back(axis(EV_ABS, ABS_RX, kWZ, -1));  // right stick left -> +yaw
      axes.push_back(axis(EV_ABS, ABS_HAT0X, kWX, 1));   // d-pad: roll
      axes.push_back(axis(EV_ABS, ABS_HAT0Y, kWY, -1));  // d-pad: pitch
      button(BTN_TL, B::DEADMAN);
      button(BTN_SOUTH, B::GRIPPER_TOGGLE);
      button(BTN_START, B::EPISODE_START);
      button(BTN_NORTH, B::EPISODE_SUCCESS);
      button(BTN_EAST, B::EPISODE_FAILURE);
      break;
    case C::KEYBOARD:
      axes.push_back(axis(EV_KEY, KEY_W, kVX, 1));
      axes.push_back(axis(EV_KEY, KEY_S, kVX, -1));
      axes.push_back(axis(EV_KEY, KEY_A, kVY, 1));
      axes.push_back(axis(EV_KEY, KEY_D, kVY, -1));
      axes.push_back(axis(EV_KEY, KEY_R, kVZ, 1));
      axes.push_back(axis(EV_KEY, KEY_F, kVZ, -1));
      axes.push_back(axis(EV_KEY, KEY_Q, kWZ, 1));
      axes.push_back(axis(EV_KEY, KEY_E, kWZ, -1));
      axes.push_back(axis(EV_KEY, KEY_LEFT, kWZ, 1));
      axes.push_back(axis(EV_KEY, KEY_RIGHT, kWZ, -1));
      axes.push_back(axis(EV_KEY, KEY_UP, kWY, 1));
      axes.push_back(axis(EV_KEY, KEY_DOWN, kWY, -1));
      axes.push_back(axis(EV_KEY, KEY_Z, kWX, 1));
      axes.push_back(axis(EV_KEY, KEY_C, kWX, -1));
      button(KEY_LEFTSHIFT, B::DEADMAN);
      button(KEY_RIGHTSHIFT, B::DEADMAN);
      button(KEY_SPACE, B::GRIPPER_TOGGLE);
      break;
  }
  // Episode keys on every kind: from the keyboard itself, or an aux_device keyboard.
  button(KEY_1, B::EPISODE_START);
  button(KEY_2, B::EPISODE_SUCCESS);
  button(KEY_3, B::EPISODE_FAILURE);
}

MappingOptions mapping_from_config(const config::TeleopConfig& cfg) {
  MappingOptions m;
  default_bindings(cfg.kind(), m.axes, m.buttons);
  if (cfg.axis_size() > 0) {
    m.axes.clear();
    for (int i = 0; i < cfg.axis_size(); ++i) {
      const auto& a = cfg.axis(i);
      const auto code = parse_code(a.code());
      const std::string where = "axis[" + std::to_string(i) + "].code";
      if (!code) throw ConfigError(where + ": unknown evdev code '" + a.code() + "' (e.g. REL_X, ABS_RY, KEY_W)");
      AxisBinding b = axis(code->type, code->code, static_cast<int>(a.target()), a.scale());
      b.one_sided = a.one_sided();
      if (a.has_raw_min() || a.has_raw_max()) {
        if (code->type == EV_ABS && !(a.has_raw_min() && a.has_raw_max())) {
          throw ConfigError("axis[" + std::to_string(i) + "]: an EV_ABS range needs raw_min and raw_max");
        }
        b.raw_min = a.has_raw_min() ? a.raw_min() : -a.raw_max();
        b.raw_max = a.raw_max();
        if (!(b.raw_max > b.raw_min) || (code->type == EV_REL && !(b.raw_max > 0))) {
          throw ConfigError("axis[" + std::to_string(i) + "]: raw_max must exceed raw_min (and 0 for REL axes)");
        }
        b.has_range = true;
      }
      m.axes.push_back(b);
    }
  }
  if (cfg.button_size() > 0) {
    m.buttons.clear();
    for (int i = 0; i < cfg.button_size(); ++i) {
      const auto& b = cfg.button(i);
      const auto code = parse_code(b.code());
      const std::string where = "button[" + std::to_string(i) + "].code";
      if (!code) throw ConfigError(where + ": unknown evdev code '" + b.code() + "' (e.g. BTN_0, BTN_TL, KEY_SPACE)");
      if (code->type != EV_KEY) throw ConfigError(where + ": '" + b.code() + "' is an axis, not a key or button");
      m.buttons.push_back({*code, b.action()});
    }
  }
  bool deadman = false;
  for (const auto& b : m.buttons) deadman = deadman || b.action == B::DEADMAN;
  if (!deadman) throw ConfigError("button: no DEADMAN binding (motion is commanded only while a deadman input is held)");
  m.dead_zone = cfg.dead_zone();
  m.max_linear_m_s = cfg.max_linear_speed_m_s();
  m.max_angular_rad_s = cfg.max_angular_speed_rad_s();
  m.rel_timeout_ns = static_cast<int64_t>(cfg.rel_axis_timeout_ms() * 1e6);
  apply_ranges(m, cfg.kind(), Capabilities{});  // the kind's table until a device says otherwise
  return m;
}

void apply_ranges(MappingOptions& m, DeviceKind kind, const Capabilities& caps) {
  for (auto& a : m.axes) {
    a.flat = 0;
    if (a.has_range || a.code.type == EV_KEY) continue;  // configured; keys need none
    if (a.code.type == EV_REL) {
      a.raw_min = -350;
      a.raw_max = 350;
      continue;
    }
    if (caps.known && a.code.code < ABS_CNT && caps.abs_range[a.code.code].known) {
      const AbsRange& r = caps.abs_range[a.code.code];
      a.raw_min = r.min;
      a.raw_max = r.max;
      a.flat = r.flat;
    } else {
      table_range(kind, a.code.code, a.raw_min, a.raw_max);
    }
  }
}

double normalise(const AxisBinding& b, int32_t raw, double dead_zone) noexcept {
  const double x = static_cast<double>(raw);
  double n, flat_share;
  if (b.code.type == EV_KEY) return raw != 0 ? 1.0 : 0.0;  // a key held: full deflection
  if (b.code.type == EV_REL) {
    n = x / b.raw_max;
    flat_share = 0;
  } else if (b.one_sided) {
    n = (x - b.raw_min) / (b.raw_max - b.raw_min);
    flat_share = b.flat / (b.raw_max - b.raw_min);
  } else {
    const double half = 0.5 * (b.raw_max - b.raw_min);
    n = (x - 0.5 * (b.raw_max + b.raw_min)) / half;
    flat_share = b.flat / half;
  }
  n = std::clamp(n, b.one_sided ? 0.0 : -1.0, 1.0);
  const double dz = std::clamp(std::max(dead_zone, flat_share), 0.0, 0.95);
  const double mag = std::fabs(n);
  if (mag <= dz) return 0.0;
  return std::copysign((mag - dz) / (1.0 - dz), n);
}

Mapper::Mapper(MappingOptions options) : opt_(std::move(options)) {
  raw_.assign(opt_.axes.size(), 0);
  raw_ns_.assign(opt_.axes.size(), 0);
}

void Mapper::reset() noexcept {
  held_.reset();
  std::fill(raw_.begin(), raw_.end(), 0);
  std::fill(raw_ns_.begin(), raw_ns_.end(), 0);
  last_event_ns_ = 0;
}

void Mapper::feed(const input_event& e, int64_t now_ns, std::vector<Action>& pressed) {
  if (e.type == EV_SYN) {
    if (e.code == SYN_DROPPED) {
      // Events were lost: the state is unknown. Everything counts as released
      // (the deadman too) until the next report.
      reset();
      dropping_ = true;
    } else if (e.code == SYN_REPORT) {
      dropping_ = false;
    }
    last_event_ns_ = now_ns;
    return;
  }
  if (dropping_) return;
  if (e.type != EV_KEY && e.type != EV_REL && e.type != EV_ABS) return;  // EV_MSC scan codes, EV_LED, ...
  last_event_ns_ = now_ns;
  if (e.type == EV_KEY && e.code < KEY_CNT) {
    const bool was = held_.test(e.code);
    held_[e.code] = e.value != 0;
    if (e.value == 1 && !was) {
      for (const auto& b : opt_.buttons) {
        if (b.code.code == e.code) pressed.push_back(b.action);
      }
    }
  }
  for (size_t i = 0; i < opt_.axes.size(); ++i) {
    const auto& a = opt_.axes[i];
    if (a.code.type != e.type || a.code.code != e.code) continue;
    raw_[i] = e.type == EV_KEY ? (e.value != 0 ? 1 : 0) : e.value;
    raw_ns_[i] = now_ns;
  }
}

bool Mapper::deadman() const noexcept {
  for (const auto& b : opt_.buttons) {
    if (b.action == config::TeleopButton::DEADMAN && held_.test(b.code.code)) return true;
  }
  return false;
}

Velocity Mapper::velocity(int64_t now_ns) const noexcept {
  std::array<double, 6> u{};
  for (size_t i = 0; i < opt_.axes.size(); ++i) {
    const auto& a = opt_.axes[i];
    if (a.code.type == EV_REL && now_ns - raw_ns_[i] > opt_.rel_timeout_ns) continue;  // silent: centred
    u[static_cast<size_t>(a.target)] += a.scale * normalise(a, raw_[i], opt_.dead_zone);
  }
  Velocity v;
  double nv = 0, nw = 0;
  for (size_t i = 0; i < 3; ++i) {
    v.v[i] = std::clamp(u[i], -1.0, 1.0) * opt_.max_linear_m_s;
    v.w[i] = std::clamp(u[3 + i], -1.0, 1.0) * opt_.max_angular_rad_s;
    nv += v.v[i] * v.v[i];
    nw += v.w[i] * v.w[i];
  }
  // The maximum speeds bound the norms (a diagonal is not faster).
  nv = std::sqrt(nv);
  nw = std::sqrt(nw);
  if (nv > opt_.max_linear_m_s) {
    for (auto& x : v.v) x *= opt_.max_linear_m_s / nv;
  }
  if (nw > opt_.max_angular_rad_s) {
    for (auto& x : v.w) x *= opt_.max_angular_rad_s / nw;
  }
  return v;
}

}  // namespace pp::teleop
