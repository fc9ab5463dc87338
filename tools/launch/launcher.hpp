#pragma once
/// @file
/// Starts the services of a deployment that belong to this host, watches
/// them over DDS (ServiceStatus, and the data topics for the end-to-end
/// figures) and stops them. Used by pp_launch and pp_loopback_demo.

#include <map>
#include <memory>
#include <string>
#include <vector>

#include "deployment.pb.h"
#include "pp/dds/participant.hpp"
#include "pp/util/process.hpp"

namespace pp::launch {

/// Paths of the service programs.
struct Binaries {
  std::string camera_encoder, policy_trunk, franka_bridge, sim_world, sim_expert;
  const std::string& of(config::DeployedService::Kind k) const;
};
/// The programs built next to this one (compile-time paths).
Binaries built_binaries();

class Launcher {
 public:
  /// `deployment_file`: its folder resolves relative config paths. Logs go
  /// to `<run_dir>/<name>.log`.
  Launcher(const config::Deployment& deployment, const std::string& deployment_file, const std::string& host,
           const std::string& run_dir, const Binaries& binaries);
  ~Launcher();  ///< stops what is still running
  /// Starts every service of this host, in the order listed.
  void start();
  /// SIGTERM, then SIGKILL after `grace_ms`; returns the exit codes by name.
  std::map<std::string, int> stop(int grace_ms = 5000);
  /// Names of started services that have exited (crashed or stopped).
  std::vector<std::string> exited();
  /// Sends `sig` to one service (tests: kill -9 and restart).
  void signal(const std::string& name, int sig);
  /// Starts one (stopped or killed) service again.
  void restart(const std::string& name);
  /// Participant options of the deployment (for a monitor on this host).
  dds::ParticipantOptions dds_options(const std::string& role) const;
  const std::string& run_dir() const noexcept { return run_dir_; }

 private:
  void start_one(const config::DeployedService& s);
  config::Deployment dep_;
  std::string dir_, host_, run_dir_;
  Binaries bin_;
  std::map<std::string, std::unique_ptr<ChildProcess>> running_;
  std::map<std::string, config::DeployedService> entries_;
};

}  // namespace pp::launch
