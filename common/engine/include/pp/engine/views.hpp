#pragma once
/// @file
/// Typed operands of the backend seam (pp/engine/backend.hpp): row-major
/// matrix views and typed backend buffers. A view names its shape and row
/// stride, so an operator can check that its operands agree (pp::Error
/// naming the operator, the operand and both values) instead of trusting a
/// list of positional integers.

#include <cstdint>
#include <memory>
#include <type_traits>
#include <utility>

#include "pp/engine/half.hpp"

namespace pp::engine {

/// rows x cols elements of backend memory, row-major, row i starting at
/// data + i * ld (ld >= cols: a view into a wider buffer, such as one of the
/// three parts of a fused QKV projection, needs no copy). Does not own.
template <class T>
struct Matrix {
  T* data = nullptr;
  int64_t rows = 0;
  int64_t cols = 0;
  int64_t ld = 0;

  constexpr Matrix() noexcept = default;
  /// A dense matrix (ld = cols).
  constexpr Matrix(T* d, int64_t r, int64_t c) noexcept : data(d), rows(r), cols(c), ld(c) {}
  constexpr Matrix(T* d, int64_t r, int64_t c, int64_t stride) noexcept : data(d), rows(r), cols(c), ld(stride) {}
  /// A view of mutable data converts to a view of const data.
  template <class U, class = std::enable_if_t<std::is_same_v<const U, T> && !std::is_same_v<U, T>>>
  constexpr Matrix(const Matrix<U>& o) noexcept : data(o.data), rows(o.rows), cols(o.cols), ld(o.ld) {}  // NOLINT

  /// Rows [first, first + count) (same columns and stride).
  constexpr Matrix rows_from(int64_t first, int64_t count) const noexcept {
    return Matrix(data + first * ld, count, cols, ld);
  }
  /// Columns [first, first + count) of every row (same stride).
  constexpr Matrix cols_from(int64_t first, int64_t count) const noexcept {
    return Matrix(data + first, rows, count, ld);
  }
  constexpr T* row(int64_t i) const noexcept { return data + i * ld; }
  constexpr bool empty() const noexcept { return rows == 0 || cols == 0; }
};

using MatrixView = Matrix<float>;
using ConstMatrixView = Matrix<const float>;

/// Backend memory for size() elements of T (host memory for the CPU
/// backend, device memory for CUDA), freed when the last copy of it goes.
/// Contents are uninitialised. Float activations and weights are
/// `Buffer`; 16-bit copies are `HalfBuffer` (IEEE half) or `Bf16Buffer`
/// (bfloat16; pp/engine/half.hpp); byte arrays (explicit attention masks)
/// are `ByteBuffer`.
template <class T>
class TypedBuffer {
 public:
  TypedBuffer() noexcept = default;
  TypedBuffer(T* data, int64_t size, std::shared_ptr<void> owner) noexcept
      : data_(data), size_(size), owner_(std::move(owner)) {}
  T* data() const noexcept { return data_; }
  int64_t size() const noexcept { return size_; }

 private:
  T* data_ = nullptr;
  int64_t size_ = 0;
  std::shared_ptr<void> owner_;
};

using Buffer = TypedBuffer<float>;
using HalfBuffer = TypedBuffer<Fp16>;
using Bf16Buffer = TypedBuffer<Bf16>;
using ByteBuffer = TypedBuffer<uint8_t>;

}  // namespace pp::engine
