#pragma once
/// @file
/// The policy-trunk's admission rules for PatchFeatures: which samples reach
/// a policy's window, in which order the rules apply, and which policy (slot)
/// serves the cell. Pure logic, no DDS and no model: the service looks up
/// the facts (the slot of the sample's encoder, whether its shape fits,
/// whether proprioception is fresh) and applies the verdict (counters,
/// messages, window resets). Tested on its own.

#include <cstdint>
#include <string>
#include <string_view>

namespace pp::policy_trunk {

/// What the service knows about one PatchFeatures sample.
struct FeatureFacts {
  bool this_cell = false;       ///< cell_id is the service's cell
  bool goal_cell = false;       ///< cell_id is the configured goal camera's cell
  int64_t oldest_capture_ns = 0;  ///< oldest view's capture stamp
  int64_t now_ns = 0;           ///< the service's clock (wall or simulated)
  int slot = -1;                ///< registered policy for its encoder (id + fingerprint), -1: none
  bool shape_fits = true;       ///< views, grid, token width and token kind fit that policy
  std::string_view source_id;   ///< header.source_id of the producer
  bool needs_proprio = false;   ///< that policy reads proprioception
  bool state_fresh = false;     ///< a RobotState newer than max_state_age_ms is held
};

/// The verdict, in the order the rules are checked.
enum class Admission {
  kOtherCell,      ///< neither this cell nor the goal cell: ignored
  kFuture,         ///< captured more than max_future ahead of now (clocks not synchronised)
  kUnknownEncoder, ///< no policy registered for this encoder
  kShape,          ///< the registered policy cannot read these features
  kGoal,           ///< an image goal for `slot`
  kOtherProducer,  ///< another producer while the cell's current one is active
  kStale,          ///< older than max_age
  kWaitingState,   ///< the policy needs proprioception and none is fresh
  kAdmit,          ///< to the window of `slot`
};
const char* to_string(Admission a) noexcept;

struct AdmissionLimits {
  int64_t max_future_ns = 1'000'000'000;  ///< capture stamps further ahead are refused
  int64_t max_age_ns = 0;                 ///< max_feature_age_ms
  int64_t producer_gap_ns = 0;            ///< episode_gap_ms: another producer is served after this much quiet
};

class FeatureAdmission {
 public:
  explicit FeatureAdmission(AdmissionLimits limits) : limits_(limits) {}

  struct Result {
    Admission verdict = Admission::kOtherCell;
    /// kUnknownEncoder: the served stream itself switched to an unregistered
    /// encoder (a hot swap upstream); no slot is active any more and the
    /// episode must restart.
    bool deactivated = false;
    /// kAdmit or kWaitingState: `slot` just became the active policy (its
    /// window restarts, a new epoch begins).
    bool switched = false;
  };
  /// Applies the rules to `f` and updates the active slot and source.
  Result decide(const FeatureFacts& f);
  /// The sample decided kAdmit was taken by the window at `now_ns`
  /// (`new_episode`: it started one, so its producer is now the cell's).
  void accepted(std::string_view source_id, int64_t now_ns, bool new_episode);

  int active() const noexcept { return active_; }
  const std::string& active_source() const noexcept { return active_source_; }

 private:
  AdmissionLimits limits_;
  int active_ = -1;
  std::string active_source_;
  int64_t last_accepted_ns_ = 0;
};

}  // namespace pp::policy_trunk
