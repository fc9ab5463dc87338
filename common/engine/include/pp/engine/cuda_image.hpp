#pragma once
/// @file
/// Image preprocessing on a CUDA backend's stream: 8-bit HWC frames ->
/// separable resize with tap tables (pp/engine/interpolate.hpp's
/// ResampleTaps, already cut to the crop) -> optional rounding to 8-bit
/// levels -> per-channel v * scale - shift, into float planes [3, H, W]
/// (a ViT's input). pp::vision::DevicePreprocessor builds the plans from a
/// PreprocessConfig; this layer only knows tables and numbers.
///
/// The arithmetic is float32 without fused multiply-adds, in the tables'
/// order, so resize_normalize_host() (the same per-pixel code on the CPU)
/// reproduces the kernels bit for bit, and both match the CPU
/// Preprocessor's BicubicResampler whenever its compiler does not contract
/// either (the default, non -march=native build).
///
/// No CUDA header here; src/cuda_image.cu implements the device part when
/// the toolkit is found, and src/cuda_absent.cpp makes its entry points
/// throw "built without CUDA" otherwise (resize_normalize_host always works).

#include <cstddef>
#include <cstdint>

#include "pp/engine/cuda_backend.hpp"

namespace pp::engine {

/// One resize + crop + normalise of images of one size. The table pointers
/// are device memory for cuda_resize_normalize(), host memory for
/// resize_normalize_host(); the plan itself is passed by value.
///
/// Pass 1 (horizontal), per image, channel c, row r < rows, column x < out_w:
///   tmp[((i * 3 + c) * rows + r) * out_w + x] = sum_j col_weights[x * col_taps + j]
///       * src[((i * in_h + row0 + r) * in_w + col_start[x] + j) * 3 + (bgr ? 2 - c : c)]
/// Pass 2 (vertical), per output row y < out_h:
///   v = sum_j row_weights[y * row_taps + j] * tmp[((i * 3 + c) * rows + row_start[y] + j) * out_w + x]
///   v = round_to_uint8 ? clamp(nearbyint(v), 0, 255) : v
///   dst[((i * 3 + c) * out_h + y) * out_w + x] = v * scale[c] - shift[c]
/// Sums run j = 0 .. count - 1 from 0. The crop is in the tables: columns
/// are the output's (already offset), rows are relative to row0.
struct ResizePlan {
  int64_t in_h = 0, in_w = 0;    ///< source images: [images, in_h, in_w, 3] bytes
  int64_t row0 = 0, rows = 0;    ///< source rows pass 1 reads: [row0, row0 + rows)
  int64_t out_h = 0, out_w = 0;  ///< output planes (after the crop)
  const int32_t* col_start = nullptr;
  const int32_t* col_count = nullptr;
  const float* col_weights = nullptr;  ///< [out_w * col_taps]
  int64_t col_taps = 0;
  const int32_t* row_start = nullptr;  ///< relative to row0
  const int32_t* row_count = nullptr;
  const float* row_weights = nullptr;  ///< [out_h * row_taps]
  int64_t row_taps = 0;
  bool bgr = false;             ///< source bytes are B, G, R (output planes are always R, G, B)
  bool round_to_uint8 = false;  ///< round and clamp the resized value to 0..255 before scaling
  float scale[3] = {1.0f, 1.0f, 1.0f};
  float shift[3] = {0.0f, 0.0f, 0.0f};

  /// Floats of the intermediate (pass 1 output) for `images` images.
  int64_t tmp_size(int64_t images) const noexcept { return images * 3 * rows * out_w; }
};

/// Throws pp::Error (prefixed with `what`) when the plan's sizes, table
/// widths or pointers are unusable, or `images` < 1. Cannot check table
/// contents (they may be device memory): the builder of the tables does.
void check_resize_plan(const ResizePlan& plan, int64_t images, const char* what);

/// Enqueues both passes on be.stream() for `images` images at src_device
/// ([images, in_h, in_w, 3] bytes), through tmp_device (plan.tmp_size(images)
/// floats) into dst_device ([images, 3, out_h, out_w] floats). Neither waits
/// nor allocates (capturable in a CUDA graph); results are ready after
/// be.synchronize() or any later download on that stream. Throws pp::Error
/// on a bad plan and when a launch fails (naming the kernel).
void cuda_resize_normalize(CudaBackend& be, const ResizePlan& plan, const uint8_t* src_device, int64_t images,
                           float* tmp_device, float* dst_device);

/// The same computation on the host (table pointers in host memory), with
/// the kernels' per-pixel code: the reference the CUDA path is tested with.
void resize_normalize_host(const ResizePlan& plan, const uint8_t* src, int64_t images, float* tmp, float* dst);

/// Enqueues a host -> device copy of `bytes` on be.stream() and returns at
/// once: `src_host` (page-locked, e.g. a PinnedBuffer, for a truly
/// asynchronous copy) must stay unchanged until the copy is done (see
/// CudaEvent). Throws pp::Error naming the copy on failure.
void cuda_upload_async(CudaBackend& be, void* dst_device, const void* src_host, size_t bytes);

/// A point in a backend's stream the host can wait for (cudaEvent_t, no
/// timing). Not copyable.
class CudaEvent {
 public:
  /// Throws pp::Error when the event cannot be created (or without CUDA).
  explicit CudaEvent(CudaBackend& be);
  ~CudaEvent();
  CudaEvent(const CudaEvent&) = delete;
  CudaEvent& operator=(const CudaEvent&) = delete;

  /// Marks the work enqueued on the backend's stream so far.
  void record();
  /// Returns when the work marked by the last record() is done (at once
  /// before the first); throws pp::Error on a failed kernel or copy.
  void wait();

 private:
  CudaBackend* be_;
  void* event_ = nullptr;
  bool recorded_ = false;
};

}  // namespace pp::engine
