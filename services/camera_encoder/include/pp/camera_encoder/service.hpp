#pragma once
/// @file
/// The camera-encoder service: capture all views -> preprocess -> encode the
/// views as one batch -> publish PatchFeatures, at the configured rate, with
/// per-stage timings in ServiceStatus.
///
/// Threads: one per camera (capture), and the thread that calls run()
/// (preprocess, encode, publish, status). stop() may be called from any
/// thread, including a signal-handling one.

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
