#pragma once
/// @file
/// Who holds a cell's emergency stop (docs/SAFETY.md, "Emergency stop
/// authority"). Every source (MessageHeader.source_id) that engaged the stop
/// holds it; a release from a holder drops that hold, and the stop lifts when
/// no hold is left. A release from any other source is refused and counted,
/// unless the source is a configured override operator, whose release lifts
/// every hold and is reported with the holds it overrode.
///
/// Without DDS Security a source_id is what the sender claims; with the
/// `secure` profile only operator identities may write EmergencyStop at all.

#include <cstdint>
#include <set>
#include <string>
#include <string_view>
#include <vector>

namespace pp::franka_bridge {

class EstopLatch {
 public:
  enum class Outcome : uint8_t {
    kEngaged,         ///< the stop was off and is now engaged
    kHoldAdded,       ///< already engaged; this source holds it too (or again)
    kReleased,        ///< the last hold was dropped: the stop is lifted
    kStillHeld,       ///< this source's hold was dropped, others still hold it
    kRefused,         ///< release from a source that holds nothing, not an override operator
    kOverridden,      ///< an override operator lifted every hold
    kNotEngaged,      ///< release while nothing was engaged (no change)
  };

  /// At most this many distinct holders are recorded (names come from the network).
  static constexpr size_t kMaxHolders = 64;

  explicit EstopLatch(std::vector<std::string> override_sources = {});

  /// Applies one EmergencyStop sample from `source`.
  Outcome apply(std::string_view source, bool engaged);

  bool engaged() const noexcept { return !holders_.empty(); }
  /// The sources that hold the stop, sorted.
  const std::set<std::string, std::less<>>& holders() const noexcept { return holders_; }
  /// Holders (other than the operator) lifted by the last kOverridden, for the log.
  const std::vector<std::string>& overridden() const noexcept { return overridden_; }
  uint64_t releases_refused() const noexcept { return refused_; }
  uint64_t overrides() const noexcept { return overrides_; }

 private:
  std::vector<std::string> override_sources_;
  std::set<std::string, std::less<>> holders_;
  std::vector<std::string> overridden_;
  uint64_t refused_ = 0, overrides_ = 0;
};

const char* to_string(EstopLatch::Outcome o) noexcept;

}  // namespace pp::franka_bridge
