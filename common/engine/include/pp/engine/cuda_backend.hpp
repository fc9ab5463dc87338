#pragma once
/// @file
/// The CUDA implementation of the backend seam (pp/engine/backend.hpp), and
/// the few device-memory helpers its callers need. No CUDA header is
/// included here: the implementation lives in src/cuda_backend.cu, compiled
/// when CMake finds the CUDA toolkit (PP_CUDA=AUTO|ON, compile definition
/// PP_HAVE_CUDA=1); without it src/cuda_absent.cpp provides the same entry
/// points, which report "built without CUDA".
///
/// Memory: every pointer passed to an operator of a CUDA backend is device
/// memory of that backend's device (AttentionMask::allowed too); host data
/// goes through upload()/download() or a PinnedBuffer.
///
/// Execution: one CUDA stream per backend, with its cuBLAS handle bound to
/// it. Operators only enqueue work on that stream and return: they never
/// wait for the device, so results are ready after synchronize() (or a
/// download(), which waits). After warm-up they never allocate: attention
/// needs no scratch, cuBLAS gets a workspace reserved at construction, and
/// the fp16/bf16 paths allocate only the first time they see a weight (its
/// converted copy) or a larger input than before (see reserve_linear and
/// prepare_weight, which do this at load instead). A CUDA error raised by a
/// kernel surfaces at the next checked call (pp::Error naming that call).
///
/// Graphs: record() is stream capture (thread-local mode) of the operators
/// `enqueue` issues into a CUDA graph, instantiated once; replay() launches
/// it on the stream. Every operator is capture-safe once warm; the calls
/// that are not (upload/download/synchronize/allocate/reserve_*/
/// prepare_weight, and a linear() that would first have to convert its
/// weight or grow the scratch) throw pp::Error while recording, and record()
/// then throws naming the cause (nothing ran). clear_weight_cache() makes
/// graphs recorded before it unusable (replay() throws: record them again).
///
/// Devices: each call makes the backend's device current and afterwards
/// restores the device the calling thread had chosen; a thread that had
/// chosen none is left on the backend's device (no context is created on
/// device 0 for it).
/// Thread-safety: one caller at a time per backend object, as for every backend.

#include <cstddef>
#include <cstdint>
#include <memory>
#include <string>

#include "pp/engine/backend.hpp"

namespace pp::engine {

/// True when CUDA device `device` is present and usable by this build: the
/// runtime finds it, a context can be created on it and this binary has
/// code for its architecture. Otherwise false, and `why` (when given) says
/// why not, e.g. "no CUDA device (cudaGetDeviceCount: ...)" or "built
/// without CUDA". Never throws.
bool cuda_available(std::string* why = nullptr, int device = 0);

// GemmPrecision: pp/engine/backend.hpp (the CPU backend has fp32 and bf16).

/// A Backend on one CUDA device, plus what a caller of it needs beyond the seam.
class CudaBackend : public Backend {
 public:
  virtual int device() const noexcept = 0;
  /// The backend's stream, as a cudaStream_t (void* keeps CUDA headers out).
  virtual void* stream() const noexcept = 0;

  // synchronize(), upload(), download(), allocate() and host_memory() (false)
  // are the seam's (backend.hpp); upload enqueues the copy (see the seam for page-locked sources), download waits for it.
  // upload_bytes() is the seam's too.
  virtual void download_bytes(void* dst_host, const void* src_device, size_t bytes) = 0;

  /// fp16/bf16: reserves the converted-input scratch for linear() calls of up
  /// to `max_rows` x `max_k` (otherwise it grows on first use). No-op for
  /// fp32/tf32.
  virtual void reserve_linear(int64_t max_rows, int64_t max_k) = 0;
  /// fp16/bf16: converts weight W [N, K] now and caches it under its pointer
  /// (otherwise done by the first linear() that uses it). A weight is
  /// assumed not to change while cached: after writing new values into one,
  /// call clear_weight_cache(). Weights in a DeviceBuffer (allocate()'s
  /// memory too) need nothing more: when the buffer is freed its converted
  /// copies are dropped (at the backend's next linear() or prepare_weight()),
  /// and a new buffer at the same address is recognised as new. For memory
  /// allocated otherwise, call clear_weight_cache() after freeing.
  /// No-op for fp32/tf32.
  virtual void prepare_weight(const float* W, int64_t N, int64_t K) = 0;
  virtual void clear_weight_cache() = 0;
  /// How many converted weights the cache holds now (0 for fp32/tf32).
  virtual size_t cached_weights() const noexcept = 0;
};

/// A CUDA backend on `device` with the given product precision. Makes
/// `device` current on the calling thread. Throws pp::Error (with the CUDA
/// or cuBLAS error and the call that failed) when it cannot, and when built
/// without CUDA.
std::unique_ptr<CudaBackend> make_cuda_backend(int device = 0, GemmPrecision precision = GemmPrecision::kFp32);

/// Device memory for `count` floats on the current device (cudaMalloc),
/// freed on destruction. Contents are uninitialised. Move-only.
class DeviceBuffer {
 public:
  DeviceBuffer() noexcept = default;
  explicit DeviceBuffer(int64_t count);  ///< throws pp::Error when cudaMalloc fails
  ~DeviceBuffer();
  DeviceBuffer(DeviceBuffer&& o) noexcept;
  DeviceBuffer& operator=(DeviceBuffer&& o) noexcept;
  DeviceBuffer(const DeviceBuffer&) = delete;
  DeviceBuffer& operator=(const DeviceBuffer&) = delete;

  float* data() noexcept { return data_; }
  const float* data() const noexcept { return data_; }
  int64_t size() const noexcept { return count_; }

 private:
  float* data_ = nullptr;
  int64_t count_ = 0;
};

/// Page-locked host memory for `count` floats (cudaMallocHost): copies from
/// and to it run at full PCIe/NVLink speed. Move-only.
class PinnedBuffer {
 public:
  PinnedBuffer() noexcept = default;
  explicit PinnedBuffer(int64_t count);  ///< throws pp::Error when cudaMallocHost fails
  ~PinnedBuffer();
  PinnedBuffer(PinnedBuffer&& o) noexcept;
  PinnedBuffer& operator=(PinnedBuffer&& o) noexcept;
  PinnedBuffer(const PinnedBuffer&) = delete;
  PinnedBuffer& operator=(const PinnedBuffer&) = delete;

  float* data() noexcept { return data_; }
  const float* data() const noexcept { return data_; }
  int64_t size() const noexcept { return count_; }

 private:
  float* data_ = nullptr;
  int64_t count_ = 0;
};

}  // namespace pp::engine
