#include "pp/msgs/tensor.hpp"

#include <cstring>

#include "pp/util/half.hpp"

namespace pp::msgs {

void encode_tensor(const float* src, size_t n, pp_msg_TensorDtype dtype, uint8_t* dst) noexcept {
  if (dtype == pp_msg_TENSOR_DTYPE_F32) {
    std::memcpy(dst, src, n * 4);
    return;
  }
  for (size_t i = 0; i < n; ++i) {
    const uint16_t h = float_to_half(src[i]);
    std::memcpy(dst + 2 * i, &h, 2);
  }
}

void decode_tensor(const uint8_t* src, size_t n, pp_msg_TensorDtype dtype, float* dst) noexcept {
  if (dtype == pp_msg_TENSOR_DTYPE_F32) {
    std::memcpy(dst, src, n * 4);
    return;
  }
  for (size_t i = 0; i < n; ++i) {
    uint16_t h;
    std::memcpy(&h, src + 2 * i, 2);
    dst[i] = half_to_float(h);
  }
}

}  // namespace pp::msgs
