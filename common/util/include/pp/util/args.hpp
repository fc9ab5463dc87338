#pragma once
/// @file
/// Small command-line parser shared by the tools and services:
/// `--name value`, `--name=value`, boolean `--name`, and positionals.
/// Unknown flags are errors (with the closest known flag suggested).

#include <string>
#include <vector>

namespace pp {

class Args {
 public:
  /// `value_flags`: flags that take a value; `bool_flags`: flags that do not.
  /// Flags may repeat (see values()). Throws pp::ConfigError on an unknown
  /// flag or a value flag without value.
  Args(int argc, const char* const* argv, std::vector<std::string> value_flags, std::vector<std::string> bool_flags);

  bool has(const std::string& flag) const;
  /// Last value of `flag`, or `fallback`.
  std::string get(const std::string& flag, const std::string& fallback = "") const;
  /// Last value parsed as a number; throws pp::ConfigError naming the flag.
  long long get_int(const std::string& flag, long long fallback) const;
  double get_double(const std::string& flag, double fallback) const;
  /// Every value given for `flag`, in order.
  std::vector<std::string> values(const std::string& flag) const;
  const std::vector<std::string>& positional() const { return positional_; }

 private:
  std::vector<std::pair<std::string, std::string>> given_;
  std::vector<std::string> positional_;
};

/// Levenshtein distance, for "did you mean" hints.
size_t edit_distance(const std::string& a, const std::string& b);

}  // namespace pp
