#pragma once
/// @file
/// The whole main() of a service process:
///
///   PROGRAM --config FILE.pbtxt [--set field.path=value]...
///
/// Loads and validates the config (errors name file, line and field; exit
/// 2), sets up logging, blocks SIGINT/SIGTERM before any thread starts and
/// turns them into Service::stop(), constructs the service and runs it.
/// Exit codes: the service's (0 = clean stop), 2 = configuration or start-up
/// error, 3 = unexpected error.

#include <cstdio>
#include <mutex>
#include <optional>

#include "pp/config/config.hpp"
#include "pp/log/log.hpp"
#include "pp/util/args.hpp"
#include "pp/util/error.hpp"
#include "pp/util/process.hpp"

namespace pp::service {

template <class Config, class Service>
int service_main(int argc, char** argv, const char* program, const char* log_name) {
  try {
    Args args(argc, argv, {"config", "set"}, {"help"});
    if (args.has("help") || !args.has("config")) {
      std::printf("usage: %s --config FILE [--set field.path=value]...\n", program);
      return args.has("help") ? 0 : 2;
    }
    Config cfg;
    config::load(args.get("config"), args.values("set"), cfg);
    log::init(log_name, cfg.log().level());
    // Declared before the signal thread, so that thread is joined before the
    // service is destroyed; the mutex orders stop() against construction.
    std::optional<Service> svc;
    std::mutex svc_mutex;
    bool stop_requested = false;
    // Before any other thread starts: every thread inherits the blocked signals.
    ShutdownSignal signals([&](int sig) {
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
  } catch (const Error& e) {
    std::fprintf(stderr, "%s: %s\n", program, e.what());
    return 2;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "%s: unexpected error: %s\n", program, e.what());
    return 3;
  }
}

}  // namespace pp::service
