#pragma once
/// @file
/// Preprocessing on a CUDA backend: the Preprocessor's semantics (resize,
/// 8-bit rounding, center crop, rescale, normalise; RGB or BGR input) written
/// straight into device memory, e.g. a VisionEncoder's input_buffer().
///
/// The resize runs as two separable passes over tap tables exported from
/// the CPU's BicubicResampler (engine::resample_taps), cut to the crop:
/// pass 1 resamples only the source rows and output columns the crop needs,
/// pass 2 only the output rows (pp/engine/cuda_image.hpp). The arithmetic is
/// the resampler's, in float32 without fused multiply-adds, so the output
/// equals Preprocessor::run's to float rounding: the plain (non-antialiased)
/// bicubic merges border taps, which moves values by ~1e-7 relative and can
/// flip a rounding tie by one 8-bit level; the antialiased and bilinear paths
/// compute exactly what the CPU does.
///
/// Builds and links without CUDA; a DevicePreprocessor then cannot be made
/// (there is no CudaBackend), and PreprocessTables works on the host.

#include <cstdint>
#include <memory>
#include <utility>

#include "pp/engine/cuda_backend.hpp"
#include "pp/engine/cuda_image.hpp"
#include "pp/engine/interpolate.hpp"
#include "pp/vision/preprocess.hpp"

namespace pp::vision {

/// The host tables of one input size: the resampler's taps cut to the crop
/// (columns: the crop's output columns; rows: the crop's output rows, relative
/// to the first source row they read), and the rounding and affine settings.
struct PreprocessTables {
  int64_t in_h = 0, in_w = 0, out_h = 0, out_w = 0;
  int64_t row0 = 0, rows = 0;  ///< source rows the columns pass reads
  engine::ResampleTaps cols, row_taps;
  bool round_to_uint8 = false;  ///< config's round_to_uint8 and the image is resized
  float scale[3] = {1.0f, 1.0f, 1.0f}, shift[3] = {0.0f, 0.0f, 0.0f};

  /// Throws pp::Error as Preprocessor::run does on a bad input size.
  static PreprocessTables build(const PreprocessConfig& config, int64_t h, int64_t w);
  /// The plan with these host tables (valid while this object lives, unmoved).
  engine::ResizePlan host_plan(ChannelOrder order) const;
  /// Runs the plan on the host (engine::resize_normalize_host): `n` images of
  /// in_h x in_w x 3 bytes, contiguous, into dst [n, 3, out_h, out_w].
  /// Allocates its intermediate: for tests and checks, not per frame.
  void run_on_host(const uint8_t* images, int64_t n, ChannelOrder order, float* dst) const;
};

/// Preprocessing on a CUDA backend's stream. Not thread-safe (one caller at
/// a time, as the backend).
class DevicePreprocessor {
 public:
  /// Throws pp::Error when the event it synchronises its staging buffer with
  /// cannot be created (always, in a build without CUDA).
  DevicePreprocessor(PreprocessConfig config, engine::CudaBackend& backend);
  ~DevicePreprocessor();
  DevicePreprocessor(const DevicePreprocessor&) = delete;
  DevicePreprocessor& operator=(const DevicePreprocessor&) = delete;

  /// `n` images of h x w x 3 bytes (`order` channels) -> device_dst, image i
  /// at device_dst + i * 3 * out_h * out_w (see config().output_size). Copies
  /// the images into page-locked staging (so they may be reused when this
  /// returns), enqueues the upload and both kernels on the backend's stream
  /// and returns without waiting for them: the result is ready for later work
  /// on that stream (a forward pass) or after backend.synchronize(). Per
  /// input size the tables are built and uploaded once; the buffers grow
  /// only for a larger input than before, so after warm-up run() allocates
  /// nothing (it waits for the previous run's upload before refilling the
  /// staging buffer). Throws pp::Error as Preprocessor::run on a bad size,
  /// on n < 1 or a null image, and on a CUDA failure.
  void run(const uint8_t* const* images, int64_t n, int64_t h, int64_t w, ChannelOrder order, float* device_dst);

  const PreprocessConfig& config() const noexcept { return config_; }
  /// How many buffers (staging, device source, intermediate, one table block
  /// per input size) have been allocated so far: constant after warm-up.
  int64_t allocations() const noexcept;

 private:
  struct Impl;
  PreprocessConfig config_;
  std::unique_ptr<Impl> impl_;
};

}  // namespace pp::vision
