#pragma once
/// @file
/// Dense float32 tensors on the host: an owning, 64-byte aligned buffer with a
/// row-major shape. Model code keeps weights and workspaces in these; the
/// per-frame path only takes views (pointers), never allocates.

#include <cstddef>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

namespace pp::engine {

using Shape = std::vector<int64_t>;

/// Product of the dimensions (1 for a scalar).
int64_t numel(const Shape& shape) noexcept;
/// "[1, 3, 224, 224]".
std::string to_string(const Shape& shape);

class Tensor {
 public:
  Tensor() = default;
  /// Zero-filled tensor of `shape`. Allocates once.
  explicit Tensor(Shape shape);
  Tensor(Tensor&&) noexcept = default;
  Tensor& operator=(Tensor&&) noexcept = default;
  Tensor(const Tensor&) = delete;
  Tensor& operator=(const Tensor&) = delete;

  const Shape& shape() const noexcept { return shape_; }
  int64_t dim(size_t i) const noexcept { return shape_[i]; }
  size_t rank() const noexcept { return shape_.size(); }
  int64_t size() const noexcept { return size_; }
  float* data() noexcept { return data_.get(); }
  const float* data() const noexcept { return data_.get(); }
  bool empty() const noexcept { return size_ == 0; }
  /// Same storage, new shape of the same element count (throws pp::Error otherwise).
  void reshape(Shape shape);

 private:
  struct Free {
    void operator()(float* p) const noexcept;
  };
  Shape shape_;
  int64_t size_ = 0;
  std::unique_ptr<float[], Free> data_;
};

}  // namespace pp::engine
