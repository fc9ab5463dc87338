// pp_camera_encoder: captures the cell's cameras, runs the ViT, publishes
// PatchFeatures.
//
//   pp_camera_encoder --config deploy/camera_encoder.pbtxt [--set field.path=value]...

#include <cstdio>
#include <mutex>
#include <optional>

#include "camera_encoder.pb.h"
#include "pp/camera_encoder/service.hpp"
#include "pp/config/config.hpp"
#include "pp/log/log.hpp"
#include "pp/util/args.hpp"
#include "pp/util/error.hpp"
#include "pp/util/process.hpp"

int main(int argc, char** argv) {
  try {
    pp::Args args(argc, argv, {"config", "set"}, {"help"});
    if (args.has("help") || !args.has("config")) {
      std::printf("usage: pp_camera_encoder --config FILE [--set field.path=value]...\n");
      return args.has("help") ? 0 : 2;
    }
    pp::config::CameraEncoderConfig cfg;
    pp::config::load(args.get("config"), args.values("set"), cfg);
    pp::log::init("camera_encoder", cfg.log().level());
    // Declared before the signal thread, so that thread is joined before the
    // service is destroyed; the mutex orders stop() against construction.
    std::optional<pp::camera_encoder::EncoderService> svc;
    std::mutex svc_mutex;
    bool stop_requested = false;
    // Before any other thread starts: every thread inherits the blocked signals.
    pp::ShutdownSignal signals([&](int sig) {
      spdlog::info("signal {}: stopping", sig);
      std::lock_guard<std::mutex> lock(svc_mutex);
      stop_requested = true;
      if (svc) svc->stop();
    });
    {
      std::lock_guard<std::mutex> lock(svc_mutex);
      svc.emplace(cfg);
      if (stop_requested) svc->stop();
    }
    return svc->run();
  } catch (const pp::Error& e) {
    std::fprintf(stderr, "pp_camera_encoder: %s\n", e.what());
    return 2;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "pp_camera_encoder: unexpected error: %s\n", e.what());
    return 3;
  }
}
