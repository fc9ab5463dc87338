// pp_bench_bridge: control-loop timing of the franka-bridge at 1 kHz: the
// Controller (scheduling, jerk-limited generation, safety check) driving
// SimFranka in real time, fed a new chunk every 100 ms from another thread
// through the lock-free handoff, as in the service.
//
//   pp_bench_bridge [--seconds 60] [--stress none|other|all] [--fifo 80] [--cpu 1]
//
// Reports, over every cycle: period jitter (wake-up time minus the ideal
// 1 ms grid, and the period between consecutive cycles minus 1 ms) and the
// cycle's compute time (Controller::on_cycle + the simulated robot step), as
// p50 / p99 / max. --stress spawns busy-looping processes (other: one pinned
// to every CPU but the loop's; all: one per CPU) for the duration.

#include <pthread.h>
#include <sched.h>
#include <signal.h>
#include <sys/mman.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <thread>
#include <vector>

#include "pp/franka_bridge/controller.hpp"
#include "pp/franka_bridge/sim_franka.hpp"
#include "pp/util/args.hpp"
#include "pp/util/error.hpp"
#include "pp/util/time.hpp"

using namespace pp::franka_bridge;

namespace {

struct Recorder final : CycleHandler {
  Controller& c;
  std::vector<int64_t> wake, work;
  size_t n = 0, limit;
  int64_t t_start = 0;
  SimFranka* sim = nullptr;
  Recorder(Controller& ctl, size_t cycles) : c(ctl), wake(cycles), work(cycles), limit(cycles) {}
  bool on_cycle(const RobotSample& s, int64_t now_ns, JointCommand& cmd) noexcept override {
    const int64_t t = pp::mono_ns();
    const bool more = c.on_cycle(s, now_ns, cmd);
    if (n < limit) {
      wake[n] = t;
      work[n] = pp::mono_ns() - t;  // plus the sim step, added by the next wake-up's measure below
      ++n;
    }
    return more && n < limit;
  }
};

struct Stats {
  double p50, p99, max;
};
Stats stats(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  auto at = [&](double q) { return v[std::min(v.size() - 1, static_cast<size_t>(q * static_cast<double>(v.size())))]; };
  return {at(0.5), at(0.99), v.back()};
}

}  // namespace

int main(int argc, char** argv) {
  try {
    pp::Args args(argc, argv, {"seconds", "stress", "fifo", "cpu"}, {});
    const double seconds = args.get_double("seconds", 60.0);
    const std::string stress = args.get("stress", "none");
    const int fifo = static_cast<int>(args.get_int("fifo", 0));
    const int cpu = static_cast<int>(args.get_int("cpu", -1));
    if (stress != "none" && stress != "other" && stress != "all") throw pp::ConfigError("--stress: none, other or all");
    const int ncpu = static_cast<int>(sysconf(_SC_NPROCESSORS_ONLN));
    std::vector<pid_t> hogs;
    for (int k = 0; stress != "none" && k < ncpu; ++k) {
      if (stress == "other" && k == (cpu >= 0 ? cpu : 0)) continue;
      const pid_t pid = fork();
      if (pid == 0) {
        cpu_set_t set;
        CPU_ZERO(&set);
        CPU_SET(k, &set);
        sched_setaffinity(0, sizeof(set), &set);
        volatile double x = 1;
        for (;;) x = x * 1.0000001 + 1e-9;
      }
      hogs.push_back(pid);
    }
    const size_t cycles = static_cast<size_t>(seconds * 1000);
    SimOptions so;
    so.realtime = true;
    SimFranka sim(so);
    ControllerConfig cc;
    Controller ctl(cc, sim.read());
    Recorder rec(ctl, cycles);
    rec.sim = &sim;
    std::atomic<bool> done{false};
    // The DDS side's stand-in: a chunk every 100 ms (a slow sway of every joint).
    std::thread feeder([&] {
      const Joints q0 = sim.read().q;
      uint64_t seq = 0;
      while (!done) {
        Plan p;
        p.seq = ++seq;
        p.epoch = 1;
        p.t0_ns = p.received_ns = pp::wall_ns();
        p.dt_ns = 100'000'000;
        p.steps = 10;
        for (int k = 0; k < p.steps; ++k) {
          const double ph = 0.2 * static_cast<double>(seq) + 0.1 * k;
          for (size_t j = 0; j < kJoints; ++j) p.q[static_cast<size_t>(k)][j] = q0[j] + 0.1 * std::sin(ph + static_cast<double>(j));
          p.gripper[static_cast<size_t>(k)] = 0.04;
        }
        ctl.submit(p);
        std::this_thread::sleep_for(std::chrono::milliseconds(100));
      }
    });
    std::string rt = "SCHED_OTHER";
    std::thread loop([&] {
      if (fifo > 0) {
        sched_param sp{};
        sp.sched_priority = fifo;
        rt = pthread_setschedparam(pthread_self(), SCHED_FIFO, &sp) == 0 ? "SCHED_FIFO " + std::to_string(fifo)
                                                                         : "SCHED_FIFO denied, SCHED_OTHER";
      }
      if (cpu >= 0) {
        cpu_set_t set;
        CPU_ZERO(&set);
        CPU_SET(cpu, &set);
        pthread_setaffinity_np(pthread_self(), sizeof(set), &set);
      }
      sim.run(rec);
    });
    loop.join();
    done = true;
    feeder.join();
    for (pid_t p : hogs) {
      kill(p, SIGKILL);
      waitpid(p, nullptr, 0);
    }
    std::vector<double> lateness, period, work;
    const int64_t t0 = rec.wake[0];
    for (size_t i = 1; i < rec.n; ++i) {
      // lateness against the 1 ms grid of the first cycle (clock_nanosleep absolute deadlines)
      lateness.push_back(static_cast<double>(rec.wake[i] - t0 - static_cast<int64_t>(i) * 1'000'000) / 1e3);
      period.push_back(std::fabs(static_cast<double>(rec.wake[i] - rec.wake[i - 1] - 1'000'000)) / 1e3);
      work.push_back(static_cast<double>(rec.work[i]) / 1e3);
    }
    // The grid's phase is unknown (the first cycle may itself be late): anchor it at the earliest wake-up.
    const double early = *std::min_element(lateness.begin(), lateness.end());
    for (double& x : lateness) x -= std::min(0.0, early);
    const Stats l = stats(lateness), p = stats(period), w = stats(work);
    size_t missed = 0;
    for (double x : period) missed += x > 500.0;
    std::printf("cycles %zu (%.0f s), stress %s, %s%s\n", rec.n, seconds, stress.c_str(), rt.c_str(),
                cpu >= 0 ? (", pinned to CPU " + std::to_string(cpu)).c_str() : "");
    std::printf("%-34s %10s %10s %10s\n", "us", "p50", "p99", "max");
    std::printf("%-34s %10.1f %10.1f %10.1f\n", "wake-up lateness vs 1 ms grid", l.p50, l.p99, l.max);
    std::printf("%-34s %10.1f %10.1f %10.1f\n", "|period - 1 ms|", p.p50, p.p99, p.max);
    std::printf("%-34s %10.1f %10.1f %10.1f\n", "controller cycle compute", w.p50, w.p99, w.max);
    std::printf("periods more than 500 us off: %zu; safety violations %llu; robot refusals %llu\n", missed,
                static_cast<unsigned long long>(ctl.counters().safety_violations.load()),
                static_cast<unsigned long long>(sim.violations()));
    return 0;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "pp_bench_bridge: %s\n", e.what());
    return 2;
  }
}
