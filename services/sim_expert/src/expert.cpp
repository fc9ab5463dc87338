#include "pp/sim_expert/expert.hpp"

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>

#include "pp/util/error.hpp"
#include "pp/util/rng.hpp"

namespace pp::sim_expert {

namespace {

constexpr double kHalf = 0.025;       // cube half size
constexpr double kGraspDz = 0.005;    // TCP above the cube's centre when grasping
constexpr double kHigh = 0.14;        // carrying height of the TCP
// Pushing height of the TCP: the fingertips (2.16 cm below it) 8 mm above
// the table, so they push the cube's lower half and never drag on the table.
constexpr double kPushZ = kHalf + 0.005;
constexpr double kOpen = 0.08, kClosed = 0.0;

double norm2(double x, double y) { return std::hypot(x, y); }


// A cube's yaw folded into [-pi/4, pi/4] (its faces repeat every 90 deg).
double fold_yaw(double yaw) {
  while (yaw > M_PI / 4) yaw -= M_PI / 2;
  while (yaw < -M_PI / 4) yaw += M_PI / 2;
  return yaw;
}

struct Goal {
  Vec3 p{};
  double yaw = 0, grip = kOpen;
  bool precise = false;
};

}  // namespace

struct Expert::Impl {
  ExpertOptions o;
  uint64_t episode = ~0ull;
  int phase = 0;
  int64_t phase_since = 0;
  const char* phase_name = "start";
  // the previous chunk, for continuity: nominal positions, yaw, grip from t0
  int64_t prev_t0 = 0;
  std::vector<Vec3> prev_path;
  std::vector<Vec3> prev_noise;
  double yaw_cmd = 0;
  Vec3 noise{};
  SplitMix64 rng{1};
  std::vector<Action> out;

  void enter(int p, int64_t now) {
    phase = p;
    phase_since = now;
  }
  double in_phase_s(int64_t now) const { return static_cast<double>(now - phase_since) * 1e-9; }

  // Where to be now along the previous chunk (or the measured TCP).
  Vec3 start(const Observation& ob, Vec3& n0) const {
    if (prev_path.empty()) {
      n0 = noise;
      return ob.tcp;
    }
    const double k = static_cast<double>(ob.stamp_ns - prev_t0) / static_cast<double>(o.dt_ns);
    const size_t i = static_cast<size_t>(std::clamp(k, 0.0, static_cast<double>(prev_path.size() - 1)));
    n0 = prev_noise[i];
    return prev_path[i];
  }

  Goal push(const Observation& ob) {
    const Vec3& c = ob.objects.at(0).first;
    const Vec3& t = ob.targets.at(0);
    double ux = t[0] - c[0], uy = t[1] - c[1];
    const double d = norm2(ux, uy);
    ux /= std::max(d, 1e-9), uy /= std::max(d, 1e-9);
    const double back = kHalf + 0.02;  // the closed fingers' centre behind the cube's centre
    Goal g;
    g.grip = kClosed;
    g.yaw = fold_yaw(std::atan2(uy, ux));
    const int64_t now = ob.stamp_ns;
    switch (phase) {
      case 0:  // above the point behind the cube
        phase_name = "push: above";
        g.p = {c[0] - ux * (back + 0.02), c[1] - uy * (back + 0.02), 0.10};
        if (norm2(ob.tcp[0] - g.p[0], ob.tcp[1] - g.p[1]) < 0.01 && std::fabs(ob.tcp[2] - g.p[2]) < 0.02) enter(1, now);
        break;
      case 1:  // down behind it
        phase_name = "push: descend";
        g.p = {c[0] - ux * (back + 0.02), c[1] - uy * (back + 0.02), kPushZ};
        g.precise = true;
        if (ob.tcp[2] < kPushZ + 0.006) enter(2, now);
        break;
      case 2: {  // push along the line to the target, leading the cube
        phase_name = "push: push";
        const double wx = c[0] - ob.tcp[0], wy = c[1] - ob.tcp[1];
        const double along = wx * ux + wy * uy, lat = std::fabs(-wx * uy + wy * ux);
        if (d < 0.006) {
          enter(3, now);
        } else if (lat > 0.02 || along < back - 0.025 || along > back + 0.05) {
          enter(3, now);  // lost the cube: lift and approach again
        }
        const double lead = std::min(d, 0.03);
        g.p = {c[0] - ux * (back - lead), c[1] - uy * (back - lead), kPushZ};
        g.precise = true;
        break;
      }
      default:  // lift clear, then approach again
        phase_name = "push: lift";
        g.p = {ob.tcp[0] - ux * 0.01, ob.tcp[1] - uy * 0.01, 0.10};
        if (ob.tcp[2] > 0.085) enter(0, now);
        break;
    }
    return g;
  }

  Goal pick_and_place(const Observation& ob, bool stack) {
    const Vec3& c = ob.objects.at(0).first;
    const double cube_yaw = fold_yaw(ob.objects.at(0).second);
    const Vec3& t = ob.targets.at(0);  // platform top / cube_b top
    const double place_yaw = stack ? fold_yaw(ob.objects.at(1).second) : yaw_cmd;
    // Where the TCP must go so that the cube (held off-centre after a
    // slipping grasp) lands on the target: correct by the cube's measured
    // offset in the hand while it is held.
    double off_x = 0, off_y = 0;
    if (phase == 4 || phase == 5) {
      off_x = std::clamp(c[0] - ob.tcp[0], -0.02, 0.02);
      off_y = std::clamp(c[1] - ob.tcp[1], -0.02, 0.02);
    }
    const Vec3 place{t[0] - off_x, t[1] - off_y, t[2] + kHalf + kGraspDz + 0.004};
    const int64_t now = ob.stamp_ns;
    const double dist_cube = std::sqrt((c[0] - ob.tcp[0]) * (c[0] - ob.tcp[0]) + (c[1] - ob.tcp[1]) * (c[1] - ob.tcp[1]) +
                                       (c[2] - ob.tcp[2]) * (c[2] - ob.tcp[2]));
    Goal g;
    switch (phase) {
      case 0:  // open, above the cube, turned to it
        phase_name = "pick: above";
        g = {{c[0], c[1], c[2] + 0.12}, cube_yaw, kOpen, false};
        if (norm2(ob.tcp[0] - c[0], ob.tcp[1] - c[1]) < 0.008 && std::fabs(ob.tcp[2] - g.p[2]) < 0.03 &&
            ob.gripper_width_m > 0.07)
          enter(1, now);
        break;
      case 1:
        phase_name = "pick: descend";
        g = {{c[0], c[1], c[2] + kGraspDz}, cube_yaw, kOpen, true};
        if (ob.tcp[2] < c[2] + kGraspDz + 0.006 && norm2(ob.tcp[0] - c[0], ob.tcp[1] - c[1]) < 0.01) enter(2, now);
        if (norm2(ob.tcp[0] - c[0], ob.tcp[1] - c[1]) > 0.03) enter(0, now);  // the cube moved
        break;
      case 2:
        phase_name = "pick: close";
        g = {{c[0], c[1], c[2] + kGraspDz}, yaw_cmd, kClosed, true};
        if (in_phase_s(now) > 0.5) {
          if (ob.gripper_width_m < 0.01) enter(7, now);  // missed: open and retry
          else if (ob.gripper_width_m < 2 * kHalf + 0.004) enter(3, now);
        }
        break;
      case 3:
        phase_name = "pick: lift";
        g = {{ob.tcp[0], ob.tcp[1], kHigh}, yaw_cmd, kClosed, false};
        if (ob.gripper_width_m < 0.01 || dist_cube > 0.04) enter(7, now);  // dropped
        else if (ob.tcp[2] > kHigh - 0.02) enter(4, now);
        break;
      case 4:
        phase_name = "place: carry";
        g = {{place[0], place[1], kHigh}, place_yaw, kClosed, false};
        if (ob.gripper_width_m < 0.01 || dist_cube > 0.04) enter(7, now);
        else if (norm2(ob.tcp[0] - place[0], ob.tcp[1] - place[1]) < 0.006) enter(5, now);
        break;
      case 5:
        phase_name = "place: lower";
        g = {place, place_yaw, kClosed, true};
        if (ob.gripper_width_m < 0.01 || dist_cube > 0.04) enter(7, now);
        else if (ob.tcp[2] < place[2] + 0.004 || (in_phase_s(now) > 3.0 && ob.tcp[2] < place[2] + 0.015)) enter(6, now);
        break;
      case 6:
        phase_name = "place: release";
        g = {{ob.tcp[0], ob.tcp[1], place[2]}, yaw_cmd, kOpen, true};
        if (in_phase_s(now) > 0.5 && ob.gripper_width_m > 2 * kHalf + 0.01) enter(8, now);
        break;
      case 7:  // open and rise, then start over
        phase_name = "retry: open and rise";
        g = {{ob.tcp[0], ob.tcp[1], std::max(ob.tcp[2], c[2] + 0.10)}, yaw_cmd, kOpen, false};
        if (ob.gripper_width_m > 0.07 && ob.tcp[2] > c[2] + 0.08) enter(0, now);
        break;
      default:  // retreat upwards; the world ends the episode on success
        phase_name = "place: retreat";
        g = {{ob.tcp[0], ob.tcp[1], place[2] + 0.08}, yaw_cmd, kOpen, false};
        if (in_phase_s(now) > 2.0) enter(0, now);  // not a success after all: again
        break;
    }
    return g;
  }
};

Expert::Expert(const ExpertOptions& o) : impl_(std::make_unique<Impl>()) { impl_->o = o; }
Expert::~Expert() = default;
const char* Expert::phase() const noexcept { return impl_->phase_name; }

const std::vector<Action>& Expert::plan(const Observation& ob) {
  Impl& m = *impl_;
  if (ob.episode_id != m.episode) {
    m.episode = ob.episode_id;
    m.phase = 0;
    m.phase_since = ob.stamp_ns;
    m.prev_path.clear();
    m.prev_noise.clear();
    m.noise = {};
    m.rng = SplitMix64(m.o.noise_seed * 0x2545F4914F6CDD1Dull ^ (ob.seed + 1) * 0x9E3779B97F4A7C15ull);
    m.yaw_cmd = 0;
  }
  Goal g;
  if (ob.task == "push_cube") {
    g = m.push(ob);
  } else if (ob.task == "pick_place") {
    g = m.pick_and_place(ob, false);
  } else if (ob.task == "stack") {
    g = m.pick_and_place(ob, true);
  } else {
    throw Error("scripted expert: unknown task '" + ob.task + "' (known: push_cube, pick_place, stack)");
  }
  Vec3 n;
  Vec3 p = m.start(ob, n);
  const double dt = static_cast<double>(m.o.dt_ns) * 1e-9;
  const double step = (g.precise ? 0.4 : 1.0) * m.o.speed_m_s * dt;
  const double a = std::exp(-dt / m.o.noise_tau_s), sig = m.o.noise_m * std::sqrt(1 - a * a);
  const double scale = g.precise ? 0.3 : 1.0;
  // Yaw turns at up to 1 rad/s towards the goal's.
  const double dyaw = std::clamp(g.yaw - m.yaw_cmd, -1.0 * dt, 1.0 * dt);
  m.out.resize(static_cast<size_t>(m.o.horizon));
  m.prev_path.resize(m.out.size());
  m.prev_noise.resize(m.out.size());
  double yaw = m.yaw_cmd;
  for (size_t k = 0; k < m.out.size(); ++k) {
    if (k > 0) {
      const double dx = g.p[0] - p[0], dy = g.p[1] - p[1], dz = g.p[2] - p[2];
      const double d = std::sqrt(dx * dx + dy * dy + dz * dz);
      const double f = d > step ? step / d : 1.0;
      p = {p[0] + dx * f, p[1] + dy * f, p[2] + dz * f};
      for (size_t i = 0; i < 3; ++i) n[i] = n[i] * a + sig * m.rng.normal();
      yaw = std::clamp(yaw + dyaw, std::min(m.yaw_cmd, g.yaw), std::max(m.yaw_cmd, g.yaw));
    }
    m.prev_path[k] = p;
    m.prev_noise[k] = n;
    // Hand pointing down (rotation pi about x), turned by yaw about z.
    const Eigen::Matrix3d R = (Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitZ()) *
                               Eigen::AngleAxisd(M_PI, Eigen::Vector3d::UnitX())).toRotationMatrix();
    const Eigen::AngleAxisd aa(R);
    const Eigen::Vector3d r = aa.axis() * aa.angle();
    Action& act = m.out[k];
    for (size_t i = 0; i < 3; ++i) act[i] = static_cast<float>(p[i] + scale * n[i]);
    for (size_t i = 0; i < 3; ++i) act[3 + i] = static_cast<float>(r[static_cast<Eigen::Index>(i)]);
    act[6] = static_cast<float>(g.grip);
  }
  m.yaw_cmd += dyaw;
  m.prev_t0 = ob.stamp_ns;
  m.noise = m.prev_noise[std::min<size_t>(1, m.prev_noise.size() - 1)];
  return m.out;
}

}  // namespace pp::sim_expert
