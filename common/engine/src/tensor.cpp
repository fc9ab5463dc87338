#include "pp/engine/tensor.hpp"

#include <cstdlib>
#include <cstring>
#include <new>

#include "pp/util/error.hpp"

namespace pp::engine {

int64_t numel(const Shape& shape) noexcept {
  int64_t n = 1;
  for (int64_t d : shape) n *= d;
  return n;
}

std::string to_string(const Shape& shape) {
  std::string s = "[";
  for (size_t i = 0; i < shape.size(); ++i) s += (i ? ", " : "") + std::to_string(shape[i]);
  return s + "]";
}

void Tensor::Free::operator()(float* p) const noexcept { std::free(p); }

Tensor::Tensor(Shape shape) : shape_(std::move(shape)), size_(numel(shape_)) {
  for (int64_t d : shape_) {
    if (d < 0) throw Error("tensor shape " + to_string(shape_) + ": negative dimension");
  }
  const size_t bytes = ((static_cast<size_t>(size_) * sizeof(float) + 63) / 64) * 64;
  void* p = std::aligned_alloc(64, bytes ? bytes : 64);
  if (p == nullptr) throw std::bad_alloc();
  std::memset(p, 0, bytes);
  data_.reset(static_cast<float*>(p));
}

void Tensor::reshape(Shape shape) {
  if (numel(shape) != size_) {
    throw Error("reshape " + to_string(shape_) + " -> " + to_string(shape) + ": element counts differ");
  }
  shape_ = std::move(shape);
}

}  // namespace pp::engine
