// Teleoperation (services/teleop): the mapping of input events (dead zone,
// scaling, keyboard, deadman, buttons), the kind check, the state machine
// (deadman gating, re-engaging from the measured pose, holds on release,
// device loss, input and state timeouts), the evdev reader on FIFOs and
// files, and pp_teleop as a process driving a SimFranka bridge from a FIFO
// of input_event records.

#include <fcntl.h>
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cmath>
#include <fstream>
#include <map>
#include <sstream>

#include "pp/dds/waitset.hpp"
#include "pp/msgs/sample.hpp"
#include "pp/msgs/sim_types.hpp"
#include "pp/msgs/types.hpp"
#include "pp/teleop/evdev.hpp"
#include "pp/teleop/mapping.hpp"
#include "pp/teleop/teleop.hpp"
#include "pp/util/process.hpp"
#include "support.hpp"

using namespace pp::teleop;

namespace {

constexpr int64_t kMs = 1'000'000;
using Cfg = pp::config::TeleopConfig;
using Btn = pp::config::TeleopButton;

input_event ev(uint16_t type, uint16_t code, int32_t value) {
  input_event e{};
  e.type = type;
  e.code = code;
  e.value = value;
  return e;
}

Cfg config_of(Cfg::DeviceKind kind) {
  Cfg c;
  c.mutable_identity()->set_service_id("t");
  c.set_device("/dev/null");
  c.set_kind(kind);
  return c;
}

// Franka's ready pose: TCP pointing down (R = diag(1, -1, -1)).
void ready_pose(double (&T)[16], double x = 0.307, double y = 0.0, double z = 0.487) {
  const double t[16] = {1, 0, 0, 0, 0, -1, 0, 0, 0, 0, -1, 0, x, y, z, 1};
  std::copy(t, t + 16, T);
}

TeleopOptions test_options() {
  TeleopOptions o;
  o.input_timeout_ns = 1000 * kMs;
  o.state_timeout_ns = 500 * kMs;
  return o;
}

}  // namespace

TEST(TeleopMapping, DeadZoneScalingAndRanges) {
  AxisBinding abs;
  abs.code = {EV_ABS, ABS_X};
  abs.raw_min = -32768;
  abs.raw_max = 32767;
  EXPECT_EQ(normalise(abs, 0, 0.1), 0.0);
  EXPECT_EQ(normalise(abs, 3000, 0.1), 0.0);  // 9 % of the half range: inside the dead zone
  EXPECT_NEAR(normalise(abs, 32767, 0.1), 1.0, 1e-9);
  EXPECT_NEAR(normalise(abs, -32768, 0.1), -1.0, 1e-9);
  EXPECT_NEAR(normalise(abs, 16384, 0.1), (0.5 - 0.1) / 0.9, 1e-3);  // rescaled to start at 0 past the dead zone
  EXPECT_NEAR(normalise(abs, 100000, 0.0), 1.0, 1e-9);                // clamped
  AxisBinding trig = abs;
  trig.one_sided = true;
  trig.raw_min = 0;
  trig.raw_max = 255;
  EXPECT_EQ(normalise(trig, 0, 0.1), 0.0);
  EXPECT_NEAR(normalise(trig, 255, 0.1), 1.0, 1e-9);
  abs.flat = 8192;  // the device's flat (a quarter of the half range) widens the dead zone
  EXPECT_EQ(normalise(abs, 8000, 0.1), 0.0);

  // SpaceMouse defaults: pushing the cap away (REL_Y < 0) is +x at up to max_linear_speed.
  Cfg cfg = config_of(Cfg::SPACEMOUSE);
  cfg.set_max_linear_speed_m_s(0.2);
  Mapper m(mapping_from_config(cfg));
  std::vector<Action> pressed;
  m.feed(ev(EV_REL, REL_Y, -350), 0, pressed);
  EXPECT_NEAR(m.velocity(0).v[0], 0.2, 1e-9);
  EXPECT_NEAR(m.velocity(0).v[1], 0.0, 1e-12);
  m.feed(ev(EV_REL, REL_Y, -175), 10 * kMs, pressed);
  EXPECT_NEAR(m.velocity(10 * kMs).v[0], 0.2 * (0.5 - 0.1) / 0.9, 1e-6);
  m.feed(ev(EV_REL, REL_Y, -20), 20 * kMs, pressed);  // 6 %: dead zone
  EXPECT_TRUE(m.velocity(20 * kMs).zero());
  // A diagonal is no faster than max_linear_speed; a silent REL axis is centred.
  m.feed(ev(EV_REL, REL_Y, -350), 30 * kMs, pressed);
  m.feed(ev(EV_REL, REL_X, -350), 30 * kMs, pressed);
  const Velocity d = m.velocity(30 * kMs);
  EXPECT_NEAR(std::hypot(d.v[0], d.v[1]), 0.2, 1e-9);
  EXPECT_GT(d.v[1], 0.1);  // cap left -> +y
  EXPECT_TRUE(m.velocity(30 * kMs + 150 * kMs).zero()) << "REL axes silent for rel_axis_timeout_ms count as 0";
  // Rotation: twist counter-clockwise (REL_RZ < 0) -> +yaw, capped.
  m.feed(ev(EV_REL, REL_RZ, -350), 200 * kMs, pressed);
  EXPECT_NEAR(m.velocity(200 * kMs).w[2], cfg.max_angular_speed_rad_s(), 1e-9);
  // ABS SpaceMice (and FIFOs, with no device to ask): +-350.
  m.feed(ev(EV_ABS, ABS_Z, -350), 300 * kMs, pressed);
  EXPECT_NEAR(m.velocity(300 * kMs).v[2], 0.2, 1e-9);
  EXPECT_TRUE(pressed.empty());
}

TEST(TeleopMapping, KeyboardDeadmanButtonsAndSynDropped) {
  Mapper m(mapping_from_config(config_of(Cfg::KEYBOARD)));
  std::vector<Action> pressed;
  EXPECT_FALSE(m.deadman());
  m.feed(ev(EV_KEY, KEY_W, 1), 0, pressed);
  m.feed(ev(EV_KEY, KEY_A, 1), 0, pressed);
  m.feed(ev(EV_SYN, SYN_REPORT, 0), 0, pressed);
  Velocity v = m.velocity(0);
  EXPECT_NEAR(std::hypot(v.v[0], v.v[1]), 0.15, 1e-9);
  EXPECT_NEAR(v.v[0], v.v[1], 1e-12);
  EXPECT_FALSE(m.deadman()) << "W and A move nothing without the deadman (the state machine gates)";
  m.feed(ev(EV_KEY, KEY_LEFTSHIFT, 1), 0, pressed);
  EXPECT_TRUE(m.deadman());
  m.feed(ev(EV_KEY, KEY_LEFTSHIFT, 2), 30 * kMs, pressed);  // auto-repeat: still held, no new press
  EXPECT_TRUE(m.deadman());
  ASSERT_EQ(pressed.size(), 1u);
  EXPECT_EQ(pressed[0], Btn::DEADMAN);
  pressed.clear();
  m.feed(ev(EV_KEY, KEY_A, 0), 40 * kMs, pressed);
  m.feed(ev(EV_KEY, KEY_Q, 1), 40 * kMs, pressed);
  v = m.velocity(40 * kMs);
  EXPECT_NEAR(v.v[0], 0.15, 1e-9);
  EXPECT_NEAR(v.v[1], 0.0, 1e-12);
  EXPECT_NEAR(v.w[2], 0.5, 1e-9);  // Q: +yaw
  m.feed(ev(EV_KEY, KEY_SPACE, 1), 50 * kMs, pressed);
  m.feed(ev(EV_KEY, KEY_SPACE, 2), 80 * kMs, pressed);
  m.feed(ev(EV_KEY, KEY_SPACE, 0), 90 * kMs, pressed);
  m.feed(ev(EV_KEY, KEY_1, 1), 100 * kMs, pressed);
  ASSERT_EQ(pressed.size(), 2u);
  EXPECT_EQ(pressed[0], Btn::GRIPPER_TOGGLE);
  EXPECT_EQ(pressed[1], Btn::EPISODE_START);
  EXPECT_EQ(m.last_event_ns(), 100 * kMs);
  // The kernel's buffer overran: nothing is known, everything is released
  // until the next report (events in between are dropped).
  m.feed(ev(EV_SYN, SYN_DROPPED, 0), 110 * kMs, pressed);
  m.feed(ev(EV_KEY, KEY_RIGHTSHIFT, 1), 110 * kMs, pressed);
  EXPECT_FALSE(m.deadman());
  EXPECT_TRUE(m.velocity(110 * kMs).zero());
  m.feed(ev(EV_SYN, SYN_REPORT, 0), 111 * kMs, pressed);
  m.feed(ev(EV_KEY, KEY_RIGHTSHIFT, 1), 112 * kMs, pressed);
  EXPECT_TRUE(m.deadman());
  m.feed(ev(EV_KEY, KEY_RIGHTSHIFT, 0), 113 * kMs, pressed);
  EXPECT_FALSE(m.deadman());
}

TEST(TeleopMapping, ConfiguredBindingsCodeNamesAndErrors) {
  EXPECT_EQ(parse_code("REL_RZ"), (Code{EV_REL, REL_RZ}));
  EXPECT_EQ(parse_code("BTN_A"), (Code{EV_KEY, BTN_SOUTH}));  // alias
  EXPECT_EQ(parse_code("0x130"), (Code{EV_KEY, BTN_SOUTH}));
  EXPECT_EQ(code_name({EV_KEY, BTN_SOUTH}), "BTN_SOUTH");
  EXPECT_EQ(code_name({EV_ABS, ABS_HAT0Y}), "ABS_HAT0Y");
  EXPECT_FALSE(parse_code("KEY_NOPE").has_value());

  Cfg cfg = config_of(Cfg::GAMEPAD);
  auto* a = cfg.add_axis();
  a->set_code("ABS_RZ");  // right trigger, one-sided, 0..1023 (an Xbox One pad)
  a->set_target(pp::config::TeleopAxis::VZ);
  a->set_one_sided(true);
  a->set_raw_min(0);
  a->set_raw_max(1023);
  auto* b = cfg.add_button();
  b->set_code("BTN_TR");
  b->set_action(Btn::DEADMAN);
  Mapper m(mapping_from_config(cfg));
  std::vector<Action> pressed;
  m.feed(ev(EV_ABS, ABS_RZ, 1023), 0, pressed);
  m.feed(ev(EV_ABS, ABS_Y, -32768), 0, pressed);  // not bound any more: the config replaced the defaults
  EXPECT_NEAR(m.velocity(0).v[2], 0.15, 1e-9);
  EXPECT_NEAR(m.velocity(0).v[0], 0.0, 1e-12);
  m.feed(ev(EV_KEY, BTN_TR, 1), 0, pressed);
  EXPECT_TRUE(m.deadman());

  // Gamepad defaults: sticks from the device's range (or -32768..32767), BTN_TL the deadman.
  Mapper g(mapping_from_config(config_of(Cfg::GAMEPAD)));
  g.feed(ev(EV_ABS, ABS_Y, -32768), 0, pressed);
  g.feed(ev(EV_KEY, BTN_TL, 1), 0, pressed);
  EXPECT_NEAR(g.velocity(0).v[0], 0.15, 1e-6);
  EXPECT_TRUE(g.deadman());

  Cfg bad = config_of(Cfg::KEYBOARD);
  bad.add_axis()->set_code("KEY_WW");
  EXPECT_NE(pp::test::error_of([&] { mapping_from_config(bad); }).find("unknown evdev code 'KEY_WW'"), std::string::npos);
  Cfg no_deadman = config_of(Cfg::KEYBOARD);
  auto* nb = no_deadman.add_button();
  nb->set_code("KEY_SPACE");
  nb->set_action(Btn::GRIPPER_TOGGLE);
  EXPECT_NE(pp::test::error_of([&] { mapping_from_config(no_deadman); }).find("no DEADMAN"), std::string::npos);
  Cfg axis_button = config_of(Cfg::KEYBOARD);
  axis_button.add_button()->set_code("ABS_X");
  EXPECT_NE(pp::test::error_of([&] { mapping_from_config(axis_button); }).find("is an axis"), std::string::npos);
}

TEST(TeleopMapping, DeviceKindCheckFromCapabilities) {
  Capabilities none;  // a FIFO or file: never checked
  EXPECT_EQ(check_kind(none, Cfg::GAMEPAD), "");
  Capabilities sm;
  sm.known = true;
  for (int i = 0; i < 6; ++i) sm.rel.set(static_cast<size_t>(REL_X + i));
  sm.keys.set(BTN_0);
  EXPECT_EQ(check_kind(sm, Cfg::SPACEMOUSE), "");
  EXPECT_NE(check_kind(sm, Cfg::KEYBOARD).find("KEY_Q"), std::string::npos);
  EXPECT_NE(check_kind(sm, Cfg::GAMEPAD).find("ABS_X"), std::string::npos);
  Capabilities kb;
  kb.known = true;
  for (uint16_t k = 0; k < 128; ++k) kb.keys.set(k);
  EXPECT_EQ(check_kind(kb, Cfg::KEYBOARD), "");
  EXPECT_NE(check_kind(kb, Cfg::SPACEMOUSE).find("SpaceMouse"), std::string::npos);
  Capabilities pad;
  pad.known = true;
  pad.abs.set(ABS_X);
  pad.abs.set(ABS_Y);
  EXPECT_NE(check_kind(pad, Cfg::GAMEPAD).find("buttons"), std::string::npos);
  pad.keys.set(BTN_SOUTH);
  EXPECT_EQ(check_kind(pad, Cfg::GAMEPAD), "");
  // Open errors name the path, the errno text and what to do.
  const std::string eacces = open_error("/dev/input/event5", EACCES);
  EXPECT_NE(eacces.find("/dev/input/event5"), std::string::npos);
  EXPECT_NE(eacces.find("Permission denied"), std::string::npos);
  EXPECT_NE(eacces.find("'input'"), std::string::npos);
  EXPECT_NE(open_error("/dev/input/event9", ENOENT).find("/dev/input/by-id"), std::string::npos);
}

TEST(TeleopStateMachine, DeadmanGatesMotionAndReengagesFromTheMeasuredPose) {
  Teleop t(test_options());
  double T[16];
  ready_pose(T);
  t.on_state(T, 0.08, 0);
  TeleopInput in;
  in.velocity.v = {0.1, 0, 0};
  in.last_event_ns = 0;
  // Released: nothing, however long the axis is deflected.
  for (int i = 0; i < 10; ++i) {
    const TeleopStep s = t.update(in, 1000 * kMs + i * 50 * kMs, i * 50 * kMs, true);
    EXPECT_FALSE(s.chunk.has_value());
    EXPECT_FALSE(t.engaged());
    in.last_event_ns = i * 50 * kMs;
    t.on_state(T, 0.08, i * 50 * kMs);
  }
  // Pressed: engaged at the measured pose, the first chunk at once.
  int64_t now = 500 * kMs, clock = 1500 * kMs;
  in.deadman = true;
  in.last_event_ns = now;
  TeleopStep s = t.update(in, clock, now, false);
  ASSERT_TRUE(s.engaged);
  ASSERT_TRUE(s.chunk.has_value());
  EXPECT_FALSE(s.chunk->hold);
  EXPECT_EQ(s.chunk->t0_ns, clock);
  EXPECT_EQ(s.chunk->horizon, 16u);
  EXPECT_NEAR(s.chunk->payload[0], 0.307, 1e-6);
  EXPECT_NEAR(s.chunk->payload[2], 0.487, 1e-6);
  EXPECT_NEAR(std::hypot(s.chunk->payload[3], s.chunk->payload[4], s.chunk->payload[5]), M_PI, 1e-5);
  EXPECT_NEAR(s.chunk->payload[6], 0.08, 1e-6);  // the gripper was open
  // The velocity is extrapolated along the chunk: step k at t0 + k dt.
  EXPECT_NEAR(s.chunk->payload[15 * 7] - s.chunk->payload[0], 0.1 * 0.15, 1e-6);
  const uint32_t epoch = s.chunk->epoch;
  // Ticks every 50 ms integrate 5 mm each.
  for (int i = 1; i <= 4; ++i) {
    t.on_state(T, 0.08, now + i * 50 * kMs);
    in.last_event_ns = now + i * 50 * kMs;
    s = t.update(in, clock + i * 50 * kMs, now + i * 50 * kMs, true);
    ASSERT_TRUE(s.chunk.has_value());
    EXPECT_NEAR(s.chunk->payload[0], 0.307 + 0.005 * i, 1e-6);
    EXPECT_EQ(s.chunk->epoch, epoch);
  }
  EXPECT_TRUE(t.gripper(Btn::GRIPPER_TOGGLE));
  EXPECT_NEAR(t.gripper_command(), 0.0, 1e-12);
  // Released: one hold chunk at the target, constant, new epoch; then nothing.
  now += 250 * kMs;
  clock += 250 * kMs;
  in.deadman = false;
  s = t.update(in, clock, now, false);
  ASSERT_TRUE(s.chunk.has_value());
  EXPECT_EQ(s.disengaged, Why::kReleased);
  EXPECT_TRUE(s.chunk->hold);
  EXPECT_GT(s.chunk->epoch, epoch);
  EXPECT_GE(static_cast<double>(s.chunk->dt_ns) * (s.chunk->horizon - 1), 500.0 * kMs - 1);
  for (uint32_t k = 0; k < s.chunk->horizon; ++k) {
    EXPECT_NEAR(s.chunk->payload[k * 7], 0.327, 1e-6);
    EXPECT_EQ(s.chunk->payload[k * 7 + 6], 0.0f);
  }
  const double held_x = t.target().p[0];
  for (int i = 0; i < 20; ++i) {
    now += 50 * kMs;
    clock += 50 * kMs;
    in.last_event_ns = now;
    s = t.update(in, clock, now, true);
    EXPECT_FALSE(s.chunk.has_value());
    EXPECT_EQ(t.target().p[0], held_x) << "integrated while released";
    EXPECT_FALSE(t.gripper(Btn::GRIPPER_TOGGLE));
  }
  // The arm was moved meanwhile (the measured pose is elsewhere): pressing
  // again starts there, not at the old target.
  double T2[16];
  ready_pose(T2, 0.40, 0.10, 0.30);
  t.on_state(T2, 0.02, now);
  in.deadman = true;
  s = t.update(in, clock, now, false);
  ASSERT_TRUE(s.engaged);
  EXPECT_NEAR(s.chunk->payload[0], 0.40, 1e-6);
  EXPECT_NEAR(s.chunk->payload[1], 0.10, 1e-6);
  EXPECT_NEAR(s.chunk->payload[2], 0.30, 1e-6);
  EXPECT_NEAR(s.chunk->payload[6], 0.0, 1e-6);  // closed, as measured
}

TEST(TeleopStateMachine, DeviceLossInputTimeoutAndStaleStateHold) {
  Teleop t(test_options());
  double T[16];
  ready_pose(T);
  TeleopInput in;
  in.deadman = true;
  in.velocity.v = {0, 0.1, 0};
  // No RobotState yet: refused once per press, no chunk.
  TeleopStep s = t.update(in, 0, 0, true);
  EXPECT_TRUE(s.refused);
  EXPECT_FALSE(s.chunk.has_value());
  t.on_state(T, 0.04, 10 * kMs);
  s = t.update(in, 10 * kMs, 10 * kMs, true);
  EXPECT_FALSE(s.refused);
  EXPECT_FALSE(t.engaged()) << "a refused press needs a release first";
  in.deadman = false;
  t.update(in, 20 * kMs, 20 * kMs, true);
  in.deadman = true;
  in.last_event_ns = 30 * kMs;
  s = t.update(in, 30 * kMs, 30 * kMs, true);
  ASSERT_TRUE(s.engaged);

  // Device lost: hold at once.
  in.device_ok = false;
  s = t.update(in, 40 * kMs, 40 * kMs, false);
  EXPECT_EQ(s.disengaged, Why::kDeviceLost);
  ASSERT_TRUE(s.chunk.has_value());
  EXPECT_TRUE(s.chunk->hold);
  in.device_ok = true;

  // Silent device for input_timeout while held: hold; a new event engages again.
  t.on_state(T, 0.04, 50 * kMs);
  in.last_event_ns = 50 * kMs;
  ASSERT_TRUE(t.update(in, 50 * kMs, 50 * kMs, true).engaged);
  t.on_state(T, 0.04, 1000 * kMs);
  s = t.update(in, 1000 * kMs, 1000 * kMs, true);
  EXPECT_FALSE(s.disengaged != Why::kNone);
  t.on_state(T, 0.04, 1100 * kMs);
  s = t.update(in, 1100 * kMs, 1100 * kMs, true);
  EXPECT_EQ(s.disengaged, Why::kInputTimeout);
  EXPECT_TRUE(s.chunk->hold);
  in.last_event_ns = 1150 * kMs;
  t.on_state(T, 0.04, 1150 * kMs);
  EXPECT_TRUE(t.update(in, 1150 * kMs, 1150 * kMs, true).engaged);

  // No RobotState for state_timeout: hold; it does not resume by itself.
  in.last_event_ns = 1700 * kMs;
  s = t.update(in, 1700 * kMs, 1700 * kMs, true);
  EXPECT_EQ(s.disengaged, Why::kStateStale);
  t.on_state(T, 0.04, 1750 * kMs);
  s = t.update(in, 1750 * kMs, 1750 * kMs, true);
  EXPECT_FALSE(s.chunk.has_value());
  EXPECT_FALSE(t.engaged());
}

TEST(TeleopStateMachine, TargetStaysInTheBoxAndNearTheMeasuredPose) {
  TeleopOptions o = test_options();
  o.max_lead_m = 0.05;
  Teleop t(o);
  double T[16];
  ready_pose(T, 0.70, 0.0, 0.40);
  t.on_state(T, 0.04, 0);
  TeleopInput in;
  in.deadman = true;
  in.velocity.v = {0.5, 0, 0};
  ASSERT_TRUE(t.update(in, 0, 0, false).engaged);
  // 1 s of +x at 0.5 m/s with the robot not moving: the target stops 5 cm
  // ahead of the measured pose, and at the box face (0.75).
  TeleopStep s;
  for (int i = 1; i <= 20; ++i) {
    t.on_state(T, 0.04, i * 50 * kMs);
    in.last_event_ns = i * 50 * kMs;
    s = t.update(in, i * 50 * kMs, i * 50 * kMs, true);
  }
  EXPECT_NEAR(t.target().p[0], 0.75, 1e-9);
  for (uint32_t k = 0; k < s.chunk->horizon; ++k) EXPECT_LE(s.chunk->payload[k * 7], 0.75f + 1e-6f);
  ready_pose(T, 0.40, 0.0, 0.40);
  t.on_state(T, 0.04, 1050 * kMs);
  in.velocity.v = {0, 0, 0};
  in.velocity.w = {0, 0, 1.0};  // yaw; the lead in rotation is capped too
  for (int i = 21; i <= 40; ++i) {
    t.on_state(T, 0.04, i * 50 * kMs);
    in.last_event_ns = i * 50 * kMs;
    s = t.update(in, i * 50 * kMs, i * 50 * kMs, true);
  }
  EXPECT_NEAR(t.target().p[0], 0.45, 1e-9);
  // Yaw of the target relative to the measured orientation: R_t = Rz(a) R_m.
  const auto& R = t.target().R;
  const double trace = R[0] * 1 + R[4] * -1 + R[8] * -1;  // trace(R_t R_m^T), R_m = diag(1, -1, -1)
  EXPECT_NEAR(std::acos((trace - 1) / 2), 0.3, 1e-6);
  const float* row = &s.chunk->payload[0];
  EXPECT_LE(std::hypot(row[3], row[4], row[5]), static_cast<float>(M_PI) + 1e-6f);
}

TEST(TeleopEpisodes, StartAndEndInOrder) {
  EpisodeControl e(7);
  std::string why;
  EXPECT_FALSE(e.on_action(Btn::EPISODE_SUCCESS, 1, why).has_value());
  EXPECT_NE(why.find("no episode"), std::string::npos);
  auto s = e.on_action(Btn::EPISODE_START, 10, why);
  ASSERT_TRUE(s.has_value());
  EXPECT_TRUE(s->start);
  EXPECT_EQ(s->episode_id, 7u);
  EXPECT_FALSE(e.on_action(Btn::EPISODE_START, 11, why).has_value());
  auto f = e.on_action(Btn::EPISODE_FAILURE, 20, why);
  ASSERT_TRUE(f.has_value());
  EXPECT_FALSE(f->success);
  EXPECT_EQ(f->episode_id, 7u);
  EXPECT_EQ(f->start_ns, 10);
  EXPECT_EQ(f->end_ns, 20);
  EXPECT_EQ(e.on_action(Btn::EPISODE_START, 30, why)->episode_id, 8u);
  EXPECT_TRUE(e.on_action(Btn::EPISODE_SUCCESS, 40, why)->success);
}

TEST(TeleopEvdev, ReadsRecordsFromAFifoAndAFileAndReportsEof) {
  const std::string dir = pp::test::temp_dir();
  const std::string fifo = dir + "/input";
  ASSERT_EQ(::mkfifo(fifo.c_str(), 0600), 0);
  const int w = ::open(fifo.c_str(), O_RDWR);
  ASSERT_GE(w, 0);
  EventDevice dev(fifo);
  EXPECT_FALSE(dev.is_char_device());
  EXPECT_FALSE(dev.caps().known);
  EXPECT_NE(dev.describe().find("FIFO"), std::string::npos);
  std::vector<input_event> out;
  EXPECT_EQ(dev.read(out), EventDevice::Result::kOk);
  EXPECT_TRUE(out.empty());
  const input_event a[2] = {ev(EV_KEY, BTN_0, 1), ev(EV_SYN, SYN_REPORT, 0)};
  const auto* bytes = reinterpret_cast<const unsigned char*>(a);
  ASSERT_EQ(::write(w, bytes, sizeof(input_event) + 5), static_cast<ssize_t>(sizeof(input_event) + 5));
  EXPECT_EQ(dev.read(out), EventDevice::Result::kOk);
  ASSERT_EQ(out.size(), 1u);  // the partial second record waits for its rest
  EXPECT_EQ(out[0].code, BTN_0);
  EXPECT_EQ(out[0].value, 1);
  ASSERT_EQ(::write(w, bytes + sizeof(input_event) + 5, sizeof(input_event) - 5),
            static_cast<ssize_t>(sizeof(input_event) - 5));
  EXPECT_EQ(dev.read(out), EventDevice::Result::kOk);
  ASSERT_EQ(out.size(), 2u);
  EXPECT_EQ(out[1].type, EV_SYN);
  ::close(w);
  EXPECT_EQ(dev.read(out), EventDevice::Result::kEof);

  const std::string file = dir + "/recorded";
  std::ofstream(file, std::ios::binary).write(reinterpret_cast<const char*>(a), sizeof a);
  EventDevice f(file);
  out.clear();
  EXPECT_EQ(f.read(out), EventDevice::Result::kEof);
  EXPECT_EQ(out.size(), 2u);

  const std::string missing = pp::test::error_of([&] { EventDevice d(dir + "/nope"); });
  EXPECT_NE(missing.find(dir + "/nope"), std::string::npos);
  EXPECT_NE(missing.find("No such file or directory"), std::string::npos);
}

// ----------------------------------------------------------------- process

namespace {

void emit(int fd, uint16_t type, uint16_t code, int32_t value, bool syn = true) {
  input_event e[2] = {ev(type, code, value), ev(EV_SYN, SYN_REPORT, 0)};
  const size_t n = syn ? sizeof e : sizeof e[0];
  ASSERT_EQ(::write(fd, e, n), static_cast<ssize_t>(n));
}

std::string slurp(const std::string& path) {
  std::ifstream in(path);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

struct SeenChunk {
  uint64_t seq;
  uint32_t horizon;
  bool hold;  // the hold chunk: 50 ms steps (motion chunks: 10 ms), every row the same
  float x0;
};

}  // namespace

// pp_franka_bridge (SimFranka) and pp_teleop reading a FIFO the test writes
// input_event records into, as /dev/input would: deadman + cap pushed away
// for 1 s moves the measured TCP along +x; release: one hold chunk, no more
// chunks, the arm holds still; re-pressing starts from the measured pose;
// EOF on the device: a hold, a clear log line, the process keeps running.
TEST(Teleop, DrivesTheBridgeFromAFifoHoldsOnReleaseAndOnEof) {
  auto opts = pp::test::isolated();
  const std::string dir = pp::test::temp_dir();
  const std::string fifo = dir + "/event0";
  ASSERT_EQ(::mkfifo(fifo.c_str(), 0600), 0);
  // The writer exists before pp_teleop opens it; close-on-exec, or the
  // children would hold the write end open and never see the EOF.
  int wfd = ::open(fifo.c_str(), O_RDWR | O_CLOEXEC);
  ASSERT_GE(wfd, 0);
  const std::string dds = "dds { domain_id: " + std::to_string(opts.domain_id) + " partition: \"" + opts.partition +
                          "\" cyclone_config: \"" + opts.cyclone_config + "\" }\n";
  std::ofstream(dir + "/bridge.pbtxt") << "identity { service_id: \"bridge_teleop\" cell_id: \"cell7\" }\n"
                                       << dds << "log { level: \"warn\" }\nstatus_period_s: 0.2\nstate_rate_hz: 100\n"
                                       << "chunk_deadline_ms: 500\nchunk_lease_ms: 1000\n";
  std::ofstream(dir + "/teleop.pbtxt") << "identity { service_id: \"teleop_test\" cell_id: \"cell7\" }\n"
                                       << dds << "log { level: \"info\" }\nstatus_period_s: 0.2\n"
                                       << "device: \"" << fifo << "\"\nkind: SPACEMOUSE\ntask: \"demo\"\n"
                                       << "max_linear_speed_m_s: 0.15\n";
  pp::dds::Participant part(opts);
  pp::dds::Reader<pp_msg_RobotState> state(part);
  pp::dds::QosSpec cq = pp::dds::profile("chunks");
  cq.depth = 64;
  pp::dds::Reader<pp_msg_ActionChunk> chunks(part, cq);
  pp::dds::QosSpec eq = pp::dds::profile("commands");
  eq.depth = 64;
  pp::dds::Reader<pp_msg_EpisodeEvent> episodes(part, eq);
  pp::dds::Reader<pp_msg_ServiceStatus> status(part);
  pp::dds::WaitSet ws(part);
  pp_msg_RobotState last{};
  bool have_state = false;
  std::vector<SeenChunk> seen;
  std::vector<pp_msg_EpisodeEvent> eps;
  std::map<std::string, std::map<std::string, uint64_t>> counters;
  bool trajectory = false;
  ws.on_data(state, [&] {
    state.take_each([&](const pp_msg_RobotState& s, const dds_sample_info_t&) {
      if (std::string(s.cell_id) != "cell7") return;
      last = s;
      have_state = true;
      trajectory = trajectory || s.control_mode == pp_msg_CONTROL_MODE_TRAJECTORY;
    });
  });
  ws.on_data(chunks, [&] {
    chunks.take_each([&](const pp_msg_ActionChunk& c, const dds_sample_info_t&) {
      if (std::string(c.header.source_id) != "teleop_test") return;
      EXPECT_EQ(c.action_space, pp_msg_ACTION_SPACE_EE_ABSOLUTE_POSE);
      EXPECT_EQ(c.action_dim, 7u);
      EXPECT_STREQ(c.policy_id, "teleop");
      bool same = true;
      for (uint32_t k = 1; k < c.horizon; ++k) {
        for (uint32_t i = 0; i < 7; ++i) same = same && c.payload._buffer[k * 7 + i] == c.payload._buffer[i];
      }
      seen.push_back({c.header.seq, c.horizon, same && c.dt_ns == 50 * kMs, c.payload._buffer[0]});
    });
  });
  ws.on_data(episodes, [&] {
    episodes.take_each([&](const pp_msg_EpisodeEvent& e, const dds_sample_info_t&) { eps.push_back(e); });
  });
  ws.on_data(status, [&] {
    status.take_each([&](const pp_msg_ServiceStatus& s, const dds_sample_info_t&) {
      auto& c = counters[s.service_kind];
      for (uint32_t i = 0; i < s.counters._length; ++i) c[s.counters._buffer[i].name] = s.counters._buffer[i].value;
    });
  });
  auto wait = [&](const std::function<bool()>& done, int64_t ms) { return pp::test::dispatch_until(ws, done, ms * kMs); };
  auto idle = [&](int64_t ms) { wait([] { return false; }, ms); };

  pp::ChildProcess bridge({PP_TEST_FRANKA_BRIDGE, "--config", dir + "/bridge.pbtxt"}, dir + "/bridge.txt");
  pp::ChildProcess teleop({PP_TEST_TELEOP, "--config", dir + "/teleop.pbtxt"}, dir + "/teleop.txt");
  ASSERT_TRUE(wait([&] { return have_state && counters["teleop"]["robot_state_fresh"] == 1; }, 20000))
      << "bridge or teleop did not start; logs in " << dir << ":\n" << slurp(dir + "/teleop.txt");
  EXPECT_EQ(last.control_mode, pp_msg_CONTROL_MODE_HOLD);
  const double x0 = last.O_T_EE[12], y0 = last.O_T_EE[13], z0 = last.O_T_EE[14];

  // Episode start (KEY_1, from an aux keyboard in real life).
  emit(wfd, EV_KEY, KEY_1, 1);
  emit(wfd, EV_KEY, KEY_1, 0);
  ASSERT_TRUE(wait([&] { return !eps.empty(); }, 3000));
  EXPECT_EQ(eps[0].kind, pp_msg_EPISODE_EVENT_START);
  EXPECT_STREQ(eps[0].task, "demo");
  EXPECT_STREQ(eps[0].cell_id, "cell7");

  // The cap pushed away without the deadman: no chunk, no motion.
  for (int i = 0; i < 10; ++i) {
    emit(wfd, EV_REL, REL_Y, -350);
    idle(20);
  }
  EXPECT_TRUE(seen.empty());
  EXPECT_NEAR(last.O_T_EE[12], x0, 1e-6);

  // Deadman + cap pushed away for 1 s (the device reports at 50 Hz).
  emit(wfd, EV_KEY, BTN_0, 1);
  for (int i = 0; i < 50; ++i) {
    emit(wfd, EV_REL, REL_Y, -350);
    idle(20);
  }
  EXPECT_TRUE(trajectory) << "the bridge never executed a teleop chunk";
  const double moved = last.O_T_EE[12] - x0;
  EXPECT_GT(moved, 0.08) << "1 s at 0.15 m/s";
  EXPECT_LT(moved, 0.16);
  EXPECT_NEAR(last.O_T_EE[13], y0, 0.005);
  EXPECT_NEAR(last.O_T_EE[14], z0, 0.005);
  EXPECT_GE(seen.size(), 15u);

  // Release: one hold chunk, then none; the arm stops where the target was.
  const size_t before = seen.size();
  emit(wfd, EV_KEY, BTN_0, 0);
  ASSERT_TRUE(wait([&] { return seen.size() > before && seen.back().hold; }, 1000));
  const SeenChunk hold = seen.back();
  EXPECT_EQ(hold.horizon, 11u);
  ASSERT_TRUE(wait([&] { return last.control_mode == pp_msg_CONTROL_MODE_HOLD; }, 2000));
  idle(100);
  const double held = last.O_T_EE[12];
  EXPECT_NEAR(held, hold.x0, 0.005);
  idle(400);
  EXPECT_NEAR(last.O_T_EE[12], held, 1e-6) << "moving after the hold";
  EXPECT_EQ(seen.back().seq, hold.seq) << "chunks after the hold chunk";
  EXPECT_EQ(last.control_mode, pp_msg_CONTROL_MODE_HOLD);

  // Pressed again: the first chunk starts at the measured pose.
  const size_t before2 = seen.size();
  emit(wfd, EV_KEY, BTN_0, 1);
  ASSERT_TRUE(wait([&] { return seen.size() > before2; }, 1000));
  EXPECT_NEAR(seen[before2].x0, last.O_T_EE[12], 0.002);
  EXPECT_FALSE(seen[before2].hold);
  for (int i = 0; i < 15; ++i) {
    emit(wfd, EV_REL, REL_Y, -350);
    idle(20);
  }
  // The episode ends (success).
  emit(wfd, EV_KEY, KEY_2, 1);
  emit(wfd, EV_KEY, KEY_2, 0);
  ASSERT_TRUE(wait([&] { return eps.size() >= 2; }, 3000));
  EXPECT_EQ(eps[1].kind, pp_msg_EPISODE_EVENT_END);
  EXPECT_TRUE(eps[1].success);
  EXPECT_EQ(eps[1].episode_id, eps[0].episode_id);

  // The device goes away mid-motion (EOF): a hold chunk, the arm holds, the
  // process lives on and says why.
  const size_t before3 = seen.size();
  ::close(wfd);
  wfd = -1;
  ASSERT_TRUE(wait([&] { return seen.size() > before3 && seen.back().hold; }, 1000));
  ASSERT_TRUE(wait([&] { return last.control_mode == pp_msg_CONTROL_MODE_HOLD; }, 2000));
  const size_t after_eof = seen.size();
  idle(500);
  EXPECT_EQ(seen.size(), after_eof);
  EXPECT_TRUE(teleop.running());
  ASSERT_TRUE(wait([&] { return counters["teleop"]["device_losses"] >= 1; }, 2000));
  EXPECT_EQ(counters["teleop"]["devices_present"], 0u);
  const std::string log = slurp(dir + "/teleop.txt");
  EXPECT_NE(log.find("input device " + fifo + ": EOF"), std::string::npos) << log;
  EXPECT_NE(log.find("holding the robot"), std::string::npos) << log;

  // The bridge accepted every teleop chunk.
  wait([&] { return counters["franka_bridge"]["chunks_accepted"] >= seen.size(); }, 2000);
  auto& b = counters["franka_bridge"];
  EXPECT_EQ(b["chunks_accepted"], seen.size());
  for (const char* r : {"shape", "range", "stale", "future", "order", "epoch", "ik"}) {
    EXPECT_EQ(b[std::string("chunks_rejected_") + r], 0u) << r;
  }
  EXPECT_EQ(b["safety_violations"], 0u);

  teleop.signal(SIGTERM);
  ASSERT_TRUE(teleop.wait_for(10000));
  EXPECT_EQ(teleop.exit_code(), 0);
  bridge.signal(SIGTERM);
  ASSERT_TRUE(bridge.wait_for(10000));
  EXPECT_EQ(bridge.exit_code(), 0);
}

// Start-up errors name the device and what is wrong (exit code 2).
TEST(Teleop, MissingOrWrongDeviceFailsWithAClearError) {
  const std::string dir = pp::test::temp_dir();
  std::ofstream(dir + "/t.pbtxt") << "identity { service_id: \"teleop_err\" }\ndevice: \"" << dir
                                  << "/event42\"\nkind: GAMEPAD\n";
  std::string out;
  int rc = pp::test::run_command(std::string(PP_TEST_TELEOP) + " --config " + dir + "/t.pbtxt", &out);
  EXPECT_EQ(rc, 2) << out;
  EXPECT_NE(out.find("cannot open input device " + dir + "/event42: No such file or directory"), std::string::npos) << out;
  rc = pp::test::run_command(std::string(PP_TEST_TELEOP) + " --config " + dir + "/t.pbtxt --set device=/dev/null", &out);
  EXPECT_EQ(rc, 2) << out;
  EXPECT_NE(out.find("/dev/null is a character device but not an evdev input device"), std::string::npos) << out;
}
