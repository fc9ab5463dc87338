#pragma once
// A comma-separated command-line value ("push_cube,pick_place") as its
// non-empty items, for the tools' list flags.

#include <sstream>
#include <string>
#include <vector>

namespace pp::tools {

inline std::vector<std::string> split_list(const std::string& s) {
  std::vector<std::string> out;
  std::stringstream ss(s);
  for (std::string t; std::getline(ss, t, ',');) {
    if (!t.empty()) out.push_back(t);
  }
  return out;
}

}  // namespace pp::tools
