#include "pp/engine/json_config.hpp"

#include <nlohmann/json.hpp>

#include "pp/util/error.hpp"
#include "pp/util/json.hpp"

namespace pp::engine {

struct JsonConfig::Impl {
  nlohmann::json j;
};

JsonConfig::JsonConfig(const std::string& path) : path_(path), impl_(std::make_unique<Impl>()) {
  impl_->j = pp::json::parse_file(path);
  if (!impl_->j.is_object()) throw Error(path + ": expected a JSON object at the top level");
}

JsonConfig::~JsonConfig() = default;
JsonConfig::JsonConfig(JsonConfig&&) noexcept = default;

namespace {
// "a/b" looks up j["a"]["b"]; null when any step is missing.
const nlohmann::json* lookup(const nlohmann::json& root, const std::string& key) {
  const nlohmann::json* cur = &root;
  size_t pos = 0;
  for (;;) {
    const size_t slash = key.find('/', pos);
    const std::string part = key.substr(pos, slash == std::string::npos ? std::string::npos : slash - pos);
    if (!cur->is_object() || !cur->contains(part)) return nullptr;
    cur = &(*cur)[part];
    if (slash == std::string::npos) return cur->is_null() ? nullptr : cur;
    pos = slash + 1;
  }
}
}  // namespace

bool JsonConfig::has(const std::string& key) const { return lookup(impl_->j, key) != nullptr; }

namespace {
[[noreturn]] void wrong(const std::string& path, const std::string& key, const char* expected, const nlohmann::json& v) {
  throw Error(path + ": key '" + key + "': expected " + expected + ", got " + pp::json::excerpt(v));
}
}  // namespace

int64_t JsonConfig::get_int(const std::string& key) const {
  if (!has(key)) throw Error(path_ + ": missing required key '" + key + "' (an integer)");
  const auto& v = *lookup(impl_->j, key);
  if (!v.is_number_integer()) wrong(path_, key, "an integer", v);
  return v.get<int64_t>();
}
double JsonConfig::get_double(const std::string& key) const {
  if (!has(key)) throw Error(path_ + ": missing required key '" + key + "' (a number)");
  const auto& v = *lookup(impl_->j, key);
  if (!v.is_number()) wrong(path_, key, "a number", v);
  return v.get<double>();
}
bool JsonConfig::get_bool(const std::string& key) const {
  if (!has(key)) throw Error(path_ + ": missing required key '" + key + "' (true or false)");
  const auto& v = *lookup(impl_->j, key);
  if (!v.is_boolean()) wrong(path_, key, "true or false", v);
  return v.get<bool>();
}
std::string JsonConfig::get_string(const std::string& key) const {
  if (!has(key)) throw Error(path_ + ": missing required key '" + key + "' (a string)");
  const auto& v = *lookup(impl_->j, key);
  if (!v.is_string()) wrong(path_, key, "a string", v);
  return v.get<std::string>();
}
int64_t JsonConfig::get_int(const std::string& key, int64_t fallback) const { return has(key) ? get_int(key) : fallback; }
double JsonConfig::get_double(const std::string& key, double fallback) const {
  return has(key) ? get_double(key) : fallback;
}
bool JsonConfig::get_bool(const std::string& key, bool fallback) const { return has(key) ? get_bool(key) : fallback; }
std::string JsonConfig::get_string(const std::string& key, const std::string& fallback) const {
  return has(key) ? get_string(key) : fallback;
}
std::vector<double> JsonConfig::get_doubles(const std::string& key, const std::vector<double>& fallback) const {
  if (!has(key)) return fallback;
  const auto& v = *lookup(impl_->j, key);
  if (!v.is_array()) wrong(path_, key, "an array of numbers", v);
  std::vector<double> out;
  for (const auto& x : v) {
    if (!x.is_number()) wrong(path_, key, "an array of numbers", v);
    out.push_back(x.get<double>());
  }
  return out;
}

}  // namespace pp::engine
