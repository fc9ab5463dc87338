#include "pp/policy_trunk/window.hpp"

#include <cstring>

namespace pp::policy_trunk {

const char* to_string(FrameVerdict v) noexcept {
  switch (v) {
    case FrameVerdict::kAppended: return "appended";
    case FrameVerdict::kGap: return "gap";
    case FrameVerdict::kNewEpisode: return "new episode";
    case FrameVerdict::kDuplicate: return "duplicate";
    case FrameVerdict::kOutOfOrder: return "out of order";
  }
  return "?";
}

FrameWindow::FrameWindow(int64_t frames, int64_t frame_floats, int64_t proprio)
    : frames_(frames),
      frame_floats_(frame_floats),
      proprio_(proprio),
      feats_(static_cast<size_t>(frames * frame_floats)),
      prop_(static_cast<size_t>(frames * proprio)) {}

void FrameWindow::reset() noexcept {
  count_ = 0;
  last_seq_ = 0;
  source_.clear();
}

FrameVerdict FrameWindow::push(const std::string& source, uint64_t frame_seq, int64_t capture_ns,
                               int64_t episode_gap_ns) {
  missed_ = 0;
  bool restart = count_ == 0 || source != source_;
  if (!restart) {
    if (frame_seq == last_seq_) return FrameVerdict::kDuplicate;
    if (frame_seq < last_seq_) {
      // A producer that restarted counts from 1 again, or at least sends
      // newer captures; anything else older than the newest frame arrived
      // out of order.
      if (frame_seq != 1 && capture_ns <= last_capture_ns_) return FrameVerdict::kOutOfOrder;
      restart = true;
    } else if (capture_ns - last_capture_ns_ > episode_gap_ns || capture_ns < last_capture_ns_) {
      restart = true;
    }
  }
  FrameVerdict v = FrameVerdict::kAppended;
  if (restart) {
    count_ = 0;
    source_ = source;
    v = FrameVerdict::kNewEpisode;
  } else if (frame_seq > last_seq_ + 1) {
    missed_ = frame_seq - last_seq_ - 1;
    v = FrameVerdict::kGap;
  }
  // Shift the window one frame towards the front (oldest drops out).
  if (frames_ > 1) {
    std::memmove(feats_.data(), feats_.data() + frame_floats_, static_cast<size_t>((frames_ - 1) * frame_floats_) * 4);
    if (proprio_ > 0) {
      std::memmove(prop_.data(), prop_.data() + proprio_, static_cast<size_t>((frames_ - 1) * proprio_) * 4);
    }
  }
  if (count_ < frames_) ++count_;
  last_seq_ = frame_seq;
  last_capture_ns_ = capture_ns;
  return v;
}

float* FrameWindow::slot() noexcept { return feats_.data() + (frames_ - 1) * frame_floats_; }
float* FrameWindow::proprio_slot() noexcept { return prop_.data() + (frames_ - 1) * proprio_; }

}  // namespace pp::policy_trunk
