// pp_bench_record: what pp_record sustains. Starts pp_record, publishes one
// episode per rate over DDS (loopback) as a cell would: two cameras of
// WxH RGB8 per sample, 10 RobotStates per sample, one chunk per sample,
// episode events; then reads the dataset back and reports samples written
// against samples published, frames/s and MB/s of image data.
//
//   pp_bench_record [--rates 30,60,120,240] [--seconds 5] [--size 224] [--gzip 0]
//                   [--record build/tools/pp_record]

#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <sstream>
#include <thread>

#include "../common/dds_flags.hpp"
#include "pp/dds/endpoint.hpp"
#include "pp/dds/participant.hpp"
#include "pp/h5/h5.hpp"
#include "pp/msgs/sample.hpp"
#include "pp/msgs/sim_types.hpp"
#include "pp/msgs/types.hpp"
#include "pp/util/args.hpp"
#include "pp/util/process.hpp"
#include "pp/util/time.hpp"

namespace {

pp::dds::QosSpec depth(const char* profile, int d) {
  pp::dds::QosSpec q = pp::dds::profile(profile);
  q.depth = d;
  return q;
}

}  // namespace

int main(int argc, char** argv) {
  try {
    pp::Args args(argc, argv, {"rates", "seconds", "size", "gzip", "record", "domain", "partition", "cyclone"}, {"help"});
    if (args.has("help")) {
      std::printf("usage: pp_bench_record [--rates 30,60,120,240] [--seconds 5] [--size 224] [--gzip 0] [--record PATH]\n");
      return 0;
    }
    std::vector<double> rates;
    std::stringstream rs(args.get("rates", "30,60,120,240"));
    for (std::string r; std::getline(rs, r, ',');) rates.push_back(std::stod(r));
    const double seconds = args.get_double("seconds", 5);
    const int size = static_cast<int>(args.get_int("size", 224));
    const std::string record = args.get("record", PP_BENCH_RECORD);
    pp::dds::ParticipantOptions o = pp::tools::dds_options(args, "pp_bench_record");
    if (o.partition.empty()) o.partition = "bench-record-" + std::to_string(getpid());
    const std::string dir = std::filesystem::temp_directory_path() / ("pp-bench-record-" + std::to_string(getpid()));
    std::filesystem::create_directories(dir);
    std::printf("pp_bench_record: 2 cameras %dx%d RGB8, 10 states + 1 chunk per sample, gzip %lld, %.0f s per rate, into %s\n",
                size, size, static_cast<long long>(args.get_int("gzip", 0)), seconds, dir.c_str());
    std::printf("| rate (samples/s) | published | written | frames/s written | image MB/s |\n| --- | --- | --- | --- | --- |\n");
    pp::dds::Participant part(o);
    pp::dds::Writer<pp_msg_CameraFrame> frames(part, depth("frames", 64));
    pp::dds::Writer<pp_msg_RobotState> states(part, depth("state", 64));
    pp::dds::Writer<pp_msg_ActionChunk> chunks(part, depth("chunks", 64));
    pp::dds::Writer<pp_msg_EpisodeEvent> events(part, depth("commands", 64));
    std::vector<uint8_t> px(static_cast<size_t>(size * size * 3));
    uint64_t seq = 0;
    int episode = 0;
    for (double rate : rates) {
      const std::string out = dir + "/rate" + std::to_string(static_cast<int>(rate));
      std::vector<std::string> a = {record, "--out", out, "--cameras", "front,wrist", "--episodes", "1", "--no-progress",
                                    "--domain", std::to_string(o.domain_id), "--partition", o.partition,
                                    "--gzip", std::to_string(args.get_int("gzip", 0))};
      if (!o.cyclone_config.empty()) a.insert(a.end(), {"--cyclone", o.cyclone_config});
      pp::ChildProcess rec(a, out + ".log");
      if (!frames.wait_for_readers(1, 10 * pp::kNsPerS) || !events.wait_for_readers(1, 10 * pp::kNsPerS) ||
          !states.wait_for_readers(1, 10 * pp::kNsPerS) || !chunks.wait_for_readers(1, 10 * pp::kNsPerS)) {
        throw pp::Error("pp_record did not match the bench's writers in 10 s (" + out + ".log)");
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(300));
      ++episode;
      const int64_t start = 1'700'000'000'000'000'000 + episode * 1'000'000 * pp::kNsPerMs;
      const int64_t period = static_cast<int64_t>(1e9 / rate);
      pp_msg_EpisodeEvent e{};
      pp::msgs::set_header(e.header, "bench", ++seq, start);
      pp::msgs::set_string(e.cell_id, "cell0");
      pp::msgs::set_string(e.task, "bench");
      e.episode_id = static_cast<uint64_t>(episode);
      e.kind = pp_msg_EPISODE_EVENT_START;
      e.start_ns = start;
      events.write(e);
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
      const int n = static_cast<int>(rate * seconds);
      const int64_t t0 = pp::mono_ns();
      std::vector<float> pay(5 * 7, 0.5f);
      for (int k = 0; k < n; ++k) {
        const int64_t t = start + k * period;
        pp::msgs::ChunkFields f;
        f.source_id = "bench";
        f.cell_id = "cell0";
        f.policy_id = "bench";
        f.seq = static_cast<uint64_t>(k + 1) + static_cast<uint64_t>(episode) * 1000000;
        f.t0_ns = t;
        f.dt_ns = period;
        f.horizon = 5;
        f.action_dim = 7;
        f.space = pp_msg_ACTION_SPACE_EE_ABSOLUTE_POSE;
        chunks.write(pp::msgs::make_chunk(f, pay.data(), pay.size()));
        for (const char* cam : {"cell0/front", "cell0/wrist"}) {
          std::fill(px.begin(), px.end(), static_cast<uint8_t>(k));
          pp_msg_CameraFrame fr{};
          pp::msgs::set_header(fr.header, "bench", ++seq, t);
          pp::msgs::set_string(fr.camera_id, cam);
          fr.capture_ns = t;
          fr.width = fr.height = static_cast<uint32_t>(size);
          fr.encoding = pp_msg_IMAGE_ENCODING_RAW_RGB8;
          pp::msgs::borrow(fr.data, px.data(), px.size());
          frames.write(fr);
        }
        for (int s = 0; s < 10; ++s) {
          pp_msg_RobotState st{};
          pp::msgs::set_header(st.header, "bench", ++seq, t + s * period / 10);
          pp::msgs::set_string(st.cell_id, "cell0");
          st.O_T_EE[0] = st.O_T_EE[5] = st.O_T_EE[10] = st.O_T_EE[15] = 1;
          st.active_chunk_seq = f.seq;
          states.write(st);
        }
        const int64_t next = t0 + (k + 1) * period;
        const int64_t now = pp::mono_ns();
        if (next > now) std::this_thread::sleep_for(std::chrono::nanoseconds(next - now));
      }
      for (int s = 0; s < 60; ++s) {
        pp_msg_RobotState st{};
        pp::msgs::set_header(st.header, "bench", ++seq, start + n * period + s * 10 * pp::kNsPerMs);
        pp::msgs::set_string(st.cell_id, "cell0");
        states.write(st);
      }
      e.kind = pp_msg_EPISODE_EVENT_END;
      e.end_ns = start + (n - 1) * period;
      e.success = true;
      pp::msgs::set_header(e.header, "bench", ++seq, e.end_ns);
      events.write(e);
      const double pub_s = static_cast<double>(pp::mono_ns() - t0) * 1e-9;
      if (!rec.wait_for(60000)) throw pp::Error("pp_record did not finish the episode in 60 s (" + out + ".log)");
      int64_t written = 0;
      try {
        pp::h5::File f(out + "/dataset.hdf5", pp::h5::File::Mode::kRead);
        written = f.root().open_group("data").attr_int("total");
      } catch (const pp::Error& err) {
        std::fprintf(stderr, "%s\n", err.what());
      }
      const double fps = 2.0 * static_cast<double>(written) / pub_s;
      std::printf("| %.0f | %d | %lld | %.0f | %.1f |\n", rate, n, static_cast<long long>(written), fps,
                  fps * size * size * 3 / 1e6);
      std::fflush(stdout);
    }
    std::filesystem::remove_all(dir);
    return 0;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "pp_bench_record: %s\n", e.what());
    return 1;
  }
}
