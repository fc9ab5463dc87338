#pragma once
/// @file
/// Linux evdev input: `struct input_event` records from /dev/input/eventN,
/// or from any file descriptor producing them (a FIFO or a regular file: the
/// scripted input device of the tests, a replay). Code names, the device's
/// capabilities (EVIOCGBIT) and the check that a device is of the configured
/// kind.

#include <linux/input.h>

#include <array>
#include <bitset>
#include <cstdint>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "teleop.pb.h"

namespace pp::teleop {

using DeviceKind = config::TeleopConfig::DeviceKind;
const char* to_string(DeviceKind kind) noexcept;

/// An event type and code, e.g. {EV_KEY, BTN_0}.
struct Code {
  uint16_t type = 0, code = 0;
  bool operator==(const Code&) const = default;
};

/// "REL_X", "ABS_RY", "KEY_W", "BTN_SOUTH" (and the aliases BTN_A, BTN_B,
/// BTN_X, BTN_Y), or a number ("0x130", "304": an EV_KEY code). nullopt
/// when unknown.
std::optional<Code> parse_code(std::string_view name);
/// The name of a code ("KEY_W"), or "EV_KEY 0x1ff" when not in the table.
std::string code_name(Code c);

struct AbsRange {
  int32_t min = 0, max = 0, flat = 0;
  bool known = false;
};

/// What a character device says it produces. `known` is false for FIFOs
/// and regular files (nothing to ask; never checked).
struct Capabilities {
  bool known = false;
  std::string name;  ///< EVIOCGNAME
  std::bitset<KEY_CNT> keys;
  std::bitset<REL_CNT> rel;
  std::bitset<ABS_CNT> abs;
  std::array<AbsRange, ABS_CNT> abs_range{};
  bool has(Code c) const noexcept;
};

/// Empty when `caps` fit `kind` (or are not known), else what is missing.
/// SPACEMOUSE: REL_X..REL_RZ or ABS_X..ABS_RZ; GAMEPAD: ABS_X, ABS_Y and a
/// gamepad or joystick button; KEYBOARD: the letter keys.
std::string check_kind(const Capabilities& caps, DeviceKind kind);

/// An open input source. Non-blocking: read() takes what is there.
class EventDevice {
 public:
  /// Opens `path` read-only, non-blocking. Throws pp::Error naming the path,
  /// the errno text and, for EACCES, the `input` group permission.
  /// `grab`: EVIOCGRAB on a character device (failure throws).
  explicit EventDevice(std::string path, bool grab = false);
  ~EventDevice();
  EventDevice(const EventDevice&) = delete;
  EventDevice& operator=(const EventDevice&) = delete;

  const std::string& path() const noexcept { return path_; }
  int fd() const noexcept { return fd_; }
  bool is_char_device() const noexcept { return char_device_; }
  const Capabilities& caps() const noexcept { return caps_; }
  /// "'SpaceMouse Compact' (/dev/input/event5)" or "FIFO /tmp/x".
  std::string describe() const;

  enum class Result { kOk, kEof, kError };
  /// Appends every complete record available now to `out` (a partial
  /// record waits for its rest). kEof: the writer closed (FIFO), the file
  /// ended; kError: `error()` holds errno (ENODEV: unplugged).
  Result read(std::vector<input_event>& out);
  int error() const noexcept { return errno_; }

 private:
  std::string path_;
  int fd_ = -1;
  bool char_device_ = false;
  Capabilities caps_;
  std::array<unsigned char, sizeof(input_event)> partial_{};
  size_t partial_len_ = 0;
  int errno_ = 0;
};

/// The message of an open failure of `path` with `err` (errno): the errno
/// text and what to do about it.
std::string open_error(const std::string& path, int err);

}  // namespace pp::teleop
