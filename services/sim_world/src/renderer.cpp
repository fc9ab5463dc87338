#include "pp/sim_world/renderer.hpp"

#include <EGL/egl.h>
#include <EGL/eglext.h>
#include <mujoco/mujoco.h>

#include <cmath>
#include <cstdlib>
#include <cstring>
#include <vector>

#include "pp/util/error.hpp"

namespace pp::sim_world {

namespace {

std::string egl_error(const char* what) {
  char buf[96];
  std::snprintf(buf, sizeof(buf), "%s failed (EGL error 0x%04x)", what, eglGetError());
  return std::string("offscreen rendering: ") + buf +
         "; headless machines need Mesa's EGL (libegl-mesa0, libgl1-mesa-dri) and EGL_PLATFORM=surfaceless";
}

}  // namespace

struct Renderer::Impl {
  EGLDisplay display = EGL_NO_DISPLAY;
  EGLContext context = EGL_NO_CONTEXT;
  mjvScene scene;
  mjvOption option;
  mjvCamera camera;
  mjrContext con;
  bool have_scene = false, have_con = false;
  std::vector<uint8_t> flip;

  void make_current() const {
    if (eglGetCurrentContext() != context && !eglMakeCurrent(display, EGL_NO_SURFACE, EGL_NO_SURFACE, context)) {
      throw Error(egl_error("eglMakeCurrent"));
    }
  }
  ~Impl() {
    if (have_con) mjr_freeContext(&con);
    if (have_scene) mjv_freeScene(&scene);
    if (context != EGL_NO_CONTEXT) {
      eglMakeCurrent(display, EGL_NO_SURFACE, EGL_NO_SURFACE, EGL_NO_CONTEXT);
      eglDestroyContext(display, context);
    }
    if (display != EGL_NO_DISPLAY) eglTerminate(display);
  }
};

Renderer::Renderer(const World& world, std::vector<CameraSpec> views, bool shadows)
    : impl_(std::make_unique<Impl>()), world_(world), views_(std::move(views)) {
  int max_w = 16, max_h = 16;
  for (const auto& v : views_) {
    if (v.width < 16 || v.width > 4096 || v.height < 16 || v.height > 4096) {
      throw ConfigError("camera '" + v.name + "': size " + std::to_string(v.width) + "x" + std::to_string(v.height) +
                        " does not fit (expected 16..4096 pixels per side)");
    }
    cam_ids_.push_back(world.camera_id(v.name));
    max_w = std::max(max_w, v.width);
    max_h = std::max(max_h, v.height);
  }
  // Without a display: Mesa's surfaceless platform unless the user chose one.
  setenv("EGL_PLATFORM", "surfaceless", 0);
  Impl& r = *impl_;
  r.display = eglGetDisplay(EGL_DEFAULT_DISPLAY);
  if (r.display == EGL_NO_DISPLAY) throw Error(egl_error("eglGetDisplay"));
  EGLint major = 0, minor = 0;
  if (!eglInitialize(r.display, &major, &minor)) throw Error(egl_error("eglInitialize"));
  const EGLint attribs[] = {EGL_RED_SIZE, 8, EGL_GREEN_SIZE, 8, EGL_BLUE_SIZE, 8, EGL_ALPHA_SIZE, 8,
                            EGL_DEPTH_SIZE, 24, EGL_STENCIL_SIZE, 8, EGL_RENDERABLE_TYPE, EGL_OPENGL_BIT,
                            EGL_SURFACE_TYPE, EGL_PBUFFER_BIT, EGL_NONE};
  EGLConfig config;
  EGLint n = 0;
  if (!eglChooseConfig(r.display, attribs, &config, 1, &n) || n < 1) {
    // The surfaceless platform offers configs without a surface type.
    const EGLint relaxed[] = {EGL_RED_SIZE, 8, EGL_GREEN_SIZE, 8, EGL_BLUE_SIZE, 8, EGL_DEPTH_SIZE, 24,
                              EGL_RENDERABLE_TYPE, EGL_OPENGL_BIT, EGL_NONE};
    if (!eglChooseConfig(r.display, relaxed, &config, 1, &n) || n < 1) throw Error(egl_error("eglChooseConfig"));
  }
  if (!eglBindAPI(EGL_OPENGL_API)) throw Error(egl_error("eglBindAPI(OpenGL)"));
  r.context = eglCreateContext(r.display, config, EGL_NO_CONTEXT, nullptr);
  if (r.context == EGL_NO_CONTEXT) throw Error(egl_error("eglCreateContext"));
  r.make_current();
  // The offscreen buffer must hold the largest view.
  mjModel* m = const_cast<mjModel*>(world.model());
  m->vis.global.offwidth = std::max(m->vis.global.offwidth, max_w);
  m->vis.global.offheight = std::max(m->vis.global.offheight, max_h);
  mjv_defaultScene(&r.scene);
  mjv_defaultOption(&r.option);
  mjv_defaultCamera(&r.camera);
  mjr_defaultContext(&r.con);
  mjv_makeScene(m, &r.scene, 2000);
  r.have_scene = true;
  mjr_makeContext(m, &r.con, mjFONTSCALE_100);
  r.have_con = true;
  mjr_setBuffer(mjFB_OFFSCREEN, &r.con);
  if (r.con.currentBuffer != mjFB_OFFSCREEN) throw Error("offscreen rendering: MuJoCo has no offscreen framebuffer");
  if (r.con.offWidth < max_w || r.con.offHeight < max_h) {
    throw ConfigError("cameras: the offscreen buffer is " + std::to_string(r.con.offWidth) + "x" +
                      std::to_string(r.con.offHeight) + ", smaller than the largest view " + std::to_string(max_w) +
                      "x" + std::to_string(max_h));
  }
  r.camera.type = mjCAMERA_FIXED;
  // Shadows cost ~13 ms per 224x224 view on llvmpipe (8 ms without).
  r.scene.flags[mjRND_SHADOW] = shadows ? 1 : 0;
}

Renderer::~Renderer() = default;

void Renderer::render(size_t v, uint8_t* rgb, const mjData_* state) {
  Impl& r = *impl_;
  r.make_current();
  const CameraSpec& s = views_.at(v);
  r.camera.fixedcamid = cam_ids_[v];
  mjv_updateScene(world_.model(), const_cast<mjData*>(state != nullptr ? state : world_.data()), &r.option, nullptr, &r.camera, mjCAT_ALL,
                  &r.scene);
  const mjrRect viewport{0, 0, s.width, s.height};
  mjr_render(viewport, &r.scene, &r.con);
  const size_t row = static_cast<size_t>(s.width) * 3;
  r.flip.resize(row * static_cast<size_t>(s.height));
  mjr_readPixels(r.flip.data(), nullptr, viewport, &r.con);
  // OpenGL's first row is the bottom one.
  for (int y = 0; y < s.height; ++y) {
    std::memcpy(rgb + row * static_cast<size_t>(y), r.flip.data() + row * static_cast<size_t>(s.height - 1 - y), row);
  }
}

Intrinsics Renderer::intrinsics(size_t v) const {
  const CameraSpec& s = views_.at(v);
  const double fovy = world_.model()->cam_fovy[cam_ids_[v]] * M_PI / 180.0;
  Intrinsics k;
  k.fy = 0.5 * s.height / std::tan(fovy / 2);
  k.fx = k.fy;  // MuJoCo renders square pixels
  k.cx = 0.5 * s.width;
  k.cy = 0.5 * s.height;
  return k;
}

std::array<double, 16> Renderer::pose(size_t v) const {
  const int c = cam_ids_.at(v);
  const double* R = world_.data()->cam_xmat + 9 * c;  // row-major, MuJoCo camera axes (x right, y up, z back)
  const double* p = world_.data()->cam_xpos + 3 * c;
  std::array<double, 16> T{};
  // OpenCV axes: x right, y down, z forward = MuJoCo's x, -y, -z.
  for (int r = 0; r < 3; ++r) {
    T[static_cast<size_t>(0 * 4 + r)] = R[3 * r + 0];
    T[static_cast<size_t>(1 * 4 + r)] = -R[3 * r + 1];
    T[static_cast<size_t>(2 * 4 + r)] = -R[3 * r + 2];
    T[static_cast<size_t>(3 * 4 + r)] = p[r];
  }
  T[15] = 1;
  return T;
}

bool Renderer::on_hand(size_t v) const { return world_.model()->cam_bodyid[cam_ids_.at(v)] != 0; }

}  // namespace pp::sim_world
