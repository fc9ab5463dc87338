#pragma once
/// @file
/// Reader of Hugging Face safetensors files (8-byte little-endian header
/// length, JSON header, raw little-endian data), memory-mapped. Tensors stored
/// as F32, F16 or BF16 are returned as float32. A model folder may hold one
/// `model.safetensors` or shards listed in `model.safetensors.index.json`.
///
/// Every inconsistency (truncated file, header that does not parse, offsets
/// outside the data or not matching shape x dtype, unknown dtype, missing
/// tensor, wrong shape) throws pp::Error naming the file, the tensor, what was
/// expected and what was found.

#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "pp/engine/tensor.hpp"

namespace pp::engine {

enum class DType { kF32, kF16, kBF16, kF64, kI64, kI32, kU8, kBool };
const char* to_string(DType d) noexcept;
size_t dtype_size(DType d) noexcept;

struct TensorInfo {
  DType dtype;
  Shape shape;
  uint64_t begin = 0, end = 0;  ///< byte range in the data section
};

class SafeTensorsFile {
 public:
  /// Maps and validates `path`. Throws pp::Error on any inconsistency.
  explicit SafeTensorsFile(const std::string& path);
  ~SafeTensorsFile();
  SafeTensorsFile(const SafeTensorsFile&) = delete;
  SafeTensorsFile& operator=(const SafeTensorsFile&) = delete;

  const std::string& path() const noexcept { return path_; }
  bool has(const std::string& name) const { return tensors_.count(name) != 0; }
  const TensorInfo& info(const std::string& name) const;
  std::vector<std::string> names() const;
  /// `__metadata__` of the header (string values).
  const std::map<std::string, std::string>& metadata() const noexcept { return metadata_; }
  /// The tensor as float32 (converted from F16/BF16/F64). When `expected` is
  /// not empty the stored shape must equal it.
  Tensor read(const std::string& name, const Shape& expected = {}) const;
  /// An integer tensor (I64, I32, U8, or F32/F64 holding whole numbers) as
  /// int64 values, with its shape; throws naming the tensor otherwise.
  std::vector<int64_t> read_int(const std::string& name, Shape* shape = nullptr) const;
  /// Raw bytes of a tensor (valid while this object lives).
  const uint8_t* bytes(const std::string& name) const;

 private:
  std::string path_;
  int fd_ = -1;
  const uint8_t* map_ = nullptr;
  size_t map_size_ = 0;
  const uint8_t* data_ = nullptr;  // start of the data section
  size_t data_size_ = 0;
  std::map<std::string, TensorInfo> tensors_;
  std::map<std::string, std::string> metadata_;
};

/// The weights of a Hugging Face model folder: `model.safetensors`, or the
/// shards named by `model.safetensors.index.json`.
class WeightStore {
 public:
  /// Throws pp::Error when neither file exists or a shard is missing.
  explicit WeightStore(const std::string& model_dir);
  bool has(const std::string& name) const;
  /// See SafeTensorsFile::read; a missing name lists the closest stored names.
  Tensor read(const std::string& name, const Shape& expected = {}) const;
  const std::string& dir() const noexcept { return dir_; }
  /// Hash of every tensor's name, dtype, shape and bytes (the weights part of
  /// an encoder fingerprint).
  uint64_t content_hash() const;

 private:
  const SafeTensorsFile& file_for(const std::string& name) const;
  std::string dir_;
  std::vector<std::unique_ptr<SafeTensorsFile>> files_;
  std::map<std::string, size_t> index_;  // tensor -> file
};

/// Writes float32 tensors (and string metadata) as a safetensors file; for
/// tools (pp_encode) and tests.
void write_safetensors(const std::string& path, const std::vector<std::pair<std::string, const Tensor*>>& tensors,
                       const std::map<std::string, std::string>& metadata = {});

/// A tensor of any dtype to write: `data` holds numel(shape) elements.
struct RawTensor {
  std::string name;
  DType dtype = DType::kF32;
  Shape shape;
  const void* data = nullptr;
};
void write_safetensors(const std::string& path, const std::vector<RawTensor>& tensors,
                       const std::map<std::string, std::string>& metadata = {});

}  // namespace pp::engine
