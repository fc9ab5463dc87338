#pragma once
/// @file
/// Typed access to a Hugging Face `config.json` (or `preprocessor_config.json`).
/// Errors name the file, the key, the expected type or range and the value found.

#include <memory>
#include <string>
#include <vector>

namespace pp::engine {

class JsonConfig {
 public:
  /// Parses `path`; throws pp::Error with the file and the parse position.
  explicit JsonConfig(const std::string& path);
  ~JsonConfig();
  JsonConfig(JsonConfig&&) noexcept;
  const std::string& path() const noexcept { return path_; }

  /// Keys may name nested values: "size/shortest_edge".
  bool has(const std::string& key) const;
  /// Required values: throw when missing or of another type.
  int64_t get_int(const std::string& key) const;
  double get_double(const std::string& key) const;
  bool get_bool(const std::string& key) const;
  std::string get_string(const std::string& key) const;
  /// Optional values with a default.
  int64_t get_int(const std::string& key, int64_t fallback) const;
  double get_double(const std::string& key, double fallback) const;
  bool get_bool(const std::string& key, bool fallback) const;
  std::string get_string(const std::string& key, const std::string& fallback) const;
  std::vector<double> get_doubles(const std::string& key, const std::vector<double>& fallback) const;

 private:
  struct Impl;
  std::string path_;
  std::unique_ptr<Impl> impl_;
};

}  // namespace pp::engine
