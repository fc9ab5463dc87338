// The host side of the image preprocessing passes (pp/engine/cuda_image.hpp):
// plan checks, shared with the CUDA entry point, and the host reference that
// runs the kernels' per-pixel code (image_resize_pixel.hpp) on the CPU.

#include <string>

#include "image_resize_pixel.hpp"
#include "pp/engine/cuda_image.hpp"
#include "pp/util/error.hpp"

namespace pp::engine {

void check_resize_plan(const ResizePlan& p, int64_t images, const char* what) {
  auto fail = [what](const std::string& why) { throw Error(std::string(what) + ": " + why); };
  if (images < 1) fail("expected at least one image, got " + std::to_string(images));
  if (p.in_h <= 0 || p.in_w <= 0 || p.out_h <= 0 || p.out_w <= 0 || p.rows <= 0) {
    fail("expected positive sizes, got in " + std::to_string(p.in_h) + "x" + std::to_string(p.in_w) + ", out " +
         std::to_string(p.out_h) + "x" + std::to_string(p.out_w) + ", rows " + std::to_string(p.rows));
  }
  if (p.row0 < 0 || p.row0 + p.rows > p.in_h) {
    fail("source rows [" + std::to_string(p.row0) + ", " + std::to_string(p.row0 + p.rows) + ") outside the image's " +
         std::to_string(p.in_h));
  }
  if (p.col_taps < 1 || p.row_taps < 1) {
    fail("expected at least one tap per axis, got " + std::to_string(p.col_taps) + " / " + std::to_string(p.row_taps));
  }
  if (p.col_start == nullptr || p.col_count == nullptr || p.col_weights == nullptr || p.row_start == nullptr ||
      p.row_count == nullptr || p.row_weights == nullptr) {
    fail("a tap table pointer is null");
  }
}

void resize_normalize_host(const ResizePlan& p, const uint8_t* src, int64_t images, float* tmp, float* dst) {
  check_resize_plan(p, images, "resize_normalize_host");
  if (src == nullptr || tmp == nullptr || dst == nullptr) throw Error("resize_normalize_host: null image or buffer");
  for (int64_t i = 0; i < images; ++i) {
    for (int c = 0; c < 3; ++c) {
      const int sc = p.bgr ? 2 - c : c;
      for (int64_t r = 0; r < p.rows; ++r) {
        const uint8_t* row = src + ((i * p.in_h + p.row0 + r) * p.in_w) * 3;
        float* out = tmp + ((i * 3 + c) * p.rows + r) * p.out_w;
        for (int64_t x = 0; x < p.out_w; ++x) out[x] = image_detail::horizontal(p, row, sc, x);
      }
    }
  }
  for (int64_t i = 0; i < images; ++i) {
    for (int c = 0; c < 3; ++c) {
      const float* plane = tmp + (i * 3 + c) * p.rows * p.out_w;
      float* out = dst + (i * 3 + c) * p.out_h * p.out_w;
      for (int64_t y = 0; y < p.out_h; ++y) {
        for (int64_t x = 0; x < p.out_w; ++x) out[y * p.out_w + x] = image_detail::vertical(p, plane, c, y, x);
      }
    }
  }
}

}  // namespace pp::engine
