#include "pp/engine/safetensors.hpp"

#include <fcntl.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>

#include "pp/util/args.hpp"
#include "pp/util/checksum.hpp"
#include "pp/util/error.hpp"
#include "pp/util/half.hpp"
#include "pp/util/json.hpp"

namespace pp::engine {

namespace fs = std::filesystem;

const char* to_string(DType d) noexcept {
  switch (d) {
    case DType::kF32: return "F32";
    case DType::kF16: return "F16";
    case DType::kBF16: return "BF16";
    case DType::kF64: return "F64";
    case DType::kI64: return "I64";
    case DType::kI32: return "I32";
    case DType::kU8: return "U8";
    case DType::kBool: return "BOOL";
  }
  return "?";
}

size_t dtype_size(DType d) noexcept {
  switch (d) {
    case DType::kF64:
    case DType::kI64: return 8;
    case DType::kF32:
    case DType::kI32: return 4;
    case DType::kF16:
    case DType::kBF16: return 2;
    case DType::kU8:
    case DType::kBool: return 1;
  }
  return 0;
}

namespace {

bool parse_dtype(const std::string& s, DType* d) {
  static const std::pair<const char*, DType> kNames[] = {{"F32", DType::kF32}, {"F16", DType::kF16},
                                                         {"BF16", DType::kBF16}, {"F64", DType::kF64},
                                                         {"I64", DType::kI64}, {"I32", DType::kI32},
                                                         {"U8", DType::kU8}, {"BOOL", DType::kBool}};
  for (const auto& [n, v] : kNames) {
    if (s == n) return (*d = v), true;
  }
  return false;
}

}  // namespace

// Longer than 80 lines: every check of an untrusted header (sizes, JSON,
// dtypes, offsets, overlaps) before anything is mapped; one error each.
SafeTensorsFile::SafeTensorsFile(const std::string& path) : path_(path) {
  fd_ = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd_ < 0) throw Error(path + ": cannot open safetensors file: " + std::strerror(errno));
  struct stat st {};
  if (::fstat(fd_, &st) != 0) {
    ::close(fd_);
    throw Error(path + ": cannot stat: " + std::strerror(errno));
  }
  map_size_ = static_cast<size_t>(st.st_size);
  if (map_size_ < 8) {
    ::close(fd_);
    throw Error(path + ": truncated safetensors file: " + std::to_string(map_size_) +
                " bytes, expected at least 8 (header length)");
  }
  void* m = ::mmap(nullptr, map_size_, PROT_READ, MAP_PRIVATE, fd_, 0);
  if (m == MAP_FAILED) {
    ::close(fd_);
    throw Error(path + ": mmap failed: " + std::strerror(errno));
  }
  map_ = static_cast<const uint8_t*>(m);
  try {
    uint64_t header_len = 0;
    std::memcpy(&header_len, map_, 8);  // little-endian hosts only (x86-64, aarch64)
    if (header_len > map_size_ - 8) {
      throw Error(path + ": header length " + std::to_string(header_len) + " exceeds the file (" +
                  std::to_string(map_size_ - 8) + " bytes after the length): truncated or not a safetensors file");
    }
    data_ = map_ + 8 + header_len;
    data_size_ = map_size_ - 8 - header_len;
    const nlohmann::json h = pp::json::parse(
        std::string_view(reinterpret_cast<const char*>(map_ + 8), static_cast<size_t>(header_len)), path + ": header");
    if (!h.is_object()) throw Error(path + ": header: expected a JSON object");
    for (auto it = h.begin(); it != h.end(); ++it) {
      const std::string& name = it.key();
      const auto& v = it.value();
      if (name == "__metadata__") {
        if (v.is_object()) {
          for (auto m2 = v.begin(); m2 != v.end(); ++m2) {
            if (m2.value().is_string()) metadata_[m2.key()] = m2.value().get<std::string>();
          }
        }
        continue;
      }
      const std::string where = path + ": tensor '" + name + "'";
      if (!v.is_object() || !v.contains("dtype") || !v.contains("shape") || !v.contains("data_offsets"))
        throw Error(where + ": expected {dtype, shape, data_offsets}, got " + pp::json::excerpt(v));
      TensorInfo info;
      if (!v["dtype"].is_string() || !parse_dtype(v["dtype"].get<std::string>(), &info.dtype))
        throw Error(where + ": unknown dtype " + pp::json::excerpt(v["dtype"]));
      if (!v["shape"].is_array()) throw Error(where + ": shape: expected an array, got " + pp::json::excerpt(v["shape"]));
      for (const auto& d : v["shape"]) {
        if (!d.is_number_integer() || d.get<int64_t>() < 0)
          throw Error(where + ": shape: expected non-negative integers, got " + pp::json::excerpt(v["shape"]));
        info.shape.push_back(d.get<int64_t>());
      }
      const auto& off = v["data_offsets"];
      if (!off.is_array() || off.size() != 2 || !off[0].is_number_unsigned() || !off[1].is_number_unsigned())
        throw Error(where + ": data_offsets: expected [begin, end], got " + pp::json::excerpt(off));
      info.begin = off[0].get<uint64_t>();
      info.end = off[1].get<uint64_t>();
      if (info.end < info.begin || info.end > data_size_) {
        throw Error(where + ": data_offsets [" + std::to_string(info.begin) + ", " + std::to_string(info.end) +
                    "] outside the data section of " + std::to_string(data_size_) + " bytes (truncated file?)");
      }
      uint64_t expect = dtype_size(info.dtype);
      for (int64_t d : info.shape) {
        if (__builtin_mul_overflow(expect, static_cast<uint64_t>(d), &expect)) {
          throw Error(where + ": shape " + to_string(info.shape) + " overflows 64-bit byte counts");
        }
      }
      if (info.end - info.begin != expect) {
        throw Error(where + ": " + std::to_string(info.end - info.begin) + " bytes stored, expected " +
                    std::to_string(expect) + " for shape " + to_string(info.shape) + " of " + to_string(info.dtype));
      }
      tensors_.emplace(name, std::move(info));
    }
  } catch (...) {
    ::munmap(const_cast<uint8_t*>(map_), map_size_);
    ::close(fd_);
    throw;
  }
}

SafeTensorsFile::~SafeTensorsFile() {
  if (map_ != nullptr) ::munmap(const_cast<uint8_t*>(map_), map_size_);
  if (fd_ >= 0) ::close(fd_);
}

const TensorInfo& SafeTensorsFile::info(const std::string& name) const {
  auto it = tensors_.find(name);
  if (it == tensors_.end()) throw Error(path_ + ": no tensor '" + name + "'");
  return it->second;
}

std::vector<std::string> SafeTensorsFile::names() const {
  std::vector<std::string> out;
  for (const auto& [n, i] : tensors_) out.push_back(n);
  return out;
}

const uint8_t* SafeTensorsFile::bytes(const std::string& name) const { return data_ + info(name).begin; }

Tensor SafeTensorsFile::read(const std::string& name, const Shape& expected) const {
  const TensorInfo& ti = info(name);
  if (!expected.empty() && ti.shape != expected) {
    throw Error(path_ + ": tensor '" + name + "': expected shape " + to_string(expected) + ", got " +
                to_string(ti.shape));
  }
  Tensor t(ti.shape);
  const uint8_t* p = data_ + ti.begin;
  const int64_t n = t.size();
  float* out = t.data();
  switch (ti.dtype) {
    case DType::kF32: std::memcpy(out, p, static_cast<size_t>(n) * 4); break;
    case DType::kF16:
      for (int64_t i = 0; i < n; ++i) {
        uint16_t h;
        std::memcpy(&h, p + 2 * i, 2);
        out[i] = half_to_float(h);
      }
      break;
    case DType::kBF16:
      for (int64_t i = 0; i < n; ++i) {
        uint16_t h;
        std::memcpy(&h, p + 2 * i, 2);
        uint32_t bits = uint32_t{h} << 16;
        std::memcpy(out + i, &bits, 4);
      }
      break;
    case DType::kF64:
      for (int64_t i = 0; i < n; ++i) {
        double d;
        std::memcpy(&d, p + 8 * i, 8);
        out[i] = static_cast<float>(d);
      }
      break;
    default:
      throw Error(path_ + ": tensor '" + name + "': expected a floating-point dtype (F32, F16, BF16, F64), got " +
                  to_string(ti.dtype));
  }
  return t;
}

WeightStore::WeightStore(const std::string& model_dir) : dir_(model_dir) {
  const fs::path dir(model_dir);
  const fs::path single = dir / "model.safetensors";
  const fs::path index = dir / "model.safetensors.index.json";
  if (fs::exists(single)) {
    files_.push_back(std::make_unique<SafeTensorsFile>(single.string()));
  } else if (fs::exists(index)) {
    const nlohmann::json j = pp::json::parse_file(index.string());
    if (!j.contains("weight_map") || !j["weight_map"].is_object())
      throw Error(index.string() + ": expected a \"weight_map\" object");
    std::map<std::string, size_t> shard_ids;
    for (auto it = j["weight_map"].begin(); it != j["weight_map"].end(); ++it) {
      if (!it.value().is_string()) throw Error(index.string() + ": weight_map['" + it.key() + "']: expected a file name");
      const std::string shard = it.value().get<std::string>();
      if (!shard_ids.count(shard)) {
        if (!fs::exists(dir / shard))
          throw Error(index.string() + ": shard '" + shard + "' (holding '" + it.key() + "') not found in " + model_dir);
        shard_ids[shard] = files_.size();
        files_.push_back(std::make_unique<SafeTensorsFile>((dir / shard).string()));
      }
    }
    for (auto it = j["weight_map"].begin(); it != j["weight_map"].end(); ++it) {
      const size_t id = shard_ids[it.value().get<std::string>()];
      if (!files_[id]->has(it.key()))
        throw Error(files_[id]->path() + ": index lists '" + it.key() + "' but the shard does not hold it");
    }
  } else {
    throw Error(model_dir + ": no model.safetensors or model.safetensors.index.json");
  }
  for (size_t i = 0; i < files_.size(); ++i) {
    for (const auto& n : files_[i]->names()) index_[n] = i;
  }
}

bool WeightStore::has(const std::string& name) const { return index_.count(name) != 0; }

const SafeTensorsFile& WeightStore::file_for(const std::string& name) const {
  auto it = index_.find(name);
  if (it == index_.end()) {
    // Name the closest stored keys: usually a prefix or naming-scheme mismatch.
    std::vector<std::pair<size_t, std::string>> near;
    for (const auto& [n, i] : index_) near.emplace_back(edit_distance(name, n), n);
    std::sort(near.begin(), near.end());
    std::string hint;
    for (size_t i = 0; i < near.size() && i < 3; ++i) hint += (i ? ", " : "") + near[i].second;
    throw Error(dir_ + ": missing weight '" + name + "'" + (hint.empty() ? "" : " (closest stored: " + hint + ")"));
  }
  return *files_[it->second];
}

Tensor WeightStore::read(const std::string& name, const Shape& expected) const {
  return file_for(name).read(name, expected);
}

uint64_t WeightStore::content_hash() const {
  uint64_t h = 0x9e3779b97f4a7c15ull;
  for (const auto& [name, file] : index_) {
    const SafeTensorsFile& f = *files_[file];
    const TensorInfo& ti = f.info(name);
    h = hash64(name.data(), name.size(), h);
    h = hash64(ti.shape.data(), ti.shape.size() * sizeof(int64_t), h ^ static_cast<uint64_t>(ti.dtype));
    h = hash64(f.bytes(name), ti.end - ti.begin, h);
  }
  return h;
}

std::vector<int64_t> SafeTensorsFile::read_int(const std::string& name, Shape* shape) const {
  const TensorInfo& ti = info(name);
  if (shape != nullptr) *shape = ti.shape;
  const int64_t n = numel(ti.shape);
  const uint8_t* p = bytes(name);
  std::vector<int64_t> out(static_cast<size_t>(n));
  for (int64_t i = 0; i < n; ++i) {
    int64_t v = 0;
    double d = 0;
    bool real = false;
    switch (ti.dtype) {
      case DType::kI64: std::memcpy(&v, p + i * 8, 8); break;
      case DType::kI32: {
        int32_t x;
        std::memcpy(&x, p + i * 4, 4);
        v = x;
        break;
      }
      case DType::kU8: v = p[i]; break;
      case DType::kF32: {
        float x;
        std::memcpy(&x, p + i * 4, 4);
        d = x;
        real = true;
        break;
      }
      case DType::kF64: std::memcpy(&d, p + i * 8, 8); real = true; break;
      default:
        throw Error(path_ + ": tensor " + name + ": expected an integer dtype (I64, I32, U8), got " +
                    to_string(ti.dtype));
    }
    if (real) {
      if (!(std::fabs(d) < 9.0e15) || d != std::floor(d)) {
        throw Error(path_ + ": tensor " + name + ": element " + std::to_string(i) + " is not an integer (" +
                    std::to_string(d) + ")");
      }
      v = static_cast<int64_t>(d);
    }
    out[static_cast<size_t>(i)] = v;
  }
  return out;
}

void write_safetensors(const std::string& path, const std::vector<RawTensor>& tensors,
                       const std::map<std::string, std::string>& metadata) {
  nlohmann::json h = nlohmann::json::object();
  uint64_t offset = 0;
  for (const auto& t : tensors) {
    const uint64_t bytes = static_cast<uint64_t>(numel(t.shape)) * dtype_size(t.dtype);
    h[t.name] = {{"dtype", to_string(t.dtype)}, {"shape", t.shape}, {"data_offsets", {offset, offset + bytes}}};
    offset += bytes;
  }
  if (!metadata.empty()) h["__metadata__"] = metadata;
  std::string header = h.dump();
  while ((8 + header.size()) % 8 != 0) header += ' ';
  std::ofstream f(path, std::ios::binary);
  if (!f) throw Error(path + ": cannot write");
  const uint64_t len = header.size();
  f.write(reinterpret_cast<const char*>(&len), 8);
  f.write(header.data(), static_cast<std::streamsize>(header.size()));
  for (const auto& t : tensors) {
    f.write(static_cast<const char*>(t.data),
            static_cast<std::streamsize>(static_cast<uint64_t>(numel(t.shape)) * dtype_size(t.dtype)));
  }
  if (!f) throw Error(path + ": write failed");
}

void write_safetensors(const std::string& path, const std::vector<std::pair<std::string, const Tensor*>>& tensors,
                       const std::map<std::string, std::string>& metadata) {
  std::vector<RawTensor> raw;
  for (const auto& [name, t] : tensors) raw.push_back({name, DType::kF32, t->shape(), t->data()});
  write_safetensors(path, raw, metadata);
}

}  // namespace pp::engine
