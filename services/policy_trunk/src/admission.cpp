#include "pp/policy_trunk/admission.hpp"

#include "pp/util/saturate.hpp"

namespace pp::policy_trunk {

const char* to_string(Admission a) noexcept {
  switch (a) {
    case Admission::kOtherCell: return "other cell";
    case Admission::kFuture: return "from the future";
    case Admission::kUnknownEncoder: return "unregistered encoder";
    case Admission::kShape: return "shape mismatch";
    case Admission::kGoal: return "image goal";
    case Admission::kOtherProducer: return "other producer";
    case Admission::kStale: return "stale";
    case Admission::kWaitingState: return "waiting for proprioception";
    case Admission::kAdmit: return "admitted";
  }
  return "unknown";
}

FeatureAdmission::Result FeatureAdmission::decide(const FeatureFacts& f) {
  Result r;
  if (!f.goal_cell && !f.this_cell) return r;  // kOtherCell
  if (f.oldest_capture_ns > sat_add(f.now_ns, limits_.max_future_ns)) {
    r.verdict = Admission::kFuture;
    return r;
  }
  if (f.slot < 0) {
    r.verdict = Admission::kUnknownEncoder;
    if (active_ >= 0 && !f.goal_cell && active_source_ == f.source_id) {
      active_ = -1;
      r.deactivated = true;
    }
    return r;
  }
  if (!f.shape_fits) {
    r.verdict = Admission::kShape;
    return r;
  }
  if (f.goal_cell) {
    r.verdict = Admission::kGoal;
    return r;
  }
  // One producer per cell at a time: another is served once the current one
  // has been quiet for producer_gap (a second encoder on the cell is a
  // misconfiguration or a rogue; interleaving would reset the window on every frame).
  if (f.slot == active_ && !active_source_.empty() && active_source_ != f.source_id &&
      f.now_ns < sat_add(last_accepted_ns_, limits_.producer_gap_ns)) {
    r.verdict = Admission::kOtherProducer;
    return r;
  }
  if (f.oldest_capture_ns < sat_sub(f.now_ns, limits_.max_age_ns)) {
    r.verdict = Admission::kStale;
    return r;
  }
  if (f.slot != active_) {
    active_ = f.slot;
    active_source_ = std::string(f.source_id);
    r.switched = true;
  }
  r.verdict = f.needs_proprio && !f.state_fresh ? Admission::kWaitingState : Admission::kAdmit;
  return r;
}

void FeatureAdmission::accepted(std::string_view source_id, int64_t now_ns, bool new_episode) {
  if (new_episode) active_source_ = std::string(source_id);
  last_accepted_ns_ = now_ns;
}

}  // namespace pp::policy_trunk
