#include "pp/camera_encoder/model_roots.hpp"

#include <filesystem>

namespace pp::camera_encoder {

namespace fs = std::filesystem;

ModelRoots::ModelRoots(const std::vector<std::string>& roots) {
  for (const auto& r : roots) {
    std::error_code ec;
    const fs::path c = fs::canonical(r, ec);
    roots_.push_back(ec ? fs::path(r).lexically_normal().string() : c.string());
  }
}

bool ModelRoots::allows(const std::string& model_dir, std::string* resolved, std::string* why) const {
  auto list = [&] {
    std::string t;
    for (const auto& r : roots_) t += (t.empty() ? "" : ", ") + r;
    return t.empty() ? std::string("(none configured)") : t;
  };
  std::error_code ec;
  const fs::path dir = fs::canonical(model_dir, ec);
  if (ec || !fs::is_directory(dir, ec)) {
    *why = "model_dir \"" + model_dir + "\" is not an existing folder";
    return false;
  }
  *resolved = dir.string();
  for (const auto& r : roots_) {
    const fs::path rel = dir.lexically_relative(r);
    if (!rel.empty() && *rel.begin() != "..") return true;
  }
  *why = "model_dir \"" + model_dir + "\" (" + dir.string() + ") is outside swap_model_roots: " + list();
  return false;
}

}  // namespace pp::camera_encoder
