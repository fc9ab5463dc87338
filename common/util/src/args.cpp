#include "pp/util/args.hpp"

#include <algorithm>
#include <cstdlib>

#include "pp/util/error.hpp"

namespace pp {

size_t edit_distance(const std::string& a, const std::string& b) {
  std::vector<size_t> prev(b.size() + 1), cur(b.size() + 1);
  for (size_t j = 0; j <= b.size(); ++j) prev[j] = j;
  for (size_t i = 1; i <= a.size(); ++i) {
    cur[0] = i;
    for (size_t j = 1; j <= b.size(); ++j) {
      cur[j] = std::min({prev[j] + 1, cur[j - 1] + 1, prev[j - 1] + (a[i - 1] == b[j - 1] ? 0 : 1)});
    }
    std::swap(prev, cur);
  }
  return prev[b.size()];
}

Args::Args(int argc, const char* const* argv, std::vector<std::string> value_flags,
           std::vector<std::string> bool_flags) {
  auto known = [&](const std::string& f, bool& takes_value) {
    if (std::find(value_flags.begin(), value_flags.end(), f) != value_flags.end()) return takes_value = true, true;
    if (std::find(bool_flags.begin(), bool_flags.end(), f) != bool_flags.end()) return takes_value = false, true;
    return false;
  };
  for (int i = 1; i < argc; ++i) {
    std::string a = argv[i];
    if (a.size() < 3 || a.rfind("--", 0) != 0) {
      positional_.push_back(a);
      continue;
    }
    std::string name = a.substr(2), value;
    bool inline_value = false;
    if (auto eq = name.find('='); eq != std::string::npos) {
      value = name.substr(eq + 1);
      name = name.substr(0, eq);
      inline_value = true;
    }
    bool takes_value = false;
    if (!known(name, takes_value)) {
      std::string best;
      size_t best_d = 4;
      for (const auto* list : {&value_flags, &bool_flags}) {
        for (const auto& f : *list) {
          size_t d = edit_distance(name, f);
          if (d < best_d) best_d = d, best = f;
        }
      }
      throw ConfigError("unknown flag --" + name + (best.empty() ? "" : " (did you mean --" + best + "?)"));
    }
    if (takes_value && !inline_value) {
      if (i + 1 >= argc) throw ConfigError("flag --" + name + " expects a value");
      value = argv[++i];
    }
    if (!takes_value && inline_value) throw ConfigError("flag --" + name + " takes no value");
    given_.emplace_back(name, value);
  }
}

bool Args::has(const std::string& flag) const {
  return std::any_of(given_.begin(), given_.end(), [&](const auto& g) { return g.first == flag; });
}

std::string Args::get(const std::string& flag, const std::string& fallback) const {
  for (auto it = given_.rbegin(); it != given_.rend(); ++it) {
    if (it->first == flag) return it->second;
  }
  return fallback;
}

long long Args::get_int(const std::string& flag, long long fallback) const {
  if (!has(flag)) return fallback;
  std::string v = get(flag);
  char* end = nullptr;
  long long x = std::strtoll(v.c_str(), &end, 10);
  if (v.empty() || *end != '\0') throw ConfigError("flag --" + flag + ": expected an integer, got '" + v + "'");
  return x;
}

double Args::get_double(const std::string& flag, double fallback) const {
  if (!has(flag)) return fallback;
  std::string v = get(flag);
  char* end = nullptr;
  double x = std::strtod(v.c_str(), &end);
  if (v.empty() || *end != '\0') throw ConfigError("flag --" + flag + ": expected a number, got '" + v + "'");
  return x;
}

std::vector<std::string> Args::values(const std::string& flag) const {
  std::vector<std::string> out;
  for (const auto& g : given_) {
    if (g.first == flag) out.push_back(g.second);
  }
  return out;
}

}  // namespace pp
