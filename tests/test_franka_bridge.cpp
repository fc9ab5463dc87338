// The franka-bridge: kinematics, chunk scheduling on the simulated clock,
// watchdog timing, the safety envelope under thousands of random and
// adversarial chunks, rejection of bad chunks, allocation-free cycles, and
// the service as a real process driving SimFranka from published chunks.

#include <gtest/gtest.h>
#include <signal.h>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <map>
#include <random>
#include <sstream>

#include "alloc_counter.hpp"
#include "pp/dds/waitset.hpp"
#include "pp/franka_bridge/chunk_gate.hpp"
#include "pp/franka_bridge/controller.hpp"
#include "pp/franka_bridge/estop_latch.hpp"
#include "pp/franka_bridge/kinematics.hpp"
#include "pp/franka_bridge/sim_franka.hpp"
#include "pp/msgs/sample.hpp"
#include "pp/msgs/types.hpp"
#include "pp/util/process.hpp"
#include "support.hpp"

using namespace pp::franka_bridge;

namespace {

constexpr int64_t kMs = 1'000'000;
constexpr int64_t kT0 = 1'000'000'000'000'000;  // a fixed simulated wall clock

SimOptions stepped() {
  SimOptions o;
  o.realtime = false;
  o.start_ns = kT0;
  return o;
}

// Runs n cycles of controller + sim; returns the last command.
JointCommand cycles(Controller& c, SimFranka& sim, int n, const std::function<void(const JointCommand&)>& each = {}) {
  JointCommand cmd;
  for (int i = 0; i < n; ++i) {
    c.on_cycle(sim.read(), sim.now_ns(), cmd);
    sim.step(cmd);
    if (each) each(cmd);
  }
  return cmd;
}

Plan constant_plan(const Joints& q, int64_t t0, int64_t dt, int steps, int64_t received, uint64_t seq, uint32_t epoch = 1) {
  Plan p;
  p.seq = seq;
  p.epoch = epoch;
  p.t0_ns = t0;
  p.dt_ns = dt;
  p.received_ns = received;
  p.steps = steps;
  for (int k = 0; k < steps; ++k) {
    p.q[static_cast<size_t>(k)] = q;
    p.gripper[static_cast<size_t>(k)] = 0.04;
  }
  return p;
}

// 4 s moving joint 1 away from q0 (0.02 rad per 100 ms step).
void submit_long_motion(Controller& c, const Joints& q0) {
  Plan p = constant_plan(q0, kT0, 100 * kMs, 40, kT0, 1);
  for (int k = 0; k < 40; ++k) p.q[static_cast<size_t>(k)][0] = q0[0] + 0.02 * k;
  c.submit(p);
}

Joints offset(const Joints& q, double d) {
  Joints o = q;
  for (auto& v : o) v += d;
  return o;
}

TEST(Kinematics, ForwardKinematicsJacobianAndIkAgree) {
  const Joints ready = SimOptions{}.q0;
  const auto p = position(forward_kinematics(ready));
  // Franka's "ready" pose puts the Franka Hand's TCP about 0.31 m ahead, 0.49 m up.
  EXPECT_NEAR(p[0], 0.307, 0.01);
  EXPECT_NEAR(p[1], 0.0, 1e-6);
  EXPECT_NEAR(p[2], 0.487, 0.01);
  // Jacobian = finite differences of the forward kinematics.
  const auto J = jacobian(ready);
  for (int j = 0; j < kJoints; ++j) {
    Joints a = ready, b = ready;
    a[static_cast<size_t>(j)] -= 1e-6;
    b[static_cast<size_t>(j)] += 1e-6;
    const auto pa = position(forward_kinematics(a)), pb = position(forward_kinematics(b));
    for (int r = 0; r < 3; ++r) {
      EXPECT_NEAR(J[static_cast<size_t>(r * kJoints + j)], (pb[static_cast<size_t>(r)] - pa[static_cast<size_t>(r)]) / 2e-6, 1e-5);
    }
  }
  // IK reaches poses of random configurations near the ready pose, inside the limits.
  std::mt19937 rng(4);
  std::uniform_real_distribution<double> u(-0.4, 0.4);
  const auto L = panda_limits();
  for (int i = 0; i < 50; ++i) {
    Joints q = ready;
    for (auto& v : q) v += u(rng);
    for (size_t j = 0; j < kJoints; ++j) q[j] = std::clamp(q[j], L.q_min[j] + 0.1, L.q_max[j] - 0.1);
    const Pose goal = forward_kinematics(q);
    const IkResult r = inverse_kinematics(goal, ready, L);
    EXPECT_TRUE(r.converged) << i << " err " << r.position_error_m << " m " << r.rotation_error_rad << " rad";
    for (size_t j = 0; j < kJoints; ++j) {
      EXPECT_GE(r.q[j], L.q_min[j]);
      EXPECT_LE(r.q[j], L.q_max[j]);
    }
  }
}

TEST(Scheduling, PastStepsAreDroppedAndANewChunkSplicesAtItsFirstFutureStep) {
  SimFranka sim(stepped());
  ControllerConfig cc;
  cc.margin_ns = 10 * kMs;
  Controller c(cc, sim.read());
  const Joints q0 = sim.read().q;
  // Steps every 20 ms from 50 ms ago: steps 0-2 are due before now + margin.
  Plan p;
  p.seq = 1;
  p.epoch = 1;
  p.t0_ns = kT0 - 50 * kMs;
  p.dt_ns = 20 * kMs;
  p.received_ns = kT0;
  p.steps = 10;
  for (int k = 0; k < 10; ++k) {
    p.q[static_cast<size_t>(k)] = offset(q0, 0.01 * k);
    p.gripper[static_cast<size_t>(k)] = 0.04;
  }
  ASSERT_TRUE(c.submit(p));
  Joints q;
  // Before the first kept step (k = 3, at now + 10 ms): on the way there from the splice point.
  ASSERT_TRUE(c.reference(kT0, q));
  EXPECT_NEAR(q[0], q0[0], 1e-9);
  ASSERT_TRUE(c.reference(kT0 + 5 * kMs, q));
  EXPECT_NEAR(q[0], q0[0] + 0.5 * 0.03, 1e-9);
  ASSERT_TRUE(c.reference(kT0 + 10 * kMs, q));
  EXPECT_NEAR(q[0], q0[0] + 0.03, 1e-9);
  // Then linear between steps, absolute times.
  ASSERT_TRUE(c.reference(kT0 + 20 * kMs, q));
  EXPECT_NEAR(q[0], q0[0] + 0.035, 1e-9);
  ASSERT_TRUE(c.reference(kT0 + 130 * kMs, q));  // the last step
  EXPECT_NEAR(q[0], q0[0] + 0.09, 1e-9);
  EXPECT_FALSE(c.reference(kT0 + 131 * kMs, q));  // past the end
}

TEST(Scheduling, RecedingHorizonSwitchesAfterKStepsEnsemblesWeightChunks) {
  const Joints A{0.1, -0.7, 0.1, -2.3, 0.1, 1.6, 0.8}, B = offset(A, 0.2);
  {
    SimFranka sim(stepped());
    ControllerConfig cc;
    cc.mode = ExecMode::kRecedingHorizon;
    cc.receding_steps = 3;
    cc.margin_ns = 0;
    Controller c(cc, sim.read());
    c.submit(constant_plan(A, kT0, 10 * kMs, 10, kT0, 1));
    Joints q;
    ASSERT_TRUE(c.reference(kT0 + 1 * kMs, q));
    c.submit(constant_plan(B, kT0 + 20 * kMs, 10 * kMs, 10, kT0 + 20 * kMs, 2));
    ASSERT_TRUE(c.reference(kT0 + 25 * kMs, q));  // 2.5 steps executed: still A
    EXPECT_NEAR(q[0], A[0], 1e-12);
    ASSERT_TRUE(c.reference(kT0 + 30 * kMs, q));  // 3 steps: switch to B (its steps start at +20 ms)
    EXPECT_NEAR(q[0], B[0], 1e-12);
  }
  for (auto mode : {ExecMode::kTemporalEnsemble, ExecMode::kAverage}) {
    SimFranka sim(stepped());
    ControllerConfig cc;
    cc.mode = mode;
    cc.ensemble_decay = 0.5;
    cc.margin_ns = 0;
    Controller c(cc, sim.read());
    c.submit(constant_plan(A, kT0, 10 * kMs, 10, kT0, 1));
    c.submit(constant_plan(B, kT0 + 20 * kMs, 10 * kMs, 10, kT0 + 20 * kMs, 2));
    Joints q;
    ASSERT_TRUE(c.reference(kT0 + 10 * kMs, q));  // only A covers it
    EXPECT_NEAR(q[0], A[0], 1e-12);
    ASSERT_TRUE(c.reference(kT0 + 40 * kMs, q));  // both: ACT weights 1 (oldest), exp(-0.5)
    const double w = mode == ExecMode::kTemporalEnsemble ? std::exp(-0.5) : 1.0;
    EXPECT_NEAR(q[0], (A[0] + w * B[0]) / (1 + w), 1e-12);
    ASSERT_TRUE(c.reference(kT0 + 100 * kMs, q));  // A ended at +90 ms: only B
    EXPECT_NEAR(q[0], B[0], 1e-12);
  }
}

TEST(Watchdog, HoldStartsWithinOneCycleOfTheTrajectoryEndAndBrakesSmoothly) {
  SimFranka sim(stepped());
  ControllerConfig cc;
  Controller c(cc, sim.read());
  const Joints q0 = sim.read().q;
  // A chunk moving joint 1 by 0.2 rad over 0.5 s, ending at t_end.
  Plan p = constant_plan(q0, kT0, 50 * kMs, 11, kT0, 1);
  for (int k = 0; k < 11; ++k) p.q[static_cast<size_t>(k)][0] = q0[0] + 0.02 * k;
  const int64_t t_end = p.t0_ns + 10 * p.dt_ns;
  c.submit(p);
  int64_t first_not_trajectory = -1;
  JointCommand cmd;
  for (int i = 0; i < 1500; ++i) {
    const int64_t now = sim.now_ns();
    c.on_cycle(sim.read(), now, cmd);
    sim.step(cmd);
    if (first_not_trajectory < 0 && c.mode() != BridgeMode::kTrajectory) first_not_trajectory = now;
  }
  // The command computed at `now` executes at now + period: the first one past t_end is the hold's.
  ASSERT_GE(first_not_trajectory, 0);
  EXPECT_GT(first_not_trajectory + cc.period_ns, t_end);
  EXPECT_LE(first_not_trajectory + cc.period_ns, t_end + cc.period_ns);
  EXPECT_EQ(c.mode(), BridgeMode::kHold);
  EXPECT_EQ(sim.violations(), 0u);
  EXPECT_EQ(c.counters().safety_violations.load(), 0u);
  EXPECT_EQ(c.counters().trajectory_ends.load(), 1u);
  // Held, still, near the end of the chunk.
  const Joints before = sim.read().q;
  cycles(c, sim, 100);
  for (size_t j = 0; j < kJoints; ++j) EXPECT_NEAR(sim.read().q[j], before[j], 1e-9);
  EXPECT_NEAR(sim.read().q[0], q0[0] + 0.2, 0.02);
}

pp_msg_ActionChunk chunk(std::vector<float>& payload, pp_msg_ActionSpace space, uint32_t horizon, uint32_t dim,
                         int64_t t0, int64_t dt, uint64_t seq, uint32_t epoch = 1, const char* policy = "p") {
  return pp::msgs::make_chunk({"policy_trunk", "cell0", policy, seq, epoch, t0, dt, horizon, dim, space}, payload.data(),
                              payload.size());
}

// The limits of docs/SAFETY.md, checked on every command by finite
// differences over the commands sent (as the robot and the last check see
// them): joints, the TCP against the workspace box, TCP speed and
// acceleration. Records the worst values.
struct CommandChecker {
  RobotLimits L = panda_limits();
  Workspace W;
  Joints q_prev{};
  Vec3 p_prev{}, v_prev{};
  int n = 0;
  double worst_out = 0, worst_speed = 0, worst_accel = 0;
  uint64_t joint_violations = 0;
  void start(const Joints& q) {
    q_prev = q;
    p_prev = position(forward_kinematics(q));
    v_prev = {0, 0, 0};
    n = 1;
  }
  void add(const JointCommand& c) {
    for (size_t j = 0; j < kJoints; ++j) {
      if (!std::isfinite(c.q[j]) || c.q[j] < L.q_min[j] || c.q[j] > L.q_max[j]) ++joint_violations;
    }
    const Vec3 p = position(forward_kinematics(c.q));
    for (size_t k = 0; k < 3; ++k) worst_out = std::max({worst_out, W.min[k] - p[k], p[k] - W.max[k]});
    Vec3 v;
    for (size_t k = 0; k < 3; ++k) v[k] = (p[k] - p_prev[k]) / 1e-3;
    worst_speed = std::max(worst_speed, std::sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]));
    double a2 = 0;
    for (size_t k = 0; k < 3; ++k) a2 += std::pow((v[k] - v_prev[k]) / 1e-3, 2);
    if (n >= 2) worst_accel = std::max(worst_accel, std::sqrt(a2));
    p_prev = p;
    v_prev = v;
    ++n;
  }
};

// Thousands of random chunks, a third of them adversarial, through the gate,
// the controller and SimFranka (which checks every command against the
// datasheet limits itself), with holds and emergency stops at random
// moments: no command may violate a joint limit, take the TCP out of the
// workspace box, or exceed the TCP speed or acceleration limit (13 m/s^2),
// and the last check never has to step in.
void random_and_adversarial_chunks(uint32_t seed) {
  SimFranka sim(stepped());
  ControllerConfig cc;
  cc.margin_ns = 5 * kMs;
  Controller ctl(cc, sim.read());
  GateConfig gc;
  gc.max_age_ns = 10'000 * kMs;
  gc.margin_ns = cc.margin_ns;
  ChunkGate gate(gc);
  const auto L = panda_limits();
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  uint64_t seq = 0, accepted = 0, rejected = 0;
  Plan plan;
  std::string why;
  JointCommand cmd;
  uint64_t commands = 0;
  CommandChecker check;
  check.W = cc.workspace;
  check.start(sim.read().q);
  for (int n = 0; n < 2500; ++n) {
    if (rng() % 40 == 0) ctl.request_hold(kHoldOperator);
    if (rng() % 60 == 0) {
      ctl.set_estop(true);
      ctl.set_estop(false);
    }
    const int kind = static_cast<int>(rng() % 4);
    const auto space = static_cast<pp_msg_ActionSpace>(kind);
    const bool ee = kind <= 1;
    const uint32_t dim = ee ? 7 : 8, horizon = 1 + rng() % 16;
    const int64_t dt = (rng() % 3 == 0) ? 1 * kMs : (10 + static_cast<int64_t>(rng() % 190)) * kMs;
    const Snapshot snap = ctl.snapshot();
    const Pose tcp = forward_kinematics(snap.q_cmd);
    std::vector<float> a(horizon * dim);
    const int adversarial = static_cast<int>(rng() % 9);
    for (uint32_t k = 0; k < horizon; ++k) {
      float* s = a.data() + k * dim;
      const double sign = (k % 2 == 0) ? 1.0 : -1.0;  // flip-flopping targets
      switch (space) {
        case pp_msg_ACTION_SPACE_EE_DELTA_POSE:
          for (int i = 0; i < 3; ++i) s[i] = static_cast<float>(0.025 * u(rng) * (adversarial == 1 ? sign : 1.0));
          for (int i = 3; i < 6; ++i) s[i] = static_cast<float>(0.15 * u(rng));
          break;
        case pp_msg_ACTION_SPACE_EE_ABSOLUTE_POSE: {
          const Vec3 rv = rotation_vector(tcp);
          for (int i = 0; i < 3; ++i) s[i] = static_cast<float>(tcp[12 + static_cast<size_t>(i)] + 0.3 * u(rng));  // may leave the box
          for (int i = 0; i < 3; ++i) s[3 + i] = static_cast<float>(rv[static_cast<size_t>(i)] + 0.2 * u(rng));
          break;
        }
        case pp_msg_ACTION_SPACE_JOINT_POSITION:
          for (size_t j = 0; j < kJoints; ++j) {
            // big jumps around the current configuration, or far-apart extremes
            s[j] = static_cast<float>(adversarial == 2 ? (sign > 0 ? L.q_max[j] : L.q_min[j])
                                                       : snap.q_cmd[j] + 0.3 * u(rng) * sign);
          }
          break;
        default:
          for (size_t j = 0; j < kJoints; ++j) s[j] = static_cast<float>(L.dq_max[j] * (adversarial == 3 ? sign : u(rng)));
      }
      s[dim - 1] = static_cast<float>(0.04 + 0.06 * u(rng));
    }
    // Adversarial payloads the gate must refuse.
    uint64_t use_seq = ++seq;
    int64_t t0 = sim.now_ns() - (dt >= 10 * kMs ? static_cast<int64_t>(rng() % 30) * kMs : 0);
    if (adversarial == 4) a[rng() % a.size()] = std::nanf("");
    if (adversarial == 5) a[rng() % a.size()] = 1e6f;
    if (adversarial == 6) use_seq = seq > 3 ? seq - 2 : seq;  // out of order
    if (adversarial == 7) t0 -= 20'000 * kMs;                  // stale
    pp_msg_ActionChunk c = chunk(a, space, horizon, dim, t0, dt, use_seq);
    if (adversarial == 8) c.action_dim = dim + 1;  // wrong shape
    if (gate.admit(c, snap, sim.now_ns(), plan, why) == Rejection::kNone) {
      ++accepted;
      ctl.submit(plan);
    } else {
      ++rejected;
    }
    const int run = 5 + static_cast<int>(rng() % 120);
    cycles(ctl, sim, run, [&](const JointCommand& cm) {
      ++commands;
      check.add(cm);
    });
    ASSERT_EQ(sim.violations(), 0u) << "seed " << seed << " chunk " << n << ": the robot refused a command (flags "
                                     << sim.last_violation() << ")";
    ASSERT_EQ(check.joint_violations, 0u) << "seed " << seed << " chunk " << n;
    if (sim.read().error_flags != 0) break;
  }
  EXPECT_EQ(sim.violations(), 0u);
  EXPECT_EQ(ctl.counters().safety_violations.load(), 0u);
  EXPECT_EQ(ctl.counters().workspace_stops.load(), 0u) << "the generator left the box; the last check had to stop it";
  EXPECT_EQ(ctl.counters().tcp_limit_stops.load(), 0u);
  EXPECT_LE(check.worst_out, cc.workspace_tolerance_m) << "seed " << seed;
  EXPECT_LE(check.worst_speed, L.ee_v_max) << "seed " << seed;
  EXPECT_LE(check.worst_accel, L.ee_a_max) << "seed " << seed;
  EXPECT_GT(accepted, 400u);
  EXPECT_GT(rejected, 1000u);
  EXPECT_GT(commands, 100'000u);
  std::printf("seed %u: chunks accepted %llu, rejected %llu, commands %llu; worst: %.4f m outside the box, "
              "TCP %.3f m/s, %.2f m/s^2\n",
              seed, static_cast<unsigned long long>(accepted), static_cast<unsigned long long>(rejected),
              static_cast<unsigned long long>(commands), check.worst_out, check.worst_speed, check.worst_accel);
}

TEST(SafetyEnvelope, RandomAndAdversarialChunksNeverViolateJointOrCartesianLimits) {
  for (uint32_t seed : {2024u, 7u, 46u}) random_and_adversarial_chunks(seed);
}

// A configuration with the TCP at `p`, the ready pose's orientation.
Joints tcp_at(const Vec3& p, const Joints& seed) {
  const Pose ready = forward_kinematics(SimOptions{}.q0);
  const IkResult r = inverse_kinematics(pose_from(p, rotation_vector(ready)), seed, panda_limits());
  EXPECT_TRUE(r.converged) << p[0] << " " << p[1] << " " << p[2];
  return r.q;
}

double outside(const Workspace& W, const Vec3& p) {
  double o = 0;
  for (size_t k = 0; k < 3; ++k) o = std::max({o, W.min[k] - p[k], p[k] - W.max[k]});
  return o;
}

// Two joint targets, both with the TCP inside the box, whose straight
// joint-space path leaves it (the gate checks targets only): the generator
// keeps the TCP inside along the whole path and still gets there.
TEST(Workspace, JointPathBetweenInBoxTargetsStaysInTheBox) {
  const ControllerConfig cc;
  // Of random in-box configurations near the floor, the pair whose
  // joint-space midpoint is furthest out of the box (deterministic).
  const auto L = panda_limits();
  std::mt19937 rng(5);
  std::vector<Joints> low;
  while (low.size() < 300) {
    Joints q;
    for (size_t j = 0; j < kJoints; ++j) {
      q[j] = std::uniform_real_distribution<double>(L.q_min[j] + 0.1, L.q_max[j] - 0.1)(rng);
    }
    const Vec3 t = position(forward_kinematics(q));
    if (outside(cc.workspace, t) <= 0 && t[2] < cc.workspace.min[2] + 0.08) low.push_back(q);
  }
  // (closest to 16.5 cm, the excursion of the defect's stepped run).
  Joints A{}, B{};
  double worst_mid = -1;
  for (size_t i = 0; i < low.size(); ++i) {
    for (size_t k = i + 1; k < low.size(); ++k) {
      Joints mid;
      for (size_t j = 0; j < kJoints; ++j) mid[j] = 0.5 * (low[i][j] + low[k][j]);
      const double o = outside(cc.workspace, position(forward_kinematics(mid)));
      if (std::fabs(o - 0.165) < std::fabs(worst_mid - 0.165)) worst_mid = o, A = low[i], B = low[k];
    }
  }
  ASSERT_GT(worst_mid, 0.10) << "no target pair whose joint path leaves the box by 10 cm";
  SimOptions so = stepped();
  so.q0 = A;
  SimFranka sim(so);
  Controller c(cc, sim.read());
  // A then B 300 ms later, as one chunk held at B for 6 s (near the faces
  // the TCP slows down: it takes its time).
  Plan p = constant_plan(B, sim.now_ns(), 100 * kMs, 64, sim.now_ns(), 1);
  p.q[0] = A;
  ASSERT_TRUE(c.submit(p));
  CommandChecker check;
  check.W = cc.workspace;
  check.start(A);
  cycles(c, sim, 6500, [&](const JointCommand& cm) { check.add(cm); });
  std::printf("joint-space midpoint %.3f m outside; commanded TCP at most %.4f m outside, %.2f m/s^2\n", worst_mid,
              check.worst_out, check.worst_accel);
  EXPECT_LE(check.worst_out, 0.001);
  EXPECT_LE(check.worst_accel, panda_limits().ee_a_max);
  EXPECT_EQ(c.counters().workspace_stops.load(), 0u);
  EXPECT_EQ(c.counters().safety_violations.load(), 0u);
  EXPECT_EQ(sim.violations(), 0u);
  // Where it ended (a joint-space target whose straight path leaves the box
  // may not be reached: the box comes first, and sliding along the faces
  // can stall far from B; a policy's consecutive joint targets are close).
  const Vec3 end = position(forward_kinematics(sim.read().q)), goal = position(forward_kinematics(B)),
             start = position(forward_kinematics(A));
  auto dist = [](const Vec3& a, const Vec3& b) {
    return std::sqrt((a[0] - b[0]) * (a[0] - b[0]) + (a[1] - b[1]) * (a[1] - b[1]) + (a[2] - b[2]) * (a[2] - b[2]));
  };
  std::printf("TCP %.3f m from B at the end (started %.3f m away)\n", dist(end, goal), dist(start, goal));
}

// The arm outside the box (3.7 cm below its floor): a valid chunk whose path
// leads back in is executed, and on the way the TCP never gets further out.
TEST(Workspace, ValidChunkFromOutsideTheBoxLeadsBackIn) {
  const ControllerConfig cc;
  const Joints ready = SimOptions{}.q0;
  SimOptions so = stepped();
  so.q0 = tcp_at({0.45, 0.0, cc.workspace.min[2] - 0.037}, ready);
  SimFranka sim(so);
  Controller c(cc, sim.read());
  const Joints in = tcp_at({0.50, 0.05, 0.15}, so.q0);
  Plan p = constant_plan(in, sim.now_ns() + 100 * kMs, 100 * kMs, 40, sim.now_ns(), 1);
  ASSERT_TRUE(c.submit(p));
  double out = outside(cc.workspace, position(forward_kinematics(so.q0))), worst_increase = 0;
  bool executed = false;
  cycles(c, sim, 4500, [&](const JointCommand& cm) {
    const double o = outside(cc.workspace, position(forward_kinematics(cm.q)));
    worst_increase = std::max(worst_increase, o - out);
    out = o;
    executed = executed || c.mode() == BridgeMode::kTrajectory;
  });
  EXPECT_TRUE(executed);
  EXPECT_LE(worst_increase, 5e-6);
  EXPECT_EQ(c.counters().workspace_stops.load(), 0u);
  EXPECT_EQ(c.counters().safety_violations.load(), 0u);
  EXPECT_EQ(sim.violations(), 0u);
  const Vec3 end = position(forward_kinematics(sim.read().q)), goal = position(forward_kinematics(in));
  for (size_t k = 0; k < 3; ++k) EXPECT_NEAR(end[k], goal[k], 0.005) << k;
}

// Sliding fast along the floor, then a hold request or an emergency stop:
// the arm stops on its path, not outside the box.
TEST(Workspace, StopWhileSlidingAlongAFaceStaysInside) {
  const ControllerConfig cc;
  const Joints ready = SimOptions{}.q0;
  for (int how = 0; how < 2; ++how) {
    for (int at : {150, 250, 350}) {
      SimOptions so = stepped();
      so.q0 = tcp_at({0.45, -0.30, cc.workspace.min[2] + 0.002}, ready);
      SimFranka sim(so);
      Controller c(cc, sim.read());
      // Along the floor to the other side in 0.5 s.
      Plan p = constant_plan(so.q0, sim.now_ns(), 50 * kMs, 11, sim.now_ns(), 1);
      Joints seed = so.q0;
      for (int k = 1; k < 11; ++k) {
        seed = tcp_at({0.45, -0.30 + 0.06 * k, cc.workspace.min[2] + 0.002}, seed);
        p.q[static_cast<size_t>(k)] = seed;
      }
      ASSERT_TRUE(c.submit(p));
      CommandChecker check;
      check.W = cc.workspace;
      check.start(so.q0);
      cycles(c, sim, at, [&](const JointCommand& cm) { check.add(cm); });
      ASSERT_EQ(c.mode(), BridgeMode::kTrajectory);
      if (how == 0) c.request_hold(kHoldOperator);
      if (how == 1) c.set_estop(true);
      cycles(c, sim, 1000, [&](const JointCommand& cm) { check.add(cm); });
      EXPECT_NE(c.mode(), BridgeMode::kTrajectory);
      EXPECT_LE(check.worst_out, 0.001) << (how == 0 ? "hold" : "emergency stop") << " at " << at << " ms";
      EXPECT_LE(check.worst_accel, panda_limits().ee_a_max);
      EXPECT_GT(check.worst_speed, 0.1) << "it was not moving";
      EXPECT_EQ(c.counters().workspace_stops.load(), 0u);
      EXPECT_EQ(c.counters().safety_violations.load(), 0u);
      EXPECT_EQ(sim.violations(), 0u);
    }
  }
}

TEST(ChunkGate, BadChunksAreRejectedAndCountedWhileTheRobotHolds) {
  SimFranka sim(stepped());
  ControllerConfig cc;
  Controller ctl(cc, sim.read());
  GateConfig gc;
  gc.expected_policy_id = "p";
  ChunkGate gate(gc);
  const Joints q0 = sim.read().q;
  Plan plan;
  std::string why;
  const int64_t now = sim.now_ns();
  auto joint_payload = [&](uint32_t h) {
    std::vector<float> a;
    for (uint32_t k = 0; k < h; ++k) {
      for (double v : q0) a.push_back(static_cast<float>(v));
      a.push_back(0.04f);
    }
    return a;
  };
  auto admit = [&](pp_msg_ActionChunk c) { return gate.admit(c, ctl.snapshot(), now, plan, why); };
  std::vector<float> good = joint_payload(5), nan = joint_payload(5), huge = joint_payload(5);
  nan[3] = std::nanf("");
  huge[2] = 40.0f;
  EXPECT_EQ(admit(chunk(good, pp_msg_ACTION_SPACE_JOINT_POSITION, 5, 8, now, 100 * kMs, 10, 2)), Rejection::kNone) << why;
  EXPECT_EQ(admit(chunk(good, pp_msg_ACTION_SPACE_JOINT_POSITION, 5, 8, now, 100 * kMs, 10, 2)), Rejection::kOrder);
  EXPECT_EQ(admit(chunk(good, pp_msg_ACTION_SPACE_JOINT_POSITION, 5, 8, now, 100 * kMs, 9, 2)), Rejection::kOrder);
  EXPECT_EQ(admit(chunk(good, pp_msg_ACTION_SPACE_JOINT_POSITION, 5, 8, now, 100 * kMs, 11, 1)), Rejection::kEpoch);
  EXPECT_EQ(admit(chunk(good, pp_msg_ACTION_SPACE_JOINT_POSITION, 5, 8, now, 100 * kMs, 12, 2, "other")),
            Rejection::kPolicy);
  EXPECT_EQ(admit(chunk(nan, pp_msg_ACTION_SPACE_JOINT_POSITION, 5, 8, now, 100 * kMs, 13, 2)), Rejection::kNonFinite);
  EXPECT_EQ(admit(chunk(huge, pp_msg_ACTION_SPACE_JOINT_POSITION, 5, 8, now, 100 * kMs, 14, 2)), Rejection::kRange);
  EXPECT_NE(why.find("joint 3"), std::string::npos) << why;
  EXPECT_EQ(admit(chunk(good, pp_msg_ACTION_SPACE_JOINT_POSITION, 5, 7, now, 100 * kMs, 15, 2)), Rejection::kShape);
  EXPECT_NE(why.find("action_dim 7, expected 8"), std::string::npos) << why;
  EXPECT_EQ(admit(chunk(good, pp_msg_ACTION_SPACE_JOINT_POSITION, 5, 8, now - 2000 * kMs, 100 * kMs, 16, 2)),
            Rejection::kStale);
  EXPECT_EQ(admit(chunk(good, pp_msg_ACTION_SPACE_JOINT_POSITION, 5, 8, now + 60'000 * kMs, 100 * kMs, 17, 2)),
            Rejection::kFuture);
  std::vector<float> delta(7 * 3, 0.0f);
  delta[0] = 0.5f;  // half a metre in one step
  EXPECT_EQ(admit(chunk(delta, pp_msg_ACTION_SPACE_EE_DELTA_POSE, 3, 7, now, 100 * kMs, 18, 2)), Rejection::kRange);
  EXPECT_EQ(gate.accepted(), 1u);
  EXPECT_EQ(gate.rejected(Rejection::kOrder), 2u);
  for (auto r : {Rejection::kEpoch, Rejection::kPolicy, Rejection::kNonFinite, Rejection::kShape, Rejection::kStale,
                 Rejection::kFuture}) {
    EXPECT_EQ(gate.rejected(r), 1u) << to_string(r);
  }
  EXPECT_EQ(gate.rejected(Rejection::kRange), 2u);
  // Nothing rejected reached the robot: it holds still.
  cycles(ctl, sim, 200);
  EXPECT_EQ(ctl.mode(), BridgeMode::kHold);
  for (size_t j = 0; j < kJoints; ++j) EXPECT_NEAR(sim.read().q[j], q0[j], 1e-12);
  // A restarted producer (sequence back to 1) is accepted again.
  EXPECT_EQ(admit(chunk(good, pp_msg_ACTION_SPACE_JOINT_POSITION, 5, 8, now, 100 * kMs, 1, 1)), Rejection::kNone) << why;
}

TEST(ChunkGate, AbsolutePoseAcceptsEitherRotationVectorOfAnOrientation) {
  SimFranka sim(stepped());
  ControllerConfig cc;
  Controller ctl(cc, sim.read());
  GateConfig gc;
  gc.expected_policy_id = "p";
  ChunkGate gate(gc);
  Plan plan;
  std::string why;
  const int64_t now = sim.now_ns();
  const Pose p = forward_kinematics(sim.read().q);
  const Vec3 t = position(p), r = rotation_vector(p);
  const double n = std::sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2]);
  ASSERT_GT(n, 0.1);
  // The same orientation as a rotation vector longer than pi: -r/|r| (2 pi - |r|).
  const double k = -(2 * M_PI - n) / n;
  auto payload = [&](double f) {
    std::vector<float> a;
    for (int s = 0; s < 3; ++s) {
      for (double v : t) a.push_back(static_cast<float>(v));
      for (double v : r) a.push_back(static_cast<float>(v * f));
      a.push_back(0.04f);
    }
    return a;
  };
  std::vector<float> same = payload(k), far = payload(7.0 / n);
  EXPECT_EQ(gate.admit(chunk(same, pp_msg_ACTION_SPACE_EE_ABSOLUTE_POSE, 3, 7, now, 100 * kMs, 1, 1),
                       ctl.snapshot(), now, plan, why),
            Rejection::kNone)
      << why;
  for (size_t j = 0; j < kJoints; ++j) EXPECT_NEAR(plan.q[plan.steps - 1][j], sim.read().q[j], 1e-3) << "joint " << j + 1;
  EXPECT_EQ(gate.admit(chunk(far, pp_msg_ACTION_SPACE_EE_ABSOLUTE_POSE, 3, 7, now, 100 * kMs, 2, 1),
                       ctl.snapshot(), now, plan, why),
            Rejection::kRange);
  EXPECT_NE(why.find("out of any reach"), std::string::npos) << why;
}

TEST(Watchdog, EmergencyStopHoldRequestsAndReflexRecovery) {
  SimFranka sim(stepped());
  ControllerConfig cc;
  Controller c(cc, sim.read());
  const Joints q0 = sim.read().q;
  // A long chunk moving away; e-stop in the middle: decelerate, hold, ignore chunks.
  submit_long_motion(c, q0);
  cycles(c, sim, 500);
  EXPECT_EQ(c.mode(), BridgeMode::kTrajectory);
  c.set_estop(true);
  cycles(c, sim, 1);
  EXPECT_EQ(c.mode(), BridgeMode::kEmergencyStop);
  c.submit(constant_plan(offset(q0, 0.1), sim.now_ns(), 100 * kMs, 10, sim.now_ns(), 2));
  cycles(c, sim, 800);
  EXPECT_EQ(c.mode(), BridgeMode::kEmergencyStop);
  for (double v : sim.read().dq) EXPECT_NEAR(v, 0.0, 1e-6);
  c.set_estop(false);
  cycles(c, sim, 50);
  EXPECT_EQ(c.mode(), BridgeMode::kHold);
  // A DDS-side hold request (deadline missed / liveliness lost) stops a running chunk.
  c.submit(constant_plan(offset(sim.read().q, 0.05), sim.now_ns(), 100 * kMs, 30, sim.now_ns(), 3));
  cycles(c, sim, 100);
  EXPECT_EQ(c.mode(), BridgeMode::kTrajectory);
  c.request_hold(kHoldDeadline);
  cycles(c, sim, 1);
  EXPECT_EQ(c.mode(), BridgeMode::kDecelerating);
  cycles(c, sim, 800);
  EXPECT_EQ(c.mode(), BridgeMode::kHold);
  // A reflex: fault until recovered, then hold where the robot stopped.
  EXPECT_EQ(sim.violations(), 0u) << "before the reflex";
  sim.inject_reflex();
  cycles(c, sim, 5);
  EXPECT_EQ(c.mode(), BridgeMode::kFault);
  EXPECT_TRUE(c.fault());
  sim.recover();
  cycles(c, sim, 5);
  EXPECT_EQ(c.mode(), BridgeMode::kHold);
  EXPECT_FALSE(c.fault());
  // Dropped cycles (lost packets) do not upset the robot.
  c.submit(constant_plan(offset(sim.read().q, -0.05), sim.now_ns(), 100 * kMs, 10, sim.now_ns(), 4));
  cycles(c, sim, 200);
  EXPECT_EQ(sim.violations(), 0u) << "before dropping cycles";
  sim.drop_next_cycles(3);
  cycles(c, sim, 600);
  EXPECT_EQ(sim.dropped(), 3u);
  EXPECT_EQ(sim.violations(), 0u);
  EXPECT_EQ(c.counters().safety_violations.load(), 0u);
  EXPECT_EQ(c.counters().estops.load(), 1u);
  EXPECT_EQ(c.counters().faults.load(), 1u);
}

TEST(RealTime, ControlCyclesAllocateNothing) {
  SimFranka sim(stepped());
  ControllerConfig cc;
  cc.mode = ExecMode::kTemporalEnsemble;
  Controller c(cc, sim.read());
  const Joints q0 = sim.read().q;
  cycles(c, sim, 100);
  JointCommand cmd;
  pp::test::AllocCounter::start();
  for (int i = 0; i < 10'000; ++i) {
    if (i % 100 == 0) {  // a new chunk every 100 ms, handed over lock-free
      Plan p = constant_plan(offset(q0, 0.05 * std::sin(i * 0.001)), sim.now_ns(), 20 * kMs, 16, sim.now_ns(),
                             static_cast<uint64_t>(i + 1));
      c.submit(p);
    }
    c.on_cycle(sim.read(), sim.now_ns(), cmd);
    sim.step(cmd);
    (void)c.snapshot();
  }
  EXPECT_EQ(pp::test::AllocCounter::stop(), 0u);
  EXPECT_EQ(c.counters().cycles.load(), 10'100u);
  EXPECT_EQ(sim.violations(), 0u);
}

// ---------------------------------------------------------------- process

std::string bridge_config(const std::string& dir, const pp::dds::ParticipantOptions& o, const std::string& extra) {
  const std::string path = dir + "/franka_bridge.pbtxt";
  std::ofstream(path) << "identity { service_id: \"bridge_test\" cell_id: \"cell5\" }\n"
                      << "dds { domain_id: " << o.domain_id << " partition: \"" << o.partition
                      << "\" cyclone_config: \"" << o.cyclone_config << "\" }\n"
                      << "log { level: \"warn\" }\nstatus_period_s: 0.2\nstate_rate_hz: 50\n"
                      << "chunk_deadline_ms: 400\nchunk_lease_ms: 1000\nmax_chunk_age_ms: 1000\n"
                      << extra;
  return path;
}

// What the bridge tests see of a franka-bridge of cell5: a chunk writer
// offering deadline 400 ms and lease 1 s, an emergency-stop writer, its
// newest RobotState and its ServiceStatus counters.
struct BridgeWatch {
  explicit BridgeWatch(const pp::dds::ParticipantOptions& opts) : part(opts), chunks(part, chunk_qos()), estop(part),
                                                                   state(part), status(part), ws(part) {
    ws.on_data(state, [this] {
      state.take_each([this](const pp_msg_RobotState& s, const dds_sample_info_t&) {
        if (std::string(s.cell_id) != "cell5") return;
        last = s;
        have_state = true;
      });
    });
    ws.on_data(status, [this] {
      status.take_each([this](const pp_msg_ServiceStatus& s, const dds_sample_info_t&) {
        if (std::string(s.service_kind) != "franka_bridge") return;
        for (uint32_t i = 0; i < s.counters._length; ++i) counters[s.counters._buffer[i].name] = s.counters._buffer[i].value;
      });
    });
  }
  static pp::dds::QosSpec chunk_qos() {
    pp::dds::QosSpec cq = pp::dds::profile("chunks");
    cq.deadline_ns = 400 * kMs;
    cq.lease_ns = 1000 * kMs;
    return cq;
  }
  pp::dds::Participant part;
  pp::dds::Writer<pp_msg_ActionChunk> chunks;
  pp::dds::Writer<pp_msg_EmergencyStop> estop;
  pp::dds::Reader<pp_msg_RobotState> state;
  pp::dds::Reader<pp_msg_ServiceStatus> status;
  pp::dds::WaitSet ws;
  pp_msg_RobotState last{};
  bool have_state = false;
  std::map<std::string, uint64_t> counters;
};

TEST(FrankaBridge, DrivesSimFrankaFromPublishedChunksAndHoldsWhenTheyStop) {
  auto opts = pp::test::isolated();
  const std::string dir = pp::test::temp_dir();
  const std::string cfg = bridge_config(dir, opts, "");
  BridgeWatch b(opts);
  auto& ws = b.ws;
  auto& chunks = b.chunks;
  auto& estop = b.estop;
  auto& last = b.last;
  auto& have_state = b.have_state;
  auto& counters = b.counters;
  pp::ChildProcess svc({PP_TEST_FRANKA_BRIDGE, "--config", cfg}, dir + "/log.txt");
  ASSERT_TRUE(chunks.wait_for_readers(1, 30 * pp::kNsPerS)) << "bridge did not start; log " << dir << "/log.txt";
  ASSERT_TRUE(pp::test::dispatch_until(ws, [&] { return have_state; }, 10 * pp::kNsPerS));
  EXPECT_EQ(last.control_mode, pp_msg_CONTROL_MODE_HOLD);
  double q0[7];
  std::copy(last.q_rad, last.q_rad + 7, q0);

  // Chunks at 10 Hz: joint targets 0.15 rad away on joint 1, 10 steps of 50 ms each.
  uint64_t seq = 0;
  auto send = [&](double target_offset, uint32_t dim) {
    std::vector<float> a;
    for (int k = 0; k < 10; ++k) {
      for (int j = 0; j < 7; ++j) a.push_back(static_cast<float>(q0[j] + (j == 0 ? target_offset : 0.0)));
      if (dim == 8) a.push_back(0.06f);
    }
    const int64_t now = pp::wall_ns();
    pp_msg_ActionChunk c{};
    pp::msgs::set_header(c.header, "test_policy", ++seq, now);
    pp::msgs::set_string(c.cell_id, "cell5");
    pp::msgs::set_string(c.policy_id, "test");
    c.epoch = 1;
    c.source_capture_ns = c.t0_ns = now;
    c.dt_ns = 50 * kMs;
    c.horizon = 10;
    c.action_dim = dim;
    c.action_space = pp_msg_ACTION_SPACE_JOINT_POSITION;
    pp::msgs::borrow(c.payload, a.data(), a.size());
    ASSERT_EQ(chunks.write(c), pp::dds::Status::kOk);
  };
  bool moving = false;
  for (int i = 0; i < 20; ++i) {
    send(0.15, 8);
    pp::test::dispatch_until(ws, [] { return false; }, 100 * kMs);
    moving = moving || last.control_mode == pp_msg_CONTROL_MODE_TRAJECTORY;
  }
  EXPECT_TRUE(moving);
  EXPECT_NEAR(last.q_rad[0], q0[0] + 0.15, 0.01) << "joint 1 did not reach the target";
  EXPECT_NEAR(last.gripper_width_m, 0.06, 0.005);
  EXPECT_GT(last.active_chunk_seq, 0u);

  // Bad chunks: wrong shape (rejected by the gate), counted; the robot keeps the last good motion.
  send(0.15, 7);
  ASSERT_TRUE(pp::test::dispatch_until(ws, [&] { return counters["chunks_rejected_shape"] >= 1; }, 5 * pp::kNsPerS));

  // Chunks stop: the last one ends 450 ms after its t0 (and the 400 ms
  // deadline fires): the robot holds.
  ASSERT_TRUE(pp::test::dispatch_until(ws, [&] { return last.control_mode == pp_msg_CONTROL_MODE_HOLD; },
                                       3 * pp::kNsPerS));
  pp::test::dispatch_until(ws, [&] { return counters["deadline_missed"] >= 1; }, 3 * pp::kNsPerS);
  EXPECT_GE(counters["deadline_missed"], 1u);
  EXPECT_GE(counters["trajectory_ends"] + counters["hold_requests"], 1u);
  const double held = last.q_rad[0];
  pp::test::dispatch_until(ws, [] { return false; }, 300 * kMs);
  EXPECT_NEAR(last.q_rad[0], held, 1e-6);

  // Emergency stop: no motion from new chunks until released.
  pp_msg_EmergencyStop e{};
  pp::msgs::set_header(e.header, "test", 1, pp::wall_ns());
  pp::msgs::set_string(e.cell_id, "cell5");
  e.engaged = true;
  pp::msgs::set_string(e.reason, "test");
  ASSERT_EQ(estop.write(e), pp::dds::Status::kOk);
  ASSERT_TRUE(pp::test::dispatch_until(ws, [&] { return last.control_mode == pp_msg_CONTROL_MODE_EMERGENCY_STOP; },
                                       3 * pp::kNsPerS));
  send(0.0, 8);
  pp::test::dispatch_until(ws, [] { return false; }, 500 * kMs);
  EXPECT_EQ(last.control_mode, pp_msg_CONTROL_MODE_EMERGENCY_STOP);
  EXPECT_NEAR(last.q_rad[0], held, 1e-6);
  EXPECT_EQ(counters["safety_violations"], 0u);

  // Only the source that engaged the stop releases it (issue 20: another
  // participant's release used to have the arm moving 7 ms later).
  pp::msgs::set_header(e.header, "intruder@laptop", 1, pp::wall_ns());
  e.engaged = false;
  pp::msgs::set_string(e.reason, "let me drive");
  ASSERT_EQ(estop.write(e), pp::dds::Status::kOk);
  ASSERT_TRUE(pp::test::dispatch_until(ws, [&] { return counters["estop_releases_refused"] >= 1; }, 3 * pp::kNsPerS));
  send(0.0, 8);
  pp::test::dispatch_until(ws, [] { return false; }, 500 * kMs);
  EXPECT_EQ(last.control_mode, pp_msg_CONTROL_MODE_EMERGENCY_STOP);
  EXPECT_NEAR(last.q_rad[0], held, 1e-6);
  pp::msgs::set_header(e.header, "test", 2, pp::wall_ns());
  pp::msgs::set_string(e.reason, "test over");
  ASSERT_EQ(estop.write(e), pp::dds::Status::kOk);
  EXPECT_TRUE(pp::test::dispatch_until(ws, [&] { return last.control_mode != pp_msg_CONTROL_MODE_EMERGENCY_STOP; },
                                       3 * pp::kNsPerS));

  svc.signal(SIGTERM);
  ASSERT_TRUE(svc.wait_for(10000));
  EXPECT_EQ(svc.exit_code(), 0);
}

// An independent process (pp_bridge_adversary: Cyclone C API and the IDL
// types only) publishes valid motion and every hostile class at a running
// bridge for a bounded time and checks every RobotState (one per control
// cycle) against the limits. It exits 0 only when: no joint limit was
// exceeded; the commanded TCP never left the box by more than 1 cm; TCP
// speed and acceleration stayed within 1.7 m/s and 13 m/s^2; 20,000 foreign
// cell ids, each unregistered after, caused no hold and no deadline miss
// while this cell's stream ran, and the bridge's memory grew by less than
// 30 MB; every chunk sent during the emergency stop is counted under exactly
// one outcome.
TEST(FrankaBridge, AdversarialPublisherBreaksNoLimitAndAnotherCellCausesNoHold) {
  auto opts = pp::test::isolated();
  const std::string dir = pp::test::temp_dir();
  const std::string cfg = dir + "/franka_bridge.pbtxt";
  std::ofstream(cfg) << "identity { service_id: \"bridge_adv\" cell_id: \"cell5\" }\n"
                     << "dds { domain_id: " << opts.domain_id << " partition: \"" << opts.partition
                     << "\" cyclone_config: \"" << opts.cyclone_config << "\" }\n"
                     << "log { level: \"warn\" }\nstatus_period_s: 0.2\nstate_rate_hz: 1000\n"
                     << "chunk_deadline_ms: 200\nchunk_lease_ms: 1000\n";
  pp::ChildProcess svc({PP_TEST_FRANKA_BRIDGE, "--config", cfg}, dir + "/bridge.txt");
#if defined(__SANITIZE_ADDRESS__)
  const char* rss_bound = " --max-rss-growth-mb 1024";  // ASan's quarantine keeps freed memory
#else
  const char* rss_bound = "";
#endif
  std::string cmd = std::string(PP_TEST_ADVERSARY) + " --cell cell5 --seconds 12 --foreign-instances 20000" +
                    " --bridge-pid " + std::to_string(svc.pid()) + rss_bound + " --report " + dir + "/report.txt";
  for (const auto& a : pp::test::dds_args(opts)) cmd += " '" + a + "'";
  std::string out;
  const int rc = pp::test::run_command("timeout 120 " + cmd, &out);
  std::map<std::string, double> r;
  {
    std::ifstream in(dir + "/report.txt");
    std::string k;
    double v;
    while (in >> k >> v) r[k] = v;
  }
  EXPECT_EQ(rc, 0) << out;
  // It checked for real: states of consecutive cycles, every class sent.
  EXPECT_GT(r["states_checked"], 5000) << out;
  EXPECT_GT(r["accel_triples_checked"], 2000) << out;
  for (const char* cls : {"valid_slow", "valid_aggressive", "valid_joint_dive", "nan", "inf", "huge", "shape_dim",
                          "shape_horizon_0", "shape_horizon_65", "shape_payload", "time_dt", "time_t0_extreme",
                          "time_stale", "time_future", "seq_extreme", "identity_epoch", "identity_producer",
                          "identity_other_cell", "flood", "oversized", "foreign_cell_flood"}) {
    EXPECT_GT(r[std::string("sent_") + cls], 0) << cls;
  }
  EXPECT_EQ(r["joint_limit_violations"], 0);
  EXPECT_LE(r["worst_outside_box_m"], 0.01);
  EXPECT_LE(r["worst_tcp_speed_m_s"], 1.7);
  EXPECT_LE(r["worst_tcp_accel_m_s2"], 13.0);
  EXPECT_EQ(r["holds_during_foreign_flood"], 0);
  EXPECT_EQ(r["deadline_missed_during_foreign_flood"], 0);
  EXPECT_EQ(r["accounting_window_outcomes"], r["accounting_window_sent"]);
  EXPECT_EQ(r["accounting_window_rejected_estop"], 500);
  EXPECT_EQ(r["bridge_safety_violations"], 0);
  EXPECT_GE(r["bridge_chunks_rejected_other_cell"], 20000);
#if !defined(__SANITIZE_ADDRESS__)
  // (Under ASan its quarantine keeps freed memory: the bound is the ordinary build's.)
  EXPECT_LT(r["bridge_rss_kb_after"] - r["bridge_rss_kb_before"], 30 * 1024);
#endif
  svc.signal(SIGTERM);
  ASSERT_TRUE(svc.wait_for(10000));
  EXPECT_EQ(svc.exit_code(), 0);
}

TEST(FrankaBridge, RealTimeRequiredAndDeniedFailsLoudly) {
  auto opts = pp::test::isolated();
  const std::string dir = pp::test::temp_dir();
  const std::string cfg = bridge_config(dir, opts, "realtime { sched_fifo: true priority: 80 required: true }\n");
  // As root (CI), take CAP_SYS_NICE away so SCHED_FIFO is denied as for an
  // unprivileged user without an rtprio limit.
  const std::string prefix = geteuid() == 0 ? "setpriv --bounding-set -sys_nice " : "";
  std::string log;
  EXPECT_EQ(pp::test::run_command(prefix + PP_TEST_FRANKA_BRIDGE + " --config " + cfg, &log), 2);
  EXPECT_NE(log.find("realtime: SCHED_FIFO priority 80 denied"), std::string::npos) << log;
  // Not required: the bridge starts, and says it is degraded.
  const std::string soft = bridge_config(dir, opts, "realtime { sched_fifo: true priority: 80 required: false }\n");
  // exec: the signal below must reach the bridge, not a shell.
  pp::ChildProcess svc({"/bin/sh", "-c", "exec " + prefix + PP_TEST_FRANKA_BRIDGE + " --config " + soft}, dir + "/soft.txt");
  pp::dds::Participant part(opts);
  pp::dds::Reader<pp_msg_RobotState> state(part);
  pp::dds::WaitSet ws(part);
  bool got = false;
  ws.on_data(state, [&] { state.take_each([&](const pp_msg_RobotState&, const dds_sample_info_t&) { got = true; }); });
  EXPECT_TRUE(pp::test::dispatch_until(ws, [&] { return got; }, 20 * pp::kNsPerS));
  svc.signal(SIGTERM);
  ASSERT_TRUE(svc.wait_for(10000));
  EXPECT_EQ(svc.exit_code(), 0);
  std::ifstream in(dir + "/soft.txt");
  std::stringstream ss;
  ss << in.rdbuf();
  EXPECT_NE(ss.str().find("REAL-TIME DEGRADED"), std::string::npos) << ss.str();
}

}  // namespace

namespace {
// An emergency stop engaged and released between two cycles still stops the
// robot; plans queued while it is engaged are dropped.
TEST(Watchdog, EmergencyStopPulseBetweenCyclesStillStops) {
  SimFranka sim(stepped());
  ControllerConfig cc;
  Controller c(cc, sim.read());
  submit_long_motion(c, sim.read().q);
  cycles(c, sim, 300);
  ASSERT_EQ(c.mode(), BridgeMode::kTrajectory);
  c.set_estop(true);
  c.set_estop(false);
  cycles(c, sim, 1);
  EXPECT_NE(c.mode(), BridgeMode::kTrajectory);
  EXPECT_EQ(c.counters().estops.load(), 1u);
  cycles(c, sim, 800);
  EXPECT_EQ(c.mode(), BridgeMode::kHold);
  EXPECT_EQ(sim.violations(), 0u);
}
}  // namespace

namespace {

using pp::franka_bridge::EstopLatch;

TEST(EstopLatch, OnlyHoldersReleaseAndOverridesAreExplicit) {
  using O = EstopLatch::Outcome;
  EstopLatch l({"supervisor@console"});
  EXPECT_EQ(l.apply("operator@console", false), O::kNotEngaged);
  EXPECT_EQ(l.apply("operator@console", true), O::kEngaged);
  EXPECT_TRUE(l.engaged());
  // Another participant cannot release it (issue 20: intruder@laptop did).
  EXPECT_EQ(l.apply("intruder@laptop", false), O::kRefused);
  EXPECT_TRUE(l.engaged());
  EXPECT_EQ(l.releases_refused(), 1u);
  // Two holders: both must release.
  EXPECT_EQ(l.apply("teleop@pendant", true), O::kHoldAdded);
  EXPECT_EQ(l.apply("operator@console", true), O::kHoldAdded);
  EXPECT_EQ(l.holders().size(), 2u);
  EXPECT_EQ(l.apply("operator@console", false), O::kStillHeld);
  EXPECT_TRUE(l.engaged());
  EXPECT_EQ(l.apply("teleop@pendant", false), O::kReleased);
  EXPECT_FALSE(l.engaged());
  // The override operator lifts every hold, and says whose.
  l.apply("operator@console", true);
  l.apply("teleop@pendant", true);
  EXPECT_EQ(l.apply("supervisor@console", false), O::kOverridden);
  EXPECT_FALSE(l.engaged());
  EXPECT_EQ(l.overridden(), (std::vector<std::string>{"operator@console", "teleop@pendant"}));
  EXPECT_EQ(l.overrides(), 1u);
  // Engaging needs no authority: anyone may stop the robot.
  EXPECT_EQ(l.apply("intruder@laptop", true), O::kEngaged);
  // An override operator that holds the stop too lifts every hold at once.
  EXPECT_EQ(l.apply("supervisor@console", true), O::kHoldAdded);
  EXPECT_EQ(l.apply("supervisor@console", false), O::kOverridden);
  EXPECT_FALSE(l.engaged());
  EXPECT_EQ(l.overridden(), (std::vector<std::string>{"intruder@laptop"}));
  // Names come from the network: at most kMaxHolders are recorded; the stop
  // stays engaged, and releases by unrecorded names are refused.
  for (size_t i = 0; i < EstopLatch::kMaxHolders + 10; ++i) l.apply("flood" + std::to_string(i), true);
  EXPECT_EQ(l.holders().size(), EstopLatch::kMaxHolders);
  EXPECT_EQ(l.apply("flood" + std::to_string(EstopLatch::kMaxHolders + 5), false), O::kRefused);
  EXPECT_TRUE(l.engaged());
  EXPECT_EQ(l.apply("supervisor@console", false), O::kOverridden);
  EXPECT_FALSE(l.engaged());
}

}  // namespace

namespace {

TEST(ChunkGate, ProducerAllowListAndOperatorTakeover) {
  SimFranka sim(stepped());
  ControllerConfig cc;
  Controller ctl(cc, sim.read());
  const Joints q0 = sim.read().q;
  std::vector<float> good;
  for (int k = 0; k < 5; ++k) {
    for (double v : q0) good.push_back(static_cast<float>(v));
    good.push_back(0.04f);
  }
  Plan plan;
  std::string why;
  int64_t now = sim.now_ns();
  auto from = [&](const char* src, uint64_t seq) {
    pp_msg_ActionChunk c = chunk(good, pp_msg_ACTION_SPACE_JOINT_POSITION, 5, 8, now, 100 * kMs, seq);
    pp::msgs::set_string(c.header.source_id, src);
    return c;
  };
  GateConfig gc;
  gc.allowed_sources = {"policy_trunk", "policy_trunk_b"};
  gc.takeover_needs_operator = true;
  ChunkGate gate(gc);
  auto admit = [&](const pp_msg_ActionChunk& c) { return gate.admit(c, ctl.snapshot(), now, plan, why); };
  EXPECT_EQ(admit(from("intruder@laptop", 1)), Rejection::kProducer);
  EXPECT_NE(why.find("not one of producer_source_ids"), std::string::npos) << why;
  EXPECT_EQ(admit(from("policy_trunk", 1)), Rejection::kNone) << why;
  EXPECT_EQ(gate.producer(), "policy_trunk");
  // Quiet for 5 s: with operator takeover another producer still waits.
  now += 5000 * kMs;
  EXPECT_EQ(admit(from("policy_trunk_b", 1)), Rejection::kProducer);
  EXPECT_NE(why.find("holds the lock"), std::string::npos) << why;
  // Liveliness lost: the same producer may start over, no other one.
  gate.reset();
  EXPECT_EQ(admit(from("policy_trunk_b", 1)), Rejection::kProducer);
  EXPECT_EQ(admit(from("policy_trunk", 1)), Rejection::kNone) << why;
  // The operator's action (an emergency stop released) hands the lock on.
  gate.unlock_producer();
  EXPECT_EQ(admit(from("policy_trunk_b", 7)), Rejection::kNone) << why;
  EXPECT_EQ(gate.producer(), "policy_trunk_b");
  EXPECT_EQ(admit(from("policy_trunk", 2)), Rejection::kProducer);
  EXPECT_EQ(gate.rejected(Rejection::kProducer), 4u);

  // The default (after quiet): another producer after 1 s.
  GateConfig quiet;
  ChunkGate q(quiet);
  now = sim.now_ns();
  EXPECT_EQ(q.admit(from("a", 1), ctl.snapshot(), now, plan, why), Rejection::kNone) << why;
  EXPECT_EQ(q.admit(from("b", 1), ctl.snapshot(), now, plan, why), Rejection::kOrder);
  now += 1500 * kMs;
  EXPECT_EQ(q.admit(from("b", 1), ctl.snapshot(), now, plan, why), Rejection::kNone) << why;
}

}  // namespace

namespace {

// The bridge's producer rules over DDS (issue 20: an independent
// publisher's chunks were executed once the trunk had been quiet for 1 s).
TEST(FrankaBridge, OnlyConfiguredProducersDriveAndTakeoverNeedsTheOperator) {
  auto opts = pp::test::isolated();
  const std::string dir = pp::test::temp_dir();
  const std::string cfg = bridge_config(
      dir, opts,
      "producer_source_ids: \"policy_trunk\"\nproducer_source_ids: \"policy_trunk_b\"\nproducer_takeover: OPERATOR\n"
      "operator_source_ids: \"operator@console\"\n");
  BridgeWatch b(opts);
  auto& ws = b.ws;
  auto& chunks = b.chunks;
  auto& estop = b.estop;
  auto& last = b.last;
  auto& have_state = b.have_state;
  auto& counters = b.counters;
  pp::ChildProcess svc({PP_TEST_FRANKA_BRIDGE, "--config", cfg}, dir + "/log.txt");
  ASSERT_TRUE(chunks.wait_for_readers(1, 30 * pp::kNsPerS)) << "bridge did not start; log " << dir << "/log.txt";
  ASSERT_TRUE(pp::test::dispatch_until(ws, [&] { return have_state; }, 10 * pp::kNsPerS));
  double q0[7];
  std::copy(last.q_rad, last.q_rad + 7, q0);
  std::map<std::string, uint64_t> seqs;
  auto send = [&](const char* source, double offset) {
    std::vector<float> a;
    for (int k = 0; k < 10; ++k) {
      for (int j = 0; j < 7; ++j) a.push_back(static_cast<float>(q0[j] + (j == 0 ? offset : 0.0)));
      a.push_back(0.04f);
    }
    const int64_t now = pp::wall_ns();
    pp_msg_ActionChunk c{};
    pp::msgs::set_header(c.header, source, ++seqs[source], now);
    pp::msgs::set_string(c.cell_id, "cell5");
    pp::msgs::set_string(c.policy_id, "test");
    c.epoch = 1;
    c.source_capture_ns = c.t0_ns = now;
    c.dt_ns = 50 * kMs;
    c.horizon = 10;
    c.action_dim = 8;
    c.action_space = pp_msg_ACTION_SPACE_JOINT_POSITION;
    pp::msgs::borrow(c.payload, a.data(), a.size());
    ASSERT_EQ(chunks.write(c), pp::dds::Status::kOk);
  };
  auto wait_counter = [&](const char* name, uint64_t at_least) {
    return pp::test::dispatch_until(ws, [&] { return counters[name] >= at_least; }, 5 * pp::kNsPerS);
  };
  // A source outside producer_source_ids is never executed.
  for (int i = 0; i < 5; ++i) send("intruder@laptop", 0.1);
  ASSERT_TRUE(wait_counter("chunks_rejected_producer", 5));
  EXPECT_EQ(counters["chunks_accepted"], 0u);
  EXPECT_EQ(last.active_chunk_seq, 0u);
  // The trunk drives; then falls quiet for 1.5 s; the second trunk is still refused.
  for (int i = 0; i < 3; ++i) {
    send("policy_trunk", 0.05);
    pp::test::dispatch_until(ws, [] { return false; }, 100 * kMs);
  }
  ASSERT_TRUE(wait_counter("chunks_accepted", 3));
  pp::test::dispatch_until(ws, [] { return false; }, 1500 * kMs);
  send("policy_trunk_b", 0.0);
  ASSERT_TRUE(wait_counter("chunks_rejected_producer", 6));
  EXPECT_EQ(counters["chunks_accepted"], 3u);
  // An emergency stop engaged and then released by `source`; true when the
  // robot stopped and came out of it.
  auto stop_and_release = [&](const char* source, const char* reason) {
    pp_msg_EmergencyStop e{};
    pp::msgs::set_string(e.cell_id, "cell5");
    pp::msgs::set_string(e.reason, reason);
    for (const bool engaged : {true, false}) {
      pp::msgs::set_header(e.header, source, engaged ? 1 : 2, pp::wall_ns());
      e.engaged = engaged;
      if (estop.write(e) != pp::dds::Status::kOk) return false;
      if (!pp::test::dispatch_until(
              ws, [&] { return (last.control_mode == pp_msg_CONTROL_MODE_EMERGENCY_STOP) == engaged; },
              3 * pp::kNsPerS))
        return false;
    }
    return true;
  };
  // By someone who is not an operator: that stop lifts, nothing is handed on.
  ASSERT_TRUE(stop_and_release("bystander", "not an operator"));
  send("policy_trunk_b", 0.0);
  ASSERT_TRUE(wait_counter("chunks_rejected_producer", 7));
  EXPECT_EQ(counters["chunks_accepted"], 3u);
  // The operator's action: an emergency stop engaged and released hands the lock on.
  ASSERT_TRUE(stop_and_release("operator@console", "handover to policy_trunk_b"));
  send("policy_trunk_b", 0.0);
  ASSERT_TRUE(wait_counter("chunks_accepted", 4));
  send("policy_trunk", 0.05);
  ASSERT_TRUE(wait_counter("chunks_rejected_producer", 8));
  EXPECT_EQ(counters["safety_violations"], 0u);
  svc.signal(SIGTERM);
  ASSERT_TRUE(svc.wait_for(10000));
  EXPECT_EQ(svc.exit_code(), 0);
}

}  // namespace
