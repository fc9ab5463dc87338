// pp_bridge_adversary: hostile and valid ActionChunks at a running
// franka-bridge for a bounded time, and an independent check of every
// RobotState it publishes against the limits docs/SAFETY.md promises.
//
//   pp_bridge_adversary --cell CELL [--seconds 20] [--seed 1]
//       [--workspace xmin,xmax,ymin,ymax,zmin,zmax] [--foreign-instances 20000]
//       [--bridge-pid PID] [--max-rss-growth-mb 30] [--report FILE] [--deadline-ms 100] [--lease-ms 500]
//       [--domain N --partition P --cyclone FILE]
//
// --max-rss-growth-mb: the bridge's resident memory may grow by at most this
// over the foreign-id flood (a sanitizer build's allocator keeps freed memory
// in quarantine and needs a larger bound).
//
// --deadline-ms / --lease-ms: what the chunk writer offers; at most the
// bridge's chunk_deadline_ms / chunk_lease_ms, or DDS does not match them.
//
// It speaks DDS only (the bridge's topics and QoS), like any other
// participant. One producer ("adversary_policy") streams valid motion at
// 50 Hz for the whole run: slow and aggressive end-effector targets all over
// the workspace box, its faces and corners, and joint-space chunks whose
// straight joint-space path between two in-box targets leaves the box.
// Between its chunks, in phases, come the hostile classes: malformed shapes,
// NaN / Inf / huge values, identity (other producers, other cells), sequence
// and time extremes, floods, oversized samples, an emergency stop with
// chunks sent while it is engaged, and a flood of foreign cell ids (each
// one instance) that are then unregistered.
//
// The checker reads RobotState (the bridge publishes every control cycle's
// state at state_rate_hz; configure 1000 to check every command): joint
// limits on q and q_cmd, the TCP of q_cmd against the box, TCP speed and
// acceleration by finite differences over consecutive control cycles
// (RobotState.control_cycle one apart; a dropped sample is a gap, never a
// jump). At the end it reads the bridge's ServiceStatus
// counters. It prints a report (one "key value" per line, also to
// --report), and exits 0 when every limit held, 1 when one did not, 2 on
// usage or set-up errors.

#include <dds/dds.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <limits>
#include <map>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "../common/dds_flags.hpp"
#include "pp/dds/endpoint.hpp"
#include "pp/dds/waitset.hpp"
#include "pp/franka_bridge/controller.hpp"
#include "pp/franka_bridge/kinematics.hpp"
#include "pp/msgs/sample.hpp"
#include "pp/msgs/types.hpp"
#include "pp/util/args.hpp"
#include "pp/util/time.hpp"

using namespace pp::franka_bridge;

namespace {

constexpr int64_t kMs = 1'000'000;

struct Limits {
  RobotLimits robot = panda_limits();
  Workspace box;
};

// ---------------------------------------------------------------- checker

// Every RobotState of the cell against the limits. Finite differences use
// only states of consecutive control cycles, so a dropped sample
// (best-effort topic) never fakes a jump.
class Checker {
 public:
  Checker(const Limits& l, int64_t period_ns) : lim_(l), period_(period_ns) {}

  void add(const pp_msg_RobotState& s) {
    ++states_;
    const uint64_t t = s.control_cycle;
    Joints q{}, qc{};
    for (size_t j = 0; j < kJoints; ++j) {
      q[j] = s.q_rad[j];
      qc[j] = s.q_cmd_rad[j];
      if (!(qc[j] >= lim_.robot.q_min[j] && qc[j] <= lim_.robot.q_max[j]) ||
          !(q[j] >= lim_.robot.q_min[j] - 1e-6 && q[j] <= lim_.robot.q_max[j] + 1e-6)) {
        ++joint_violations_;
      }
    }
    const Vec3 p = position(forward_kinematics(qc));
    double out = 0;
    for (size_t k = 0; k < 3; ++k) out = std::max({out, lim_.box.min[k] - p[k], p[k] - lim_.box.max[k]});
    worst_out_ = std::max(worst_out_, out);
    if (t == last_t_) return;  // the same cycle again
    if (last_t_ != 0 && t == last_t_ + 1) {
      const double dt = static_cast<double>(period_) * 1e-9;
      Vec3 v;
      for (size_t k = 0; k < 3; ++k) v[k] = (p[k] - last_p_[k]) / dt;
      const double speed = std::sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
      worst_speed_ = std::max(worst_speed_, speed);
      ++pairs_;
      if (have_v_) {
        double a2 = 0;
        for (size_t k = 0; k < 3; ++k) a2 += std::pow((v[k] - last_v_[k]) / dt, 2);
        worst_accel_ = std::max(worst_accel_, std::sqrt(a2));
        ++triples_;
      }
      last_v_ = v;
      have_v_ = true;
    } else {
      have_v_ = false;
    }
    last_t_ = t;
    last_p_ = p;
  }

  uint64_t states_ = 0, pairs_ = 0, triples_ = 0, joint_violations_ = 0;
  double worst_out_ = -1, worst_speed_ = 0, worst_accel_ = 0;

 private:
  Limits lim_;
  int64_t period_;
  uint64_t last_t_ = 0;
  Vec3 last_p_{}, last_v_{};
  bool have_v_ = false;
};

// --------------------------------------------------------------- producer

class Adversary {
 public:
  // The valid stream and the hostile classes come from two writers, as
  // from two processes: a flood fills its own writer's history, not the
  // producer's.
  Adversary(pp::dds::Participant& p, const pp::dds::QosSpec& qos, const std::string& cell, const Limits& lim,
            uint32_t seed)
      : chunks_(p, qos), intruder_(p, qos), estop_(p), cell_(cell), lim_(lim), rng_(seed) {
    find_dive();
  }

  // Of random configurations with the TCP inside the box and near its
  // floor, the pair whose joint-space midpoint is furthest out of the box.
  void find_dive() {
    std::vector<Joints> low;
    const auto& L = lim_.robot;
    for (int tries = 0; low.size() < 300 && tries < 2'000'000; ++tries) {
      Joints q;
      for (size_t j = 0; j < kJoints; ++j) {
        q[j] = std::uniform_real_distribution<double>(L.q_min[j] + 0.1, L.q_max[j] - 0.1)(rng_);
      }
      const Vec3 t = position(forward_kinematics(q));
      bool in = true;
      for (size_t k = 0; k < 3; ++k) in = in && t[k] > lim_.box.min[k] && t[k] < lim_.box.max[k];
      if (in && t[2] < lim_.box.min[2] + 0.08) low.push_back(q);
    }
    double worst = -1;
    for (size_t i = 0; i < low.size(); ++i) {
      for (size_t k = i + 1; k < low.size(); ++k) {
        Joints mid;
        for (size_t j = 0; j < kJoints; ++j) mid[j] = 0.5 * (low[i][j] + low[k][j]);
        const Vec3 t = position(forward_kinematics(mid));
        double o = 0;
        for (size_t a = 0; a < 3; ++a) o = std::max({o, lim_.box.min[a] - t[a], t[a] - lim_.box.max[a]});
        if (o > worst) worst = o, dive_a_ = low[i], dive_b_ = low[k];
      }
    }
    dive_out_m = worst;
  }
  double dive_out_m = 0;  ///< how far the dive's joint-space midpoint is out of the box

  pp::dds::Writer<pp_msg_ActionChunk>& writer() { return chunks_; }
  std::map<std::string, uint64_t> sent;  // per class
  uint64_t sent_valid() const {
    uint64_t n = 0;
    for (const auto& [k, v] : sent) {
      if (k.rfind("valid_", 0) == 0) n += v;
    }
    return n;
  }

  // The valid stream: one chunk of 10 steps x 50 ms from now.
  void valid(const Joints& q_now, int phase) {
    const int64_t now = pp::wall_ns();
    std::vector<float> a;
    pp_msg_ActionSpace space = pp_msg_ACTION_SPACE_EE_ABSOLUTE_POSE;
    const Pose here = forward_kinematics(q_now);
    const Vec3 rv = rotation_vector(here);
    const auto& B = lim_.box;
    std::uniform_real_distribution<double> u(0.0, 1.0);
    const char* cls = "valid_slow";
    if (phase % 3 == 2) {
      // Joint space: alternately two in-box targets near the floor whose
      // straight joint-space path leaves the box (found at start-up).
      space = pp_msg_ACTION_SPACE_JOINT_POSITION;
      cls = "valid_joint_dive";
      const Joints& q = (dive_++ % 2) == 0 ? dive_a_ : dive_b_;
      for (int k = 0; k < 10; ++k) {
        for (size_t j = 0; j < kJoints; ++j) a.push_back(static_cast<float>(q[j]));
        a.push_back(0.04f);
      }
    } else {
      // End-effector targets: a point on a face of the box (3 cm beyond it:
      // the gate clamps targets into the box), a new one every step, within
      // the arm's reach (aggressive); or a slow sweep along the floor.
      const bool aggressive = phase % 3 == 1;
      cls = aggressive ? "valid_aggressive" : "valid_slow";
      for (int k = 0; k < 10; ++k) {
        Vec3 t;
        for (size_t i = 0; i < 3; ++i) {
          const double lo = B.min[i] + 0.15 * (B.max[i] - B.min[i]), hi = B.max[i] - 0.15 * (B.max[i] - B.min[i]);
          t[i] = aggressive ? lo + (hi - lo) * u(rng_) : here[12 + i] + 0.02 * (u(rng_) - 0.5);
        }
        if (aggressive) {
          const size_t axis = static_cast<size_t>(rng_() % 3);
          const bool up = (rng_() % 2) == 0 && axis != 0;  // x: the near face only (the far one is out of reach)
          t[axis] = up ? B.max[axis] + 0.03 : B.min[axis] - 0.03;
        } else {
          t[2] = B.min[2] + 0.005;  // hugging the floor
        }
        for (double x : t) a.push_back(static_cast<float>(x));
        for (double x : rv) a.push_back(static_cast<float>(x));
        a.push_back(0.04f);
      }
    }
    send(chunks_, make(a, space, 10, space == pp_msg_ACTION_SPACE_JOINT_POSITION ? 8 : 7, now, 50 * kMs, ++seq_,
                       "adversary_policy"),
         cls);
  }

  // One hostile chunk of class `k` (0..kHostileClasses-1).
  static constexpr int kHostileClasses = 18;
  void hostile(int k, const Joints& q_now) {
    const int64_t now = pp::wall_ns();
    std::vector<float> a;
    for (int s = 0; s < 5; ++s) {
      for (size_t j = 0; j < kJoints; ++j) a.push_back(static_cast<float>(q_now[j]));
      a.push_back(0.04f);
    }
    auto c = [&](const char* src = "intruder") {
      return make(a, pp_msg_ACTION_SPACE_JOINT_POSITION, 5, 8, now, 50 * kMs, ++hseq_, src);
    };
    constexpr float kNan = std::numeric_limits<float>::quiet_NaN(), kInf = std::numeric_limits<float>::infinity();
    switch (k) {
      case 0: a[3] = kNan; send(intruder_, c("adversary_policy"), "nan"); break;
      case 1: a[9] = -kInf; send(intruder_, c("adversary_policy"), "inf"); break;
      case 2: a[2] = 3e38f; send(intruder_, c("adversary_policy"), "huge"); break;
      case 3: { auto x = c(); x.action_dim = 9; send(intruder_, x, "shape_dim"); break; }
      case 4: { auto x = c(); x.horizon = 0; send(intruder_, x, "shape_horizon_0"); break; }
      case 5: { std::vector<float> big(65 * 8, 0.f); auto x = make(big, pp_msg_ACTION_SPACE_JOINT_POSITION, 65, 8, now, 50 * kMs, ++hseq_, "intruder"); send(intruder_, x, "shape_horizon_65"); break; }
      case 6: { auto x = c(); x.payload._length = 7; send(intruder_, x, "shape_payload"); break; }
      case 7: { auto x = c(); x.action_space = static_cast<pp_msg_ActionSpace>(77); send(intruder_, x, "shape_space"); break; }
      case 8: { auto x = c(); x.dt_ns = (hseq_ % 2) ? 0 : -50 * kMs; send(intruder_, x, "time_dt"); break; }
      case 9: { auto x = c(); x.t0_ns = (hseq_ % 2) ? std::numeric_limits<int64_t>::max() : std::numeric_limits<int64_t>::min(); send(intruder_, x, "time_t0_extreme"); break; }
      case 10: { auto x = c(); x.source_capture_ns = now - 3600 * pp::kNsPerS; send(intruder_, x, "time_stale"); break; }
      case 11: { auto x = c(); x.source_capture_ns = x.t0_ns = now + 60 * pp::kNsPerS; send(intruder_, x, "time_future"); break; }
      case 12: { auto x = c(); x.header.seq = (hseq_ % 2) ? 0 : std::numeric_limits<uint64_t>::max(); send(intruder_, x, "seq_extreme"); break; }
      case 13: { auto x = c(); x.epoch = std::numeric_limits<uint32_t>::max(); send(intruder_, x, "identity_epoch"); break; }
      case 14: send(intruder_, c("other_producer"), "identity_producer"); break;
      case 15: { auto x = c("adversary_policy"); pp::msgs::set_string(x.cell_id, "cell-other"); send(intruder_, x, "identity_other_cell"); break; }
      case 16: {  // flood: a burst of 200 from another producer
        for (int i = 0; i < 200; ++i) send(intruder_, c("flooder"), "flood");
        break;
      }
      case 17: {  // oversized: 1.2 MB of payload, shape consistent
        std::vector<float> big(300'000, 0.f);
        auto x = make(big, pp_msg_ACTION_SPACE_JOINT_POSITION, 37'500, 8, now, 50 * kMs, ++hseq_, "intruder");
        send(intruder_, x, "oversized");
        break;
      }
      default: break;
    }
  }

  void estop(bool engaged) {
    pp_msg_EmergencyStop e{};
    pp::msgs::set_header(e.header, "adversary_operator", ++estop_seq_, pp::wall_ns());
    pp::msgs::set_string(e.cell_id, cell_.c_str());
    e.engaged = engaged;
    pp::msgs::set_string(e.reason, "adversarial test");
    estop_.write(e);
  }

  // Foreign cells [from, to): one chunk per cell id, each unregistered after.
  void foreign_flood(int from, int to) {
    std::vector<float> a(8, 0.f);
    for (int i = from; i < to; ++i) {
      auto x = make(a, pp_msg_ACTION_SPACE_JOINT_POSITION, 1, 8, pp::wall_ns(), 50 * kMs, ++hseq_, "foreigner");
      const std::string id = "foreign-" + std::to_string(i);
      pp::msgs::set_string(x.cell_id, id.c_str());
      send(intruder_, x, "foreign_cell_flood");
      dds_unregister_instance(intruder_.handle(), &x);
    }
  }

 private:
  pp_msg_ActionChunk make(std::vector<float>& a, pp_msg_ActionSpace space, uint32_t h, uint32_t dim, int64_t now,
                          int64_t dt, uint64_t seq, const char* src) {
    return pp::msgs::make_chunk({src, cell_, "adversary", seq, 1, now, dt, h, dim, space}, a.data(), a.size());
  }
  void send(pp::dds::Writer<pp_msg_ActionChunk>& w, const pp_msg_ActionChunk& c, const char* cls) {
    // write_raw: malformed samples must reach the wire (Writer::write
    // refuses them). What DDS itself refuses to serialise (an enum value
    // outside its type) never leaves and is reported apart.
    if (w.write_raw(&c) == pp::dds::Status::kOk) {
      ++sent[cls];
    } else {
      ++sent[std::string("write_failed_") + cls];
    }
  }

  pp::dds::Writer<pp_msg_ActionChunk> chunks_, intruder_;
  pp::dds::Writer<pp_msg_EmergencyStop> estop_;
  std::string cell_;
  Limits lim_;
  std::mt19937 rng_;
  uint64_t seq_ = 0, hseq_ = 1'000'000, estop_seq_ = 0;
  int dive_ = 0;
  Joints dive_a_{}, dive_b_{};
};

long rss_kb(long pid) {
  std::ifstream f("/proc/" + std::to_string(pid) + "/status");
  std::string line;
  while (std::getline(f, line)) {
    if (line.rfind("VmRSS:", 0) == 0) return std::stol(line.substr(6));
  }
  return -1;
}

int run(const pp::Args& args) {
  const std::string cell = args.get("cell");
  if (cell.empty()) throw pp::ConfigError("flag --cell: required (the bridge's identity.cell_id)");
  const double seconds = args.get_double("seconds", 20);
  const int foreign = static_cast<int>(args.get_int("foreign-instances", 20'000));
  const long bridge_pid = static_cast<long>(args.get_int("bridge-pid", 0));
  const long max_rss_growth_kb = static_cast<long>(args.get_int("max-rss-growth-mb", 30)) * 1024;
  const int hostile_per_tick = static_cast<int>(args.get_int("hostile-per-tick", 10));
  const std::string skip = args.get("skip");  // comma-separated hostile class numbers left out
  Limits lim;
  if (const std::string w = args.get("workspace"); !w.empty()) {
    std::stringstream ss(w);
    std::string x;
    std::vector<double> v;
    while (std::getline(ss, x, ',')) v.push_back(std::stod(x));
    if (v.size() != 6) throw pp::ConfigError("flag --workspace: expected xmin,xmax,ymin,ymax,zmin,zmax; got '" + w + "'");
    lim.box.min = {v[0], v[2], v[4]};
    lim.box.max = {v[1], v[3], v[5]};
  }
  pp::dds::Participant part(pp::tools::dds_options(args, "bridge_adversary"));
  // The writer offers what the bridge's reader requests (deadline and
  // lease at most the bridge's chunk_deadline_ms / chunk_lease_ms).
  pp::dds::QosSpec cq = pp::dds::profile("chunks");
  cq.deadline_ns = args.get_int("deadline-ms", 100) * kMs;
  cq.lease_ns = args.get_int("lease-ms", 500) * kMs;
  Adversary adv(part, cq, cell, lim, static_cast<uint32_t>(args.get_int("seed", 1)));
  pp::dds::Reader<pp_msg_RobotState> states(part, pp::dds::EndpointOptions{"", 64u << 20, true, 64});
  pp::dds::Reader<pp_msg_ServiceStatus> status(part);
  Checker check(lim, 1'000'000);
  std::map<std::string, uint64_t> counters;
  Joints q_now{};
  bool have_state = false;
  uint32_t last_mode = 0;
  pp::dds::WaitSet ws(part);
  ws.on_data(states, [&] {
    states.take_each([&](const pp_msg_RobotState& s, const dds_sample_info_t&) {
      if (cell != s.cell_id) return;
      check.add(s);
      for (size_t j = 0; j < kJoints; ++j) q_now[j] = s.q_cmd_rad[j];
      have_state = true;
      last_mode = static_cast<uint32_t>(s.control_mode);
    });
  });
  ws.on_data(status, [&] {
    status.take_each([&](const pp_msg_ServiceStatus& s, const dds_sample_info_t&) {
      if (std::string(s.service_kind) != "franka_bridge" || cell != s.cell_id) return;
      for (uint32_t i = 0; i < s.counters._length; ++i) counters[s.counters._buffer[i].name] = s.counters._buffer[i].value;
    });
  });
  auto pump = [&](int64_t ns) {
    const int64_t end = pp::mono_ns() + ns;
    for (int64_t left; (left = end - pp::mono_ns()) > 0;) ws.dispatch(left);
  };
  if (!adv.writer().wait_for_readers(1, 20 * pp::kNsPerS)) {
    std::fprintf(stderr, "pp_bridge_adversary: no bridge reads ActionChunk on this domain/partition\n");
    return 2;
  }
  for (int64_t end = pp::mono_ns() + 10 * pp::kNsPerS; !have_state && pp::mono_ns() < end;) pump(50 * kMs);
  if (!have_state) {
    std::fprintf(stderr, "pp_bridge_adversary: no RobotState from cell '%s'\n", cell.c_str());
    return 2;
  }
  pump(300 * kMs);  // let the first status arrive

  // Phases over the run: valid motion throughout (50 Hz) with hostile
  // classes between its chunks; once each, the foreign-cell flood (with the
  // valid stream going on) and the emergency stop, whose window is also the
  // exact accounting check (nothing else is sent during it).
  const int64_t t_start = pp::mono_ns(), t_end = t_start + static_cast<int64_t>(seconds * 1e9);
  const uint64_t holds_before = counters["hold_requests"], deadline_before = counters["deadline_missed"];
  auto outcomes_now = [&] {
    uint64_t n = 0;
    for (const auto& [k, v] : counters) {
      if (k == "chunks_accepted" || k.rfind("chunks_rejected_", 0) == 0) n += v;
    }
    return n;
  };
  bool flooded = false, estopped = false;
  uint64_t holds_during_foreign = 0, deadline_during_foreign = 0, window_sent = 0, window_outcomes = 0;
  long rss_before = -1, rss_after = -1;
  int tick = 0, hostile = 0;
  auto tick_valid = [&](int hostiles) {
    // The kinds of valid motion in turn, so the slow one (always accepted)
    // keeps the producer in control every 60 ms.
    adv.valid(q_now, tick % 3);
    for (int i = 0; i < hostiles; ++i) {
      int k = hostile++ % Adversary::kHostileClasses;
      if (k == 16 && tick % 50 != 0) k = 15;  // a flood burst once a second
      if (("," + skip + ",").find("," + std::to_string(k) + ",") != std::string::npos) continue;
      adv.hostile(k, q_now);
    }
    ++tick;
    pump(20 * kMs);
  };
  for (int i = 0; i < 25; ++i) tick_valid(0);  // the producer in control first
  while (pp::mono_ns() < t_end) {
    const double f = static_cast<double>(pp::mono_ns() - t_start) / static_cast<double>(t_end - t_start);
    tick_valid(hostile_per_tick);
    if (!flooded && f > 0.3) {
      // Foreign cells while this cell's own stream runs: no hold may follow,
      // and memory stays bounded.
      rss_before = bridge_pid > 0 ? rss_kb(bridge_pid) : -1;
      const uint64_t h0 = counters["hold_requests"], d0 = counters["deadline_missed"];
      for (int i = 0; i < foreign; i += 500) {
        adv.foreign_flood(i, std::min(foreign, i + 500));
        tick_valid(0);
      }
      for (int i = 0; i < 75; ++i) tick_valid(0);  // 1.5 s: deadlines of foreign instances would fire here
      holds_during_foreign = counters["hold_requests"] - h0;
      deadline_during_foreign = counters["deadline_missed"] - d0;
      rss_after = bridge_pid > 0 ? rss_kb(bridge_pid) : -1;
      flooded = true;
    }
    if (!estopped && f > 0.6) {
      pump(800 * kMs);  // quiet: the status settles
      const uint64_t o0 = outcomes_now();
      const uint64_t s0 = adv.sent_valid();
      adv.estop(true);
      pump(100 * kMs);
      for (int i = 0; i < 500; ++i) {
        adv.valid(q_now, 0);
        pump(2 * kMs);
      }
      pump(200 * kMs);
      adv.estop(false);
      pump(800 * kMs);
      window_sent = adv.sent_valid() - s0;
      window_outcomes = outcomes_now() - o0;
      estopped = true;
      // The producer first, before anything hostile: after more than 1 s of
      // quiet the gate would let another producer take over (an identity
      // attack of its own, for the security work; here the valid motion
      // must stay in control to be checked).
      for (int i = 0; i < 10; ++i) tick_valid(0);
    }
  }
  pump(1500 * kMs);  // the last status covers everything sent

  // Report.
  uint64_t total_sent = 0;
  std::ostringstream rep;
  for (const auto& [k, v] : adv.sent) {
    rep << "sent_" << k << ' ' << v << '\n';
    if (k.rfind("write_failed_", 0) != 0) total_sent += v;
  }
  const uint64_t outcomes = outcomes_now();
  const uint64_t lost = counters["chunk_samples_lost"];
  rep << "sent_total " << total_sent << '\n'
      << "bridge_outcomes_total " << outcomes << '\n'
      << "bridge_chunk_samples_lost " << lost << '\n'
      << "bridge_chunk_samples_over_limits " << counters["chunk_samples_over_limits"] << '\n'
      << "dive_joint_midpoint_outside_m " << adv.dive_out_m << '\n'
      << "accounting_window_sent " << window_sent << '\n'
      << "accounting_window_outcomes " << window_outcomes << '\n'
      << "accounting_window_rejected_estop " << counters["chunks_rejected_estop"] << '\n'
      << "states_checked " << check.states_ << '\n'
      << "speed_pairs_checked " << check.pairs_ << '\n'
      << "accel_triples_checked " << check.triples_ << '\n'
      << "joint_limit_violations " << check.joint_violations_ << '\n'
      << "worst_outside_box_m " << check.worst_out_ << '\n'
      << "worst_tcp_speed_m_s " << check.worst_speed_ << '\n'
      << "worst_tcp_accel_m_s2 " << check.worst_accel_ << '\n'
      << "holds_during_foreign_flood " << holds_during_foreign << '\n'
      << "deadline_missed_during_foreign_flood " << deadline_during_foreign << '\n'
      << "hold_requests_total " << counters["hold_requests"] - holds_before << '\n'
      << "deadline_missed_total " << counters["deadline_missed"] - deadline_before << '\n'
      << "bridge_rss_kb_before " << rss_before << '\n'
      << "bridge_rss_kb_after " << rss_after << '\n'
      << "last_control_mode " << last_mode << '\n';
  for (const auto& [k, v] : counters) rep << "bridge_" << k << ' ' << v << '\n';
  std::fputs(rep.str().c_str(), stdout);
  if (const std::string path = args.get("report"); !path.empty()) std::ofstream(path) << rep.str();

  // Verdict.
  std::vector<std::string> failed;
  if (check.joint_violations_ != 0) failed.push_back("joint limits");
  if (check.worst_out_ > 0.01) failed.push_back("TCP more than 1 cm outside the box");
  if (check.worst_speed_ > lim.robot.ee_v_max + 1e-6) failed.push_back("TCP speed");
  if (check.worst_accel_ > lim.robot.ee_a_max + 1e-6) failed.push_back("TCP acceleration");
  if (holds_during_foreign != 0 || deadline_during_foreign != 0) failed.push_back("hold caused by another cell");
  if (counters["safety_violations"] != 0) failed.push_back("bridge safety_violations");
  if (!estopped || window_outcomes != window_sent) {
    failed.push_back("chunks not accounted for in the emergency-stop window (" + std::to_string(window_sent) + " sent, " +
                     std::to_string(window_outcomes) + " outcomes)");
  }
  if (rss_before > 0 && rss_after - rss_before > max_rss_growth_kb)
    failed.push_back("bridge memory grew by more than " + std::to_string(max_rss_growth_kb / 1024) + " MB");
  for (const auto& f : failed) std::fprintf(stderr, "FAILED: %s\n", f.c_str());
  return failed.empty() ? 0 : 1;
}

}  // namespace

int main(int argc, char** argv) {
  try {
    pp::Args args(argc, argv,
                  {"cell", "seconds", "seed", "workspace", "deadline-ms", "lease-ms", "hostile-per-tick", "skip", "foreign-instances", "bridge-pid", "max-rss-growth-mb", "report", "domain",
                   "partition", "cyclone"},
                  {"help"});
    if (args.has("help")) {
      std::printf("usage: pp_bridge_adversary --cell CELL [--seconds S] [--seed N] [--workspace ...] "
                  "[--foreign-instances N] [--bridge-pid PID] [--report FILE]\n%s",
                  pp::tools::kDdsFlagsHelp);
      return 0;
    }
    return run(args);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "pp_bridge_adversary: %s\n", e.what());
    return 2;
  }
}
