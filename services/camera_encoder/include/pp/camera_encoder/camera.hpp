#pragma once
/// @file
/// Camera sources behind one interface, and the multi-view capture that runs
/// them concurrently (one thread per camera) and hands the encoder the newest
/// frame of every view.

#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "camera_encoder.pb.h"
#include "pp/dds/participant.hpp"
#include "pp/vision/preprocess.hpp"

namespace pp::camera_encoder {

/// One captured image: 8-bit, row-major, 3 channels.
struct Frame {
  std::vector<uint8_t> pixels;  ///< height x width x 3
  int64_t width = 0, height = 0;
  vision::ChannelOrder order = vision::ChannelOrder::kRGB;
  int64_t capture_ns = 0;       ///< wall clock at exposure
  uint64_t seq = 0;             ///< per camera, from 1
};

enum class GrabResult { kFrame, kTimeout, kError, kEnd };

/// A camera. grab() blocks until the next frame (or timeout) and fills `out`,
/// reusing its buffer. Implementations are used from one thread.
class CameraSource {
 public:
  virtual ~CameraSource() = default;
  virtual const std::string& id() const noexcept = 0;
  virtual GrabResult grab(Frame& out, int64_t timeout_ns) = 0;
  /// Why the last grab failed (kError / kEnd), for status and logs.
  virtual std::string last_error() const { return {}; }
};

/// A deterministic moving scene (gradient background, a bright square moving
/// along a Lissajous path, a frame counter bar) at `fps`, paced by the clock.
class SyntheticCamera final : public CameraSource {
 public:
  SyntheticCamera(std::string id, int64_t width, int64_t height, double fps, uint64_t seed);
  const std::string& id() const noexcept override { return id_; }
  GrabResult grab(Frame& out, int64_t timeout_ns) override;

 private:
  std::string id_;
  int64_t width_, height_;
  int64_t period_ns_;
  uint64_t seed_;
  int64_t next_ns_ = 0;  // monotonic due time of the next frame
  uint64_t seq_ = 0;
};

/// The source a config entry asks for: SYNTHETIC, VIDEO_CAPTURE (OpenCV:
/// device, file, GStreamer pipeline or RTSP URL; devices and streams
/// reconnect with exponential backoff), IMAGE_FOLDER (sorted images replayed
/// at fps) or DDS (CameraFrame samples of this camera id, raw or JPEG, read
/// through `participant`). Throws pp::ConfigError naming the camera.
std::unique_ptr<CameraSource> make_camera(const config::CameraSource& cfg, dds::Participant* participant);

/// Wakes a consumer when any camera delivered a frame: a counter of
/// frames and a condition variable, shared by the captures of a service.
class FrameSignal {
 public:
  /// One more frame (any camera); wakes every waiter.
  void notify();
  /// Frames so far. Read it before looking at the captures, then wait_past()
  /// it: a frame that arrives in between is not missed.
  uint64_t count() const;
  /// Blocks until count() > `seen` or CLOCK_MONOTONIC reaches `deadline_ns`.
  /// True if a frame came.
  bool wait_past(uint64_t seen, int64_t deadline_ns) const;

 private:
  mutable std::mutex mutex_;
  mutable std::condition_variable cv_;
  uint64_t count_ = 0;  // guarded by mutex_
};

/// Runs every camera on its own thread; keeps the newest frame of each.
class MultiViewCapture {
 public:
  /// `signal` (optional, outliving this) is notified after every new frame.
  explicit MultiViewCapture(std::vector<std::unique_ptr<CameraSource>> cameras, FrameSignal* signal = nullptr);
  ~MultiViewCapture();
  size_t views() const noexcept { return slots_.size(); }
  const std::string& view_id(size_t i) const { return slots_[i]->camera->id(); }

  /// Copies the newest frame of every view into `out` when all views have a
  /// frame newer than `after_seq[i]` and their capture stamps lie within
  /// `max_skew_ns` of each other. Returns false otherwise (nothing copied).
  bool latest(std::vector<Frame>& out, const std::vector<uint64_t>& after_seq, int64_t max_skew_ns);

  struct ViewCounters {
    uint64_t frames = 0, errors = 0, timeouts = 0;
    bool ended = false;
    std::string last_error;
  };
  ViewCounters counters(size_t i) const;

 private:
  struct Slot {
    std::unique_ptr<CameraSource> camera;
    mutable std::mutex mutex;
    Frame newest;     // guarded by mutex
    ViewCounters counters;  // guarded by mutex
    std::thread thread;
  };
  void run(Slot& slot);
  void capture_loop(Slot& slot);
  std::vector<std::unique_ptr<Slot>> slots_;
  FrameSignal* signal_;
  std::atomic<bool> stop_{false};
};

}  // namespace pp::camera_encoder
