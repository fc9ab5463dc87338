#include "pp/h5/h5.hpp"

#include <fcntl.h>
#include <hdf5.h>
#include <unistd.h>

#include <cerrno>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <mutex>

namespace pp::h5 {

namespace {

enum Kind { kNone, kFileK, kGroupK, kDatasetK, kSpaceK, kPlistK, kAttrK, kTypeK };

void quiet() {
  static std::once_flag once;
  std::call_once(once, [] {
    // HDF5 1.10 closes the files still open at exit; one whose flush failed
    // (a full disk) cannot be closed and crashes that pass. Every file here
    // is closed explicitly, and a failed one is abandoned (removed).
    H5dont_atexit();
    H5Eset_auto2(H5E_DEFAULT, nullptr, nullptr);
  });
}

hid_t mem_type(Type t) {
  switch (t) {
    case Type::kU8: return H5T_NATIVE_UINT8;
    case Type::kI64: return H5T_NATIVE_INT64;
    case Type::kU64: return H5T_NATIVE_UINT64;
    case Type::kF16: return H5T_NATIVE_UINT16;  // replaced by the IEEE half type below
    case Type::kF32: return H5T_NATIVE_FLOAT;
    case Type::kF64: return H5T_NATIVE_DOUBLE;
  }
  return H5T_NATIVE_UINT8;
}

// IEEE 754 binary16, little-endian (numpy's float16: h5py reads it as such).
hid_t half_type() {
  static hid_t t = [] {
    hid_t h = H5Tcopy(H5T_IEEE_F32LE);
    H5Tset_fields(h, 15, 10, 5, 0, 10);
    H5Tset_size(h, 2);
    H5Tset_ebias(h, 15);
    H5Tlock(h);
    return h;
  }();
  return t;
}

hid_t file_type(Type t) {
  switch (t) {
    case Type::kU8: return H5T_STD_U8LE;
    case Type::kI64: return H5T_STD_I64LE;
    case Type::kU64: return H5T_STD_U64LE;
    case Type::kF16: return half_type();
    case Type::kF32: return H5T_IEEE_F32LE;
    case Type::kF64: return H5T_IEEE_F64LE;
  }
  return H5T_STD_U8LE;
}

hid_t memory(Type t) { return t == Type::kF16 ? half_type() : mem_type(t); }

herr_t walk(unsigned n, const H5E_error2_t* e, void* out) {
  auto* s = static_cast<std::string*>(out);
  if (n == 0 && e->desc != nullptr) *s = e->desc;  // innermost: the actual cause
  return 0;
}

std::string hdf5_reason() {
  const int err = errno;
  std::string s;
  H5Ewalk2(H5E_DEFAULT, H5E_WALK_DOWNWARD, walk, &s);
  H5Eclear2(H5E_DEFAULT);
  if (err == ENOSPC || err == EDQUOT || err == EFBIG || err == EIO || err == EACCES || err == EROFS || err == ENOENT) {
    s += (s.empty() ? "" : " (") + std::string(std::strerror(err)) + (s.empty() ? "" : ")");
  }
  return s.empty() ? "HDF5 error" : s;
}

std::string join(const std::string& a, const std::string& b) { return a.empty() || a == "/" ? b : a + "/" + b; }

}  // namespace

size_t type_size(Type t) noexcept {
  switch (t) {
    case Type::kU8: return 1;
    case Type::kF16: return 2;
    case Type::kF32: return 4;
    default: return 8;
  }
}

Handle& Handle::operator=(Handle&& o) noexcept {
  if (this != &o) {
    this->~Handle();
    id_ = o.id_;
    kind_ = o.kind_;
    o.id_ = -1;
  }
  return *this;
}

Handle::~Handle() {
  if (id_ < 0) return;
  switch (kind_) {
    case kFileK: H5Fclose(id_); break;
    case kGroupK: H5Gclose(id_); break;
    case kDatasetK: H5Dclose(id_); break;
    case kSpaceK: H5Sclose(id_); break;
    case kPlistK: H5Pclose(id_); break;
    case kAttrK: H5Aclose(id_); break;
    case kTypeK: H5Tclose(id_); break;
    default: break;
  }
  id_ = -1;
  H5Eclear2(H5E_DEFAULT);
}

void Handle::close(const std::string& what) {
  if (id_ < 0) return;
  herr_t r = 0;
  switch (kind_) {
    case kFileK: r = H5Fclose(id_); break;
    case kDatasetK: r = H5Dclose(id_); break;
    case kGroupK: r = H5Gclose(id_); break;
    default: this->~Handle(); return;
  }
  id_ = -1;
  if (r < 0) throw H5Error(what + ": close: " + hdf5_reason());
}

// ------------------------------------------------------------------ File

File::File(const std::string& path, Mode mode) : path_(path) {
  quiet();
  errno = 0;
  hid_t id = -1;
  switch (mode) {
    case Mode::kCreate: id = H5Fcreate(path.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT); break;
    case Mode::kCreateExclusive: id = H5Fcreate(path.c_str(), H5F_ACC_EXCL, H5P_DEFAULT, H5P_DEFAULT); break;
    case Mode::kRead:
    case Mode::kReadWrite: {
      if (!std::filesystem::exists(path)) throw H5Error(path + ": no such file");
      if (H5Fis_hdf5(path.c_str()) <= 0) {
        H5Eclear2(H5E_DEFAULT);
        throw H5Error(path + ": not an HDF5 file (corrupt, truncated or another format)");
      }
      id = H5Fopen(path.c_str(), mode == Mode::kRead ? H5F_ACC_RDONLY : H5F_ACC_RDWR, H5P_DEFAULT);
      break;
    }
  }
  if (id < 0) throw H5Error(path + ": cannot " + (mode == Mode::kRead ? "open" : "create") + ": " + hdf5_reason());
  h_ = Handle(id, kFileK);
}

Group File::root() const {
  hid_t g = H5Gopen2(h_.id(), "/", H5P_DEFAULT);
  if (g < 0) fail("/", "open");
  return Group(this, Handle(g, kGroupK), "");
}

void File::fail(const std::string& object, const std::string& what) const {
  throw H5Error(path_ + ": " + (object.empty() ? "/" : object) + ": " + what + ": " + hdf5_reason());
}

void File::close() {
  if (!h_.valid()) return;
  errno = 0;
  if (H5Fflush(h_.id(), H5F_SCOPE_LOCAL) < 0) fail("/", "flush");
  h_.close(path_);
}

void File::close_and_sync() {
  close();
  const int fd = ::open(path_.c_str(), O_RDONLY);
  if (fd < 0) throw H5Error(path_ + ": open for fsync: " + std::strerror(errno));
  const int r = ::fsync(fd);
  const int err = errno;
  ::close(fd);
  if (r != 0) throw H5Error(path_ + ": fsync: " + std::strerror(err));
}

DatasetInfo File::info(const std::string& dataset) const {
  if (H5Lexists(h_.id(), dataset.c_str(), H5P_DEFAULT) <= 0) {
    H5Eclear2(H5E_DEFAULT);
    throw H5Error(path_ + ": " + dataset + ": missing");
  }
  Handle d(H5Dopen2(h_.id(), dataset.c_str(), H5P_DEFAULT), kDatasetK);
  if (!d.valid()) fail(dataset, "open dataset");
  Handle s(H5Dget_space(d.id()), kSpaceK);
  Handle t(H5Dget_type(d.id()), kTypeK);
  DatasetInfo info;
  const int rank = H5Sget_simple_extent_ndims(s.id());
  std::vector<hsize_t> dims(static_cast<size_t>(std::max(rank, 0)));
  H5Sget_simple_extent_dims(s.id(), dims.data(), nullptr);
  for (hsize_t x : dims) info.dims.push_back(static_cast<int64_t>(x));
  const H5T_class_t c = H5Tget_class(t.id());
  const size_t sz = H5Tget_size(t.id());
  if (c == H5T_FLOAT) {
    info.type = sz == 2 ? Type::kF16 : sz == 4 ? Type::kF32 : Type::kF64;
  } else if (c == H5T_INTEGER) {
    info.type = sz == 1 ? Type::kU8 : H5Tget_sign(t.id()) == H5T_SGN_NONE ? Type::kU64 : Type::kI64;
  } else {
    throw H5Error(path_ + ": " + dataset + ": expected a numeric dataset, got HDF5 type class " + std::to_string(c));
  }
  return info;
}

std::vector<uint8_t> File::read(const std::string& dataset, Type type) const {
  const DatasetInfo i = info(dataset);
  int64_t n = 1;
  for (int64_t x : i.dims) n *= x;
  return i.dims.empty() ? read_rows(dataset, type, 0, 1) : read_rows(dataset, type, 0, i.dims[0]);
}

std::vector<uint8_t> File::read_rows(const std::string& dataset, Type type, int64_t first, int64_t count) const {
  const DatasetInfo i = info(dataset);
  Handle d(H5Dopen2(h_.id(), dataset.c_str(), H5P_DEFAULT), kDatasetK);
  if (!d.valid()) fail(dataset, "open dataset");
  Handle fs(H5Dget_space(d.id()), kSpaceK);
  int64_t row = 1;
  for (size_t k = 1; k < i.dims.size(); ++k) row *= i.dims[k];
  if (i.dims.empty()) {
    std::vector<uint8_t> out(type_size(type));
    if (H5Dread(d.id(), memory(type), H5S_ALL, H5S_ALL, H5P_DEFAULT, out.data()) < 0) fail(dataset, "read");
    return out;
  }
  if (first < 0 || count < 0 || first + count > i.dims[0]) {
    throw H5Error(path_ + ": " + dataset + ": rows [" + std::to_string(first) + ", " + std::to_string(first + count) +
                  ") requested, the dataset has " + std::to_string(i.dims[0]));
  }
  std::vector<uint8_t> out(static_cast<size_t>(count * row) * type_size(type));
  if (count == 0) return out;
  std::vector<hsize_t> start(i.dims.size(), 0), cnt(i.dims.begin(), i.dims.end());
  start[0] = static_cast<hsize_t>(first);
  cnt[0] = static_cast<hsize_t>(count);
  H5Sselect_hyperslab(fs.id(), H5S_SELECT_SET, start.data(), nullptr, cnt.data(), nullptr);
  Handle ms(H5Screate_simple(static_cast<int>(cnt.size()), cnt.data(), nullptr), kSpaceK);
  if (H5Dread(d.id(), memory(type), ms.id(), fs.id(), H5P_DEFAULT, out.data()) < 0) fail(dataset, "read");
  return out;
}

// ----------------------------------------------------------------- Group

Group Group::create_group(const std::string& name) const {
  errno = 0;
  hid_t g = H5Gcreate2(h_.id(), name.c_str(), H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT);
  if (g < 0) file_->fail(join(path_, name), "create group");
  return Group(file_, Handle(g, kGroupK), join(path_, name));
}

Group Group::open_group(const std::string& name) const {
  if (!has(name)) throw H5Error(file_->path() + ": " + join(path_, name) + ": missing");
  hid_t g = H5Gopen2(h_.id(), name.c_str(), H5P_DEFAULT);
  if (g < 0) file_->fail(join(path_, name), "open group");
  return Group(file_, Handle(g, kGroupK), join(path_, name));
}

bool Group::has(const std::string& name) const {
  const htri_t r = H5Lexists(h_.id(), name.c_str(), H5P_DEFAULT);
  H5Eclear2(H5E_DEFAULT);
  return r > 0;
}

namespace {
herr_t collect(hid_t, const char* name, const H5L_info_t*, void* out) {
  static_cast<std::vector<std::string>*>(out)->emplace_back(name);
  return 0;
}
}  // namespace

std::vector<std::string> Group::children() const {
  std::vector<std::string> out;
  hsize_t idx = 0;
  if (H5Literate(h_.id(), H5_INDEX_NAME, H5_ITER_INC, &idx, collect, &out) < 0) file_->fail(path_, "list");
  return out;
}

void Group::set_attr(const std::string& name, const std::string& value) const {
  errno = 0;
  Handle t(H5Tcopy(H5T_C_S1), kTypeK);
  H5Tset_size(t.id(), value.empty() ? 1 : value.size());
  H5Tset_cset(t.id(), H5T_CSET_UTF8);
  Handle s(H5Screate(H5S_SCALAR), kSpaceK);
  if (H5Aexists(h_.id(), name.c_str()) > 0) H5Adelete(h_.id(), name.c_str());
  Handle a(H5Acreate2(h_.id(), name.c_str(), t.id(), s.id(), H5P_DEFAULT, H5P_DEFAULT), kAttrK);
  if (!a.valid()) file_->fail(path_, "attribute " + name);
  const char* p = value.empty() ? "" : value.data();
  if (H5Awrite(a.id(), t.id(), p) < 0) file_->fail(path_, "attribute " + name);
}

void Group::set_attr(const std::string& name, int64_t value) const {
  Handle s(H5Screate(H5S_SCALAR), kSpaceK);
  if (H5Aexists(h_.id(), name.c_str()) > 0) H5Adelete(h_.id(), name.c_str());
  Handle a(H5Acreate2(h_.id(), name.c_str(), H5T_STD_I64LE, s.id(), H5P_DEFAULT, H5P_DEFAULT), kAttrK);
  if (!a.valid() || H5Awrite(a.id(), H5T_NATIVE_INT64, &value) < 0) file_->fail(path_, "attribute " + name);
}

void Group::set_attr(const std::string& name, double value) const {
  Handle s(H5Screate(H5S_SCALAR), kSpaceK);
  if (H5Aexists(h_.id(), name.c_str()) > 0) H5Adelete(h_.id(), name.c_str());
  Handle a(H5Acreate2(h_.id(), name.c_str(), H5T_IEEE_F64LE, s.id(), H5P_DEFAULT, H5P_DEFAULT), kAttrK);
  if (!a.valid() || H5Awrite(a.id(), H5T_NATIVE_DOUBLE, &value) < 0) file_->fail(path_, "attribute " + name);
}

bool Group::has_attr(const std::string& name) const {
  const htri_t r = H5Aexists(h_.id(), name.c_str());
  H5Eclear2(H5E_DEFAULT);
  return r > 0;
}

std::string Group::attr_string(const std::string& name) const {
  if (!has_attr(name)) throw H5Error(file_->path() + ": " + (path_.empty() ? "/" : path_) + ": attribute " + name + ": missing");
  Handle a(H5Aopen(h_.id(), name.c_str(), H5P_DEFAULT), kAttrK);
  Handle t(H5Aget_type(a.id()), kTypeK);
  if (H5Tget_class(t.id()) != H5T_STRING) {
    throw H5Error(file_->path() + ": " + path_ + ": attribute " + name + ": expected a string");
  }
  if (H5Tis_variable_str(t.id()) > 0) {
    Handle mt(H5Tcopy(H5T_C_S1), kTypeK);
    H5Tset_size(mt.id(), H5T_VARIABLE);
    char* p = nullptr;
    if (H5Aread(a.id(), mt.id(), &p) < 0) file_->fail(path_, "attribute " + name);
    std::string s = p != nullptr ? p : "";
    H5free_memory(p);
    return s;
  }
  const size_t n = H5Tget_size(t.id());
  std::string s(n, '\0');
  if (H5Aread(a.id(), t.id(), s.data()) < 0) file_->fail(path_, "attribute " + name);
  s.resize(std::strlen(s.c_str()));
  return s;
}

int64_t Group::attr_int(const std::string& name) const {
  if (!has_attr(name)) throw H5Error(file_->path() + ": " + (path_.empty() ? "/" : path_) + ": attribute " + name + ": missing");
  Handle a(H5Aopen(h_.id(), name.c_str(), H5P_DEFAULT), kAttrK);
  int64_t v = 0;
  if (H5Aread(a.id(), H5T_NATIVE_INT64, &v) < 0) file_->fail(path_, "attribute " + name + " (expected an integer)");
  return v;
}

void Group::write(const std::string& name, Type type, const std::vector<int64_t>& dims, const void* data) const {
  errno = 0;
  std::vector<hsize_t> d(dims.begin(), dims.end());
  Handle s(H5Screate_simple(static_cast<int>(d.size()), d.data(), nullptr), kSpaceK);
  Handle ds(H5Dcreate2(h_.id(), name.c_str(), file_type(type), s.id(), H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT), kDatasetK);
  if (!ds.valid()) file_->fail(join(path_, name), "create dataset");
  int64_t n = 1;
  for (int64_t x : dims) n *= x;
  if (n > 0 && H5Dwrite(ds.id(), memory(type), H5S_ALL, H5S_ALL, H5P_DEFAULT, data) < 0) file_->fail(join(path_, name), "write");
  ds.close(file_->path() + ": " + join(path_, name));
}

void Group::link_external(const std::string& name, const std::string& target_file, const std::string& target_path) const {
  if (H5Lcreate_external(target_file.c_str(), target_path.c_str(), h_.id(), name.c_str(), H5P_DEFAULT, H5P_DEFAULT) < 0) {
    file_->fail(join(path_, name), "external link to " + target_file);
  }
}

// ------------------------------------------------------------- RowWriter

RowWriter::RowWriter(const Group& parent, const std::string& name, Type type, std::vector<int64_t> row,
                     int64_t rows_per_chunk, int gzip)
    : file_(&parent.file()), path_(join(parent.path(), name)), type_(type), row_(std::move(row)) {
  errno = 0;
  std::vector<hsize_t> dims{0}, maxd{H5S_UNLIMITED}, chunk{static_cast<hsize_t>(std::max<int64_t>(1, rows_per_chunk))};
  for (int64_t x : row_) {
    dims.push_back(static_cast<hsize_t>(x));
    maxd.push_back(static_cast<hsize_t>(x));
    chunk.push_back(static_cast<hsize_t>(x));
  }
  Handle s(H5Screate_simple(static_cast<int>(dims.size()), dims.data(), maxd.data()), kSpaceK);
  Handle p(H5Pcreate(H5P_DATASET_CREATE), kPlistK);
  H5Pset_chunk(p.id(), static_cast<int>(chunk.size()), chunk.data());
  if (gzip > 0) H5Pset_deflate(p.id(), static_cast<unsigned>(gzip));
  h_ = Handle(H5Dcreate2(parent.id(), name.c_str(), file_type(type), s.id(), H5P_DEFAULT, p.id(), H5P_DEFAULT), kDatasetK);
  if (!h_.valid()) file_->fail(path_, "create dataset");
}

void RowWriter::append(const void* row) {
  errno = 0;
  std::vector<hsize_t> dims{static_cast<hsize_t>(rows_ + 1)}, start{static_cast<hsize_t>(rows_)}, cnt{1};
  for (int64_t x : row_) {
    dims.push_back(static_cast<hsize_t>(x));
    start.push_back(0);
    cnt.push_back(static_cast<hsize_t>(x));
  }
  if (H5Dset_extent(h_.id(), dims.data()) < 0) file_->fail(path_, "append row " + std::to_string(rows_));
  Handle fs(H5Dget_space(h_.id()), kSpaceK);
  H5Sselect_hyperslab(fs.id(), H5S_SELECT_SET, start.data(), nullptr, cnt.data(), nullptr);
  Handle ms(H5Screate_simple(static_cast<int>(cnt.size()), cnt.data(), nullptr), kSpaceK);
  if (H5Dwrite(h_.id(), memory(type_), ms.id(), fs.id(), H5P_DEFAULT, row) < 0) {
    file_->fail(path_, "append row " + std::to_string(rows_));
  }
  ++rows_;
}

// ------------------------------------------------------------ atomically

void write_atomically(const std::string& path, const std::function<void(const std::string&)>& fn) {
  namespace fs = std::filesystem;
  const fs::path p(path);
  const std::string tmp = (p.parent_path() / ("." + p.filename().string() + ".tmp")).string();
  std::error_code ec;
  fs::remove(tmp, ec);
  try {
    fn(tmp);
    const int fd = ::open(tmp.c_str(), O_RDONLY);
    if (fd < 0) throw H5Error(tmp + ": open for fsync: " + std::strerror(errno));
    const int r = ::fsync(fd);
    const int err = errno;
    ::close(fd);
    if (r != 0) throw H5Error(tmp + ": fsync: " + std::strerror(err));
    if (std::rename(tmp.c_str(), path.c_str()) != 0) throw H5Error(path + ": rename from " + tmp + ": " + std::strerror(errno));
  } catch (...) {
    fs::remove(tmp, ec);
    throw;
  }
  const std::string dir = p.parent_path().empty() ? "." : p.parent_path().string();
  const int dfd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY);
  if (dfd >= 0) {
    ::fsync(dfd);
    ::close(dfd);
  }
}

}  // namespace pp::h5
