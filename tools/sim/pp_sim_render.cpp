// pp_sim_render: PNG pictures of the simulated cell's camera views, one per
// task and view, at the start of an episode (seed), after the objects have
// settled for 0.2 s with the arm holding its pose.
//
//   pp_sim_render --out docs/sim [--seed 0] [--size 224] [--tasks push_cube,pick_place,stack]
//                 [--views front,wrist] [--mjcf-dir DIR]
//
// Writes <out>/<task>_<view>.png and prints each file with its intrinsics.

#include <cstdio>
#include <filesystem>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "../common/list_arg.hpp"
#include "pp/sim_world/renderer.hpp"
#include "pp/sim_world/service.hpp"
#include "pp/sim_world/world.hpp"
#include "pp/util/args.hpp"
#include "pp/util/error.hpp"

int main(int argc, char** argv) {
  try {
    pp::Args args(argc, argv, {"out", "seed", "size", "tasks", "views", "mjcf-dir"}, {"help", "shadows"});
    if (args.has("help") || !args.has("out")) {
      std::printf("usage: pp_sim_render --out DIR [--seed 0] [--size 224] [--tasks push_cube,pick_place,stack] "
                  "[--views front,wrist] [--mjcf-dir DIR] [--shadows]\n");
      return args.has("help") ? 0 : 2;
    }
    const std::string out = args.get("out");
    std::filesystem::create_directories(out);
    const int size = static_cast<int>(args.get_int("size", 224));
    const auto tasks = pp::tools::split_list(args.get("tasks", "push_cube,pick_place,stack"));
    const auto views = pp::tools::split_list(args.get("views", "front,wrist"));
    for (const auto& task : tasks) {
      pp::sim_world::WorldOptions o;
      o.mjcf_dir = args.get("mjcf-dir", pp::sim_world::default_mjcf_dir());
      o.task = task;
      pp::sim_world::World world(o);
      world.reset(static_cast<uint64_t>(args.get_int("seed", 0)));
      pp::sim_world::ArmCommand hold;
      hold.q = world.state().q;
      hold.gripper_width_m = world.state().gripper_width_m;
      for (int i = 0; i < 200; ++i) world.step(hold);
      std::vector<pp::sim_world::CameraSpec> specs;
      for (const auto& v : views) specs.push_back({v, size, size});
      pp::sim_world::Renderer r(world, specs, args.has("shadows"));
      std::vector<uint8_t> rgb(static_cast<size_t>(size) * size * 3);
      for (size_t v = 0; v < r.views(); ++v) {
        r.render(v, rgb.data());
        cv::Mat img(size, size, CV_8UC3, rgb.data()), bgr;
        cv::cvtColor(img, bgr, cv::COLOR_RGB2BGR);
        const std::string file = out + "/" + task + "_" + views[v] + ".png";
        if (!cv::imwrite(file, bgr)) throw pp::Error("cannot write " + file);
        const auto k = r.intrinsics(v);
        std::printf("%s  (%dx%d, fx %.1f fy %.1f cx %.1f cy %.1f)\n", file.c_str(), size, size, k.fx, k.fy, k.cx, k.cy);
      }
    }
    return 0;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "pp_sim_render: %s\n", e.what());
    return 2;
  }
}
