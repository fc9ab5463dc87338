// BatchWindow (pp/camera_encoder/batcher.hpp).

#include "pp/camera_encoder/batcher.hpp"

#include <algorithm>

namespace pp::camera_encoder {

BatchWindow::BatchWindow(size_t cells, int64_t max_wait_ns)
    : state_(cells, State::kWaiting), max_wait_(std::max<int64_t>(max_wait_ns, 0)), pending_(cells) {}

void BatchWindow::start(int64_t deadline_ns) noexcept {
  std::fill(state_.begin(), state_.end(), State::kWaiting);
  pending_ = state_.size();
  deadline_ = deadline_ns;
}

void BatchWindow::join(size_t cell, int64_t now_ns) noexcept {
  if (state_[cell] != State::kWaiting) return;
  state_[cell] = State::kJoined;
  --pending_;
  deadline_ = std::min(deadline_, now_ns + max_wait_);
}

void BatchWindow::drop(size_t cell) noexcept {
  if (state_[cell] != State::kWaiting) return;
  state_[cell] = State::kDropped;
  --pending_;
}

}  // namespace pp::camera_encoder
