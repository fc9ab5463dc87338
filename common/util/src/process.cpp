#include "pp/util/process.hpp"

#include <fcntl.h>
#include <pthread.h>
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <limits.h>

#include "pp/util/error.hpp"
#include "pp/util/time.hpp"

extern char** environ;

namespace pp {

ChildProcess::ChildProcess(const std::vector<std::string>& argv, const std::string& stdout_path) {
  if (argv.empty()) throw Error("ChildProcess: empty argument list");
  std::vector<char*> args;
  args.reserve(argv.size() + 1);
  for (const auto& a : argv) args.push_back(const_cast<char*>(a.c_str()));
  args.push_back(nullptr);

  posix_spawn_file_actions_t actions;
  posix_spawn_file_actions_init(&actions);
  if (!stdout_path.empty()) {
    posix_spawn_file_actions_addopen(&actions, STDOUT_FILENO, stdout_path.c_str(),
                                     O_WRONLY | O_CREAT | O_APPEND, 0644);  // a restarted process keeps its predecessor's log
    posix_spawn_file_actions_adddup2(&actions, STDOUT_FILENO, STDERR_FILENO);
  }
  // The child starts with SIGINT/SIGTERM unblocked even if the parent blocks them.
  posix_spawnattr_t attr;
  posix_spawnattr_init(&attr);
  sigset_t none;
  sigemptyset(&none);
  posix_spawnattr_setsigmask(&attr, &none);
  posix_spawnattr_setflags(&attr, POSIX_SPAWN_SETSIGMASK);
  int rc = posix_spawn(&pid_, args[0], &actions, &attr, args.data(), environ);
  posix_spawn_file_actions_destroy(&actions);
  posix_spawnattr_destroy(&attr);
  if (rc != 0) throw Error("cannot start '" + argv[0] + "': " + std::strerror(rc));
}

ChildProcess::~ChildProcess() {
  if (running()) {
    ::kill(pid_, SIGKILL);
    wait_for(5000);
  }
}

void ChildProcess::signal(int sig) noexcept {
  if (exit_code_ < 0 && pid_ > 0) ::kill(pid_, sig);
}

bool ChildProcess::running() {
  if (exit_code_ >= 0 || pid_ <= 0) return false;
  return !wait_for(0);
}

bool ChildProcess::wait_for(int timeout_ms) {
  if (exit_code_ >= 0) return true;
  const int64_t deadline = mono_ns() + int64_t{timeout_ms} * kNsPerMs;
  for (;;) {
    int status = 0;
    pid_t r = ::waitpid(pid_, &status, WNOHANG);
    if (r == pid_) {
      exit_code_ = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
      return true;
    }
    if (r < 0 && errno != EINTR) {
      exit_code_ = 255;
      return true;
    }
    if (mono_ns() >= deadline) return false;
    // Reaping a child has no event we can wait on portably without owning
    // SIGCHLD; a short sleep here is in test and launcher code only.
    ::usleep(2000);
  }
}

std::string self_executable() {
  char buf[PATH_MAX];
  ssize_t n = ::readlink("/proc/self/exe", buf, sizeof(buf) - 1);
  if (n <= 0) throw Error("cannot read /proc/self/exe");
  return std::string(buf, static_cast<size_t>(n));
}

ShutdownSignal::ShutdownSignal(std::function<void(int)> on_signal) : on_signal_(std::move(on_signal)) {
  sigset_t set;
  sigemptyset(&set);
  sigaddset(&set, SIGINT);
  sigaddset(&set, SIGTERM);
  pthread_sigmask(SIG_BLOCK, &set, nullptr);
  thread_ = std::thread([this, set] {
    for (;;) {
      int sig = 0;
      if (sigwait(&set, &sig) != 0) continue;
      if (stopping_.load()) return;
      requested_.store(true);
      if (on_signal_) on_signal_(sig);
    }
  });
}

ShutdownSignal::~ShutdownSignal() {
  stopping_.store(true);
  pthread_kill(thread_.native_handle(), SIGTERM);
  thread_.join();
}

}  // namespace pp
