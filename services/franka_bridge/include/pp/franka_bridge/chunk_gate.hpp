#pragma once
/// @file
/// The bridge's trust boundary for ActionChunks (non-real-time thread):
/// checks identity, ordering, age, shape and values, converts the actions
/// to a joint-space Plan (IK for end-effector spaces, workspace and joint
/// limits applied), and counts every rejection by reason.

#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "patch_policy.h"
#include "pp/franka_bridge/controller.hpp"

namespace pp::franka_bridge {

enum class Rejection : uint8_t {
  kNone,
  kShape,       ///< horizon, action_dim, payload length, dt
  kNonFinite,   ///< NaN / Inf
  kRange,       ///< values no robot step should have (huge deltas, joints far outside the limits)
  kStale,       ///< source capture older than max_chunk_age, or nothing left to execute
  kFuture,      ///< t0 too far in the future (clocks not synchronised)
  kPolicy,      ///< not the expected policy id
  kEpoch,       ///< older epoch than the current one
  kOrder,       ///< duplicate or out-of-order sequence number
  kIk,          ///< an end-effector target the arm cannot reach
  kProducer,    ///< a source not in allowed_sources, or another producer holds the lock (operator takeover)
  kCount
};
const char* to_string(Rejection r) noexcept;

struct GateConfig {
  std::string expected_policy_id;  ///< empty: any
  /// Producers (MessageHeader.source_id) whose chunks may be executed; empty: any.
  std::vector<std::string> allowed_sources;
  /// How another producer takes over from the one holding the lock. false:
  /// once the holder has been quiet for 1 s, or at once after reset()
  /// (liveliness lost). true: only after unlock_producer(), an operator's
  /// action (the bridge calls it when an emergency stop is released);
  /// reset() then lets the same producer start its sequence over, no other.
  bool takeover_needs_operator = false;
  int64_t max_age_ns = 300'000'000;
  int64_t margin_ns = 10'000'000;
  int64_t max_future_ns = 2'000'000'000;
  double max_step_translation_m = 0.05;  ///< ee_delta_pose: per step
  double max_step_rotation_rad = 0.3;
  Workspace workspace;
  RobotLimits limits = panda_limits();
  double position_margin_rad = 0.05;
};

class ChunkGate {
 public:
  explicit ChunkGate(const GateConfig& config) : cfg_(config) {}
  /// Checks `c` and builds `plan` from it, relative to the commanded state
  /// in `now` (delta actions accumulate from the commanded TCP pose).
  /// Returns kNone on success; otherwise why (details in `why`).
  Rejection admit(const pp_msg_ActionChunk& c, const Snapshot& now, int64_t now_ns, Plan& plan, std::string& why);
  /// Forget the producer (liveliness lost: a restarted policy starts over,
  /// another producer may take over at once).
  void reset() noexcept;
  /// Operator action: the next producer accepted takes the lock (any
  /// producer in allowed_sources, the current one included).
  void unlock_producer() noexcept { unlocked_ = true; }
  /// The producer holding the lock ("" before the first chunk).
  const std::string& producer() const noexcept { return source_; }
  uint64_t rejected(Rejection r) const noexcept { return counts_[static_cast<size_t>(r)]; }
  uint64_t accepted() const noexcept { return counts_[0]; }

 private:
  GateConfig cfg_;
  std::string source_;
  uint64_t last_seq_ = 0;
  int64_t last_capture_ns_ = 0, last_accept_ns_ = 0;
  uint32_t epoch_ = 0;
  bool unlocked_ = false, restart_pending_ = false;
  std::array<uint64_t, static_cast<size_t>(Rejection::kCount)> counts_{};
};

}  // namespace pp::franka_bridge
