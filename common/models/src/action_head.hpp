#pragma once
// Private to pp::models: the action heads of a policy, one interface over
// the trunk's output rows. VqBetHead (vqbet_head.cpp) and DiffusionHead
// (diffusion_head.cpp) implement it; Policy (policy.cpp) holds the trunk
// and one head, chosen by the checkpoint's config.

#include <cstdint>
#include <memory>
#include <string>

#include "policy_parts.hpp"
#include "pp/models/policy.hpp"
#include "trunk.hpp"

namespace pp::models::detail {

class ActionHead {
 public:
  virtual ~ActionHead() = default;
  // The head reads only the newest token's row (the trunk then prunes its
  // last layer to that row), or every row.
  virtual bool reads_last_token_only() const noexcept = 0;
  // Throws pp::Error, prefixed with `who`, on head-specific inputs or
  // options out of range (the observation was checked by the policy).
  virtual void check(const PolicyInput& in, const SampleOptions& opt, const char* who) const = 0;
  // The action chunk from the trunk's output of this run (Trunk::run done).
  virtual PolicyOutput run(const PolicyInput& in, const SampleOptions& opt) = 0;
  // Flops of the head computed densely.
  virtual double dense_flops(const SampleOptions& opt) const = 0;
};

std::unique_ptr<ActionHead> make_vqbet_head(const PolicyConfig& cfg, Runtime& rt, const Trunk& trunk, Weights& w);
std::unique_ptr<ActionHead> make_diffusion_head(const PolicyConfig& cfg, Runtime& rt, const Trunk& trunk,
                                                Weights& w);

// Normalised actions -> the action space: (n - offset) / scale per
// dimension, `rows` rows of cfg.action.dim.
void unnormalize(const PolicyConfig& cfg, const float* n, int64_t rows, float* out);

// 2 x the multiply-adds of an MLP in -> hidden... -> out on one row.
double mlp_flops(double in, const std::vector<int64_t>& hidden, double out);

}  // namespace pp::models::detail
