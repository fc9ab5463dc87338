#pragma once
/// @file
/// Turns the streams of one episode (camera frames, robot states, executed
/// chunks) into aligned samples, by capture stamp. The rule is documented in
/// docs/DATASETS.md ("Alignment rule"); this class is that rule, without DDS
/// or files, so it is tested on its own.

#include <cstdint>
#include <deque>
#include <functional>
#include <map>
#include <optional>
#include <string>
#include <vector>

namespace pp::recorder {

struct Frame {
  int64_t capture_ns = 0;
  uint32_t width = 0, height = 0;
  std::vector<uint8_t> rgb;  ///< height x width x 3, RGB
};

struct State {
  int64_t stamp_ns = 0;
  double q[7] = {}, dq[7] = {};
  double O_T_EE[16] = {};  ///< column-major
  double gripper_width_m = 0;
  uint64_t active_chunk_seq = 0;
};

struct Chunk {
  uint64_t seq = 0;
  int64_t t0_ns = 0, dt_ns = 0;
  uint32_t horizon = 0, dim = 0;
  int space = 0;
  std::string source_id, policy_id;
  std::vector<float> payload;  ///< horizon x dim
};

struct AlignOptions {
  int64_t sync_tolerance_ns = 20'000'000;
  int64_t state_tolerance_ns = 25'000'000;
  int64_t reorder_window_ns = 300'000'000;
  int64_t camera_timeout_ns = 1'000'000'000;
};

/// One aligned sample: a frame per camera, the state, the action.
struct Sample {
  int64_t t_ns = 0;
  std::vector<const Frame*> frames;  ///< one per camera, in camera order (valid during the callback)
  State state;
  std::vector<float> action;
  uint64_t chunk_seq = 0;  ///< the chunk the action came from (0: held from the previous sample)
};

struct AlignCounters {
  uint64_t frames = 0, states = 0, chunks = 0;
  uint64_t late = 0;           ///< arrived after their time was decided: dropped
  uint64_t outside = 0;        ///< captured outside the episode
  uint64_t no_sync = 0;        ///< candidates without a frame of every camera within tolerance
  uint64_t no_state = 0;       ///< candidates without a state within tolerance
  uint64_t no_chunk = 0;       ///< candidates before the first chunk, or whose chunk was never received
};

class Aligner {
 public:
  Aligner(std::vector<std::string> cameras, AlignOptions options);

  /// Starts an episode whose samples are captured at or after `start_ns`.
  void begin(int64_t start_ns);
  /// `camera` is an index into the camera list.
  void add_frame(size_t camera, Frame&& f);
  void add_state(const State& s);
  void add_chunk(Chunk&& c);

  /// Decides every candidate older than the stamp clock minus the reorder
  /// window (`flush`: every candidate up to `end_ns`), handing samples to `out`.
  void poll(const std::function<void(const Sample&)>& out, bool flush = false,
            int64_t end_ns = INT64_MAX);

  /// Set once a camera stopped while the others went on ("camera wrist sent
  /// no frame for 1.02 s (last at ...)"); the episode is then unusable.
  const std::optional<std::string>& camera_stopped() const noexcept { return stopped_; }
  const AlignCounters& counters() const noexcept { return n_; }
  /// Newest stamp seen (frames and states): the recorder's clock.
  int64_t now_ns() const noexcept { return now_; }
  /// Capture stamp of the first frame of the first camera in the episode (0: none yet).
  int64_t first_capture_ns() const noexcept { return first_capture_; }
  /// Chunks that supplied an action, in seq order.
  std::vector<const Chunk*> used_chunks() const;

  /// The action of `c` at time t: rows interpolated linearly, held past the end.
  static std::vector<float> action_at(const Chunk& c, int64_t t_ns);

 private:
  const Frame* nearest(size_t camera, int64_t t) const;
  const State* nearest_state(int64_t t) const;
  void check_cameras();

  std::vector<std::string> cameras_;
  AlignOptions o_;
  int64_t start_ = 0, now_ = INT64_MIN, decided_ = INT64_MIN, first_capture_ = 0;
  std::vector<std::deque<Frame>> frames_;   // per camera, sorted by capture
  std::vector<int64_t> last_capture_;
  std::deque<State> states_;                // sorted by stamp
  std::map<uint64_t, Chunk> chunks_;
  std::map<uint64_t, bool> used_;
  std::vector<float> last_action_;
  std::optional<std::string> stopped_;
  AlignCounters n_;
};

}  // namespace pp::recorder
