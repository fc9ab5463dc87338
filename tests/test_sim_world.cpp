// The simulated cell: World (MuJoCo physics, the joint impedance
// controller, tasks) and Renderer in process; pp_sim_world,
// pp_franka_bridge (backend SIM_WORLD) and pp_sim_expert as real processes
// over DDS on loopback.

#include <gtest/gtest.h>
#include <signal.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <map>
#include <sstream>

#include "pp/dds/endpoint.hpp"
#include "pp/dds/participant.hpp"
#include "pp/dds/waitset.hpp"
#include "pp/franka_bridge/kinematics.hpp"
#include "pp/msgs/sim_types.hpp"
#include "pp/msgs/types.hpp"
#include "pp/sim_expert/expert.hpp"
#include "pp/sim_world/renderer.hpp"
#include "pp/sim_world/service.hpp"
#include "pp/sim_world/world.hpp"
#include "pp/util/process.hpp"
#include "pp/util/time.hpp"
#include "support.hpp"

namespace {

using pp::sim_world::ArmCommand;
using pp::sim_world::World;
using pp::sim_world::WorldOptions;

WorldOptions options(const std::string& task) {
  WorldOptions o;
  o.mjcf_dir = pp::sim_world::default_mjcf_dir();
  o.task = task;
  return o;
}

ArmCommand hold_of(const World& w) {
  ArmCommand c;
  c.q = w.state().q;
  c.gripper_width_m = w.state().gripper_width_m;
  return c;
}

double dist(const pp::sim_world::Vec3& a, const pp::sim_world::Vec3& b) {
  return std::sqrt((a[0] - b[0]) * (a[0] - b[0]) + (a[1] - b[1]) * (a[1] - b[1]) + (a[2] - b[2]) * (a[2] - b[2]));
}

}  // namespace

TEST(SimWorld, MjcfArmMatchesTheBridgesKinematics) {
  World w(options("push_cube"));
  pp::sim_world::Rng rng(3);
  const auto L = pp::franka_bridge::panda_limits();
  for (int i = 0; i < 50; ++i) {
    pp::sim_world::Joints q;
    pp::franka_bridge::Joints qb;
    for (size_t j = 0; j < 7; ++j) qb[j] = q[j] = rng.uniform(L.q_min[j] + 0.05, L.q_max[j] - 0.05);
    w.teleport(q);
    const auto pose = pp::franka_bridge::forward_kinematics(qb);  // column-major 4x4
    const pp::sim_world::Vec3 fk{pose[12], pose[13], pose[14]};
    EXPECT_LT(dist(w.tcp_position(), fk), 1e-9) << "sample " << i;
  }
}

TEST(SimWorld, ArmHoldingStillStaysWithinAMillimetreUnderGravity) {
  World w(options("pick_place"));
  pp::sim_world::Rng rng(11);
  const auto L = pp::franka_bridge::panda_limits();
  for (int pose = 0; pose < 4; ++pose) {
    if (pose > 0) {
      pp::sim_world::Joints q = pp::sim_world::kReadyPose;
      for (size_t j = 0; j < 7; ++j) q[j] = std::clamp(q[j] + rng.uniform(-0.6, 0.6), L.q_min[j] + 0.1, L.q_max[j] - 0.1);
      w.teleport(q);
    }
    const auto p0 = w.tcp_position();
    const ArmCommand hold = hold_of(w);
    double worst = 0;
    for (int k = 0; k < 3000; ++k) {  // 3 s
      w.step(hold);
      worst = std::max(worst, dist(w.tcp_position(), p0));
    }
    EXPECT_LT(worst, 1e-3) << "pose " << pose;
    EXPECT_EQ(w.state().error_flags, 0u) << w.fault();
  }
}

TEST(SimWorld, FollowsACommandedMotionAndTheGripperAtItsRatedSpeed) {
  World w(options("push_cube"));
  ArmCommand c = hold_of(w);
  const double q0 = c.q[0];
  double worst_lag = 0;
  // Joint 1 by 0.5 rad in 1 s along a smooth (1 - cos) profile, gripper 0.08 -> 0.
  for (int k = 0; k <= 1000; ++k) {
    c.q[0] = q0 + 0.25 * (1 - std::cos(M_PI * k / 1000.0));
    c.gripper_width_m = 0.0;
    w.step(c);
    if (k > 0) worst_lag = std::max(worst_lag, std::fabs(w.state().q[0] - c.q[0]));
  }
  for (int k = 0; k < 200; ++k) w.step(c);
  EXPECT_LT(worst_lag, 0.01) << "the impedance controller tracks within 10 mrad";
  EXPECT_NEAR(w.state().q[0], q0 + 0.5, 1e-3);
  EXPECT_EQ(w.state().error_flags, 0u) << w.fault();
  // 0.08 m at 0.1 m/s takes 0.8 s: after 1.2 s it is closed, never faster.
  EXPECT_LT(w.state().gripper_width_m, 0.002);
  World g(options("push_cube"));
  ArmCommand gc = hold_of(g);
  gc.gripper_width_m = 0.0;
  for (int k = 0; k < 400; ++k) g.step(gc);
  EXPECT_GT(g.state().gripper_width_m, 0.08 - 0.1 * 0.4 - 0.004) << "the fingers move at most 0.1 m/s";
}

TEST(SimWorld, SameSeedSameTrajectoryDifferentSeedDifferentObjects) {
  auto run = [](uint64_t seed) {
    World w(options("stack"));
    w.reset(seed);
    ArmCommand c = hold_of(w);
    std::ostringstream os;
    os.precision(17);
    for (int k = 0; k < 1500; ++k) {
      c.q[1] = w.state().q[1];
      c.q[0] = pp::sim_world::kReadyPose[0] + 0.2 * (1 - std::cos(k * 1e-3 * 2.0));
      w.step(c);
    }
    for (const auto& o : w.task_state().objects) os << o.p[0] << ' ' << o.p[1] << ' ' << o.p[2] << ' ';
    for (double q : w.state().q) os << q << ' ';
    return os.str();
  };
  EXPECT_EQ(run(5), run(5));
  EXPECT_NE(run(5), run(6));
}

TEST(SimWorld, TaskSuccessTestsFollowTheObjects) {
  World w(options("push_cube"));
  w.reset(1);
  auto s = w.task_state();
  ASSERT_EQ(s.objects.size(), 1u);
  ASSERT_EQ(s.targets.size(), 1u);
  EXPECT_FALSE(s.success) << "a new episode starts unsolved";
  EXPECT_GE(std::hypot(s.objects[0].p[0] - s.targets[0].p[0], s.objects[0].p[1] - s.targets[0].p[1]), 0.10);
  for (const auto& t : World::tasks()) {
    World x(options(t));
    for (uint64_t seed = 0; seed < 20; ++seed) {
      x.reset(seed);
      EXPECT_FALSE(x.task_state().success) << t << " seed " << seed;
    }
  }
}

TEST(SimWorld, BadInputGivesClearErrors) {
  EXPECT_NE(pp::test::error_of([] { World w(options("juggle")); }).find("unknown task 'juggle'"), std::string::npos);
  WorldOptions missing = options("push_cube");
  missing.mjcf_dir = "/nonexistent/mjcf";
  EXPECT_NE(pp::test::error_of([&] { World w(missing); }).find("/nonexistent/mjcf/push_cube.xml does not exist"),
            std::string::npos);
  // A malformed MJCF: the error names the file and MuJoCo's reason.
  const std::string dir = pp::test::temp_dir();
  for (const char* f : {"panda.xml", "cell.xml"}) {
    std::filesystem::copy_file(std::string(pp::sim_world::default_mjcf_dir()) + "/" + f, dir + "/" + f);
  }
  std::ofstream(dir + "/push_cube.xml") << "<mujoco><include file=\"cell.xml\"/><worldbody><body name=\"cube_a\">"
                                           "<geom type=\"box\" size=\"0.1\"/></worldbody></mujoco>";
  WorldOptions bad = options("push_cube");
  bad.mjcf_dir = dir;
  const std::string e = pp::test::error_of([&] { World w(bad); });
  EXPECT_NE(e.find(dir + "/push_cube.xml"), std::string::npos) << e;
  // A camera the model lacks, a size that does not fit.
  World w(options("push_cube"));
  EXPECT_NE(pp::test::error_of([&] { pp::sim_world::Renderer r(w, {{"ceiling", 64, 64}}); }).find("cameras: front, wrist"),
            std::string::npos);
  EXPECT_NE(pp::test::error_of([&] { pp::sim_world::Renderer r(w, {{"front", 8000, 64}}); }).find("does not fit"),
            std::string::npos);
  // A NaN command is refused; the arm holds and stays finite.
  ArmCommand c = hold_of(w);
  const auto p0 = w.tcp_position();
  c.q[3] = std::nan("");
  for (int k = 0; k < 100; ++k) w.step(c);
  EXPECT_EQ(w.refused_commands(), 100u);
  EXPECT_LT(dist(w.tcp_position(), p0), 1e-3);
  EXPECT_EQ(w.state().error_flags, 0u);
  // A jump is a reflex naming the joint; the arm brakes where it is.
  ArmCommand jump = hold_of(w);
  jump.q[2] += 0.3;
  w.step(jump);
  EXPECT_NE(w.state().error_flags & 2u, 0u) << "velocity limit bit";
  EXPECT_NE(w.fault().find("joint 3"), std::string::npos) << w.fault();
  EXPECT_EQ(w.limit_violations(), 1u);
  w.recover();
  EXPECT_EQ(w.state().error_flags, 0u);
}

TEST(SimWorld, PhysicsBlowUpIsAReflexWithAReason) {
  // A model whose gravity is absurd: MuJoCo's state diverges, it resets it
  // and warns; the world stops the arm and says what happened.
  const std::string dir = pp::test::temp_dir();
  for (const char* f : {"panda.xml", "cell.xml", "push_cube.xml"}) {
    std::filesystem::copy_file(std::string(pp::sim_world::default_mjcf_dir()) + "/" + f, dir + "/" + f);
  }
  std::ifstream in(dir + "/cell.xml");
  std::stringstream text;
  text << in.rdbuf();
  std::string cell = text.str();
  const std::string opt = "<option timestep=";
  ASSERT_NE(cell.find(opt), std::string::npos);
  cell.replace(cell.find(opt), opt.size(), "<option gravity=\"0 0 -1e12\" timestep=");
  std::ofstream(dir + "/cell.xml") << cell;
  WorldOptions o = options("push_cube");
  o.mjcf_dir = dir;
  World w(o);
  const ArmCommand c = hold_of(w);
  for (int k = 0; k < 500 && w.fault().empty(); ++k) w.step(c);
  EXPECT_GE(w.blowups(), 1u);
  EXPECT_NE(w.state().error_flags & 32u, 0u) << "ROBOT_ERROR_REFLEX";
  EXPECT_NE(w.fault().find("physics blow-up"), std::string::npos) << w.fault();
  for (double q : w.state().q) EXPECT_TRUE(std::isfinite(q));
}

TEST(SimWorld, RendersEveryViewWithIntrinsicsAndPose) {
  World w(options("stack"));
  pp::sim_world::Renderer r(w, {{"front", 96, 64}, {"wrist", 64, 64}});
  for (size_t v = 0; v < r.views(); ++v) {
    const auto& s = r.view(v);
    std::vector<uint8_t> rgb(static_cast<size_t>(s.width) * s.height * 3);
    r.render(v, rgb.data());
    double mean = 0, var = 0;
    for (uint8_t b : rgb) mean += b;
    mean /= static_cast<double>(rgb.size());
    for (uint8_t b : rgb) var += (b - mean) * (b - mean);
    EXPECT_GT(var / static_cast<double>(rgb.size()), 50.0) << s.name << ": not a flat image";
    const auto k = r.intrinsics(v);
    EXPECT_GT(k.fx, 0);
    EXPECT_DOUBLE_EQ(k.cx, s.width / 2.0);
  }
  // The front camera looks at the table: its optical axis (OpenCV z) points down and towards the robot.
  const auto T = r.pose(0);
  EXPECT_LT(T[10], -0.3);
  EXPECT_LT(T[8], -0.3);
  EXPECT_FALSE(r.on_hand(0));
  EXPECT_TRUE(r.on_hand(1));
}

// --------------------------------------------------------------- processes

namespace {

struct Cell {
  pp::dds::ParticipantOptions o;
  std::string dir;
  std::vector<std::unique_ptr<pp::ChildProcess>> procs;

  std::string dds() const {
    return "dds { domain_id: " + std::to_string(o.domain_id) + " partition: \"" + o.partition + "\" cyclone_config: \"" +
           o.cyclone_config + "\" }\nlog { level: \"info\" }\n";
  }
  std::string write(const std::string& name, const std::string& text) const {
    const std::string p = dir + "/" + name + ".pbtxt";
    std::ofstream(p) << text;
    return p;
  }
  pp::ChildProcess& world(const std::string& extra) {
    const std::string cfg = write("sim_world", "identity { service_id: \"world\" cell_id: \"simcell\" }\n" + dds() +
                                                   "status_period_s: 0.2\nchunk_wait_timeout_ms: 20000\n" + extra);
    procs.push_back(std::make_unique<pp::ChildProcess>(std::vector<std::string>{PP_TEST_SIM_WORLD, "--config", cfg},
                                                       dir + "/world.log"));
    return *procs.back();
  }
  pp::ChildProcess& bridge(const std::string& extra = "") {
    const std::string cfg = write(
        "bridge", "identity { service_id: \"bridge\" cell_id: \"simcell\" }\n" + dds() +
                      "backend: SIM_WORLD\nreceding_steps: 2\nmax_chunk_age_ms: 300\nchunk_deadline_ms: 2000\n"
                      "chunk_lease_ms: 1000\nstatus_period_s: 0.2\nstate_rate_hz: 100\n"
                      "workspace { x_min_m: 0.25 x_max_m: 0.75 y_min_m: -0.35 y_max_m: 0.35 z_min_m: 0.01 z_max_m: 0.70 }\n" +
                      extra);
    procs.push_back(std::make_unique<pp::ChildProcess>(std::vector<std::string>{PP_TEST_FRANKA_BRIDGE, "--config", cfg},
                                                       dir + "/bridge.log"));
    return *procs.back();
  }
  pp::ChildProcess& expert() {
    const std::string cfg = write("expert", "identity { service_id: \"expert\" cell_id: \"simcell\" }\n" + dds());
    procs.push_back(std::make_unique<pp::ChildProcess>(std::vector<std::string>{PP_TEST_SIM_EXPERT, "--config", cfg},
                                                       dir + "/expert.log"));
    return *procs.back();
  }
  ~Cell() {
    for (auto& p : procs) {
      if (p->running()) p->signal(SIGTERM);
    }
    for (auto& p : procs) p->wait_for(5000);
  }
};

// Episode ends and the latest counters of every service, over DDS.
struct Watch {
  pp::dds::Participant part;
  pp::dds::Reader<pp_msg_EpisodeEvent> episodes;
  pp::dds::Reader<pp_msg_ServiceStatus> status;
  pp::dds::WaitSet ws;
  std::vector<pp_msg_EpisodeEvent> ends;
  std::map<std::string, std::map<std::string, uint64_t>> counters;  // service kind -> counters

  static pp::dds::QosSpec episode_qos() {
    pp::dds::QosSpec q = pp::dds::profile("commands");
    q.depth = 64;
    return q;
  }
  explicit Watch(const pp::dds::ParticipantOptions& o) : part(o), episodes(part, episode_qos()), status(part), ws(part) {
    ws.on_data(episodes, [&] {
      episodes.take_each([&](const pp_msg_EpisodeEvent& e, const dds_sample_info_t&) {
        if (e.kind == pp_msg_EPISODE_EVENT_END) ends.push_back(e);
      });
    });
    ws.on_data(status, [&] {
      status.take_each([&](const pp_msg_ServiceStatus& s, const dds_sample_info_t&) {
        auto& c = counters[s.service_kind];
        for (uint32_t i = 0; i < s.counters._length; ++i) c[s.counters._buffer[i].name] = s.counters._buffer[i].value;
      });
    });
  }
  bool until(const std::function<bool()>& done, double seconds) {
    return pp::test::dispatch_until(ws, done, static_cast<int64_t>(seconds * 1e9));
  }
  int successes() const {
    int n = 0;
    for (const auto& e : ends) n += e.success ? 1 : 0;
    return n;
  }
  std::string failures() const {
    std::string s;
    for (const auto& e : ends) {
      if (!e.success) s += "\n  seed " + std::to_string(e.seed) + ": " + e.reason;
    }
    return s;
  }
};

// The expert on `episodes` seeds of `task`; returns the number of successes.
void expect_expert_succeeds(const std::string& task, const std::string& time, int episodes, int min_successes,
                            double seconds) {
  Cell cell{pp::test::isolated(), pp::test::temp_dir(), {}};
  Watch watch(cell.o);
  auto& world = cell.world("task: \"" + task + "\"\ntime: " + time + "\nepisodes: " + std::to_string(episodes) + "\n");
  cell.bridge();
  cell.expert();
  ASSERT_TRUE(watch.until([&] { return static_cast<int>(watch.ends.size()) >= episodes; }, seconds))
      << watch.ends.size() << " of " << episodes << " episodes ended; logs in " << cell.dir;
  EXPECT_GE(watch.successes(), min_successes) << task << " (" << time << "): " << watch.successes() << "/" << episodes
                                              << " successes; failures:" << watch.failures() << "\nlogs in " << cell.dir;
  ASSERT_TRUE(world.wait_for(10000)) << "the world exits after its episodes";
  EXPECT_EQ(world.exit_code(), 0);
  // Let the last status reports arrive: no limit was ever exceeded.
  watch.until([&] { return false; }, 0.5);
  EXPECT_EQ(watch.counters["sim_world"]["limit_violations"], 0u) << "the simulated robot saw a command over its limits";
  EXPECT_EQ(watch.counters["sim_world"]["physics_blowups"], 0u);
  EXPECT_EQ(watch.counters["franka_bridge"]["safety_violations"], 0u);
  EXPECT_GT(watch.counters["franka_bridge"]["chunks_accepted"], 0u);
}

}  // namespace

TEST(SimCell, ExpertPushesTheCubeInSimulatedTime) { expect_expert_succeeds("push_cube", "SIMULATED", 20, 19, 240); }
TEST(SimCell, ExpertPicksAndPlacesInSimulatedTime) { expect_expert_succeeds("pick_place", "SIMULATED", 20, 19, 300); }
TEST(SimCell, ExpertStacksInSimulatedTime) { expect_expert_succeeds("stack", "SIMULATED", 20, 19, 300); }
TEST(SimCell, ExpertPushesTheCubeInRealTime) { expect_expert_succeeds("push_cube", "REALTIME", 20, 19, 330); }

TEST(SimCell, SameSeedGivesIdenticalTrajectoriesInSimulatedTime) {
  std::string logs[2];
  for (int run = 0; run < 2; ++run) {
    Cell cell{pp::test::isolated("run" + std::to_string(run)), pp::test::temp_dir(), {}};
    cell.o.partition += "-" + std::to_string(run);
    logs[run] = cell.dir + "/trajectory.txt";
    auto& world = cell.world("task: \"pick_place\"\nfirst_seed: 4\nepisodes: 1\ntrajectory_log: \"" + logs[run] + "\"\n");
    cell.bridge();
    cell.expert();
    ASSERT_TRUE(world.wait_for(120000)) << "logs in " << cell.dir;
    ASSERT_EQ(world.exit_code(), 0);
  }
  std::ifstream a(logs[0]), b(logs[1]);
  std::stringstream sa, sb;
  sa << a.rdbuf();
  sb << b.rdbuf();
  ASSERT_GT(sa.str().size(), 100000u) << "a whole episode of cycles";
  EXPECT_TRUE(sa.str() == sb.str()) << "the two runs of seed 4 differ: diff " << logs[0] << " " << logs[1];
}

TEST(SimCell, KilledProducerMakesTheBridgeHoldAndTheArmStops) {
  Cell cell{pp::test::isolated(), pp::test::temp_dir(), {}};
  pp::dds::Participant part(cell.o);
  pp::dds::Reader<pp_msg_RobotState> state(part);
  pp::dds::Reader<pp_msg_SimRobotState> arm(part);
  pp::dds::WaitSet ws(part);
  pp_msg_RobotState last{};
  pp_msg_SimRobotState last_arm{};
  ws.on_data(state, [&] { state.take_each([&](const pp_msg_RobotState& s, const dds_sample_info_t&) { last = s; }); });
  ws.on_data(arm, [&] { arm.take_each([&](const pp_msg_SimRobotState& s, const dds_sample_info_t&) { last_arm = s; }); });
  cell.world("task: \"pick_place\"\ntime: REALTIME\nmax_episode_s: 120\n");
  cell.bridge();
  auto& expert = cell.expert();
  auto speed = [&] {
    double v = 0;
    for (double d : last_arm.dq_rad_s) v = std::max(v, std::fabs(d));
    return v;
  };
  ASSERT_TRUE(pp::test::dispatch_until(ws, [&] { return last.control_mode == pp_msg_CONTROL_MODE_TRAJECTORY && speed() > 0.05; },
                                       30 * pp::kNsPerS))
      << "the expert's chunks move the arm; logs in " << cell.dir;
  expert.signal(SIGKILL);
  const int64_t killed = pp::mono_ns();
  ASSERT_TRUE(pp::test::dispatch_until(ws, [&] { return last.control_mode == pp_msg_CONTROL_MODE_HOLD; }, 5 * pp::kNsPerS))
      << "mode " << last.control_mode;
  const double held_after_s = static_cast<double>(pp::mono_ns() - killed) * 1e-9;
  EXPECT_LT(held_after_s, 2.5) << "liveliness lease 1 s (or the plan running out) brings the hold";
  // Holding: the simulated arm comes to rest and stays there.
  ASSERT_TRUE(pp::test::dispatch_until(ws, [&] { return speed() < 1e-3; }, 3 * pp::kNsPerS)) << "arm speed " << speed();
  double q0[7];
  std::copy(last_arm.q_rad, last_arm.q_rad + 7, q0);
  pp::test::dispatch_until(ws, [] { return false; }, pp::kNsPerS);
  double moved = 0;
  for (int j = 0; j < 7; ++j) moved = std::max(moved, std::fabs(last_arm.q_rad[j] - q0[j]));
  EXPECT_LT(moved, 1e-3) << "the held arm stays put";
  EXPECT_EQ(last.control_mode, pp_msg_CONTROL_MODE_HOLD);
}

// A producer that joins after the first observation went out (a policy
// still loading) gets it again: simulated time waits, the world repeats the
// observation with its stamp, and the episode goes on when it is answered.
TEST(SimCell, UnansweredObservationIsPublishedAgainUntilALateProducerAnswers) {
  Cell cell{pp::test::isolated(), pp::test::temp_dir(), {}};
  Watch watch(cell.o);
  pp::dds::QosSpec fq = pp::dds::profile("frames");
  fq.depth = 16;
  pp::dds::Reader<pp_msg_CameraFrame> frames(watch.part, fq);
  std::map<int64_t, int> copies;  // capture stamp -> front frames seen
  watch.ws.on_data(frames, [&] {
    frames.take_each([&](const pp_msg_CameraFrame& f, const dds_sample_info_t&) {
      if (std::string(f.camera_id) == "simcell/front") ++copies[f.capture_ns];
    });
  });
  cell.world("task: \"push_cube\"\nepisodes: 1\nmax_episode_s: 2\nobservation_resend_ms: 300\n"
             "cameras { name: \"front\" width: 32 height: 32 }\n");
  cell.bridge();
  ASSERT_TRUE(watch.until([&] { return !copies.empty() && copies.begin()->second >= 3; }, 60))
      << copies.size() << " observations; logs in " << cell.dir;
  EXPECT_EQ(copies.size(), 1u) << "no new observation while the first is unanswered";
  cell.expert();
  ASSERT_TRUE(watch.until([&] { return !watch.ends.empty(); }, 60)) << "logs in " << cell.dir;
  EXPECT_EQ(std::string(watch.ends[0].reason).find("no chunk"), std::string::npos) << watch.ends[0].reason;
  EXPECT_GE(copies.size(), 15u) << "the episode went on once the expert answered";
  watch.until([&] { return false; }, 0.6);
  EXPECT_GE(watch.counters["sim_world"]["observation_resends"], 2u);
  EXPECT_EQ(watch.counters["sim_world"]["chunk_wait_timeouts"], 0u);
}

TEST(SimCell, CamerasPublishFramesOnTheSimulationClockWithIntrinsics) {
  Cell cell{pp::test::isolated(), pp::test::temp_dir(), {}};
  pp::dds::Participant part(cell.o);
  pp::dds::Reader<pp_msg_CameraFrame> frames(part);
  pp::dds::Reader<pp_msg_CameraInfo> infos(part);
  pp::dds::Reader<pp_msg_SimWorldState> worlds(part);
  pp::dds::WaitSet ws(part);
  std::map<std::string, int64_t> last_capture;
  std::map<std::string, pp_msg_CameraInfo> info;
  std::vector<int64_t> world_stamps;
  size_t bytes = 0;
  ws.on_data(frames, [&] {
    frames.take_each([&](const pp_msg_CameraFrame& f, const dds_sample_info_t&) {
      last_capture[f.camera_id] = f.capture_ns;
      bytes = f.data._length;
    });
  });
  ws.on_data(infos, [&] { infos.take_each([&](const pp_msg_CameraInfo& c, const dds_sample_info_t&) { info[c.camera_id] = c; }); });
  ws.on_data(worlds, [&] {
    worlds.take_each([&](const pp_msg_SimWorldState& w, const dds_sample_info_t&) { world_stamps.push_back(w.header.stamp_ns); });
  });
  cell.world("task: \"stack\"\nepisodes: 1\nmax_episode_s: 3\ncameras { name: \"front\" width: 64 height: 48 }\n"
             "cameras { name: \"wrist\" width: 32 height: 32 camera_id: \"wrist-cam\" }\n");
  cell.bridge();
  cell.expert();
  ASSERT_TRUE(pp::test::dispatch_until(ws, [&] { return world_stamps.size() >= 10 && info.size() == 2; }, 60 * pp::kNsPerS))
      << "logs in " << cell.dir;
  ASSERT_EQ(last_capture.count("simcell/front"), 1u);
  ASSERT_EQ(last_capture.count("wrist-cam"), 1u);
  // Frames carry the simulation's clock: every capture stamp is an observation stamp, 100 ms apart in simulated time.
  EXPECT_NE(std::find(world_stamps.begin(), world_stamps.end(), last_capture["simcell/front"]), world_stamps.end());
  for (size_t i = 1; i < world_stamps.size(); ++i) EXPECT_EQ(world_stamps[i] - world_stamps[i - 1], 100 * pp::kNsPerMs);
  EXPECT_EQ(info["simcell/front"].width, 64u);
  EXPECT_EQ(info["simcell/front"].height, 48u);
  EXPECT_GT(info["simcell/front"].fx, 10.0);
  EXPECT_TRUE(info["wrist-cam"].on_hand);
  EXPECT_GT(bytes, 0u);
}

TEST(SimCell, BadConfigurationsFailWithClearErrors) {
  const std::string dir = pp::test::temp_dir();
  auto o = pp::test::isolated();
  auto run = [&](const std::vector<std::string>& argv, std::string& out) {
    pp::ChildProcess p(argv, dir + "/out.txt");
    EXPECT_TRUE(p.wait_for(60000));
    std::ifstream f(dir + "/out.txt");
    std::stringstream s;
    s << f.rdbuf();
    out = s.str();
    return p.exit_code();
  };
  const std::string dds = "dds { domain_id: " + std::to_string(o.domain_id) + " partition: \"" + o.partition +
                          "\" cyclone_config: \"" + o.cyclone_config + "\" }\n";
  std::ofstream(dir + "/w.pbtxt") << "identity { service_id: \"w\" cell_id: \"c\" }\n" << dds << "task: \"juggle\"\n";
  std::string out;
  EXPECT_EQ(run({PP_TEST_SIM_WORLD, "--config", dir + "/w.pbtxt"}, out), 2);
  EXPECT_NE(out.find("unknown task 'juggle'"), std::string::npos) << out;
  std::ofstream(dir + "/w2.pbtxt") << "identity { service_id: \"w\" cell_id: \"c\" }\n" << dds
                                   << "cameras { name: \"ceiling\" }\n";
  EXPECT_EQ(run({PP_TEST_SIM_WORLD, "--config", dir + "/w2.pbtxt"}, out), 2);
  EXPECT_NE(out.find("camera 'ceiling'"), std::string::npos) << out;
  // A bridge on SIM_WORLD without a world says so, bounded.
  std::ofstream(dir + "/b.pbtxt") << "identity { service_id: \"b\" cell_id: \"nocell\" }\n" << dds
                                  << "backend: SIM_WORLD\nsim_world_wait_ms: 500\n";
  EXPECT_NE(run({PP_TEST_FRANKA_BRIDGE, "--config", dir + "/b.pbtxt"}, out), 0);
  EXPECT_NE(out.find("no SimRobotState for cell 'nocell'"), std::string::npos) << out;
}

TEST(SimExpert, UnknownTaskIsAnError) {
  pp::sim_expert::Expert e({});
  pp::sim_expert::Observation ob;
  ob.task = "juggle";
  EXPECT_NE(pp::test::error_of([&] { e.plan(ob); }).find("unknown task 'juggle'"), std::string::npos);
}
