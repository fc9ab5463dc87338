#include "launcher.hpp"

#include <signal.h>

#include <filesystem>

#include "pp/util/error.hpp"

namespace pp::launch {

const std::string& Binaries::of(config::DeployedService::Kind k) const {
  switch (k) {
    case config::DeployedService::CAMERA_ENCODER: return camera_encoder;
    case config::DeployedService::POLICY_TRUNK: return policy_trunk;
    case config::DeployedService::FRANKA_BRIDGE: return franka_bridge;
    case config::DeployedService::SIM_WORLD: return sim_world;
    case config::DeployedService::SIM_EXPERT: return sim_expert;
  }
  return camera_encoder;
}

Binaries built_binaries() {
  return {PP_BIN_CAMERA_ENCODER, PP_BIN_POLICY_TRUNK, PP_BIN_FRANKA_BRIDGE, PP_BIN_SIM_WORLD, PP_BIN_SIM_EXPERT};
}

Launcher::Launcher(const config::Deployment& d, const std::string& file, const std::string& host,
                   const std::string& run_dir, const Binaries& b)
    : dep_(d), dir_(std::filesystem::absolute(file).parent_path().string()), host_(host), run_dir_(run_dir), bin_(b) {
  std::filesystem::create_directories(run_dir_);
  for (const auto& s : dep_.services()) {
    if (entries_.count(s.name())) throw ConfigError(file + ": services: name '" + s.name() + "' used twice");
    entries_[s.name()] = s;
  }
}

Launcher::~Launcher() {
  if (!running_.empty()) stop(2000);
}

dds::ParticipantOptions Launcher::dds_options(const std::string& role) const {
  dds::ParticipantOptions o;
  o.domain_id = dep_.domain_id();
  o.partition = dep_.partition();
  o.cyclone_config = dep_.cyclone_config();
  o.name = role;
  return o;
}

void Launcher::start_one(const config::DeployedService& s) {
  std::vector<std::string> argv(s.prefix().begin(), s.prefix().end());
  argv.insert(argv.end(), {bin_.of(s.kind()), "--config", s.config()});
  argv.push_back("--set");
  argv.push_back("dds.domain_id=" + std::to_string(dep_.domain_id()));
  argv.push_back("--set");
  argv.push_back("dds.partition=" + dep_.partition());
  if (dep_.has_cyclone_config()) {
    argv.push_back("--set");
    argv.push_back("dds.cyclone_config=" + dep_.cyclone_config());
  }
  for (const auto& kv : s.set()) {
    argv.push_back("--set");
    argv.push_back(kv);
  }
  running_[s.name()] = std::make_unique<ChildProcess>(argv, run_dir_ + "/" + s.name() + ".log");
}

void Launcher::start() {
  for (const auto& s : dep_.services()) {
    if (s.host() == host_) start_one(s);
  }
  if (running_.empty()) throw ConfigError("deployment '" + dep_.name() + "': no service runs on host '" + host_ + "'");
}

std::map<std::string, int> Launcher::stop(int grace_ms) {
  std::map<std::string, int> codes;
  for (auto& [name, p] : running_) p->signal(SIGTERM);
  for (auto& [name, p] : running_) {
    if (!p->wait_for(grace_ms)) {
      p->signal(SIGKILL);
      p->wait_for(2000);
    }
    codes[name] = p->exit_code();
  }
  running_.clear();
  return codes;
}

std::vector<std::string> Launcher::exited() {
  std::vector<std::string> out;
  for (auto& [name, p] : running_) {
    if (!p->running()) out.push_back(name);
  }
  return out;
}

void Launcher::signal(const std::string& name, int sig) {
  auto it = running_.find(name);
  if (it == running_.end()) throw Error("launcher: no running service '" + name + "'");
  it->second->signal(sig);
  if (sig == SIGKILL) it->second->wait_for(5000);
}

void Launcher::restart(const std::string& name) {
  auto it = entries_.find(name);
  if (it == entries_.end()) throw Error("launcher: no service '" + name + "' in the deployment");
  if (it->second.host() != host_) {
    throw Error("launcher: service '" + name + "' runs on host '" + it->second.host() + "', not '" + host_ + "'");
  }
  if (auto r = running_.find(name); r != running_.end() && r->second->running()) {
    throw Error("launcher: service '" + name + "' is still running");
  }
  start_one(it->second);
}

}  // namespace pp::launch
