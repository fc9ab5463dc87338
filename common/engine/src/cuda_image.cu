// Image preprocessing kernels (pp/engine/cuda_image.hpp): the two passes of a
// separable resize with the crop folded into the tap tables, plus the
// asynchronous upload and event helpers the DevicePreprocessor needs.
//
// - Pass 1 (resize_rows_kernel): one block per (source row, image). The
//   row's bytes are read once, coalesced (16- or 4-byte words when aligned),
//   into shared memory; the threads then compute the output columns of each
//   channel in turn from it and write [images, 3, rows, out_w] floats,
//   consecutive threads on consecutive columns (coalesced stores). Rows wider than the
//   shared-memory budget are read from global memory instead.
// - Pass 2 (resize_cols_kernel): one thread per output pixel, threads of a
//   block on consecutive pixels of one plane, so the tap reads of the
//   intermediate and the stores into the ViT input are coalesced; rounds to
//   8-bit levels (when the plan says) and applies the channel's affine map.
//
// The per-pixel arithmetic is image_resize_pixel.hpp, shared with the host
// reference. Every launch is checked with cudaGetLastError and throws
// pp::Error naming the kernel; nothing here waits for the device or
// allocates, so the two launches can be captured in a CUDA graph.

#include <cuda_runtime.h>

#include <climits>
#include <cstdint>
#include <string>

#include "cuda_device_scope.cuh"
#include "image_resize_pixel.hpp"
#include "pp/engine/cuda_image.hpp"
#include "pp/util/error.hpp"

namespace pp::engine {

namespace {

// Messages are built only on failure: run() must not allocate.
void check(cudaError_t e, const char* call) {
  if (e != cudaSuccess) {
    cudaGetLastError();
    throw Error(std::string("cuda: ") + call + " failed: " + cudaGetErrorName(e) + " (" + cudaGetErrorString(e) + ")");
  }
}

constexpr int kRowThreads = 256;
constexpr int kPixelThreads = 256;
constexpr int64_t kMaxSharedRow = 48 * 1024;  // bytes of dynamic shared memory without opting in
constexpr int64_t kMaxGridY = 65535;

// Copies `n` bytes from global `src` to shared `dst` with the block's
// threads, in the widest words both alignments allow.
__device__ __forceinline__ void load_row(uint8_t* dst, const uint8_t* src, int64_t n) {
  const uintptr_t a = reinterpret_cast<uintptr_t>(src);
  int64_t done = 0;
  if ((a & 15) == 0) {
    const int64_t words = n / 16;
    const uint4* s = reinterpret_cast<const uint4*>(src);
    uint4* d = reinterpret_cast<uint4*>(dst);
    for (int64_t i = threadIdx.x; i < words; i += blockDim.x) d[i] = s[i];
    done = words * 16;
  } else if ((a & 3) == 0) {
    const int64_t words = n / 4;
    const uint32_t* s = reinterpret_cast<const uint32_t*>(src);
    uint32_t* d = reinterpret_cast<uint32_t*>(dst);
    for (int64_t i = threadIdx.x; i < words; i += blockDim.x) d[i] = s[i];
    done = words * 4;
  }
  for (int64_t i = done + threadIdx.x; i < n; i += blockDim.x) dst[i] = src[i];
}

template <bool kShared>
__global__ void resize_rows_kernel(ResizePlan p, const uint8_t* __restrict__ src, float* __restrict__ tmp) {
  extern __shared__ __align__(16) uint8_t srow[];
  const int64_t r = blockIdx.x;
  const int64_t img = blockIdx.y;
  const uint8_t* row = src + ((img * p.in_h + p.row0 + r) * p.in_w) * 3;
  if constexpr (kShared) {
    load_row(srow, row, p.in_w * 3);
    __syncthreads();
    row = srow;
  }
  for (int c = 0; c < 3; ++c) {
    const int sc = p.bgr ? 2 - c : c;
    float* out = tmp + ((img * 3 + c) * p.rows + r) * p.out_w;
    for (int64_t x = threadIdx.x; x < p.out_w; x += blockDim.x) out[x] = image_detail::horizontal(p, row, sc, x);
  }
}

__global__ void resize_cols_kernel(ResizePlan p, const float* __restrict__ tmp, float* __restrict__ dst) {
  // 32-bit index math: the host checks out_h * out_w <= INT_MAX.
  const int pixels = static_cast<int>(p.out_h * p.out_w), ow = static_cast<int>(p.out_w);
  const int i = static_cast<int>(blockIdx.x * blockDim.x + threadIdx.x);
  if (i >= pixels) return;
  const int64_t plane = blockIdx.y;  // image * 3 + channel
  const int c = static_cast<int>(blockIdx.y % 3);
  const int y = i / ow, x = i - y * ow;
  dst[plane * pixels + i] = image_detail::vertical(p, tmp + plane * p.rows * p.out_w, c, y, x);
}

}  // namespace

void cuda_resize_normalize(CudaBackend& be, const ResizePlan& plan, const uint8_t* src_device, int64_t images,
                           float* tmp_device, float* dst_device) {
  check_resize_plan(plan, images, "cuda_resize_normalize");
  if (src_device == nullptr || tmp_device == nullptr || dst_device == nullptr) {
    throw Error("cuda_resize_normalize: null image or buffer pointer");
  }
  if (images > kMaxGridY || images * 3 > kMaxGridY || plan.rows > INT_MAX) {
    throw Error("cuda_resize_normalize: " + std::to_string(images) + " images of " + std::to_string(plan.rows) +
                " rows exceed the grid (at most " + std::to_string(kMaxGridY / 3) + " images, " +
                std::to_string(INT_MAX) + " rows)");
  }
  if (plan.out_h * plan.out_w > INT_MAX - kPixelThreads) {
    throw Error("cuda_resize_normalize: output " + std::to_string(plan.out_h) + "x" + std::to_string(plan.out_w) +
                " has more pixels than the columns kernel indexes (int32)");
  }
  const int64_t blocks = (plan.out_h * plan.out_w + kPixelThreads - 1) / kPixelThreads;
  DeviceScope ds(be.device());
  cudaStream_t stream = static_cast<cudaStream_t>(be.stream());
  const dim3 rows_grid(static_cast<unsigned>(plan.rows), static_cast<unsigned>(images));
  const int64_t row_bytes = plan.in_w * 3;
  if (row_bytes <= kMaxSharedRow) {
    resize_rows_kernel<true><<<rows_grid, kRowThreads, static_cast<size_t>(row_bytes), stream>>>(plan, src_device,
                                                                                                 tmp_device);
    check(cudaGetLastError(), "resize_rows_kernel launch (shared row)");
  } else {
    resize_rows_kernel<false><<<rows_grid, kRowThreads, 0, stream>>>(plan, src_device, tmp_device);
    check(cudaGetLastError(), "resize_rows_kernel launch (global row)");
  }
  const dim3 cols_grid(static_cast<unsigned>(blocks), static_cast<unsigned>(images * 3));
  resize_cols_kernel<<<cols_grid, kPixelThreads, 0, stream>>>(plan, tmp_device, dst_device);
  check(cudaGetLastError(), "resize_cols_kernel launch");
}

void cuda_upload_async(CudaBackend& be, void* dst_device, const void* src_host, size_t bytes) {
  if (bytes == 0) return;
  DeviceScope ds(be.device());
  const cudaError_t e =
      cudaMemcpyAsync(dst_device, src_host, bytes, cudaMemcpyHostToDevice, static_cast<cudaStream_t>(be.stream()));
  if (e != cudaSuccess) check(e, ("cudaMemcpyAsync(" + std::to_string(bytes) + " bytes, host to device)").c_str());
}

CudaEvent::CudaEvent(CudaBackend& be) : be_(&be) {
  DeviceScope ds(be.device());
  cudaEvent_t e = nullptr;
  check(cudaEventCreateWithFlags(&e, cudaEventDisableTiming), "cudaEventCreateWithFlags");
  event_ = e;
}

CudaEvent::~CudaEvent() {
  if (event_ != nullptr) cudaEventDestroy(static_cast<cudaEvent_t>(event_));
}

void CudaEvent::record() {
  DeviceScope ds(be_->device());
  check(cudaEventRecord(static_cast<cudaEvent_t>(event_), static_cast<cudaStream_t>(be_->stream())),
        "cudaEventRecord");
  recorded_ = true;
}

void CudaEvent::wait() {
  if (!recorded_) return;
  check(cudaEventSynchronize(static_cast<cudaEvent_t>(event_)), "cudaEventSynchronize");
}

}  // namespace pp::engine
