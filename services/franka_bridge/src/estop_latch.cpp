#include "pp/franka_bridge/estop_latch.hpp"

#include <algorithm>

namespace pp::franka_bridge {

EstopLatch::EstopLatch(std::vector<std::string> override_sources) : override_sources_(std::move(override_sources)) {}

EstopLatch::Outcome EstopLatch::apply(std::string_view source, bool engaged) {
  if (engaged) {
    const bool was = this->engaged();
    // Bounded: past kMaxHolders the stop stays engaged, the new name is not
    // recorded (its release is then refused; an override still lifts all).
    if (holders_.size() < kMaxHolders || holders_.count(source)) holders_.emplace(source);
    return was ? Outcome::kHoldAdded : Outcome::kEngaged;
  }
  if (holders_.empty()) return Outcome::kNotEngaged;
  // An override operator's release lifts every hold, its own included.
  if (std::find(override_sources_.begin(), override_sources_.end(), source) != override_sources_.end() &&
      (holders_.size() > 1 || !holders_.count(source))) {
    overridden_.clear();
    for (const auto& h : holders_)
      if (h != source) overridden_.push_back(h);
    holders_.clear();
    ++overrides_;
    return Outcome::kOverridden;
  }
  const auto it = holders_.find(source);
  if (it != holders_.end()) {
    holders_.erase(it);
    return holders_.empty() ? Outcome::kReleased : Outcome::kStillHeld;
  }
  ++refused_;
  return Outcome::kRefused;
}

const char* to_string(EstopLatch::Outcome o) noexcept {
  switch (o) {
    case EstopLatch::Outcome::kEngaged: return "engaged";
    case EstopLatch::Outcome::kHoldAdded: return "hold added";
    case EstopLatch::Outcome::kReleased: return "released";
    case EstopLatch::Outcome::kStillHeld: return "still held by others";
    case EstopLatch::Outcome::kRefused: return "release refused";
    case EstopLatch::Outcome::kOverridden: return "overridden";
    case EstopLatch::Outcome::kNotEngaged: return "not engaged";
  }
  return "?";
}

}  // namespace pp::franka_bridge
