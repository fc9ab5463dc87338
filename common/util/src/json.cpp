#include "pp/util/json.hpp"

#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "pp/util/error.hpp"

namespace pp::json {

namespace {
// Depth of [ and { outside strings; the position where `max_depth` is first
// exceeded, or npos. Linear, no recursion, so any input is safe to scan.
size_t too_deep_at(std::string_view text, int max_depth) {
  int depth = 0;
  bool in_string = false, escaped = false;
  for (size_t i = 0; i < text.size(); ++i) {
    const char c = text[i];
    if (in_string) {
      if (escaped) escaped = false;
      else if (c == '\\') escaped = true;
      else if (c == '"') in_string = false;
      continue;
    }
    if (c == '"') in_string = true;
    else if (c == '[' || c == '{') {
      if (++depth > max_depth) return i;
    } else if (c == ']' || c == '}') {
      --depth;
    }
  }
  return std::string_view::npos;
}
}  // namespace

nlohmann::json parse(std::string_view text, const std::string& origin, int max_depth) {
  const size_t at = too_deep_at(text, max_depth);
  if (at != std::string_view::npos) {
    throw Error(origin + ": invalid JSON: nested deeper than " + std::to_string(max_depth) + " levels at byte " +
                std::to_string(at));
  }
  try {
    return nlohmann::json::parse(text.begin(), text.end());
  } catch (const nlohmann::json::exception& e) {  // parse_error, out_of_range (number overflow), ...
    throw Error(origin + ": invalid JSON: " + e.what());
  }
}

nlohmann::json parse_file(const std::string& path, int max_depth) {
  std::ifstream f(path, std::ios::binary);
  if (!f) throw Error(path + ": cannot open");
  std::ostringstream ss;
  ss << f.rdbuf();
  if (f.bad()) throw Error(path + ": read error");
  return parse(ss.view(), path, max_depth);
}

std::string excerpt(const nlohmann::json& v, size_t max_chars) {
  std::string s = v.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
  if (s.size() > max_chars) {
    s.resize(max_chars);
    // do not cut inside a UTF-8 sequence
    while (!s.empty() && (static_cast<unsigned char>(s.back()) & 0xC0) == 0x80) s.pop_back();
    if (!s.empty() && (static_cast<unsigned char>(s.back()) & 0x80)) s.pop_back();
    s += "...";
  }
  return s;
}

}  // namespace pp::json
