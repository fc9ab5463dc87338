#pragma once
/// @file
/// The camera-encoder service: capture all views -> preprocess -> encode the
/// views as one batch -> publish PatchFeatures, at the configured rate, with
/// per-stage timings in ServiceStatus. With `cells`, one service serves
/// several robot cells: the ready view sets of all cells form one batch, and
/// each cell's features are published under its own cell_id and frame_seq
/// (a late cell waits at most max_batch_wait_ms, then goes next tick).
///
/// Hot swap: an EncoderCommand SWAP for this service (`ppctl encoder swap`)
/// loads and warms the new model folder on a loader thread, with its own
/// backend, while the current model keeps serving; the encode loop switches
/// at the next frame boundary and publishes the new encoder id and
/// fingerprint (EncoderStatus reports LOADING / WARMING / SERVING / FAILED,
/// load and warm-up times). A swap that fails keeps the current model.
///
/// Threads: one per camera (capture), the thread that calls run()
/// (commands, preprocess, encode, publish, status) and, during a swap, the
/// loader. stop() may be called from any thread, including a
/// signal-handling one.

#include <atomic>
#include <memory>
#include <string>

#include "camera_encoder.pb.h"

namespace pp::camera_encoder {

class EncoderService {
 public:
  /// Loads the model, opens the cameras and creates the DDS endpoints.
  /// Throws pp::Error / pp::ConfigError / pp::dds::DdsError with context.
  explicit EncoderService(const config::CameraEncoderConfig& config);
  ~EncoderService();
  EncoderService(const EncoderService&) = delete;
  EncoderService& operator=(const EncoderService&) = delete;

  /// Runs until stop(); returns the process exit code (0 = clean stop).
  int run();
  void stop() noexcept;

  /// Identity of the encoder (weights + preprocessing), as published.
  uint64_t fingerprint() const noexcept;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace pp::camera_encoder
