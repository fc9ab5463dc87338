// The CUDA entry points of a build without the CUDA toolkit (PP_CUDA=OFF, or
// AUTO without nvcc): no device is ever available, and asking for a backend
// or device memory throws. The real implementations are cuda_backend.cu and
// cuda_image.cu.

#include <utility>

#include "pp/engine/cuda_backend.hpp"
#include "pp/engine/cuda_image.hpp"
#include "pp/util/error.hpp"

namespace pp::engine {

namespace {
constexpr const char* kAbsent = "built without CUDA (configure with -DPP_CUDA=ON on a host with the CUDA toolkit)";

[[noreturn]] void absent(const char* what) { throw Error(std::string(what) + ": " + kAbsent); }
}  // namespace

bool cuda_available(std::string* why, int /*device*/) {
  if (why != nullptr) *why = "built without CUDA";
  return false;
}

std::unique_ptr<CudaBackend> make_cuda_backend(int, GemmPrecision) { absent("make_cuda_backend"); }

DeviceBuffer::DeviceBuffer(int64_t) { absent("DeviceBuffer"); }
DeviceBuffer::~DeviceBuffer() = default;
DeviceBuffer::DeviceBuffer(DeviceBuffer&& o) noexcept
    : data_(std::exchange(o.data_, nullptr)), count_(std::exchange(o.count_, 0)) {}
DeviceBuffer& DeviceBuffer::operator=(DeviceBuffer&& o) noexcept {
  std::swap(data_, o.data_);
  std::swap(count_, o.count_);
  return *this;
}

PinnedBuffer::PinnedBuffer(int64_t) { absent("PinnedBuffer"); }
PinnedBuffer::~PinnedBuffer() = default;
PinnedBuffer::PinnedBuffer(PinnedBuffer&& o) noexcept
    : data_(std::exchange(o.data_, nullptr)), count_(std::exchange(o.count_, 0)) {}
PinnedBuffer& PinnedBuffer::operator=(PinnedBuffer&& o) noexcept {
  std::swap(data_, o.data_);
  std::swap(count_, o.count_);
  return *this;
}

void cuda_resize_normalize(CudaBackend&, const ResizePlan&, const uint8_t*, int64_t, float*, float*) {
  absent("cuda_resize_normalize");
}
void cuda_upload_async(CudaBackend&, void*, const void*, size_t) { absent("cuda_upload_async"); }

CudaEvent::CudaEvent(CudaBackend& be) : be_(&be) { absent("CudaEvent"); }
CudaEvent::~CudaEvent() = default;
void CudaEvent::record() { absent("CudaEvent::record"); }
void CudaEvent::wait() { absent("CudaEvent::wait"); }

}  // namespace pp::engine
