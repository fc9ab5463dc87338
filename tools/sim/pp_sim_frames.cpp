// pp_sim_frames: a labelled image set of the simulated cell, for
// self-supervised pretraining of a frozen encoder and for probing what its
// features carry. Not demonstrations: each frame is a fresh scene (objects
// placed from its seed, as an episode starts) with the arm posed at a
// random hand-down TCP pose above the table (by IK), half of them near the
// first cube, then 0.15 s of physics holding that pose so contacts settle.
// The labels are read after the settling, from the same state the picture
// shows.
//
//   pp_sim_frames --out FILE.hdf5 [--frames 3000] [--first-seed 100000] [--size 112]
//                 [--tasks push_cube,pick_place] [--views front,wrist] [--mjcf-dir DIR]
//
// FILE.hdf5: images_<view> uint8 [N, H, W, 3]; objects float32 [N, 2, 3]
// (cube_a, cube_b or its target: the first two of the task's objects and
// targets, positions in the robot base frame, m); tcp float32 [N, 3];
// gripper_width float32 [N]; seed int64 [N]; task_index int64 [N] with
// the attribute `tasks` (comma separated). Frame i uses seed first-seed + i
// and task tasks[i % tasks]. Keep first-seed away from the seeds of
// recorded demonstrations and of evaluation.

#include <cmath>
#include <cstdio>
#include <filesystem>

#include "../common/list_arg.hpp"
#include "pp/franka_bridge/kinematics.hpp"
#include "pp/franka_bridge/robot.hpp"
#include "pp/h5/h5.hpp"
#include "pp/sim_world/renderer.hpp"
#include "pp/sim_world/service.hpp"
#include "pp/sim_world/world.hpp"
#include "pp/util/args.hpp"
#include "pp/util/error.hpp"

namespace {

// Hand pointing down (TCP z along -z of the base), turned by `yaw` about z.
pp::franka_bridge::Pose hand_down(const pp::franka_bridge::Vec3& p, double yaw) {
  const double c = std::cos(yaw), s = std::sin(yaw);
  // columns: x = (c, s, 0), y = (s, -c, 0), z = (0, 0, -1)
  return {c, s, 0, 0, s, -c, 0, 0, 0, 0, -1, 0, p[0], p[1], p[2], 1};
}

}  // namespace

int main(int argc, char** argv) {
  try {
    pp::Args args(argc, argv, {"out", "frames", "first-seed", "size", "tasks", "views", "mjcf-dir"}, {"help"});
    if (args.has("help") || !args.has("out")) {
      std::printf("usage: pp_sim_frames --out FILE.hdf5 [--frames 3000] [--first-seed 100000] [--size 112]\n"
                  "                     [--tasks push_cube,pick_place] [--views front,wrist] [--mjcf-dir DIR]\n");
      return args.has("help") ? 0 : 2;
    }
    const std::string out = args.get("out");
    const long long n = args.get_int("frames", 3000);
    if (n < 1) throw pp::ConfigError("--frames: expected >= 1, got " + std::to_string(n));
    const long long first_seed = args.get_int("first-seed", 100000);
    const int size = static_cast<int>(args.get_int("size", 112));
    const auto tasks = pp::tools::split_list(args.get("tasks", "push_cube,pick_place"));
    const auto views = pp::tools::split_list(args.get("views", "front,wrist"));
    if (tasks.empty() || views.empty()) throw pp::ConfigError("--tasks and --views: expected at least one name each");

    std::vector<std::unique_ptr<pp::sim_world::World>> worlds;
    std::vector<std::unique_ptr<pp::sim_world::Renderer>> renderers;
    for (const auto& t : tasks) {
      pp::sim_world::WorldOptions o;
      o.mjcf_dir = args.get("mjcf-dir", pp::sim_world::default_mjcf_dir());
      o.task = t;
      worlds.push_back(std::make_unique<pp::sim_world::World>(o));
      std::vector<pp::sim_world::CameraSpec> specs;
      for (const auto& v : views) specs.push_back({v, size, size});
      renderers.push_back(std::make_unique<pp::sim_world::Renderer>(*worlds.back(), specs));
    }

    if (std::filesystem::path(out).has_parent_path()) std::filesystem::create_directories(std::filesystem::path(out).parent_path());
    pp::h5::File file(out + ".partial", pp::h5::File::Mode::kCreate);
    const pp::h5::Group root = file.root();
    std::string joined;
    for (const auto& t : tasks) joined += (joined.empty() ? "" : ",") + t;
    root.set_attr("tasks", joined);
    root.set_attr("producer", std::string("pp_sim_frames"));
    root.set_attr("first_seed", static_cast<int64_t>(first_seed));
    std::vector<pp::h5::RowWriter> images;
    for (const auto& v : views) images.emplace_back(root, "images_" + v, pp::h5::Type::kU8, std::vector<int64_t>{size, size, 3});
    pp::h5::RowWriter objects(root, "objects", pp::h5::Type::kF32, {2, 3}, 256);
    pp::h5::RowWriter tcp(root, "tcp", pp::h5::Type::kF32, {3}, 256);
    pp::h5::RowWriter grip(root, "gripper_width", pp::h5::Type::kF32, {}, 256);
    pp::h5::RowWriter seeds(root, "seed", pp::h5::Type::kI64, {}, 256);
    pp::h5::RowWriter task_index(root, "task_index", pp::h5::Type::kI64, {}, 256);

    const auto limits = pp::franka_bridge::panda_limits();
    std::vector<uint8_t> rgb(static_cast<size_t>(size) * size * 3);
    long long ik_failed = 0;
    for (long long i = 0; i < n; ++i) {
      const size_t ti = static_cast<size_t>(i) % tasks.size();
      auto& world = *worlds[ti];
      const uint64_t seed = static_cast<uint64_t>(first_seed + i);
      world.reset(seed);
      pp::sim_world::Rng rng(seed ^ 0x5EEDF4A3E5ull);
      auto uni = [&](double a, double b) { return a + (b - a) * rng.uniform(); };
      const auto ts = world.task_state();
      pp::franka_bridge::Vec3 p;
      if (rng.uniform() < 0.5 && !ts.objects.empty()) {
        const auto& c = ts.objects[0].p;
        p = {c[0] + uni(-0.06, 0.06), c[1] + uni(-0.06, 0.06), uni(0.06, 0.20)};
      } else {
        p = {uni(0.35, 0.65), uni(-0.25, 0.25), uni(0.08, 0.40)};
      }
      const auto ik = pp::franka_bridge::inverse_kinematics(hand_down(p, uni(-M_PI / 4, M_PI / 4)),
                                                            pp::sim_world::kReadyPose, limits);
      if (!ik.converged) ++ik_failed;  // the closest pose IK found is still a valid picture
      world.teleport(ik.q);
      pp::sim_world::ArmCommand hold;
      hold.q = ik.q;
      hold.gripper_width_m = uni(0.0, 0.08);
      for (int k = 0; k < 150; ++k) world.step(hold);
      auto& r = *renderers[ti];
      for (size_t v = 0; v < r.views(); ++v) {
        r.render(v, rgb.data());
        images[v].append(rgb.data());
      }
      const auto after = world.task_state();
      float obj[2][3]{};
      for (size_t k = 0; k < 2; ++k) {
        const pp::sim_world::Pose3* src = nullptr;
        if (k < after.objects.size()) {
          src = &after.objects[k];
        } else if (k - after.objects.size() < after.targets.size()) {
          src = &after.targets[k - after.objects.size()];
        }
        if (src != nullptr) {
          for (int j = 0; j < 3; ++j) obj[k][j] = static_cast<float>(src->p[static_cast<size_t>(j)]);
        }
      }
      objects.append(obj);
      const auto t = world.tcp_position();
      const float tf[3] = {static_cast<float>(t[0]), static_cast<float>(t[1]), static_cast<float>(t[2])};
      tcp.append(tf);
      const float g = static_cast<float>(world.state().gripper_width_m);
      grip.append(&g);
      const int64_t s = static_cast<int64_t>(seed), tix = static_cast<int64_t>(ti);
      seeds.append(&s);
      task_index.append(&tix);
      if ((i + 1) % 250 == 0 || i + 1 == n) {
        std::printf("pp_sim_frames: %lld/%lld frames\n", i + 1, n);
        std::fflush(stdout);
      }
    }
    root.set_attr("ik_not_converged", static_cast<int64_t>(ik_failed));
    images.clear();
    objects = {};
    tcp = {};
    grip = {};
    seeds = {};
    task_index = {};
    file.close_and_sync();
    std::filesystem::rename(out + ".partial", out);
    std::printf("pp_sim_frames: wrote %s (%lld frames, %zu views at %dx%d; IK did not converge for %lld)\n", out.c_str(), n,
                views.size(), size, size, ik_failed);
    return 0;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "pp_sim_frames: %s\n", e.what());
    return 2;
  }
}
