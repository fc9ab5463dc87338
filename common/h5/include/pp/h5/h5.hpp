#pragma once
/// @file
/// A small RAII layer over the HDF5 C API for the recorder, the features
/// tool and their tests: files, groups, extendable row datasets, string and
/// integer attributes, external links. Every failure throws pp::H5Error
/// naming the file, the object path, what was being done and HDF5's (or the
/// OS's) reason, e.g. "/data/x.hdf5: data/demo_3/actions: append row 41: No
/// space left on device". The HDF5 library's own error printing is switched
/// off (its stack is folded into the message instead).

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "pp/util/error.hpp"

namespace pp::h5 {

class H5Error : public Error {
 public:
  using Error::Error;
};

/// Element types of the datasets we write.
enum class Type { kU8, kI64, kU64, kF16, kF32, kF64 };

/// An owned hid_t (file, group, dataset, ...), closed on destruction.
class Handle {
 public:
  Handle() = default;
  Handle(int64_t id, int kind) noexcept : id_(id), kind_(kind) {}
  Handle(Handle&& o) noexcept : id_(o.id_), kind_(o.kind_) { o.id_ = -1; }
  Handle& operator=(Handle&& o) noexcept;
  Handle(const Handle&) = delete;
  Handle& operator=(const Handle&) = delete;
  ~Handle();
  int64_t id() const noexcept { return id_; }
  bool valid() const noexcept { return id_ >= 0; }
  /// Closes now; throws on failure (a failed close of a file is a failed write).
  void close(const std::string& what);

 private:
  int64_t id_ = -1;
  int kind_ = 0;
};

class File;

/// A group (or the root) of an open file.
class Group {
 public:
  Group() = default;
  Group(const File* file, Handle h, std::string path) : file_(file), h_(std::move(h)), path_(std::move(path)) {}
  const std::string& path() const noexcept { return path_; }
  int64_t id() const noexcept { return h_.id(); }
  const File& file() const noexcept { return *file_; }

  Group create_group(const std::string& name) const;
  Group open_group(const std::string& name) const;
  bool has(const std::string& name) const;  ///< a link (group, dataset or external link) of this name
  std::vector<std::string> children() const;

  void set_attr(const std::string& name, const std::string& value) const;
  void set_attr(const std::string& name, int64_t value) const;
  void set_attr(const std::string& name, double value) const;
  bool has_attr(const std::string& name) const;
  std::string attr_string(const std::string& name) const;
  int64_t attr_int(const std::string& name) const;

  /// A fixed-size dataset written at once; `dims` its shape.
  void write(const std::string& name, Type type, const std::vector<int64_t>& dims, const void* data) const;
  /// External link `name` -> `target_file`:`target_path` (relative file
  /// names resolve against the linking file's folder).
  void link_external(const std::string& name, const std::string& target_file, const std::string& target_path) const;

 private:
  const File* file_ = nullptr;
  Handle h_;
  std::string path_;
};

/// A dataset of rows of `row` shape, grown by append(); chunked one row per
/// chunk (or `rows_per_chunk`), optionally gzip-compressed.
class RowWriter {
 public:
  RowWriter() = default;
  RowWriter(const Group& parent, const std::string& name, Type type, std::vector<int64_t> row, int64_t rows_per_chunk = 1,
            int gzip = 0);
  void append(const void* row);
  int64_t rows() const noexcept { return rows_; }
  const std::string& path() const noexcept { return path_; }

 private:
  const File* file_ = nullptr;
  Handle h_;
  std::string path_;
  Type type_ = Type::kU8;
  std::vector<int64_t> row_;
  int64_t rows_ = 0;
};

/// Shape and type of a dataset, and reading it whole.
struct DatasetInfo {
  Type type = Type::kU8;
  std::vector<int64_t> dims;
};

class File {
 public:
  enum class Mode { kCreate, kCreateExclusive, kRead, kReadWrite };
  File(const std::string& path, Mode mode);
  ~File() = default;
  File(File&&) = default;
  const std::string& path() const noexcept { return path_; }
  Group root() const;
  /// H5Fflush, then closes the file; throws when the data did not reach the OS.
  void close();
  /// Closes, then fsync()s the file (the data is on the disk).
  void close_and_sync();
  int64_t id() const noexcept { return h_.id(); }

  DatasetInfo info(const std::string& dataset) const;
  /// Reads a dataset whole, converted to `type` (HDF5 converts numbers).
  std::vector<uint8_t> read(const std::string& dataset, Type type) const;
  /// Reads rows [first, first + count) of a dataset.
  std::vector<uint8_t> read_rows(const std::string& dataset, Type type, int64_t first, int64_t count) const;

  /// "FILE: PATH: WHAT: reason" with HDF5's innermost error and errno.
  [[noreturn]] void fail(const std::string& object, const std::string& what) const;

 private:
  std::string path_;
  Handle h_;
};

size_t type_size(Type t) noexcept;

/// Writes `path` atomically: `fn(tmp_path)` writes a temporary file next to
/// it, which is fsync()ed and renamed over `path` (then the folder is
/// fsync()ed). A failure removes the temporary file and leaves `path` as it was.
void write_atomically(const std::string& path, const std::function<void(const std::string&)>& fn);

}  // namespace pp::h5
