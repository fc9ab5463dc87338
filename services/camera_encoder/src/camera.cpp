#include "pp/camera_encoder/camera.hpp"

#include <time.h>

#include <chrono>
#include <cmath>

#include "pp/util/error.hpp"
#include "pp/util/time.hpp"

namespace pp::camera_encoder {

SyntheticCamera::SyntheticCamera(std::string id, int64_t width, int64_t height, double fps, uint64_t seed)
    : id_(std::move(id)), width_(width), height_(height), period_ns_(static_cast<int64_t>(1e9 / fps)), seed_(seed) {}

GrabResult SyntheticCamera::grab(Frame& out, int64_t timeout_ns) {
  const int64_t now = mono_ns();
  if (next_ns_ == 0) next_ns_ = now;
  if (next_ns_ - now > timeout_ns) {
    const int64_t until = now + timeout_ns;  // wait out the timeout: no busy loop at low rates
    timespec t{static_cast<time_t>(until / kNsPerS), static_cast<long>(until % kNsPerS)};
    clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &t, nullptr);
    return GrabResult::kTimeout;
  }
  // A camera delivers at its frame rate: wait for the exposure time.
  timespec ts{static_cast<time_t>(next_ns_ / kNsPerS), static_cast<long>(next_ns_ % kNsPerS)};
  clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, nullptr);
  next_ns_ += period_ns_;
  if (next_ns_ < mono_ns()) next_ns_ = mono_ns();  // fell behind: do not burst

  ++seq_;
  out.width = width_;
  out.height = height_;
  out.order = vision::ChannelOrder::kRGB;
  out.capture_ns = wall_ns();
  out.seq = seq_;
  out.pixels.resize(static_cast<size_t>(width_ * height_ * 3));
  const double t = static_cast<double>(seq_) / 30.0 + static_cast<double>(seed_);
  const int64_t sq = std::max<int64_t>(8, std::min(width_, height_) / 6);
  const int64_t cx = static_cast<int64_t>((0.5 + 0.4 * std::sin(t * 1.3)) * static_cast<double>(width_ - sq));
  const int64_t cy = static_cast<int64_t>((0.5 + 0.4 * std::sin(t * 0.7 + 1.0)) * static_cast<double>(height_ - sq));
  uint8_t* p = out.pixels.data();
  for (int64_t y = 0; y < height_; ++y) {
    for (int64_t x = 0; x < width_; ++x, p += 3) {
      const bool in_sq = x >= cx && x < cx + sq && y >= cy && y < cy + sq;
      p[0] = in_sq ? 250 : static_cast<uint8_t>(255 * x / width_);
      p[1] = in_sq ? 240 : static_cast<uint8_t>(255 * y / height_);
      p[2] = in_sq ? 30 : static_cast<uint8_t>((seed_ * 40 + seq_) % 256);
    }
  }
  return GrabResult::kFrame;
}

void FrameSignal::notify() {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    ++count_;
  }
  cv_.notify_all();
}

uint64_t FrameSignal::count() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return count_;
}

bool FrameSignal::wait_past(uint64_t seen, int64_t deadline_ns) const {
  // steady_clock is CLOCK_MONOTONIC, the clock of mono_ns().
  const auto deadline = std::chrono::steady_clock::time_point(std::chrono::nanoseconds(deadline_ns));
  std::unique_lock<std::mutex> lock(mutex_);
  return cv_.wait_until(lock, deadline, [&] { return count_ > seen; });
}

MultiViewCapture::MultiViewCapture(std::vector<std::unique_ptr<CameraSource>> cameras, FrameSignal* signal)
    : signal_(signal) {
  for (auto& c : cameras) {
    auto s = std::make_unique<Slot>();
    s->camera = std::move(c);
    slots_.push_back(std::move(s));
  }
  // Start after every slot exists: the views are captured concurrently.
  try {
    for (auto& s : slots_) {
      Slot* slot = s.get();
      slot->thread = std::thread([this, slot] { run(*slot); });
    }
  } catch (...) {
    stop_ = true;
    for (auto& s : slots_) {
      if (s->thread.joinable()) s->thread.join();
    }
    throw;
  }
}

MultiViewCapture::~MultiViewCapture() {
  stop_ = true;
  for (auto& s : slots_) {
    if (s->thread.joinable()) s->thread.join();
  }
}

void MultiViewCapture::run(Slot& slot) {
  // An exception must not escape a thread (std::terminate): it ends the view
  // and is reported through its counters.
  try {
    capture_loop(slot);
  } catch (const std::exception& e) {
    std::lock_guard<std::mutex> lock(slot.mutex);
    slot.counters.ended = true;
    slot.counters.last_error = std::string("capture failed: ") + e.what();
  }
}

void MultiViewCapture::capture_loop(Slot& slot) {
  Frame frame;
  while (!stop_) {
    const GrabResult r = slot.camera->grab(frame, 100 * kNsPerMs);
    {
      std::lock_guard<std::mutex> lock(slot.mutex);
      switch (r) {
        case GrabResult::kFrame:
          std::swap(slot.newest, frame);  // keeps both buffers: no allocation once warm
          ++slot.counters.frames;
          break;
        case GrabResult::kTimeout: ++slot.counters.timeouts; break;
        case GrabResult::kError:
          ++slot.counters.errors;
          slot.counters.last_error = slot.camera->last_error();
          break;
        case GrabResult::kEnd:
          slot.counters.ended = true;
          slot.counters.last_error = slot.camera->last_error();
          return;
      }
    }
    if (r == GrabResult::kFrame && signal_ != nullptr) signal_->notify();  // the frame is visible to latest() now
  }
}

bool MultiViewCapture::latest(std::vector<Frame>& out, const std::vector<uint64_t>& after_seq, int64_t max_skew_ns) {
  out.resize(slots_.size());
  // Hold every view's lock while checking and copying, so the set is consistent.
  std::vector<std::unique_lock<std::mutex>> locks;
  locks.reserve(slots_.size());
  int64_t lo = INT64_MAX, hi = INT64_MIN;
  for (size_t i = 0; i < slots_.size(); ++i) {
    locks.emplace_back(slots_[i]->mutex);
    const Frame& f = slots_[i]->newest;
    if (f.seq == 0 || f.seq <= after_seq[i]) return false;
    lo = std::min(lo, f.capture_ns);
    hi = std::max(hi, f.capture_ns);
  }
  if (hi - lo > max_skew_ns) return false;
  for (size_t i = 0; i < slots_.size(); ++i) {
    const Frame& f = slots_[i]->newest;
    Frame& o = out[i];
    o.pixels.assign(f.pixels.begin(), f.pixels.end());
    o.width = f.width;
    o.height = f.height;
    o.order = f.order;
    o.capture_ns = f.capture_ns;
    o.seq = f.seq;
  }
  return true;
}

MultiViewCapture::ViewCounters MultiViewCapture::counters(size_t i) const {
  std::lock_guard<std::mutex> lock(slots_[i]->mutex);
  return slots_[i]->counters;
}

}  // namespace pp::camera_encoder
