// pp_launch: starts the services of a deployment that run on this host,
// shows a live status line, and stops them (Ctrl-C or --duration-s).
//
//   pp_launch --deployment deploy/loopback.deploy.pbtxt [--host localhost] [--duration-s 0] [--run-dir DIR]
//
// Exit codes: 0 all services ran and stopped cleanly; 1 a service exited
// early or not cleanly; 2 configuration error.

#include <unistd.h>

#include <cstdio>

#include "deployment.pb.h"
#include "launcher.hpp"
#include "monitor.hpp"
#include "pp/config/config.hpp"
#include "pp/log/log.hpp"
#include "pp/util/args.hpp"
#include "pp/util/process.hpp"
#include "run.hpp"

namespace {
pp::tools::Shutdown g_shutdown;
}

int main(int argc, char** argv) {
  try {
    pp::Args args(argc, argv, {"deployment", "host", "duration-s", "run-dir", "set"}, {"help", "quiet"});
    if (args.has("help") || !args.has("deployment")) {
      std::printf("usage: pp_launch --deployment FILE [--host NAME] [--duration-s S] [--run-dir DIR] [--set f=v]...\n");
      return args.has("help") ? 0 : 2;
    }
    pp::config::Deployment dep;
    pp::config::load(args.get("deployment"), args.values("set"), dep);
    pp::log::init("pp_launch", "warn");
    pp::ShutdownSignal signals([](int) { g_shutdown.request(); });
    const std::string run_dir = args.get("run-dir", "/tmp/pp-launch-" + std::to_string(getpid()));
    pp::launch::Launcher launcher(dep, args.get("deployment"), args.get("host", "localhost"), run_dir,
                                  pp::launch::built_binaries());
    pp::dds::Participant participant(launcher.dds_options("pp_launch"));
    pp::launch::Monitor monitor(participant);
    launcher.start();
    std::printf("deployment '%s': started on host '%s', logs in %s\n", dep.name().c_str(),
                args.get("host", "localhost").c_str(), run_dir.c_str());
    const auto r = pp::launch::watch(launcher, monitor, args.get_double("duration-s", 0.0), g_shutdown,
                                     !args.has("quiet"));
    return r.crashed || !r.clean_exit ? 1 : 0;
  } catch (const pp::Error& e) {
    std::fprintf(stderr, "pp_launch: %s\n", e.what());
    return 2;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "pp_launch: %s\n", e.what());
    return 2;
  }
}
