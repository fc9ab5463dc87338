#pragma once
/// @file
/// Child processes and signal handling for services, the demo launcher and
/// the integration tests.

#include <sys/types.h>

#include <atomic>
#include <functional>
#include <string>
#include <thread>
#include <vector>

namespace pp {

/// A child process started with posix_spawn. The destructor kills (SIGKILL)
/// and reaps a child that is still running, so a failing test never leaks one.
class ChildProcess {
 public:
  /// Starts `argv[0]` with arguments. `stdout_path`, when not empty, receives
  /// the child's stdout and stderr. Throws pp::Error if the spawn fails.
  explicit ChildProcess(const std::vector<std::string>& argv, const std::string& stdout_path = "");
  ~ChildProcess();
  ChildProcess(const ChildProcess&) = delete;
  ChildProcess& operator=(const ChildProcess&) = delete;

  pid_t pid() const noexcept { return pid_; }
  /// Sends `sig` to the child (no effect once reaped).
  void signal(int sig) noexcept;
  /// Waits up to `timeout_ms` for the child to exit. Returns true once it
  /// has; `exit_code()` then holds its status (128 + signal if killed).
  bool wait_for(int timeout_ms);
  bool running();
  int exit_code() const noexcept { return exit_code_; }

 private:
  pid_t pid_ = -1;
  int exit_code_ = -1;
};

/// Path of the running executable (/proc/self/exe).
std::string self_executable();

/// Blocks SIGINT and SIGTERM in the calling thread (call it in main before
/// any thread starts, so every thread inherits the mask) and runs `on_signal`
/// from a dedicated thread when one arrives. `on_signal` may do anything a
/// normal thread may (log, trigger a DDS guard condition).
class ShutdownSignal {
 public:
  explicit ShutdownSignal(std::function<void(int)> on_signal);
  ~ShutdownSignal();
  ShutdownSignal(const ShutdownSignal&) = delete;
  ShutdownSignal& operator=(const ShutdownSignal&) = delete;
  bool requested() const noexcept { return requested_.load(); }

 private:
  std::function<void(int)> on_signal_;
  std::atomic<bool> requested_{false};
  std::atomic<bool> stopping_{false};
  std::thread thread_;
};

}  // namespace pp
