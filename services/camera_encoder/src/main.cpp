// pp_camera_encoder: captures the cell's cameras, runs the ViT, publishes
// PatchFeatures.
//
//   pp_camera_encoder --config deploy/camera_encoder.pbtxt [--set field.path=value]...

#include <cstdio>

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
    std::atomic<pp::camera_encoder::EncoderService*> service{nullptr};
    // Before any thread starts: every thread inherits the blocked signals.
    pp::ShutdownSignal signals([&](int sig) {
      spdlog::info("signal {}: stopping", sig);
      if (auto* s = service.load()) s->stop();
    });
    pp::camera_encoder::EncoderService svc(cfg);
    service = &svc;
    if (signals.requested()) svc.stop();
    const int rc = svc.run();
    service = nullptr;
    return rc;
  } catch (const pp::Error& e) {
    std::fprintf(stderr, "pp_camera_encoder: %s\n", e.what());
    return 2;
  }
}
