#include "pp/util/stats.hpp"

#include <algorithm>

namespace pp {

LatencyWindow::LatencyWindow(size_t capacity) : values_(capacity ? capacity : 1), scratch_(values_.size()) {}

void LatencyWindow::record(int64_t value_ns) noexcept {
  values_[next_] = value_ns;
  next_ = (next_ + 1) % values_.size();
  if (size_ < values_.size()) ++size_;
  ++total_;
}

LatencyWindow::Summary LatencyWindow::summarize() const {
  Summary s;
  s.count = size_;
  if (size_ == 0) return s;
  std::copy_n(values_.begin(), size_, scratch_.begin());
  auto begin = scratch_.begin();
  auto end = scratch_.begin() + static_cast<std::ptrdiff_t>(size_);
  std::sort(begin, end);
  auto rank = [&](double p) {
    size_t idx = static_cast<size_t>(p * static_cast<double>(size_ - 1) + 0.5);
    return scratch_[std::min(idx, size_ - 1)];
  };
  s.p50_ns = rank(0.50);
  s.p90_ns = rank(0.90);
  s.p99_ns = rank(0.99);
  s.min_ns = scratch_[0];
  s.max_ns = scratch_[size_ - 1];
  double sum = 0.0;
  for (auto it = begin; it != end; ++it) sum += static_cast<double>(*it);
  s.mean_ns = sum / static_cast<double>(size_);
  return s;
}

void RateMeter::tick(int64_t now_ns, size_t bytes) noexcept {
  if (window_start_ns_ < 0) window_start_ns_ = now_ns;
  ++events_;
  ++total_;
  bytes_ += bytes;
}

RateMeter::Rate RateMeter::take(int64_t now_ns) noexcept {
  Rate r;
  r.events = events_;
  if (window_start_ns_ >= 0 && now_ns > window_start_ns_) {
    double dt = static_cast<double>(now_ns - window_start_ns_) * 1e-9;
    r.hz = static_cast<double>(events_) / dt;
    r.bytes_per_s = static_cast<double>(bytes_) / dt;
  }
  window_start_ns_ = now_ns;
  events_ = 0;
  bytes_ = 0;
  return r;
}

}  // namespace pp
