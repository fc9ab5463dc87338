#pragma once
/// @file
/// pp_sim_expert: the scripted expert (expert.hpp) as a chunk producer.
/// Every SimWorldState of its cell gives one ActionChunk
/// (EE_ABSOLUTE_POSE, t0 = the observation's stamp, epoch = the episode),
/// published on pp/action_chunk like the policy-trunk's.

#include <memory>

#include "sim_expert.pb.h"

namespace pp::sim_expert {

class ExpertService {
 public:
  explicit ExpertService(const config::SimExpertConfig& config);
  ~ExpertService();
  ExpertService(const ExpertService&) = delete;
  ExpertService& operator=(const ExpertService&) = delete;
  int run();
  void stop() noexcept;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace pp::sim_expert
