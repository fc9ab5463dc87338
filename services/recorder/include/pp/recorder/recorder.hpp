#pragma once
/// @file
/// pp_record's process: subscribes to a cell's CameraFrames, CameraInfo,
/// RobotState, ActionChunks and EpisodeEvents over DDS and writes one
/// episode per demonstration into a Dataset (docs/DATASETS.md). Episodes are
/// delimited by EpisodeEvent START / END (from the simulated world, the
/// teleoperation producer or an evaluator).

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "pp/dds/participant.hpp"
#include "pp/recorder/aligner.hpp"

namespace pp::recorder {

struct RecorderOptions {
  std::string out_dir;
  std::string cell_id = "cell0";
  /// Camera names (the camera_id after "<cell>/", or the whole camera_id); the first is the sample clock.
  std::vector<std::string> cameras;
  AlignOptions align;
  int gzip = 0;
  int64_t episodes = 0;          ///< stop after this many written episodes (discarded ones do not count; 0: until stopped)
  bool progress = true;          ///< a status line on the terminal
  dds::ParticipantOptions dds;
};

struct RecorderSummary {
  int64_t finished = 0, discarded = 0, lost = 0, samples = 0;
  uint64_t frames = 0, bytes = 0;
  double wall_s = 0;
  std::string error;  ///< why recording stopped early (a write failed), empty otherwise
};

class Recorder {
 public:
  explicit Recorder(const RecorderOptions& options);
  ~Recorder();
  /// Records until stop(), the requested number of episodes, or a write
  /// failure (then summary().error says why; finished episodes stay valid).
  RecorderSummary run();
  void stop() noexcept;  ///< from a signal handler or another thread

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace pp::recorder
