#pragma once
/// @file
/// Offscreen rendering of a World's cameras with EGL (no display: Mesa's
/// surfaceless platform, llvmpipe on this machine, a GPU driver where there
/// is one) and MuJoCo's OpenGL renderer. One Renderer owns one EGL context
/// and must be used from one thread.

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "pp/sim_world/world.hpp"

namespace pp::sim_world {

struct CameraSpec {
  std::string name;  ///< a camera of the model ("front", "wrist")
  int width = 224, height = 224;
};

/// Pinhole intrinsics of a rendered view (square pixels, centred).
struct Intrinsics {
  double fx = 0, fy = 0, cx = 0, cy = 0;
};

class Renderer {
 public:
  /// Creates the EGL context and MuJoCo's render context for these views.
  /// Throws pp::ConfigError for a camera the model lacks or a size outside
  /// 16..4096, pp::Error when EGL or OpenGL cannot be set up. `shadows`:
  /// cast shadows (about 2.5x the render time on llvmpipe).
  Renderer(const World& world, std::vector<CameraSpec> views, bool shadows = false);
  ~Renderer();
  Renderer(const Renderer&) = delete;
  Renderer& operator=(const Renderer&) = delete;

  /// Renders view `v` of the world's current state (or of `state`, a copy
  /// of the world's mjData taken for another thread) into `rgb`
  /// (width*height*3 bytes, row-major from the top row, RGB).
  void render(size_t v, uint8_t* rgb, const mjData_* state = nullptr);
  size_t views() const noexcept { return views_.size(); }
  const CameraSpec& view(size_t v) const { return views_[v]; }
  Intrinsics intrinsics(size_t v) const;
  /// Camera pose in the world (robot base) frame, OpenCV axes (x right,
  /// y down, z forward), column-major 4x4.
  std::array<double, 16> pose(size_t v) const;
  bool on_hand(size_t v) const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
  const World& world_;
  std::vector<CameraSpec> views_;
  std::vector<int> cam_ids_;
};

}  // namespace pp::sim_world
