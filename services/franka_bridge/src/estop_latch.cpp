#include "pp/franka_bridge/estop_latch.hpp"

#include <algorithm>

namespace pp::franka_bridge {

EstopLatch::EstopLatch(std::vector<std::string> override_sources) : override_sources_(std::move(override_sources)) {}

EstopLatch::Outcome EstopLatch::apply(std::string_view source, bool engaged) {
  if (engaged) {
    const bool was = this->engaged();
    holders_.emplace(source);
    return was ? Outcome::kHoldAdded : Outcome::kEngaged;
  }
  if (holders_.empty()) return Outcome::kNotEngaged;
  const auto it = holders_.find(source);
  if (it != holders_.end()) {
    holders_.erase(it);
    return holders_.empty() ? Outcome::kReleased : Outcome::kStillHeld;
  }
  if (std::find(override_sources_.begin(), override_sources_.end(), source) != override_sources_.end()) {
    overridden_.assign(holders_.begin(), holders_.end());
    holders_.clear();
    ++overrides_;
    return Outcome::kOverridden;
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
