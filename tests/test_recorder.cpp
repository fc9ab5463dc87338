// The recorder: the alignment rule in process; pp_record as a real process
// over DDS against a scripted cell (out-of-order frames, a camera that
// stops, a full disk) and against the simulated cell (kill -9 mid-episode).

#include <gtest/gtest.h>
#include <signal.h>

#include <cstring>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <thread>

#include "pp/dds/endpoint.hpp"
#include "pp/dds/participant.hpp"
#include "pp/h5/h5.hpp"
#include "pp/msgs/sample.hpp"
#include "pp/msgs/sim_types.hpp"
#include "pp/msgs/types.hpp"
#include "pp/recorder/aligner.hpp"
#include "pp/util/process.hpp"
#include "pp/util/time.hpp"
#include "support.hpp"

namespace {

namespace fs = std::filesystem;
using pp::recorder::Aligner;
using pp::recorder::AlignOptions;
using pp::recorder::Chunk;
using pp::recorder::Frame;
using pp::recorder::Sample;
using pp::recorder::State;

constexpr int64_t kMs = 1'000'000;

Frame frame(int64_t t, uint8_t v) {
  Frame f;
  f.capture_ns = t;
  f.width = 2;
  f.height = 2;
  f.rgb.assign(12, v);
  return f;
}

State state(int64_t t, uint64_t chunk) {
  State s;
  s.stamp_ns = t;
  s.active_chunk_seq = chunk;
  s.q[0] = static_cast<double>(t) * 1e-9;
  return s;
}

Chunk chunk(uint64_t seq, int64_t t0, float base) {
  Chunk c;
  c.seq = seq;
  c.t0_ns = t0;
  c.dt_ns = 100 * kMs;
  c.horizon = 3;
  c.dim = 2;
  c.payload = {base, 0, base + 1, 10, base + 2, 20};
  return c;
}

TEST(Recorder, AlignerSortsFramesWithinTheWindowAndDropsLateOnes) {
  Aligner a({"front", "wrist"}, AlignOptions{});
  a.begin(1000 * kMs);
  a.add_chunk(chunk(1, 1000 * kMs, 0));
  std::vector<Sample> out;
  std::vector<std::pair<uint8_t, uint8_t>> pixels;
  auto collect = [&](const Sample& s) {
    out.push_back(s);
    pixels.emplace_back(s.frames[0]->rgb[0], s.frames[1]->rgb[0]);
  };
  // Wrist frames in swapped pairs, front frames in order; states at 10 ms.
  for (int k = 0; k < 10; ++k) {
    const int64_t t = (1000 + 100 * k) * kMs;
    a.add_frame(0, frame(t, static_cast<uint8_t>(k)));
    const int j = k % 2 == 0 ? k + 1 : k - 1;
    a.add_frame(1, frame((1000 + 100 * j) * kMs, static_cast<uint8_t>(100 + j)));
    for (int s = 0; s < 10; ++s) a.add_state(state(t + s * 10 * kMs, 1));
    a.poll(collect);
  }
  a.add_frame(1, frame(1000 * kMs, 7));  // long decided: dropped
  a.poll(collect, true, 1900 * kMs);
  ASSERT_EQ(out.size(), 10u);
  for (int k = 0; k < 10; ++k) {
    EXPECT_EQ(out[k].t_ns, (1000 + 100 * k) * kMs);
    EXPECT_EQ(pixels[k].first, k);
    EXPECT_EQ(pixels[k].second, 100 + k) << "sample " << k << " got another wrist frame";
  }
  EXPECT_EQ(a.counters().late, 1u);
  EXPECT_FALSE(a.camera_stopped());
}

TEST(Recorder, AlignerInterpolatesTheExecutingChunkAndHoldsWithoutOne) {
  const Chunk c = chunk(5, 0, 1.0f);
  EXPECT_FLOAT_EQ(Aligner::action_at(c, 0)[0], 1.0f);
  EXPECT_FLOAT_EQ(Aligner::action_at(c, 50 * kMs)[0], 1.5f);
  EXPECT_FLOAT_EQ(Aligner::action_at(c, 150 * kMs)[1], 15.0f);
  EXPECT_FLOAT_EQ(Aligner::action_at(c, 900 * kMs)[0], 3.0f);   // held past the end
  EXPECT_FLOAT_EQ(Aligner::action_at(c, -50 * kMs)[0], 1.0f);  // before t0: the first row

  Aligner a({"front"}, AlignOptions{});
  a.begin(0);
  a.add_chunk(chunk(5, 0, 1.0f));
  std::vector<Sample> out;
  a.add_frame(0, frame(0, 0));
  a.add_state(state(0, 0));            // before any chunk executes: skipped
  a.add_frame(0, frame(100 * kMs, 1));
  a.add_state(state(100 * kMs, 5));    // chunk 5 at 100 ms: row 1
  a.add_frame(0, frame(200 * kMs, 2));
  a.add_state(state(200 * kMs, 0));    // holding: the previous action
  a.add_frame(0, frame(300 * kMs, 3));
  a.add_state(state(300 * kMs, 9));    // a chunk never received: skipped
  a.poll([&](const Sample& s) { out.push_back(s); }, true, 1000 * kMs);
  ASSERT_EQ(out.size(), 2u);
  EXPECT_FLOAT_EQ(out[0].action[0], 2.0f);
  EXPECT_EQ(out[0].chunk_seq, 5u);
  EXPECT_FLOAT_EQ(out[1].action[0], 2.0f);
  EXPECT_EQ(out[1].chunk_seq, 0u);
  EXPECT_EQ(a.counters().no_chunk, 2u);
}

TEST(Recorder, AlignerReportsACameraThatStops) {
  Aligner a({"front", "wrist"}, AlignOptions{});
  a.begin(0);
  for (int k = 0; k < 30; ++k) {
    const int64_t t = 100 * k * kMs;
    a.add_frame(0, frame(t, 0));
    if (k < 10) a.add_frame(1, frame(t, 0));
    a.add_state(state(t, 0));
  }
  ASSERT_TRUE(a.camera_stopped());
  EXPECT_NE(a.camera_stopped()->find("camera wrist"), std::string::npos) << *a.camera_stopped();
  // Nothing moves (a paused world) is not a stopped camera.
  Aligner b({"front", "wrist"}, AlignOptions{});
  b.begin(0);
  b.add_frame(0, frame(0, 0));
  b.add_frame(1, frame(0, 0));
  EXPECT_FALSE(b.camera_stopped());
}

// A scripted cell over DDS: camera frames of two cameras, robot states,
// one chunk per sample and episode events, at synthetic stamps.
struct ScriptedCell {
  pp::dds::Participant part;
  pp::dds::Writer<pp_msg_CameraFrame> frames;
  pp::dds::Writer<pp_msg_RobotState> states;
  pp::dds::Writer<pp_msg_ActionChunk> chunks;
  pp::dds::Writer<pp_msg_EpisodeEvent> events;
  uint64_t chunk_seq = 0, frame_seq = 0, state_seq = 0;
  int size = 32;

  static pp::dds::QosSpec depth(const char* profile, int d) {
    pp::dds::QosSpec q = pp::dds::profile(profile);
    q.depth = d;
    return q;
  }
  explicit ScriptedCell(const pp::dds::ParticipantOptions& o)
      : part(o),
        frames(part, depth("frames", 64)),
        states(part, depth("state", 64)),
        chunks(part, depth("chunks", 64)),
        events(part, depth("commands", 64)) {}

  bool wait_for_recorder() {
    return frames.wait_for_readers(1, 10'000 * kMs) && states.wait_for_readers(1, 10'000 * kMs) &&
           chunks.wait_for_readers(1, 10'000 * kMs) && events.wait_for_readers(1, 10'000 * kMs);
  }
  void event(uint64_t id, pp_msg_EpisodeEventKind kind, int64_t start, int64_t end) {
    pp_msg_EpisodeEvent e{};
    pp::msgs::set_header(e.header, "script", id * 2 + (kind == pp_msg_EPISODE_EVENT_END ? 1 : 0), end);
    pp::msgs::set_string(e.cell_id, "cell0");
    pp::msgs::set_string(e.task, "scripted");
    e.episode_id = id;
    e.seed = id;
    e.kind = kind;
    e.success = true;
    e.start_ns = start;
    e.end_ns = end;
    pp::msgs::set_string(e.reason, "success");
    events.write(e);
  }
  void frame(const char* cam, int64_t t, uint8_t v) {
    std::vector<uint8_t> px(static_cast<size_t>(size * size * 3), v);
    pp_msg_CameraFrame f{};
    pp::msgs::set_header(f.header, "script", ++frame_seq, t);
    pp::msgs::set_string(f.camera_id, std::string("cell0/") + cam);
    f.capture_ns = t;
    f.width = static_cast<uint32_t>(size);
    f.height = static_cast<uint32_t>(size);
    f.encoding = pp_msg_IMAGE_ENCODING_RAW_RGB8;
    pp::msgs::borrow(f.data, px.data(), px.size());
    frames.write(f);
  }
  void state(int64_t t, uint64_t active) {
    pp_msg_RobotState s{};
    pp::msgs::set_header(s.header, "script", ++state_seq, t);
    pp::msgs::set_string(s.cell_id, "cell0");
    s.q_rad[0] = static_cast<double>(t % 1000000000) * 1e-9;
    s.O_T_EE[0] = s.O_T_EE[5] = s.O_T_EE[10] = s.O_T_EE[15] = 1;
    s.gripper_width_m = 0.08;
    s.active_chunk_seq = active;
    states.write(s);
  }
  uint64_t chunk(int64_t t0) {
    std::vector<float> p(5 * 7);
    for (int k = 0; k < 5; ++k) p[static_cast<size_t>(k * 7)] = static_cast<float>(chunk_seq + 1) + 0.1f * k;
    pp::msgs::ChunkFields f;
    f.source_id = "script";
    f.cell_id = "cell0";
    f.policy_id = "scripted";
    f.seq = ++chunk_seq;
    f.t0_ns = t0;
    f.dt_ns = 100 * kMs;
    f.horizon = 5;
    f.action_dim = 7;
    f.space = pp_msg_ACTION_SPACE_EE_ABSOLUTE_POSE;
    chunks.write(pp::msgs::make_chunk(f, p.data(), p.size()));
    return f.seq;
  }
  // An episode of n samples at 10 Hz (stamp time) from `start`; the wrist
  // camera's frames come in swapped pairs, and stop after `wrist_until`.
  void episode(uint64_t id, int64_t start, int n, int wrist_until = 1 << 30) {
    event(id, pp_msg_EPISODE_EVENT_START, start, 0);
    std::this_thread::sleep_for(std::chrono::nanoseconds(50 * kMs));
    for (int k = 0; k < n; ++k) {
      const int64_t t = start + 100 * k * kMs;
      const uint64_t c = chunk(t);
      frame("front", t, static_cast<uint8_t>(k));
      const int j = k % 2 == 0 ? std::min(k + 1, n - 1) : k - 1;
      if (j < wrist_until) frame("wrist", start + 100 * j * kMs, static_cast<uint8_t>(j));
      for (int s = 0; s < 10; ++s) state(t + s * 10 * kMs, c);
      std::this_thread::sleep_for(std::chrono::nanoseconds(4 * kMs));
    }
    // The last sample's later states (the recorder decides with them).
    for (int s = 0; s < 40; ++s) state(start + (100 * n + s * 10) * kMs, 0);
    event(id, pp_msg_EPISODE_EVENT_END, start, start + 100 * (n - 1) * kMs);
    std::this_thread::sleep_for(std::chrono::nanoseconds(50 * kMs));
  }
};

std::vector<std::string> record_args(const pp::dds::ParticipantOptions& o, const std::string& out, int episodes) {
  std::vector<std::string> a = {PP_TEST_RECORD, "--out", out, "--cameras", "front,wrist", "--episodes",
                                std::to_string(episodes), "--no-progress"};
  for (const auto& s : pp::test::dds_args(o)) a.push_back(s);
  return a;
}

std::string slurp(const std::string& p) {
  std::ifstream in(p);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

std::vector<uint8_t> read_u8(const pp::h5::File& f, const std::string& path) { return f.read(path, pp::h5::Type::kU8); }

TEST(Recorder, RecordsAScriptedCellOverDdsSortingOutOfOrderFramesAndSetsAsideAStoppedCamera) {
  const std::string dir = pp::test::temp_dir();
  const auto o = pp::test::isolated("script");
  pp::ChildProcess rec(record_args(o, dir + "/ds", 2), dir + "/record.log");
  ScriptedCell cell(o);
  ASSERT_TRUE(cell.wait_for_recorder()) << slurp(dir + "/record.log");
  std::this_thread::sleep_for(std::chrono::nanoseconds(300 * kMs));
  const int64_t base = 1'700'000'000'000'000'000;
  cell.episode(1, base, 30);
  cell.episode(2, base + 10'000 * kMs, 30, /*wrist stops after*/ 8);
  cell.episode(3, base + 20'000 * kMs, 20);
  ASSERT_TRUE(rec.wait_for(15000)) << slurp(dir + "/record.log");
  EXPECT_EQ(rec.exit_code(), 0) << slurp(dir + "/record.log");
  const std::string log = slurp(dir + "/record.log");

  pp::h5::File idx(dir + "/ds/dataset.hdf5", pp::h5::File::Mode::kRead);
  const pp::h5::Group data = idx.root().open_group("data");
  EXPECT_EQ(data.children(), (std::vector<std::string>{"demo_0", "demo_2"})) << log;
  EXPECT_EQ(data.attr_int("total"), 30 + 20);
  EXPECT_EQ(data.attr_string("cameras"), "[\"front\",\"wrist\"]");
  // Through the index's links: every sample pairs the front and wrist frame of
  // the same instant although the wrist frames arrived in swapped pairs.
  const auto front = read_u8(idx, "data/demo_0/obs/front_image");
  const auto wrist = read_u8(idx, "data/demo_0/obs/wrist_image");
  ASSERT_EQ(front.size(), 30u * 32 * 32 * 3);
  for (size_t k = 0; k < 30; ++k) {
    EXPECT_EQ(front[k * 32 * 32 * 3], k);
    EXPECT_EQ(wrist[k * 32 * 32 * 3], k) << "sample " << k;
  }
  const auto stamps = idx.read("data/demo_0/stamps/capture_ns", pp::h5::Type::kI64);
  const auto* t = reinterpret_cast<const int64_t*>(stamps.data());
  for (size_t k = 1; k < 30; ++k) EXPECT_EQ(t[k] - t[k - 1], 100 * kMs);
  // Actions: the chunk published at each sample, its first row.
  const auto act = idx.read("data/demo_0/actions", pp::h5::Type::kF32);
  const auto* a = reinterpret_cast<const float*>(act.data());
  for (size_t k = 0; k < 30; ++k) EXPECT_NEAR(a[k * 7], static_cast<float>(k + 1), 1e-5) << "sample " << k;
  const pp::h5::Group d0 = data.open_group("demo_0");
  EXPECT_EQ(d0.attr_int("num_samples"), 30);
  EXPECT_EQ(d0.attr_string("action_space"), "ee_absolute_pose");
  EXPECT_EQ(d0.attr_string("producer"), "script");
  // The episode whose wrist camera stopped is kept aside with the reason.
  ASSERT_TRUE(fs::exists(dir + "/ds/discarded/demo_1.hdf5")) << log;
  pp::h5::File dis(dir + "/ds/discarded/demo_1.hdf5", pp::h5::File::Mode::kRead);
  EXPECT_NE(dis.root().attr_string("pp_discarded").find("camera wrist"), std::string::npos);
  EXPECT_NE(log.find("discarded"), std::string::npos) << log;
}

TEST(Recorder, FullDiskStopsWithAClearErrorAndKeepsTheFinishedEpisodes) {
  const std::string dir = pp::test::temp_dir();
  if (std::system("unshare -m true 2>/dev/null") != 0) {
    GTEST_SKIP() << "needs a mount namespace (unshare -m: root or CAP_SYS_ADMIN) for a small tmpfs";
  }
  const auto o = pp::test::isolated("script");
  // pp_record on a 1.5 MB tmpfs in its own mount namespace; afterwards the
  // shell copies what is there out for the checks.
  std::string cmd = "mkdir -p " + dir + "/mnt " + dir + "/copy && mount -t tmpfs -o size=1536k tmpfs " + dir +
                    "/mnt && ";
  for (const auto& s : record_args(o, dir + "/mnt/ds", 4)) cmd += "'" + s + "' ";
  cmd += "; rc=$?; cp -a " + dir + "/mnt/. " + dir + "/copy/; exit $rc";
  pp::ChildProcess rec({"/usr/bin/unshare", "-m", "--propagation", "private", "/bin/sh", "-c", cmd}, dir + "/record.log");
  ScriptedCell cell(o);
  cell.size = 64;  // 24.6 kB per sample: an episode of 25 is 0.6 MB
  ASSERT_TRUE(cell.wait_for_recorder()) << slurp(dir + "/record.log");
  std::this_thread::sleep_for(std::chrono::nanoseconds(300 * kMs));
  const int64_t base = 1'700'000'000'000'000'000;
  for (int e = 0; e < 4 && rec.running(); ++e) cell.episode(static_cast<uint64_t>(e + 1), base + e * 10'000 * kMs, 25);
  ASSERT_TRUE(rec.wait_for(15000)) << slurp(dir + "/record.log");
  const std::string log = slurp(dir + "/record.log");
  EXPECT_EQ(rec.exit_code(), 1) << log;
  EXPECT_NE(log.find("No space left on device"), std::string::npos) << log;
  EXPECT_NE(log.find("finished episodes"), std::string::npos) << log;
  // Every episode the index links is complete and readable.
  pp::h5::File idx(dir + "/copy/ds/dataset.hdf5", pp::h5::File::Mode::kRead);
  const pp::h5::Group data = idx.root().open_group("data");
  const auto demos = data.children();
  EXPECT_GE(demos.size(), 1u) << log;
  EXPECT_LT(demos.size(), 4u) << log;
  for (const auto& d : demos) {
    const int64_t n = data.open_group(d).attr_int("num_samples");
    EXPECT_EQ(n, 25);
    EXPECT_EQ(idx.info("data/" + d + "/obs/wrist_image").dims[0], n);
    EXPECT_EQ(read_u8(idx, "data/" + d + "/obs/front_image").size(), static_cast<size_t>(n) * 64 * 64 * 3);
  }
  // The failed episode's partial file was removed (the space is free again).
  for (const auto& e : fs::directory_iterator(dir + "/copy/ds/episodes")) {
    EXPECT_EQ(e.path().filename().string().find(".partial"), std::string::npos) << e.path();
  }
}

}  // namespace

namespace {

// The simulated cell (world, bridge, expert) and pp_record: kill -9 during
// an episode loses that episode only; a restarted recorder continues.
TEST(Recorder, KilledMidEpisodeLosesOnlyThatEpisodeAndARestartContinues) {
  const std::string dir = pp::test::temp_dir();
  const auto o = pp::test::isolated("test");
  std::string dds = "dds { domain_id: " + std::to_string(o.domain_id) + " partition: \"" + o.partition +
                    "\" cyclone_config: \"" + o.cyclone_config + "\" }\nlog { level: \"info\" }\n";
  auto write = [&](const std::string& name, const std::string& text) {
    std::ofstream(dir + "/" + name + ".pbtxt") << text;
    return dir + "/" + name + ".pbtxt";
  };
  const std::string world = write("world", "identity { service_id: \"world\" cell_id: \"cell0\" }\n" + dds +
                                              "task: \"push_cube\"\nepisodes: 8\nmin_frame_readers: 1\n"
                                              "cameras { name: \"front\" width: 64 height: 64 }\n"
                                              "cameras { name: \"wrist\" width: 64 height: 64 }\n");
  const std::string bridge = write("bridge", "identity { service_id: \"bridge\" cell_id: \"cell0\" }\n" + dds +
                                                "backend: SIM_WORLD\nreceding_steps: 2\nmax_chunk_age_ms: 300\n"
                                                "chunk_deadline_ms: 2000\nchunk_lease_ms: 3000\nstate_rate_hz: 1000\n"
                                                "workspace { x_min_m: 0.25 x_max_m: 0.75 y_min_m: -0.35 y_max_m: 0.35 "
                                                "z_min_m: 0.01 z_max_m: 0.70 }\n");
  const std::string expert = write("expert", "identity { service_id: \"expert\" cell_id: \"cell0\" }\n" + dds +
                                                "chunk_lease_ms: 3000\n");
  const std::string ds = dir + "/ds";
  auto rec = std::make_unique<pp::ChildProcess>(record_args(o, ds, 0), dir + "/record1.log");
  pp::ChildProcess b({PP_TEST_FRANKA_BRIDGE, "--config", bridge}, dir + "/bridge.log");
  pp::ChildProcess e({PP_TEST_SIM_EXPERT, "--config", expert}, dir + "/expert.log");
  std::this_thread::sleep_for(std::chrono::milliseconds(500));
  pp::ChildProcess w({PP_TEST_SIM_WORLD, "--config", world}, dir + "/world.log");
  // Once demo_0 is written and demo_1 is under way: kill -9.
  const int64_t until = pp::mono_ns() + 60'000 * kMs;
  while (pp::mono_ns() < until &&
         !(fs::exists(ds + "/episodes/demo_0.hdf5") && fs::exists(ds + "/episodes/.demo_1.hdf5.partial"))) {
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
  ASSERT_TRUE(fs::exists(ds + "/episodes/.demo_1.hdf5.partial")) << slurp(dir + "/record1.log") << slurp(dir + "/world.log");
  std::this_thread::sleep_for(std::chrono::milliseconds(150));
  rec->signal(SIGKILL);
  ASSERT_TRUE(rec->wait_for(5000));
  {
    pp::h5::File idx(ds + "/dataset.hdf5", pp::h5::File::Mode::kRead);
    const pp::h5::Group data = idx.root().open_group("data");
    EXPECT_EQ(data.children(), std::vector<std::string>{"demo_0"});
    const int64_t n = data.open_group("demo_0").attr_int("num_samples");
    EXPECT_GT(n, 30);
    EXPECT_EQ(data.attr_int("total"), n);
    EXPECT_EQ(idx.info("data/demo_0/obs/front_image").dims, (std::vector<int64_t>{n, 64, 64, 3}));
    EXPECT_EQ(idx.info("data/demo_0/actions").dims, (std::vector<int64_t>{n, 7}));
    EXPECT_EQ(read_u8(idx, "data/demo_0/obs/wrist_image").size(), static_cast<size_t>(n) * 64 * 64 * 3);
  }
  // A new recorder on the same folder: the killed episode's file stays, the
  // numbering goes on after it, the index links both finished episodes.
  pp::ChildProcess rec2(record_args(o, ds, 1), dir + "/record2.log");
  ASSERT_TRUE(rec2.wait_for(90000)) << slurp(dir + "/record2.log");
  EXPECT_EQ(rec2.exit_code(), 0) << slurp(dir + "/record2.log");
  const std::string log2 = slurp(dir + "/record2.log");
  EXPECT_NE(log2.find(".demo_1.hdf5.partial: an episode a stopped recorder did not finish"), std::string::npos) << log2;
  EXPECT_TRUE(fs::exists(ds + "/episodes/.demo_1.hdf5.partial"));
  pp::h5::File idx(ds + "/dataset.hdf5", pp::h5::File::Mode::kRead);
  const auto demos = idx.root().open_group("data").children();
  ASSERT_EQ(demos.size(), 2u) << log2;
  EXPECT_EQ(demos[0], "demo_0");
  EXPECT_NE(demos[1], "demo_1");
  EXPECT_GT(idx.root().open_group("data").open_group(demos[1]).attr_int("num_samples"), 30);
}

}  // namespace

namespace {

// A small dataset in the recorder's layout written here, then broken in
// the ways the bad-input rules name.
void write_dataset(const std::string& dir, int64_t n, int64_t wrist_rows) {
  fs::create_directories(dir);
  pp::h5::File f(dir + "/dataset.hdf5", pp::h5::File::Mode::kCreate);
  pp::h5::Group d = f.root().create_group("data");
  d.set_attr("pp_format", std::string("pp_dataset"));
  d.set_attr("pp_dataset_id", std::string("00000000000000aa"));
  d.set_attr("cameras", std::string("[\"front\",\"wrist\"]"));
  pp::h5::Group demo = d.create_group("demo_0");
  demo.set_attr("num_samples", n);
  pp::h5::Group obs = demo.create_group("obs");
  std::vector<uint8_t> px(static_cast<size_t>(n * 8 * 8 * 3), 100);
  obs.write("front_image", pp::h5::Type::kU8, {n, 8, 8, 3}, px.data());
  obs.write("wrist_image", pp::h5::Type::kU8, {wrist_rows, 8, 8, 3}, px.data());
  demo = {};
  obs = {};
  d = {};
  f.close();
}

TEST(Recorder, EncodeAndRecordRefuseForeignFilesTruncatedEpisodesAndOverwrites) {
  const std::string dir = pp::test::temp_dir();
  const std::string enc = std::string(PP_TEST_PP_ENCODE) + " --model " + PP_TEST_DEMO_MODELS_DIR + "/dinov2-small-demo --dataset ";
  std::string out;
  // Not HDF5.
  fs::create_directories(dir + "/text");
  std::ofstream(dir + "/text/dataset.hdf5") << "not a dataset\n";
  EXPECT_EQ(pp::test::run_command(enc + dir + "/text/dataset.hdf5", &out), 2) << out;
  EXPECT_NE(out.find(dir + "/text/dataset.hdf5: not an HDF5 file"), std::string::npos) << out;
  // HDF5 of someone else.
  fs::create_directories(dir + "/foreign");
  {
    pp::h5::File f(dir + "/foreign/dataset.hdf5", pp::h5::File::Mode::kCreate);
    f.root().create_group("data");
    f.close();
  }
  out.clear();
  EXPECT_EQ(pp::test::run_command(enc + dir + "/foreign/dataset.hdf5", &out), 2) << out;
  EXPECT_NE(out.find("data: attribute pp_format: expected 'pp_dataset', found none"), std::string::npos) << out;
  // pp_record does not write into it either.
  out.clear();
  EXPECT_EQ(pp::test::run_command(std::string(PP_TEST_RECORD) + " --out " + dir + "/foreign --cameras front", &out), 1) << out;
  EXPECT_NE(out.find("not written by pp_record"), std::string::npos) << out;
  // A truncated episode: the wrist camera has 3 of 5 rows.
  write_dataset(dir + "/short", 5, 3);
  out.clear();
  EXPECT_EQ(pp::test::run_command(enc + dir + "/short/dataset.hdf5", &out), 2) << out;
  EXPECT_NE(out.find("data/demo_0/obs/wrist_image: expected shape [5, 8, 8, 3]"), std::string::npos) << out;
  EXPECT_NE(out.find("got [3, 8, 8, 3]"), std::string::npos) << out;
  EXPECT_FALSE(fs::exists(dir + "/short/features_dinov2-small-demo.hdf5"));
  // A good one encodes; a second run does not overwrite without --force.
  write_dataset(dir + "/good", 2, 2);
  out.clear();
  ASSERT_EQ(pp::test::run_command(enc + dir + "/good/dataset.hdf5 --threads 2", &out), 0) << out;
  const std::string feat = dir + "/good/features_dinov2-small-demo.hdf5";
  {
    pp::h5::File f(feat, pp::h5::File::Mode::kRead);
    EXPECT_EQ(f.root().attr_string("dataset_id"), "00000000000000aa");
    EXPECT_EQ(f.root().attr_string("encoder_id"), "dinov2-small-demo");
    EXPECT_EQ(f.root().attr_string("encoder_fingerprint").size(), 18u);
    EXPECT_EQ(f.info("data/demo_0/wrist/patch_tokens").dims, (std::vector<int64_t>{2, 256, 384}));
    EXPECT_EQ(f.info("data/demo_0/front/cls").type, pp::h5::Type::kF16);
  }
  const auto before = fs::last_write_time(feat);
  out.clear();
  EXPECT_EQ(pp::test::run_command(enc + dir + "/good/dataset.hdf5", &out), 2) << out;
  EXPECT_NE(out.find("exists (pass --force to overwrite it)"), std::string::npos) << out;
  EXPECT_EQ(fs::last_write_time(feat), before);
}

}  // namespace

namespace {

// The real-robot path: cameras published by pp_camera_publish (JPEG, wall
// clock stamps), states and chunks on the wall clock, recorded.
TEST(Recorder, RecordsJpegCamerasFromPpCameraPublishOnTheWallClock) {
  const std::string dir = pp::test::temp_dir();
  const auto o = pp::test::isolated("script");
  pp::ChildProcess rec(record_args(o, dir + "/ds", 1), dir + "/record.log");
  std::vector<std::unique_ptr<pp::ChildProcess>> cams;
  for (const char* c : {"front", "wrist"}) {
    std::vector<std::string> a = {PP_TEST_CAMERA_PUBLISH, "--camera-id", std::string("cell0/") + c, "--synthetic",
                                  "--width", "64", "--height", "48", "--fps", "30", "--jpeg", "90"};
    for (const auto& s : pp::test::dds_args(o)) a.push_back(s);
    cams.push_back(std::make_unique<pp::ChildProcess>(a, dir + "/" + c + ".log"));
  }
  ScriptedCell cell(o);
  ASSERT_TRUE(cell.wait_for_recorder()) << slurp(dir + "/record.log");
  std::this_thread::sleep_for(std::chrono::milliseconds(500));
  const int64_t start = pp::wall_ns();
  cell.event(1, pp_msg_EPISODE_EVENT_START, start, 0);
  uint64_t c = 0;
  for (int k = 0; k < 200; ++k) {  // 2 s: a chunk every 100 ms, a state every 10 ms
    if (k % 10 == 0) c = cell.chunk(pp::wall_ns());
    cell.state(pp::wall_ns(), c);
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  const int64_t end = pp::wall_ns() - 400 * kMs;
  for (int k = 0; k < 40; ++k) {
    cell.state(pp::wall_ns(), c);
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  cell.event(1, pp_msg_EPISODE_EVENT_END, start, end);
  ASSERT_TRUE(rec.wait_for(15000)) << slurp(dir + "/record.log");
  EXPECT_EQ(rec.exit_code(), 0) << slurp(dir + "/record.log");
  pp::h5::File idx(dir + "/ds/dataset.hdf5", pp::h5::File::Mode::kRead);
  const int64_t n = idx.root().open_group("data").open_group("demo_0").attr_int("num_samples");
  EXPECT_GE(n, 35) << slurp(dir + "/record.log");  // 1.6 s at 30 Hz: unsynchronised cameras pair within 16.7 ms < 20
  EXPECT_EQ(idx.info("data/demo_0/obs/front_image").dims, (std::vector<int64_t>{n, 48, 64, 3}));
  EXPECT_EQ(idx.info("data/demo_0/obs/wrist_image").dims, (std::vector<int64_t>{n, 48, 64, 3}));
  const auto px = read_u8(idx, "data/demo_0/obs/front_image");
  uint64_t sum = 0;
  for (uint8_t v : px) sum += v;
  EXPECT_GT(sum, px.size() * 5) << "decoded images are black";
  for (auto& p : cams) p->signal(SIGTERM);
  for (auto& p : cams) {
    ASSERT_TRUE(p->wait_for(5000));
    EXPECT_EQ(p->exit_code(), 0);
  }
}

}  // namespace
