#include "top.hpp"

#include <poll.h>
#include <sys/ioctl.h>
#include <termios.h>
#include <unistd.h>

#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <ctime>
#include <filesystem>
#include <string>

#include "monitor.hpp"
#include "pp/util/process.hpp"
#include "pp/util/time.hpp"

namespace pp::tools {

namespace {

termios g_saved{};  // the terminal's settings before top, for the atexit hook

// Keys without Enter and without echo while alive; Ctrl-C still raises SIGINT.
class RawTerminal {
 public:
  RawTerminal() {
    if (!isatty(STDIN_FILENO) || tcgetattr(STDIN_FILENO, &saved_) != 0) return;
    termios t = saved_;
    t.c_lflag &= static_cast<tcflag_t>(~(ICANON | ECHO));
    t.c_cc[VMIN] = 0;
    t.c_cc[VTIME] = 0;
    active_ = tcsetattr(STDIN_FILENO, TCSANOW, &t) == 0;
    if (active_) {
      // Also restored by exit(), which skips this destructor.
      g_saved = saved_;
      std::atexit([] { tcsetattr(STDIN_FILENO, TCSANOW, &g_saved); });
    }
  }
  ~RawTerminal() {
    if (active_) tcsetattr(STDIN_FILENO, TCSANOW, &saved_);
  }
  bool active() const noexcept { return active_; }
  RawTerminal(const RawTerminal&) = delete;
  RawTerminal& operator=(const RawTerminal&) = delete;

 private:
  termios saved_{};
  bool active_ = false;
};

// The alternate screen and a hidden cursor on a terminal, restored on exit.
class Screen {
 public:
  Screen() : tty_(isatty(STDOUT_FILENO) != 0) {
    if (tty_) std::fputs("\x1b[?1049h\x1b[?25l", stdout);
  }
  ~Screen() {
    if (tty_) std::fputs("\x1b[?25h\x1b[?1049l", stdout);
    std::fflush(stdout);
  }
  Screen(const Screen&) = delete;
  Screen& operator=(const Screen&) = delete;
  bool tty() const noexcept { return tty_; }
  int columns() const {
    winsize w{};
    if (tty_ && ioctl(STDOUT_FILENO, TIOCGWINSZ, &w) == 0 && w.ws_col > 0) return w.ws_col;
    return 160;
  }

 private:
  bool tty_;
};

// True when 'q' or 'Q' was typed (stdin readable without blocking).
bool quit_key() {
  pollfd p{STDIN_FILENO, POLLIN, 0};
  if (poll(&p, 1, 0) <= 0 || !(p.revents & POLLIN)) return false;
  char c[64];
  const ssize_t n = read(STDIN_FILENO, c, sizeof c);
  for (ssize_t i = 0; i < n; ++i) {
    if (c[i] == 'q' || c[i] == 'Q') return true;
  }
  return false;
}

std::string clock_text() {
  const time_t t = time(nullptr);
  tm local{};
  localtime_r(&t, &local);
  char b[16];
  std::strftime(b, sizeof b, "%H:%M:%S", &local);
  return b;
}

}  // namespace

int cmd_top(pp::dds::Participant& participant, const pp::Args& args, Shutdown& shutdown) {
  const double period_s = args.get_double("period-s", 1.0);
  if (!(period_s >= 0.1 && period_s <= 60)) throw ConfigError("flag --period-s: expected 0.1..60");
  const long long count = args.get_int("count", 0);
  const double timeout_s = args.get_double("timeout-s", 0);
  launch::Monitor monitor(participant);
  RawTerminal raw;
  Screen screen;
  const int64_t t0 = mono_ns(), period = static_cast<int64_t>(period_s * 1e9);
  int64_t next = t0;
  long long shown = 0;
  // A closed pipe (ppctl top | head) ends the loop through a failed write,
  // not SIGPIPE, so the terminal is restored.
  std::signal(SIGPIPE, SIG_IGN);
  while (!shutdown.requested()) {
    if (timeout_s > 0 && static_cast<double>(mono_ns() - t0) / 1e9 >= timeout_s) break;
    if (raw.active() && quit_key()) break;  // stdin is read only when it is this terminal
    if (mono_ns() >= next) {
      next += period;
      ++shown;
      const std::string body = monitor.screen(screen.columns());
      if (screen.tty()) {
        std::printf("\x1b[H\x1b[2J%s\nrefreshed %s (screen %lld, every %.1f s)\n", body.c_str(), clock_text().c_str(), shown,
                    period_s);
      } else {
        std::printf("--- screen %lld %s\n%s", shown, clock_text().c_str(), body.c_str());
      }
      if (std::fflush(stdout) != 0 || std::ferror(stdout)) break;  // the reader went away
      if (count > 0 && shown >= count) break;
    }
    monitor.poll(50 * kNsPerMs);
  }
  return 0;
}

int cmd_latency(pp::dds::Participant& participant, const pp::Args& args, Shutdown& shutdown) {
  if (!args.has("out")) throw ConfigError("ppctl latency: --out DIR is required");
  const std::string out = args.get("out");
  const double seconds = args.get_double("seconds", 10);
  if (!(seconds > 0 && seconds <= 86400)) throw ConfigError("flag --seconds: expected 0..86400 s");
  launch::Monitor monitor(participant);
  monitor.keep_timeline(4u << 20);
  const int64_t t0 = mono_ns();
  int64_t next_line = t0 + kNsPerS;
  const bool progress = isatty(STDERR_FILENO) != 0;
  while (!shutdown.requested() && static_cast<double>(mono_ns() - t0) / 1e9 < seconds) {
    monitor.poll(100 * kNsPerMs);
    if (progress && mono_ns() >= next_line) {
      next_line += kNsPerS;
      std::fprintf(stderr, "\rppctl latency: %.0f / %.0f s, %llu features, %llu chunks", static_cast<double>(mono_ns() - t0) / 1e9,
                   seconds, static_cast<unsigned long long>(monitor.features()),
                   static_cast<unsigned long long>(monitor.chunks()));
    }
  }
  if (progress) std::fprintf(stderr, "\n");
  const double duration = static_cast<double>(mono_ns() - t0) / 1e9;
  monitor.write_latency_report(out, duration);
  std::printf("%s", monitor.summary(duration).c_str());
  std::printf("\nwrote %s/latency.json and %s/timeline.csv\n", out.c_str(), out.c_str());
  if (monitor.features() == 0 && monitor.chunks() == 0) {
    std::fprintf(stderr, "ppctl latency: no PatchFeatures or ActionChunk arrived in %.0f s (domain, partition?)\n", duration);
    return 1;
  }
  if (!args.has("no-plot")) {
    const std::string script = args.get("plot-script", PP_PLOT_LATENCY);
    if (!std::filesystem::exists(script)) {
      std::fprintf(stderr, "ppctl latency: %s not found: no PNG (--plot-script PATH, or run it on the files above)\n",
                   script.c_str());
      return 0;
    }
    pp::ChildProcess plot({"/usr/bin/python3", script, out});
    if (!plot.wait_for(120000) || plot.exit_code() != 0) {
      std::fprintf(stderr, "ppctl latency: %s %s failed (exit %d): the JSON and CSV are written, no PNG\n", script.c_str(),
                   out.c_str(), plot.exit_code());
      return 1;
    }
  }
  return 0;
}

}  // namespace pp::tools
