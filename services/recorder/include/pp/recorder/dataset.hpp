#pragma once
/// @file
/// A dataset folder of recorded episodes (docs/DATASETS.md): one HDF5 file
/// per finished episode, written as a `.partial` file and renamed when
/// complete, and the index `dataset.hdf5` (robomimic's /data group, one
/// external link per episode) rewritten atomically after each episode.

#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "pp/recorder/aligner.hpp"

namespace pp::recorder {

/// What the index describes about the cell (the env_args attribute).
struct CellDescription {
  std::string env_name;           ///< the task
  std::string env_type = "robot"; ///< pp_sim_world for the simulated cell
  std::string cell_id;
  std::vector<std::string> cameras;
  std::string cameras_json = "{}";  ///< {name: {width, height, fx, ...}}
  double sample_rate_hz = 0;
};

/// The attributes of one episode.
struct EpisodeMeta {
  std::string task, reason, producer, policy_id, action_space;
  uint64_t seed = 0, episode_id = 0;
  bool success = false;
  int64_t start_ns = 0, end_ns = 0;
  double action_dt_s = 0;
};

/// Writes one episode into its .partial file, sample by sample.
class EpisodeWriter {
 public:
  /// `gzip` 0 (none) .. 9 for the images.
  EpisodeWriter(const std::string& path, int index, const std::vector<std::string>& cameras, int gzip);
  ~EpisodeWriter();
  EpisodeWriter(const EpisodeWriter&) = delete;
  EpisodeWriter& operator=(const EpisodeWriter&) = delete;

  void append(const Sample& s);
  /// Writes the attributes, rewards/dones and the chunks, closes and fsyncs.
  void finish(const EpisodeMeta& meta, const std::vector<const Chunk*>& chunks);
  int64_t samples() const noexcept;
  uint64_t bytes() const noexcept;  ///< payload bytes appended so far
  const std::string& path() const noexcept;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

class Dataset {
 public:
  /// Opens or creates DIR (and DIR/episodes, DIR/discarded). An existing
  /// dataset must have the same cameras (else pp::Error naming the file,
  /// the attribute, expected and found). Episodes found in DIR/episodes are
  /// checked (readable, num_samples) and re-linked in the index.
  Dataset(const std::string& dir, const CellDescription& cell);

  const std::string& dir() const noexcept { return dir_; }
  const std::string& index_path() const noexcept { return index_; }
  const std::string& dataset_id() const noexcept { return id_; }
  /// The next free demo number (after every finished, partial and discarded file).
  int next_index() const noexcept { return next_; }
  std::string partial_path(int n) const;
  std::string episode_path(int n) const;
  /// Renames episode n's finished .partial file into place and rewrites the index.
  void commit(int n, int64_t samples);
  /// Moves episode n's .partial file to discarded/ (the reason is an attribute there).
  void discard(int n, const std::string& reason);
  /// Removes episode n's .partial file (a write failed).
  void drop(int n);
  size_t episodes() const noexcept { return samples_.size(); }
  int64_t total_samples() const noexcept;
  /// Updates the description (camera intrinsics arrive after start) for the next index rewrite.
  void describe(const CellDescription& cell) { cell_ = cell; }
  void rewrite_index();

 private:
  std::string dir_, index_, id_;
  CellDescription cell_;
  std::map<int, int64_t> samples_;  // finished episodes: demo number -> samples
  int next_ = 0;
};

}  // namespace pp::recorder
