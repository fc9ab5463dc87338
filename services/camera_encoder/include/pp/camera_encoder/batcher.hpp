#pragma once
/// @file
/// BatchWindow: when the camera-encoder stops waiting for views and encodes
/// the batch it has. Pure logic (no DDS, no clock of its own), unit-tested
/// in tests/test_camera_encoder.cpp.
///
/// Each tick the encoder serves several cells; a cell joins the batch with a
/// fresh, consistent set of its views. The window closes when every cell has
/// been heard from, at the tick's deadline, or `max_wait` after the first
/// cell joined, whichever is first: a late cell does not hold up the others
/// by more than max_wait (it is counted and goes next tick).

#include <cstddef>
#include <cstdint>
#include <vector>

namespace pp::camera_encoder {

class BatchWindow {
 public:
  /// `cells` cells; `max_wait_ns` >= 0 (the config's max_batch_wait_ms).
  BatchWindow(size_t cells, int64_t max_wait_ns);

  /// A new tick: no cell heard from, the window open until `deadline_ns`.
  void start(int64_t deadline_ns) noexcept;
  /// Still waiting at `now_ns`: a cell not heard from and time left.
  bool open(int64_t now_ns) const noexcept { return pending_ > 0 && now_ns < deadline_; }
  /// When the window closes (the deadline, moved earlier by joins).
  int64_t deadline() const noexcept { return deadline_; }
  /// Not heard from yet this tick (neither joined nor dropped).
  bool waiting(size_t cell) const noexcept { return state_[cell] == State::kWaiting; }

  /// Cell `cell` has a usable set of views at `now_ns`: it is in the batch,
  /// and the window closes by now_ns + max_wait at the latest.
  void join(size_t cell, int64_t now_ns) noexcept;
  /// Cell `cell` had a set that cannot be used (dropped and counted by the
  /// caller): nothing more to wait for from it this tick, not in the batch.
  void drop(size_t cell) noexcept;

  bool joined(size_t cell) const noexcept { return state_[cell] == State::kJoined; }
  /// Cells that gave nothing this tick (neither joined nor dropped), once
  /// the window has closed.
  size_t silent() const noexcept { return pending_; }

 private:
  enum class State : uint8_t { kWaiting, kJoined, kDropped };
  std::vector<State> state_;
  int64_t max_wait_;
  int64_t deadline_ = 0;
  size_t pending_ = 0;
};

}  // namespace pp::camera_encoder
