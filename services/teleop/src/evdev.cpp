#include "pp/teleop/evdev.hpp"

#include <fcntl.h>
#include <sys/ioctl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cctype>
#include <cerrno>
#include <cstdio>
#include <cstdlib>
#include <cstring>

#include "pp/util/error.hpp"

namespace pp::teleop {

namespace {

struct NamedCode {
  const char* name;
  uint16_t type, code;
};

constexpr NamedCode kCodes[] = {
#include "codes.inc"
};

template <size_t N>
bool test_bit(const unsigned long (&bits)[N], size_t i) {
  constexpr size_t kBits = sizeof(unsigned long) * 8;
  return i / kBits < N && ((bits[i / kBits] >> (i % kBits)) & 1UL) != 0;
}

constexpr size_t kLongBits = sizeof(unsigned long) * 8;

}  // namespace

const char* to_string(DeviceKind kind) noexcept {
  switch (kind) {
    case config::TeleopConfig::SPACEMOUSE: return "SPACEMOUSE";
    case config::TeleopConfig::GAMEPAD: return "GAMEPAD";
    case config::TeleopConfig::KEYBOARD: return "KEYBOARD";
  }
  return "?";
}

std::optional<Code> parse_code(std::string_view name) {
  for (const auto& c : kCodes) {
    if (name == c.name) return Code{c.type, c.code};
  }
  // A number: an EV_KEY code.
  if (!name.empty() && (std::isdigit(static_cast<unsigned char>(name[0])) != 0)) {
    const std::string s(name);
    char* end = nullptr;
    const unsigned long v = std::strtoul(s.c_str(), &end, 0);
    if (end != nullptr && *end == '\0' && v < KEY_CNT) return Code{EV_KEY, static_cast<uint16_t>(v)};
  }
  return std::nullopt;
}

std::string code_name(Code c) {
  for (const auto& n : kCodes) {
    if (n.type == c.type && n.code == c.code) return n.name;
  }
  char buf[48];
  std::snprintf(buf, sizeof buf, "%s 0x%x",
                c.type == EV_KEY ? "EV_KEY" : c.type == EV_REL ? "EV_REL" : c.type == EV_ABS ? "EV_ABS" : "EV_?",
                static_cast<unsigned>(c.code));
  return buf;
}

bool Capabilities::has(Code c) const noexcept {
  switch (c.type) {
    case EV_KEY: return c.code < KEY_CNT && keys.test(c.code);
    case EV_REL: return c.code < REL_CNT && rel.test(c.code);
    case EV_ABS: return c.code < ABS_CNT && abs.test(c.code);
    default: return false;
  }
}

std::string check_kind(const Capabilities& caps, DeviceKind kind) {
  if (!caps.known) return "";
  switch (kind) {
    case config::TeleopConfig::SPACEMOUSE: {
      bool rel6 = true, abs6 = true;
      for (uint16_t i = 0; i < 6; ++i) {
        rel6 = rel6 && caps.rel.test(REL_X + i);
        abs6 = abs6 && caps.abs.test(ABS_X + i);
      }
      if (rel6 || abs6) return "";
      return "it has neither the six relative axes REL_X..REL_RZ nor the six absolute axes ABS_X..ABS_RZ of a SpaceMouse";
    }
    case config::TeleopConfig::GAMEPAD: {
      if (!caps.abs.test(ABS_X) || !caps.abs.test(ABS_Y)) return "it has no ABS_X/ABS_Y stick";
      bool button = false;
      for (uint16_t b = BTN_JOYSTICK; b < BTN_DIGI; ++b) button = button || caps.keys.test(b);  // joystick + gamepad buttons
      if (!button) return "it has no gamepad or joystick buttons (BTN_SOUTH.., BTN_TRIGGER..)";
      return "";
    }
    case config::TeleopConfig::KEYBOARD: {
      for (uint16_t k : {KEY_Q, KEY_W, KEY_E, KEY_A, KEY_S, KEY_D, KEY_SPACE}) {
        if (!caps.keys.test(k)) return "it has no " + code_name({EV_KEY, k}) + " (not a keyboard)";
      }
      return "";
    }
  }
  return "";
}

std::string open_error(const std::string& path, int err) {
  std::string m = "cannot open input device " + path + ": " + std::strerror(err);
  if (err == EACCES || err == EPERM) {
    m += " (evdev devices belong to group 'input': add the user to it with `sudo usermod -aG input $USER` and log in "
         "again, or add a udev rule giving the device to the user; docs/TELEOP.md)";
  } else if (err == ENOENT || err == ENODEV || err == ENXIO) {
    m += " (list the input devices with `ls -l /dev/input/by-id/` or `cat /proc/bus/input/devices`; is it plugged in?)";
  }
  return m;
}

EventDevice::EventDevice(std::string path, bool grab) : path_(std::move(path)) {
  fd_ = ::open(path_.c_str(), O_RDONLY | O_NONBLOCK | O_CLOEXEC);
  if (fd_ < 0) throw Error(open_error(path_, errno));
  struct stat st{};
  if (::fstat(fd_, &st) == 0) char_device_ = S_ISCHR(st.st_mode);
  if (!char_device_) return;
  // A character device: ask it what it produces.
  int version = 0;
  if (::ioctl(fd_, EVIOCGVERSION, &version) < 0) {
    const int e = errno;
    ::close(fd_);
    fd_ = -1;
    throw Error(path_ + " is a character device but not an evdev input device (EVIOCGVERSION: " + std::strerror(e) +
                "); use a /dev/input/eventN or /dev/input/by-id/*-event-* path");
  }
  caps_.known = true;
  char name[256] = {0};
  if (::ioctl(fd_, EVIOCGNAME(sizeof name - 1), name) >= 0) caps_.name = name;
  unsigned long keys[(KEY_CNT + kLongBits - 1) / kLongBits] = {0};
  unsigned long rel[(REL_CNT + kLongBits - 1) / kLongBits] = {0};
  unsigned long abs[(ABS_CNT + kLongBits - 1) / kLongBits] = {0};
  ::ioctl(fd_, EVIOCGBIT(EV_KEY, sizeof keys), keys);
  ::ioctl(fd_, EVIOCGBIT(EV_REL, sizeof rel), rel);
  ::ioctl(fd_, EVIOCGBIT(EV_ABS, sizeof abs), abs);
  for (size_t i = 0; i < KEY_CNT; ++i) caps_.keys[i] = test_bit(keys, i);
  for (size_t i = 0; i < REL_CNT; ++i) caps_.rel[i] = test_bit(rel, i);
  for (size_t i = 0; i < ABS_CNT; ++i) {
    caps_.abs[i] = test_bit(abs, i);
    if (!caps_.abs[i]) continue;
    input_absinfo ai{};
    if (::ioctl(fd_, EVIOCGABS(i), &ai) >= 0 && ai.maximum > ai.minimum) {
      caps_.abs_range[i] = {ai.minimum, ai.maximum, ai.flat, true};
    }
  }
  if (grab && ::ioctl(fd_, EVIOCGRAB, 1) < 0) {
    const int e = errno;
    ::close(fd_);
    fd_ = -1;
    throw Error("cannot grab input device " + path_ + " (EVIOCGRAB): " + std::strerror(e) +
                (e == EBUSY ? " (another program grabbed it)" : ""));
  }
}

EventDevice::~EventDevice() {
  if (fd_ >= 0) ::close(fd_);
}

std::string EventDevice::describe() const {
  if (char_device_) return "'" + caps_.name + "' (" + path_ + ")";
  struct stat st{};
  const bool fifo = fd_ >= 0 && ::fstat(fd_, &st) == 0 && S_ISFIFO(st.st_mode);
  return std::string(fifo ? "FIFO " : "file ") + path_;
}

EventDevice::Result EventDevice::read(std::vector<input_event>& out) {
  alignas(input_event) unsigned char buf[64 * sizeof(input_event)];
  for (;;) {
    std::memcpy(buf, partial_.data(), partial_len_);
    const ssize_t n = ::read(fd_, buf + partial_len_, sizeof buf - partial_len_);
    if (n < 0) {
      if (errno == EINTR) continue;
      if (errno == EAGAIN || errno == EWOULDBLOCK) return Result::kOk;
      errno_ = errno;
      return Result::kError;
    }
    if (n == 0) return Result::kEof;
    const size_t total = partial_len_ + static_cast<size_t>(n);
    const size_t whole = total / sizeof(input_event);
    for (size_t i = 0; i < whole; ++i) {
      input_event e;
      std::memcpy(&e, buf + i * sizeof(input_event), sizeof e);
      out.push_back(e);
    }
    partial_len_ = total - whole * sizeof(input_event);
    std::memcpy(partial_.data(), buf + whole * sizeof(input_event), partial_len_);
  }
}

}  // namespace pp::teleop
