#pragma once
// Internal to the CUDA sources of pp::engine (cuda_backend.cu, cuda_image.cu):
// making a backend's device current for the duration of a call.

#include <cudaTypedefs.h>  // PFN_cuCtxGetCurrent (the driver API is found at run time, not linked)
#include <cuda_runtime.h>

#include <string>

#include "pp/util/error.hpp"

namespace pp::engine {
namespace {

[[noreturn]] inline void throw_device_error(cudaError_t e, const char* call) {
  throw Error(std::string("cuda: ") + call + " failed: " + cudaGetErrorName(e) + " (" + cudaGetErrorString(e) + ")");
}

// Whether the calling thread has a current CUDA context, i.e. has chosen a
// device (cudaSetDevice, or a runtime call that made one current). The
// runtime cannot tell: cudaGetDevice reads 0 on a thread that chose none.
// The driver's cuCtxGetCurrent can; it is looked up at run time, because
// linking libcuda would make every binary need a GPU driver just to start.
// Unknown (no such entry point): true, so the caller restores as before.
inline bool thread_has_context() noexcept {
  static const PFN_cuCtxGetCurrent_v4000 get = [] {
    void* fn = nullptr;
    cudaDriverEntryPointQueryResult found{};
#if CUDART_VERSION >= 12050
    const cudaError_t e = cudaGetDriverEntryPointByVersion("cuCtxGetCurrent", &fn, 4000, cudaEnableDefault, &found);
#else  // before 12.5 (the unversioned call is gone in 13.0)
    const cudaError_t e = cudaGetDriverEntryPoint("cuCtxGetCurrent", &fn, cudaEnableDefault, &found);
#endif
    if (e != cudaSuccess || found != cudaDriverEntryPointSuccess) {
      cudaGetLastError();
      fn = nullptr;
    }
    return reinterpret_cast<PFN_cuCtxGetCurrent_v4000>(fn);
  }();
  if (get == nullptr) return true;
  CUcontext ctx = nullptr;
  return get(&ctx) == CUDA_SUCCESS && ctx != nullptr;
}

// Makes the backend's device current for the duration of an operator (a
// thread may drive backends on several devices), then restores the device
// the thread had chosen before. A thread that had chosen none keeps the
// backend's: "restoring" device 0 there would create a context on device 0
// (memory, a process on that GPU) that nobody asked for. `nothrow`: for
// destructors, errors are ignored.
class DeviceScope {
 public:
  explicit DeviceScope(int device, bool nothrow = false) {
    int cur = -1;
    const cudaError_t e = cudaGetDevice(&cur);
    if (e != cudaSuccess) {
      if (!nothrow) throw_device_error(e, "cudaGetDevice");
      cudaGetLastError();
      return;
    }
    if (cur != device) {
      const bool had_device = thread_has_context();
      const cudaError_t s = cudaSetDevice(device);
      if (s != cudaSuccess) {
        if (!nothrow) throw_device_error(s, "cudaSetDevice");
        cudaGetLastError();
        return;
      }
      if (had_device) prev_ = cur;
    }
  }
  ~DeviceScope() {
    if (prev_ >= 0) cudaSetDevice(prev_);
  }
  DeviceScope(const DeviceScope&) = delete;
  DeviceScope& operator=(const DeviceScope&) = delete;

 private:
  int prev_ = -1;
};

}  // namespace
}  // namespace pp::engine
