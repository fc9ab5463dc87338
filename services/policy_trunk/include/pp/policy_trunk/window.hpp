#pragma once
/// @file
/// The rolling observation window of the policy-trunk: the last T frames of
/// features (and proprioception), oldest first, with the bookkeeping that
/// decides when a sample is a duplicate, out of order, after a gap, or the
/// start of a new episode. Pure logic, no DDS: tested on its own.

#include <cstdint>
#include <string>
#include <vector>

namespace pp::policy_trunk {

/// What push() made of a frame.
enum class FrameVerdict {
  kAppended,    ///< next frame of the episode
  kGap,         ///< appended; frames were missed before it (missed() says how many)
  kNewEpisode,  ///< window restarted with this frame (first frame, source restart, long capture gap)
  kDuplicate,   ///< same frame_seq as the newest: dropped
  kOutOfOrder,  ///< older than the newest frame: dropped
};
const char* to_string(FrameVerdict v) noexcept;

class FrameWindow {
 public:
  /// T frames of `frame_floats` features and `proprio` floats each.
  FrameWindow(int64_t frames, int64_t frame_floats, int64_t proprio);

  /// Classifies the frame (source id, frame sequence number, capture time);
  /// on append/new episode the caller then fills slot() and proprio_slot().
  /// `episode_gap_ns`: a capture gap longer than this starts a new episode.
  FrameVerdict push(const std::string& source, uint64_t frame_seq, int64_t capture_ns, int64_t episode_gap_ns);
  /// Starts over (next push is a new episode).
  void reset() noexcept;

  /// Storage of the frame just pushed.
  float* slot() noexcept;
  float* proprio_slot() noexcept;

  /// Frames held (1..T once something was pushed), oldest first.
  int64_t count() const noexcept { return count_; }
  const float* features() const noexcept { return feats_.data() + (frames_ - count_) * frame_floats_; }
  const float* proprio() const noexcept { return prop_.data() + (frames_ - count_) * proprio_; }
  uint64_t missed() const noexcept { return missed_; }  ///< frames missed by the last kGap
  uint64_t newest_seq() const noexcept { return last_seq_; }

 private:
  int64_t frames_, frame_floats_, proprio_;
  std::vector<float> feats_, prop_;  // [T, ...], newest at the end
  int64_t count_ = 0;
  std::string source_;
  uint64_t last_seq_ = 0, missed_ = 0;
  int64_t last_capture_ns_ = 0;
};

}  // namespace pp::policy_trunk
