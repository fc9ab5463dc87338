// From demonstrations to a deployed policy, end to end in the simulated
// cell: record expert episodes through DDS (pp_record), encode them
// (pp_encode --dataset), train each head for a few dozen steps
// (tools/pp_train.py, PyTorch on the CPU), export, check the C++ policy
// against the trained model on held-out windows, then serve the checkpoint
// in a running policy-trunk through pp_eval and see its chunks executed by
// the bridge and its report match the world's episode events.

#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <opencv2/videoio.hpp>
#include <set>
#include <sstream>

#include "pp/dds/endpoint.hpp"
#include "pp/dds/participant.hpp"
#include "pp/dds/waitset.hpp"
#include "pp/h5/h5.hpp"
#include "pp/msgs/sim_types.hpp"
#include "pp/msgs/types.hpp"
#include "pp/util/process.hpp"
#include "pp/util/time.hpp"
#include "support.hpp"

namespace {

namespace fs = std::filesystem;

std::string slurp(const std::string& p) {
  std::ifstream in(p);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

std::string dds_flags(const pp::dds::ParticipantOptions& o) {
  std::string s;
  for (const auto& a : pp::test::dds_args(o)) s += " '" + a + "'";
  return s;
}

int run(const std::string& cmd, const std::string& log) {
  std::string out;
  const int rc = pp::test::run_command(cmd, &out);
  std::ofstream(log) << "$ " << cmd << "\n" << out;
  return rc;
}

TEST(Training, RecordEncodeTrainExportAndServeInTheSimulatedCell) {
  const std::string dir = pp::test::temp_dir();
  const auto o = pp::test::isolated("test");
  const std::string src = PP_TEST_SOURCE_DIR;
  const std::string encoder = std::string(PP_TEST_DEMO_MODELS_DIR) + "/dinov2-small-demo";
  ASSERT_TRUE(fs::exists(encoder + "/model.safetensors")) << encoder;

  // 1. Three expert episodes of push_cube, recorded over DDS.
  ASSERT_EQ(run(std::string(PP_TEST_DEMO) + " --world push_cube --episodes 3 --seed 0 --record " + dir + "/ds --run-dir " +
                    dir + "/record" + dds_flags(o),
                dir + "/record.txt"),
            0)
      << slurp(dir + "/record.txt") << slurp(dir + "/record/pp_record.log");
  {
    pp::h5::File idx(dir + "/ds/dataset.hdf5", pp::h5::File::Mode::kRead);
    ASSERT_EQ(idx.root().open_group("data").children().size(), 3u) << slurp(dir + "/record/pp_record.log");
  }
  // 2. Features of the frozen encoder (the demo model: random weights, labelled so).
  ASSERT_EQ(run(std::string(PP_TEST_PP_ENCODE) + " --model " + encoder + " --threads 2 --dataset " + dir +
                    "/ds/dataset.hdf5",
                dir + "/encode.txt"),
            0)
      << slurp(dir + "/encode.txt");
  const std::string features = dir + "/ds/features_dinov2-small-demo.hdf5";
  ASSERT_TRUE(fs::exists(features)) << slurp(dir + "/encode.txt");

  // 3. Each head: a few dozen steps of a small model, export, parity with
  // the C++ policy on held-out windows.
  const std::string train = "/usr/bin/python3 " + src + "/tools/pp_train.py";
  const std::string common = " --dataset " + dir + "/ds/dataset.hdf5 --features " + features +
                             " --frames 2 --chunk 5 --d-model 64 --layers 2 --heads 2 --batch 16 --val-demos 1 --seed 0 --quiet";
  // VQ-BeT on the patch tokens pooled 4x4 per view (the paper's compression
  // study; all 2 x 256 patches cost 40 s a step here), Diffusion on the
  // pooled baseline. A few dozen VQ-BeT steps give chunks near the data;
  // a diffusion head needs a few hundred before most of its samples are
  // reachable poses (the bridge refuses the others).
  const std::map<std::string, std::string> heads = {
      {"vqbet", " --compress avg_pool:4x4 --steps 40 --vqvae-steps 300 --vq-latent 32 --vq-hidden 64"
                " --vq-decoder-hidden 32"},
      {"diffusion", " --tokens pooled --steps 400 --batch 32 --dp-d-model 64 --dp-layers 2 --dp-heads 2"
                    " --inference-steps 4"}};
  for (const auto& [head, flags] : heads) {
    const std::string run_dir = dir + "/run_" + head, ckpt = dir + "/ckpt_" + head;
    ASSERT_EQ(run(train + common + " --head " + head + flags + " --out " + run_dir + " --export " + ckpt + " --policy-id " +
                      head + "-e2e",
                  dir + "/train_" + head + ".txt"),
              0)
        << slurp(dir + "/train_" + head + ".txt");
    ASSERT_TRUE(fs::exists(ckpt + "/config.json"));
    ASSERT_TRUE(fs::exists(ckpt + "/registration.pbtxt"));
    ASSERT_EQ(run(train + " parity " + run_dir + " --checkpoint " + ckpt + " --pp-policy-run " + PP_TEST_POLICY_RUN +
                      " --windows 4",
                  dir + "/parity_" + head + ".txt"),
              0)
        << slurp(dir + "/parity_" + head + ".txt");
  }

  // 4. Serve each checkpoint: pp_eval runs 2 rollouts through camera-encoder
  // + policy-trunk on the rendered views and the bridge executing the
  // trained policy's chunks; its report must be what happened on DDS.
  for (const auto& [head, flags] : heads) {
    pp::dds::Participant part(o);
    pp::dds::QosSpec cq = pp::dds::profile("chunks");
    cq.depth = 64;
    pp::dds::Reader<pp_msg_ActionChunk> chunks(part, cq);
    pp::dds::QosSpec sq = pp::dds::profile("state");
    sq.depth = 64;
    pp::dds::Reader<pp_msg_RobotState> states(part, sq);
    pp::dds::QosSpec eq = pp::dds::profile("commands");
    eq.depth = 64;
    pp::dds::Reader<pp_msg_EpisodeEvent> events(part, eq);
    std::set<uint64_t> seqs;
    uint64_t executed = 0;
    std::vector<pp_msg_EpisodeEvent> ends;
    pp::dds::WaitSet ws(part);
    ws.on_data(chunks, [&] {
      chunks.take_each([&](const pp_msg_ActionChunk& c, const dds_sample_info_t&) {
        if (std::string(c.policy_id) == head + "-e2e") seqs.insert(c.header.seq);
      });
    });
    ws.on_data(states, [&] {
      states.take_each([&](const pp_msg_RobotState& s, const dds_sample_info_t&) {
        if (s.active_chunk_seq != 0 && seqs.count(s.active_chunk_seq) != 0) ++executed;
      });
    });
    ws.on_data(events, [&] {
      events.take_each([&](const pp_msg_EpisodeEvent& e, const dds_sample_info_t&) {
        if (e.kind == pp_msg_EPISODE_EVENT_END) ends.push_back(e);
      });
    });
    const std::string eval_dir = dir + "/eval_" + head;
    std::vector<std::string> argv = {PP_TEST_EVAL, "--task", "push_cube", "--encoder-model", encoder, "--checkpoint",
                                     dir + "/ckpt_" + head, "--rollouts", "2", "--first-seed", "1000", "--episode-s", "2",
                                     "--run-dir", eval_dir};
    for (const auto& a : pp::test::dds_args(o)) argv.push_back(a);
    pp::ChildProcess eval(argv, dir + "/eval_" + head + ".txt");
    const int64_t until = pp::mono_ns() + 240 * pp::kNsPerS;
    while (eval.running() && pp::mono_ns() < until) ws.dispatch(100 * pp::kNsPerMs);
    ws.dispatch(200 * pp::kNsPerMs);
    ASSERT_TRUE(eval.wait_for(20000)) << slurp(dir + "/eval_" + head + ".txt");
    const std::string log = slurp(dir + "/eval_" + head + ".txt");
    EXPECT_EQ(eval.exit_code(), 0) << log;
    EXPECT_GE(seqs.size(), 5u) << head << ": chunks of the trained policy\n" << log << slurp(eval_dir + "/policy_trunk.log");
    EXPECT_GT(executed, 0u) << head << ": no RobotState executing one of its chunks\n" << slurp(eval_dir + "/franka_bridge.log");
    // The report is what the world said.
    std::ifstream jf(eval_dir + "/results.json");
    ASSERT_TRUE(jf) << log;
    nlohmann::json j;
    jf >> j;
    ASSERT_EQ(ends.size(), 2u) << log;
    ASSERT_EQ(j["rollouts"].size(), 2u) << j.dump(2);
    int64_t successes = 0;
    uint64_t reported_chunks = 0;
    for (size_t i = 0; i < 2; ++i) {
      const auto& r = j["rollouts"][i];
      EXPECT_EQ(r["seed"].get<uint64_t>(), 1000 + i);
      EXPECT_EQ(r["seed"].get<uint64_t>(), ends[i].seed);
      EXPECT_EQ(r["success"].get<bool>(), static_cast<bool>(ends[i].success));
      EXPECT_EQ(r["reason"].get<std::string>(), std::string(ends[i].reason));
      EXPECT_NEAR(r["sim_s"].get<double>(), static_cast<double>(ends[i].end_ns - ends[i].start_ns) * 1e-9, 1e-9);
      successes += ends[i].success ? 1 : 0;
      reported_chunks += r["chunks"].get<uint64_t>();
      // Each rollout saw frames, and every chunk it counted has a latency
      // from the frame it was computed from (both stamps on this host).
      EXPECT_GT(r["observations"].get<uint64_t>(), 0u) << r.dump(2);
      EXPECT_GT(r["frame_to_chunk_ms"]["n"].get<uint64_t>(), 0u) << r.dump(2);
      EXPECT_GT(r["frame_to_chunk_ms"]["p50"].get<double>(), 0.0) << r.dump(2);
      EXPECT_GE(r["frame_to_chunk_ms"]["p50"].get<double>(), r["inference_ms"]["p50"].get<double>() * 0.5) << r.dump(2);
      EXPECT_LT(r["frame_to_chunk_ms"]["max"].get<double>(), 240000.0) << r.dump(2);
      const std::string video = r["video"].get<std::string>();
      if (!video.empty()) {
        // the first success and the first failure are filmed, named by their result
        EXPECT_NE(video.find(ends[i].success ? "_success.mp4" : "_failure.mp4"), std::string::npos) << video;
        cv::VideoCapture cap(video);
        ASSERT_TRUE(cap.isOpened()) << video;
        const double n = cap.get(cv::CAP_PROP_FRAME_COUNT);
        EXPECT_GE(n, 0.8 * static_cast<double>(r["observations"].get<uint64_t>())) << video;
        EXPECT_LE(n, static_cast<double>(r["observations"].get<uint64_t>())) << video;
      }
    }
    // One MP4 per kind of result the two rollouts had.
    size_t videos = 0;
    for (const auto& r : j["rollouts"]) videos += r["video"].get<std::string>().empty() ? 0 : 1;
    EXPECT_EQ(videos, successes == 1 ? 2u : 1u) << j.dump(2);
    EXPECT_GE(j["latency_ms"]["frame_to_chunk"]["n"].get<uint64_t>() + 2, reported_chunks) << j.dump(2);
    {
      std::ifstream png(eval_dir + "/results.png", std::ios::binary);
      char magic[8] = {};
      png.read(magic, 8);
      EXPECT_EQ(std::string(magic + 1, 3), "PNG") << "no plot: " << slurp(eval_dir + "/plot.log");
    }
    EXPECT_EQ(j["successes"].get<int64_t>(), successes);
    EXPECT_EQ(j["ended"].get<int64_t>(), 2);
    EXPECT_LE(reported_chunks, seqs.size());
    EXPECT_GE(reported_chunks + 2, seqs.size());  // the test's reader may see a chunk after the last END
    EXPECT_LE(j["ci95"][0].get<double>(), j["success_rate"].get<double>());
    EXPECT_GE(j["ci95"][1].get<double>(), j["success_rate"].get<double>());
  }
}

}  // namespace
