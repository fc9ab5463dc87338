#pragma once
/// @file
/// GraphCache: runs a fixed sequence of backend operators as one recorded
/// graph (Backend::record / replay; a CUDA graph on the CUDA backend), one
/// graph per key, for the device regions of a model's forward pass.
///
/// run(key, enqueue), per key: the first call runs `enqueue` eagerly (lazy
/// first-use work such as reduced-precision weight copies happens there);
/// the second records it and replays the recording; later calls only replay.
/// A backend without graphs (record() gives nullptr, the CPU backend) runs
/// eagerly every time, and the cache stops trying. When recording fails the
/// cache logs the reason once (warn), turns graphs off for good and runs
/// eagerly; the failed recording executed nothing, so results are the same.
///
/// The key must identify everything the region's recording bakes in (see
/// Backend::record): every host scalar that can differ between calls
/// (shapes, offsets) and every pointer that is not fixed for the cache's
/// lifetime. Buffers the region names must outlive the cache, or clear() it
/// before they go. After warm-up run() allocates nothing.
/// Thread-safety: one caller at a time, like the backend it drives.

#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <unordered_map>

#include "pp/engine/backend.hpp"

namespace pp::engine {

class GraphCache {
 public:
  /// `enabled` false: run() is always eager (graphs off).
  GraphCache(Backend& backend, bool enabled = true);
  ~GraphCache();
  GraphCache(const GraphCache&) = delete;
  GraphCache& operator=(const GraphCache&) = delete;

  /// Runs the operators `enqueue` issues: eagerly, or recorded and
  /// replayed, as above. Exceptions from `enqueue` (eager) and from replay
  /// propagate.
  void run(uint64_t key, const std::function<void()>& enqueue);

  /// Drops every graph and every seen key (e.g. after buffers the regions
  /// name were reallocated); graphs stay on unless they were turned off.
  void clear() noexcept;

  /// True while graphs may still be used: enabled, supported by the backend
  /// (as far as known yet) and no recording has failed.
  bool active() const noexcept { return state_ == State::kOn; }
  /// Graphs recorded (and kept).
  int64_t graphs() const noexcept { return graphs_; }
  /// Graph launches, and eager runs of `enqueue` (failed recordings not counted).
  int64_t replays() const noexcept { return replays_; }
  int64_t eager_runs() const noexcept { return eager_; }
  /// Why graphs are not used: "" while active, else "disabled", "the backend
  /// has no graphs" or the failed recording's error.
  const std::string& reason() const noexcept { return reason_; }

 private:
  enum class State { kOn, kOff, kUnsupported, kFailed };
  struct Entry {
    std::unique_ptr<Graph> graph;  // null: seen once, not recorded yet
  };
  void eager(const std::function<void()>& enqueue);

  Backend& backend_;
  State state_;
  std::unordered_map<uint64_t, Entry> entries_;
  int64_t graphs_ = 0, replays_ = 0, eager_ = 0;
  std::string reason_;
};

}  // namespace pp::engine
