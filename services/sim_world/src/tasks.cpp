// The tasks: object placement from a seed and the success test, both on
// the simulator's state. docs/SIMULATION.md lists the ranges and tests.

#include <mujoco/mujoco.h>

#include <cmath>

#include "pp/sim_world/world.hpp"
#include "pp/util/error.hpp"

namespace pp::sim_world {

namespace {

constexpr double kHalf = 0.025;  // cube half size (m)

// Where objects may start: reachable from above with the hand pointing down,
// inside the bridge's default workspace box.
constexpr double kXMin = 0.38, kXMax = 0.62, kYMin = -0.18, kYMax = 0.18;

struct Body {
  int body = -1, qpos = -1;
};

Body free_body(const mjModel* m, const char* name) {
  Body b;
  b.body = mj_name2id(m, mjOBJ_BODY, name);
  if (b.body < 0) throw ConfigError(std::string("MJCF: the task needs a body '") + name + "'");
  const int j = m->body_jntadr[b.body];
  if (j < 0 || m->jnt_type[j] != mjJNT_FREE) throw ConfigError(std::string("MJCF: body '") + name + "' needs a free joint");
  b.qpos = m->jnt_qposadr[j];
  return b;
}

void place(mjData* d, const Body& b, double x, double y, double z, double yaw) {
  double* q = d->qpos + b.qpos;
  q[0] = x, q[1] = y, q[2] = z;
  q[3] = std::cos(yaw / 2), q[4] = 0, q[5] = 0, q[6] = std::sin(yaw / 2);
}

Pose3 pose_of(const mjData* d, const Body& b, const char* name) {
  Pose3 p;
  p.name = name;
  for (int i = 0; i < 3; ++i) p.p[static_cast<size_t>(i)] = d->xpos[3 * b.body + i];
  for (int i = 0; i < 4; ++i) p.q[static_cast<size_t>(i)] = d->xquat[4 * b.body + i];
  return p;
}

// Any contact between a geom of body a and one of the hand's fingers.
bool held(const mjModel* m, const mjData* d, int body, int finger_l, int finger_r) {
  for (int i = 0; i < d->ncon; ++i) {
    const int b1 = m->geom_bodyid[d->contact[i].geom1], b2 = m->geom_bodyid[d->contact[i].geom2];
    const int other = b1 == body ? b2 : b2 == body ? b1 : -1;
    if (other == finger_l || other == finger_r) return true;
  }
  return false;
}

// A second point at least `min_d` (and at most `max_d`) from (x, y).
void apart(Rng& r, double x, double y, double min_d, double max_d, double& ox, double& oy) {
  for (int i = 0; i < 1000; ++i) {
    ox = r.uniform(kXMin, kXMax);
    oy = r.uniform(kYMin, kYMax);
    const double dist = std::hypot(ox - x, oy - y);
    if (dist >= min_d && dist <= max_d) return;
  }
  ox = x, oy = y > 0 ? y - min_d : y + min_d;  // not reached with these ranges
}

class TaskBase : public Task {
 protected:
  explicit TaskBase(const mjModel* m) : cube_a_(free_body(m, "cube_a")) {
    finger_l_ = mj_name2id(m, mjOBJ_BODY, "finger_left");
    finger_r_ = mj_name2id(m, mjOBJ_BODY, "finger_right");
  }
  Body cube_a_;
  int finger_l_ = -1, finger_r_ = -1;
};

class PushCube final : public TaskBase {
 public:
  explicit PushCube(const mjModel* m) : TaskBase(m), target_(mj_name2id(m, mjOBJ_SITE, "target")) {
    if (target_ < 0) throw ConfigError("MJCF push_cube: needs a site 'target'");
  }
  void reset(World&, mjModel* m, mjData* d, uint64_t seed) override {
    Rng r(seed);
    const double x = r.uniform(kXMin + 0.02, kXMax - 0.02), y = r.uniform(kYMin + 0.02, kYMax - 0.02);
    place(d, cube_a_, x, y, kHalf, r.uniform(-M_PI / 4, M_PI / 4));
    double tx, ty;
    apart(r, x, y, 0.10, 0.20, tx, ty);
    m->site_pos[3 * target_] = tx;
    m->site_pos[3 * target_ + 1] = ty;
  }
  TaskState evaluate(const mjModel* m, const mjData* d) const override {
    TaskState s;
    s.objects.push_back(pose_of(d, cube_a_, "cube_a"));
    Pose3 t;
    t.name = "target";
    for (int i = 0; i < 3; ++i) t.p[static_cast<size_t>(i)] = d->site_xpos[3 * target_ + i];
    s.targets.push_back(t);
    const Vec3& c = s.objects[0].p;
    // The cube's centre inside the 8 cm square, less 1 cm, resting on the table.
    s.success = std::fabs(c[0] - t.p[0]) <= 0.03 && std::fabs(c[1] - t.p[1]) <= 0.03 && c[2] < kHalf + 0.005;
    (void)m;
    return s;
  }
  double limit_s() const override { return 15.0; }

 private:
  int target_;
};

class PickPlace final : public TaskBase {
 public:
  explicit PickPlace(const mjModel* m) : TaskBase(m), platform_(mj_name2id(m, mjOBJ_BODY, "platform")),
                                         target_(mj_name2id(m, mjOBJ_SITE, "target")) {
    if (platform_ < 0 || target_ < 0) throw ConfigError("MJCF pick_place: needs a body 'platform' and a site 'target'");
    const int g = m->body_geomadr[platform_];
    top_ = m->body_pos[3 * platform_ + 2] + m->geom_size[3 * g + 2];
  }
  void reset(World&, mjModel* m, mjData* d, uint64_t seed) override {
    Rng r(seed);
    const double x = r.uniform(kXMin, kXMax), y = r.uniform(kYMin, kYMax);
    place(d, cube_a_, x, y, kHalf, r.uniform(-M_PI / 4, M_PI / 4));
    double px, py;
    apart(r, x, y, 0.15, 0.30, px, py);
    m->body_pos[3 * platform_] = px;
    m->body_pos[3 * platform_ + 1] = py;
  }
  TaskState evaluate(const mjModel* m, const mjData* d) const override {
    TaskState s;
    s.objects.push_back(pose_of(d, cube_a_, "cube_a"));
    Pose3 t;
    t.name = "platform_top";
    for (int i = 0; i < 3; ++i) t.p[static_cast<size_t>(i)] = d->site_xpos[3 * target_ + i];
    t.p[2] = top_;
    s.targets.push_back(t);
    const Vec3& c = s.objects[0].p;
    // Resting on the platform's top (within 3 cm of its centre) and let go.
    s.success = std::fabs(c[0] - t.p[0]) <= 0.03 && std::fabs(c[1] - t.p[1]) <= 0.03 &&
                std::fabs(c[2] - (top_ + kHalf)) <= 0.006 && !held(m, d, cube_a_.body, finger_l_, finger_r_);
    return s;
  }
  double limit_s() const override { return 15.0; }

 private:
  int platform_, target_;
  double top_ = 0.04;
};

class Stack final : public TaskBase {
 public:
  explicit Stack(const mjModel* m) : TaskBase(m), cube_b_(free_body(m, "cube_b")) {}
  void reset(World&, mjModel*, mjData* d, uint64_t seed) override {
    Rng r(seed);
    const double x = r.uniform(kXMin, kXMax), y = r.uniform(kYMin, kYMax);
    place(d, cube_a_, x, y, kHalf, r.uniform(-M_PI / 4, M_PI / 4));
    double bx, by;
    apart(r, x, y, 0.12, 0.30, bx, by);
    place(d, cube_b_, bx, by, kHalf, r.uniform(-M_PI / 4, M_PI / 4));
  }
  TaskState evaluate(const mjModel* m, const mjData* d) const override {
    TaskState s;
    s.objects.push_back(pose_of(d, cube_a_, "cube_a"));
    s.objects.push_back(pose_of(d, cube_b_, "cube_b"));
    Pose3 t = s.objects[1];
    t.name = "cube_b_top";
    t.p[2] += kHalf;
    s.targets.push_back(t);
    const Vec3 &a = s.objects[0].p, &b = s.objects[1].p;
    // cube_a centred on cube_b (1.5 cm), one cube height above it, cube_b
    // on the table, cube_a let go.
    s.success = std::hypot(a[0] - b[0], a[1] - b[1]) <= 0.015 && std::fabs(a[2] - b[2] - 2 * kHalf) <= 0.006 &&
                b[2] < kHalf + 0.005 && !held(m, d, cube_a_.body, finger_l_, finger_r_);
    return s;
  }
  double limit_s() const override { return 20.0; }

 private:
  Body cube_b_;
};

}  // namespace

std::unique_ptr<Task> Task::make(const std::string& name, const mjModel_* m) {
  if (name == "push_cube") return std::make_unique<PushCube>(m);
  if (name == "pick_place") return std::make_unique<PickPlace>(m);
  if (name == "stack") return std::make_unique<Stack>(m);
  throw ConfigError("task: unknown task '" + name + "' (known: push_cube, pick_place, stack)");
}

}  // namespace pp::sim_world
