#pragma once
/// @file
/// Latency percentiles and rates over a sliding window, for ServiceStatus and
/// the demo's summary. Not thread-safe: one owner thread records and reports.
/// Memory is reserved at construction; record() does not allocate.

#include <cstddef>
#include <cstdint>
#include <vector>

namespace pp {

/// Percentiles of the last `capacity` recorded values (nanoseconds).
class LatencyWindow {
 public:
  explicit LatencyWindow(size_t capacity = 4096);

  /// Records one value. O(1), no allocation.
  void record(int64_t value_ns) noexcept;

  struct Summary {
    uint64_t count = 0;  ///< values in the window
    int64_t p50_ns = 0, p90_ns = 0, p99_ns = 0, max_ns = 0, min_ns = 0;
    double mean_ns = 0.0;
  };
  /// Percentiles of the values in the window (nearest-rank). Uses a scratch
  /// buffer reserved at construction: no allocation.
  Summary summarize() const;

  uint64_t total() const noexcept { return total_; }
  void clear() noexcept { size_ = 0; next_ = 0; }

 private:
  std::vector<int64_t> values_;
  mutable std::vector<int64_t> scratch_;
  size_t size_ = 0, next_ = 0;
  uint64_t total_ = 0;
};

/// Event rate over a fixed window of monotonic time.
class RateMeter {
 public:
  /// Counts one event of `bytes` bytes at monotonic time `now_ns`.
  void tick(int64_t now_ns, size_t bytes = 0) noexcept;
  /// Events per second and bytes per second since the last call to
  /// take(), which then restarts the window at `now_ns`.
  struct Rate { double hz = 0.0; double bytes_per_s = 0.0; uint64_t events = 0; };
  Rate take(int64_t now_ns) noexcept;
  uint64_t total() const noexcept { return total_; }

 private:
  int64_t window_start_ns_ = -1;
  uint64_t events_ = 0, bytes_ = 0, total_ = 0;
};

}  // namespace pp
