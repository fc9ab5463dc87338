// pp_bench_world: the simulated cell's speed on this machine, in process
// (no DDS): physics control cycles per second (1 kHz cycles of two 0.5 ms
// MuJoCo steps with the joint impedance controller), render time per view
// (EGL offscreen, read-back included), and the world rate with two views
// rendered at the observation rate (simulated seconds per wall second).
//
//   pp_bench_world [--task stack] [--cycles 20000] [--renders 100] [--size 224] [--rate-hz 10]

#include <algorithm>
#include <cmath>
#include <chrono>
#include <cstdio>
#include <vector>

#include "pp/sim_world/renderer.hpp"
#include "pp/sim_world/service.hpp"
#include "pp/sim_world/world.hpp"
#include "pp/util/args.hpp"
#include "pp/util/time.hpp"

namespace {

double pct(std::vector<double> v, double p) {
  std::sort(v.begin(), v.end());
  return v[std::min(v.size() - 1, static_cast<size_t>(p * static_cast<double>(v.size())))];
}

}  // namespace

int main(int argc, char** argv) {
  try {
    pp::Args args(argc, argv, {"task", "cycles", "renders", "size", "rate-hz"}, {"help"});
    if (args.has("help")) {
      std::printf("usage: pp_bench_world [--task stack] [--cycles 20000] [--renders 100] [--size 224] [--rate-hz 10]\n");
      return 0;
    }
    pp::sim_world::WorldOptions o;
    o.mjcf_dir = pp::sim_world::default_mjcf_dir();
    o.task = args.get("task", "stack");
    const long long cycles = args.get_int("cycles", 20000);
    const int renders = static_cast<int>(args.get_int("renders", 100));
    const int size = static_cast<int>(args.get_int("size", 224));
    const double rate = args.get_double("rate-hz", 10.0);
    pp::sim_world::World world(o);
    world.reset(0);
    // A slow cosine on every joint, so the arm moves through the cell.
    auto command = [&](long long k) {
      pp::sim_world::ArmCommand c;
      for (size_t j = 0; j < 7; ++j) {
        // starts at rest: velocity 0, acceleration 0.5 rad/s^2 (within every limit)
        c.q[j] = pp::sim_world::kReadyPose[j] + 0.2 * (1 - std::cos(2 * M_PI * 0.25 * static_cast<double>(k) * 1e-3));
      }
      c.gripper_width_m = 0.04;
      return c;
    };
    for (int k = 0; k < 300; ++k) world.step(command(0));  // settle (command(0) is the reset pose)
    int64_t t0 = pp::mono_ns();
    for (long long k = 0; k < cycles; ++k) world.step(command(k));
    const double phys_s = static_cast<double>(pp::mono_ns() - t0) * 1e-9;
    const double cps = static_cast<double>(cycles) / phys_s;
    std::printf("task %s: %lld control cycles in %.3f s: %.0f cycles/s = %.0f MuJoCo steps/s (%.1f us per cycle), "
                "%llu limit violations\n",
                o.task.c_str(), cycles, phys_s, cps, 2 * cps, 1e6 / cps,
                static_cast<unsigned long long>(world.limit_violations()));
    if (!world.fault().empty()) std::printf("  fault: %s\n", world.fault().c_str());

    pp::sim_world::Renderer r(world, {{"front", size, size}, {"wrist", size, size}});
    std::vector<uint8_t> rgb(static_cast<size_t>(size) * size * 3);
    for (size_t v = 0; v < r.views(); ++v) {
      for (int i = 0; i < 5; ++i) r.render(v, rgb.data());  // warm-up
      std::vector<double> ms;
      for (int i = 0; i < renders; ++i) {
        world.step(command(cycles + i));
        const int64_t s = pp::mono_ns();
        r.render(v, rgb.data());
        ms.push_back(static_cast<double>(pp::mono_ns() - s) * 1e-6);
      }
      std::printf("render %s %dx%d: p50 %.2f ms, p90 %.2f ms, max %.2f ms (%d renders, read-back included)\n",
                  r.view(v).name.c_str(), size, size, pct(ms, 0.5), pct(ms, 0.9), pct(ms, 1.0), renders);
    }
    const long long every = std::max<long long>(1, std::llround(1000.0 / rate));
    const long long world_cycles = std::min<long long>(cycles, 10000);
    t0 = pp::mono_ns();
    for (long long k = 0; k < world_cycles; ++k) {
      if (k % every == 0) {
        for (size_t v = 0; v < r.views(); ++v) r.render(v, rgb.data());
      }
      world.step(command(k));
    }
    const double w_s = static_cast<double>(pp::mono_ns() - t0) * 1e-9;
    std::printf("world with 2 views at %.0f Hz: %.2f simulated s per wall s (%lld cycles in %.3f s)\n", rate,
                static_cast<double>(world_cycles) * 1e-3 / w_s, world_cycles, w_s);
    return 0;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "pp_bench_world: %s\n", e.what());
    return 2;
  }
}
