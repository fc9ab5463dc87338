// The camera-encoder service as a real process over DDS on loopback:
// synthetic cameras -> preprocessing -> DINOv2 (golden tiny weights) ->
// PatchFeatures and ServiceStatus; graceful SIGTERM; config errors.

#include <gtest/gtest.h>
#include <signal.h>
#include <unistd.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <functional>
#include <tuple>
#include <cstring>
#include <map>
#include <set>
#include <thread>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/videoio.hpp>

#include "pp/camera_encoder/batcher.hpp"
#include "pp/camera_encoder/camera.hpp"
#include "pp/engine/cuda_backend.hpp"
#include "pp/engine/safetensors.hpp"
#include "pp/msgs/sample.hpp"
#include "pp/dds/waitset.hpp"
#include "pp/msgs/types.hpp"
#include "pp/engine/backend.hpp"
#include "pp/models/vit.hpp"
#include "pp/util/process.hpp"
#include "pp/util/time.hpp"
#include "pp/vision/preprocess.hpp"
#include "support.hpp"

namespace {

std::string shared_golden(const std::string& name) {
  const char* env = std::getenv("PP_SHARED_DIR");
  return std::string(env && env[0] ? env : pp::test::source_dir() + "/../shared") + "/golden/" + name;
}

std::string write_config(const std::string& dir, const pp::dds::ParticipantOptions& o, const std::string& extra) {
  const std::string path = dir + "/camera_encoder.pbtxt";
  std::ofstream(path) << "identity { service_id: \"enc_test\" cell_id: \"cell7\" }\n"
                      << "dds { domain_id: " << o.domain_id << " partition: \"" << o.partition
                      << "\" cyclone_config: \"" << o.cyclone_config << "\" }\n"
                      << "log { level: \"warn\" }\n" << extra;
  return path;
}

// The encode loop waits for frames on a FrameSignal instead of polling: a
// wait ends when a frame comes (also one that came between count() and the
// wait) or at the deadline, and a capture notifies it for every frame.
TEST(FrameSignal, WakesOnAFrameNeverMissesOneAndEndsAtTheDeadline) {
  using pp::camera_encoder::FrameSignal;
  FrameSignal s;
  uint64_t seen = s.count();
  int64_t t0 = pp::mono_ns();
  EXPECT_FALSE(s.wait_past(seen, t0 + 50 * pp::kNsPerMs));
  EXPECT_GE(pp::mono_ns() - t0, 45 * pp::kNsPerMs);
  std::thread t([&] {
    usleep(20000);
    s.notify();
  });
  t0 = pp::mono_ns();
  EXPECT_TRUE(s.wait_past(seen, t0 + 5 * pp::kNsPerS));
  EXPECT_LT(pp::mono_ns() - t0, 2 * pp::kNsPerS);
  t.join();
  seen = s.count();
  s.notify();  // before the wait: not missed
  EXPECT_TRUE(s.wait_past(seen, pp::mono_ns()));

  pp::config::CameraSource cam;
  cam.set_id("cam0");
  cam.set_width(64);
  cam.set_height(48);
  cam.set_fps(50);
  std::vector<std::unique_ptr<pp::camera_encoder::CameraSource>> cams;
  cams.push_back(pp::camera_encoder::make_camera(cam, nullptr));
  pp::camera_encoder::MultiViewCapture capture(std::move(cams), &s);
  std::vector<pp::camera_encoder::Frame> frames;
  const std::vector<uint64_t> after = {0};
  int woken = 0;
  for (int i = 0; i < 5; ++i) {
    seen = s.count();
    if (s.wait_past(seen, pp::mono_ns() + 2 * pp::kNsPerS)) ++woken;
  }
  EXPECT_EQ(woken, 5);
  EXPECT_TRUE(capture.latest(frames, after, 0));
  EXPECT_GE(capture.counters(0).frames, 5u);
}

TEST(CameraEncoder, PublishesFeaturesFromSyntheticCamerasAndStopsOnSigterm) {
  auto opts = pp::test::isolated();
  auto dir = pp::test::temp_dir();
  const std::string cfg = write_config(dir, opts, R"(
cameras { id: "cam0" width: 320 height: 240 fps: 30 seed: 1 }
cameras { id: "cam1" width: 320 height: 240 fps: 30 seed: 2 }
encoder { model_dir: ")" + shared_golden("dinov2_tiny_reg4") + R"(" threads: 1 }
rate_hz: 10
status_period_s: 0.5
)");
  pp::dds::Participant p(opts);
  pp::dds::Reader<pp_msg_PatchFeatures> features(p);
  pp::dds::Reader<pp_msg_ServiceStatus> status(p);
  pp::dds::WaitSet ws(p);
  std::vector<pp_msg_PatchFeatures> got;  // shallow copies: only scalar fields are used after the callback
  uint64_t fingerprint = 0;
  bool shapes_ok = true, stamps_ok = true;
  std::string bad;
  ws.on_data(features, [&] {
    features.take_each([&](const pp_msg_PatchFeatures& s, const dds_sample_info_t&) {
      got.push_back(s);
      if (s.num_views != 2 || s.grid_h != 16 || s.grid_w != 16 || s.token_dim != 96 ||
          s.dtype != pp_msg_TENSOR_DTYPE_F32 || s.cls._length != 2 * 96 * 4 || s.pooled._length != 2 * 96 * 4) {
        shapes_ok = false;
      }
      if (s.capture_ns._length != 2 || s.encode_end_ns < s.encode_start_ns || s.header.stamp_ns > s.encode_start_ns ||
          std::string(s.view_ids._buffer[1]) != "cam1") {
        stamps_ok = false;
      }
      if (fingerprint == 0) fingerprint = s.encoder_fingerprint;
      if (s.encoder_fingerprint != fingerprint) bad = "fingerprint changed";
      if (std::string(s.encoder_id) != "dinov2_tiny_reg4" || std::string(s.cell_id) != "cell7") bad = "ids";
    });
  });
  std::string status_text;
  ws.on_data(status, [&] {
    status.take_each([&](const pp_msg_ServiceStatus& s, const dds_sample_info_t&) {
      status_text = std::string(s.service_kind) + " state=" + std::to_string(s.state);
      for (uint32_t i = 0; i < s.counters._length; ++i) {
        status_text += " " + std::string(s.counters._buffer[i].name) + "=" + std::to_string(s.counters._buffer[i].value);
      }
    });
  });
  pp::ChildProcess svc({PP_TEST_CAMERA_ENCODER, "--config", cfg}, dir + "/log.txt");
  ASSERT_TRUE(pp::test::dispatch_until(ws, [&] { return got.size() >= 5 && !status_text.empty(); }, 30 * pp::kNsPerS))
      << "features: " << got.size() << " status: '" << status_text << "'";
  EXPECT_TRUE(shapes_ok);
  EXPECT_TRUE(stamps_ok);
  EXPECT_EQ(bad, "");
  EXPECT_NE(fingerprint, 0u);
  for (size_t i = 1; i < got.size(); ++i) EXPECT_GT(got[i].frame_seq, got[i - 1].frame_seq);
  EXPECT_NE(status_text.find("camera_encoder state=1"), std::string::npos) << status_text;  // RUNNING
  EXPECT_NE(status_text.find("features_published="), std::string::npos) << status_text;
  EXPECT_NE(status_text.find("cam1_frames="), std::string::npos) << status_text;
  EXPECT_EQ(features.counters().invalid.load(), 0u);
  svc.signal(SIGTERM);
  ASSERT_TRUE(svc.wait_for(10000)) << "no clean exit 10 s after SIGTERM";
  EXPECT_EQ(svc.exit_code(), 0);
  std::filesystem::remove_all(dir);
}

TEST(CameraEncoder, ConfigErrorsStopTheServiceWithAClearMessage) {
  auto opts = pp::test::isolated();
  auto dir = pp::test::temp_dir();
  const std::string model = shared_golden("dinov2_tiny_sizeinterp");
  auto run = [&](const std::string& extra) {
    std::string out;
    const std::string cfg = write_config(dir, opts, extra);
    int rc = pp::test::run_command(std::string(PP_TEST_CAMERA_ENCODER) + " --config " + cfg, &out);
    return std::make_pair(rc, out);
  };
  auto [rc1, out1] = run("cameras { id: \"cam0\" kind: VIDEO_CAPTURE uri: \"/no/such/video.avi\" }\nencoder { model_dir: \"" +
                         model + "\" }\n");
  EXPECT_EQ(rc1, 2);
  EXPECT_NE(out1.find("camera 'cam0': uri '/no/such/video.avi' is no existing video file"), std::string::npos) << out1;
  auto [rc2, out2] = run("cameras { id: \"cam0\" }\nencoder { model_dir: \"/no/such/model\" }\n");
  EXPECT_EQ(rc2, 2);
  EXPECT_NE(out2.find("encoder.model_dir: expected an existing path"), std::string::npos) << out2;
  auto [rc3, out3] = run("cameras { id: \"cam0\" }\nencoder { model_dir: \"" + model + "\" backend: \"tpu\" }\n");
  EXPECT_EQ(rc3, 2);
  EXPECT_NE(out3.find("encoder.backend: expected \"cpu\""), std::string::npos) << out3;
  auto [rc4, out4] = run("cameras { id: \"cam0\" }\nencoder { model_dir: \"" + model + "\" precision: \"fp8\" }\n");
  EXPECT_EQ(rc4, 2);
  EXPECT_NE(out4.find("encoder.precision: the cpu backend computes in \"fp32\" or \"bf16\", got \"fp8\""),
            std::string::npos)
      << out4;
  // Views: `cameras` or `cells`, never neither or both; camera ids unique
  // across cells; one batch, so one input size.
  auto [rc6, out6] = run("encoder { model_dir: \"" + model + "\" }\n");
  EXPECT_EQ(rc6, 2);
  EXPECT_NE(out6.find("cameras: expected at least 1 entry (or a `cells` list), got 0"), std::string::npos) << out6;
  auto [rc7, out7] = run("cameras { id: \"cam0\" }\ncells { cell_id: \"a\" cameras { id: \"cam1\" } }\nencoder { model_dir: \"" +
                         model + "\" }\n");
  EXPECT_EQ(rc7, 2);
  EXPECT_NE(out7.find("cameras and cells: give the views of one cell as `cameras` or several cells as `cells`, not both"),
            std::string::npos)
      << out7;
  auto [rc8, out8] = run("cells { cell_id: \"a\" cameras { id: \"cam0\" } }\ncells { cell_id: \"b\" cameras { id: \"cam0\" } }\n"
                         "encoder { model_dir: \"" + model + "\" }\n");
  EXPECT_EQ(rc8, 2);
  EXPECT_NE(out8.find("camera id \"cam0\" is used in cell a and in cell b"), std::string::npos) << out8;
  auto [rc10, out10] = run("cells { cell_id: \"a\" cameras { id: \"cam0\" } }\n"
                           "cells { cell_id: \"b\" cameras { id: \"cam1\" width: 1280 height: 480 } }\n"
                           "encoder { model_dir: \"" + model + "\" preprocessing { crop_height: 0 crop_width: 0 } }\n");
  EXPECT_EQ(rc10, 2);
  EXPECT_NE(out10.find("camera 'cam1' (cell b): 1280x480 preprocesses to another size than camera 'cam0' (640x480)"),
            std::string::npos)
      << out10;
  if (!pp::engine::cuda_available()) {
    // No GPU here: asking for one is a clear start-up error, not a crash.
    auto [rc5, out5] = run("cameras { id: \"cam0\" }\nencoder { model_dir: \"" + model + "\" backend: \"cuda\" }\n");
    EXPECT_EQ(rc5, 2);
    EXPECT_NE(out5.find("encoder.backend: \"cuda\" (encoder.device 0) asked for, but CUDA is not usable here"), std::string::npos) << out5;
  }
  std::filesystem::remove_all(dir);
}

cv::Mat scene(int i) {
  cv::Mat m(240, 320, CV_8UC3, cv::Scalar(40, 80, 120));
  cv::circle(m, cv::Point(40 + 10 * (i % 20), 120), 30, cv::Scalar(255, 255, 255), -1);
  return m;
}

// One service run with a view of each other kind: a video file (OpenCV
// VideoCapture), an image folder, and JPEG CameraFrames over DDS.
TEST(CameraEncoder, VideoFileImageFolderAndDdsCameras) {
  auto opts = pp::test::isolated();
  auto dir = pp::test::temp_dir();
  {
    cv::VideoWriter vw(dir + "/clip.avi", cv::VideoWriter::fourcc('M', 'J', 'P', 'G'), 30, cv::Size(320, 240));
    ASSERT_TRUE(vw.isOpened()) << "OpenCV cannot write MJPG/AVI here";
    for (int i = 0; i < 20; ++i) vw.write(scene(i));
  }
  std::filesystem::create_directories(dir + "/frames");
  for (int i = 0; i < 3; ++i) ASSERT_TRUE(cv::imwrite(dir + "/frames/" + std::to_string(i) + ".png", scene(i)));
  const std::string cfg = write_config(dir, opts, R"(
cameras { id: "video" kind: VIDEO_CAPTURE uri: ")" + dir + R"(/clip.avi" width: 320 height: 240 fps: 30 loop: true }
cameras { id: "folder" kind: IMAGE_FOLDER uri: ")" + dir + R"(/frames" width: 320 height: 240 fps: 30 loop: true }
cameras { id: "remote0" kind: DDS width: 320 height: 240 fps: 30 }
encoder { model_dir: ")" + shared_golden("dinov2_tiny_sizeinterp") + R"(" threads: 1 }
rate_hz: 10
max_view_skew_ms: 200
output_dtype: F16
)");
  pp::dds::Participant p(opts);
  pp::dds::Reader<pp_msg_PatchFeatures> features(p);
  pp::dds::Writer<pp_msg_CameraFrame> frames(p);
  pp::dds::WaitSet ws(p);
  int got = 0;
  bool ok = true;
  ws.on_data(features, [&] {
    features.take_each([&](const pp_msg_PatchFeatures& s, const dds_sample_info_t&) {
      ++got;
      ok = ok && s.num_views == 3 && s.dtype == pp_msg_TENSOR_DTYPE_F16 && s.payload._length == 3 * 256 * 96 * 2 &&
           std::string(s.view_ids._buffer[2]) == "remote0";
    });
  });
  pp::ChildProcess svc({PP_TEST_CAMERA_ENCODER, "--config", cfg}, dir + "/log.txt");
  // Play the remote camera: JPEG frames at ~30 Hz until enough features arrived.
  std::vector<uint8_t> jpeg;
  uint64_t seq = 0;
  const int64_t end = pp::mono_ns() + 40 * pp::kNsPerS;
  while (got < 4 && pp::mono_ns() < end && svc.running()) {
    cv::imencode(".jpg", scene(static_cast<int>(seq)), jpeg);
    pp_msg_CameraFrame f{};
    pp::msgs::set_header(f.header, "camera-host", ++seq, pp::wall_ns());
    pp::msgs::set_string(f.camera_id, "remote0");
    f.capture_ns = pp::wall_ns();
    f.width = 320;
    f.height = 240;
    f.encoding = pp_msg_IMAGE_ENCODING_JPEG;
    pp::msgs::borrow(f.data, jpeg.data(), jpeg.size());
    frames.write(f);
    pp::test::dispatch_until(ws, [] { return false; }, 33 * pp::kNsPerMs);
  }
  std::ifstream log(dir + "/log.txt");
  std::string log_text((std::istreambuf_iterator<char>(log)), std::istreambuf_iterator<char>());
  EXPECT_GE(got, 4) << log_text;
  EXPECT_TRUE(ok);
  svc.signal(SIGTERM);
  ASSERT_TRUE(svc.wait_for(10000));
  EXPECT_EQ(svc.exit_code(), 0) << log_text;
  std::filesystem::remove_all(dir);
}

TEST(CameraEncoder, MultiViewCaptureDeliversFreshConsistentViews) {
  std::vector<std::unique_ptr<pp::camera_encoder::CameraSource>> cams;
  cams.push_back(std::make_unique<pp::camera_encoder::SyntheticCamera>("a", 64, 48, 50, 1));
  cams.push_back(std::make_unique<pp::camera_encoder::SyntheticCamera>("b", 64, 48, 50, 2));
  pp::camera_encoder::MultiViewCapture cap(std::move(cams));
  std::vector<pp::camera_encoder::Frame> frames;
  std::vector<uint64_t> last = {0, 0};
  const int64_t end = pp::mono_ns() + 5 * pp::kNsPerS;
  int sets = 0;
  while (sets < 3 && pp::mono_ns() < end) {
    if (cap.latest(frames, last, 15 * pp::kNsPerMs)) {
      ASSERT_EQ(frames.size(), 2u);
      EXPECT_GT(frames[0].seq, last[0]);
      EXPECT_LE(std::llabs(frames[0].capture_ns - frames[1].capture_ns), 15 * pp::kNsPerMs);
      EXPECT_EQ(frames[1].pixels.size(), 64u * 48u * 3u);
      last = {frames[0].seq, frames[1].seq};
      ++sets;
    } else {
      usleep(2000);
    }
  }
  EXPECT_EQ(sets, 3);
  // Nothing newer than the last set: no set.
  EXPECT_FALSE(cap.latest(frames, {UINT64_MAX - 1, UINT64_MAX - 1}, 15 * pp::kNsPerMs));
}

}  // namespace

namespace {
// pp_encode over 8-bit images and video frames (feature precompute).
TEST(PpEncode, ImagesAndVideoThroughThePreprocessing) {
  auto dir = pp::test::temp_dir();
  ASSERT_TRUE(cv::imwrite(dir + "/a.png", scene(1)));
  ASSERT_TRUE(cv::imwrite(dir + "/b.png", scene(7)));
  {
    cv::VideoWriter vw(dir + "/clip.avi", cv::VideoWriter::fourcc('M', 'J', 'P', 'G'), 30, cv::Size(320, 240));
    ASSERT_TRUE(vw.isOpened());
    for (int i = 0; i < 20; ++i) vw.write(scene(i));
  }
  const std::string model = shared_golden("dinov2_tiny_sizeinterp");
  std::string out;
  ASSERT_EQ(pp::test::run_command(std::string(PP_TEST_PP_ENCODE) + " --model " + model + " --images " + dir +
                                      "/a.png --images " + dir + "/b.png --out " + dir + "/img.safetensors --threads 1",
                                  &out),
            0)
      << out;
  pp::engine::SafeTensorsFile img(dir + "/img.safetensors");
  EXPECT_EQ(img.info("patch_tokens").shape, (pp::engine::Shape{2, 256, 96}));
  EXPECT_EQ(img.metadata().at("source"), "2 images");
  pp::engine::Tensor t = img.read("patch_tokens");
  double diff = 0;  // different images give different tokens
  for (int64_t i = 0; i < 256 * 96; ++i) diff += std::fabs(t.data()[i] - t.data()[256 * 96 + i]);
  EXPECT_GT(diff, 1.0);
  out.clear();
  ASSERT_EQ(pp::test::run_command(std::string(PP_TEST_PP_ENCODE) + " --model " + model + " --video " + dir +
                                      "/clip.avi --every 5 --out " + dir + "/vid.safetensors --threads 1",
                                  &out),
            0)
      << out;
  pp::engine::SafeTensorsFile vid(dir + "/vid.safetensors");
  EXPECT_EQ(vid.info("cls_token").shape, (pp::engine::Shape{4, 96}));
  out.clear();
  EXPECT_EQ(pp::test::run_command(std::string(PP_TEST_PP_ENCODE) + " --model " + model + " --images " + dir +
                                      "/missing.png --out " + dir + "/x.safetensors",
                                  &out),
            2);
  EXPECT_NE(out.find("missing.png: cannot read image"), std::string::npos) << out;
  std::filesystem::remove_all(dir);
}
}  // namespace

namespace {
// Frames the encoder cannot use (a remote camera sending another size than
// configured, with preprocessing that does not resize) are dropped and
// reported; the service keeps running and publishes again once frames fit.
TEST(CameraEncoder, UnusableFramesAreDroppedReportedAndTheServiceGoesOn) {
  auto opts = pp::test::isolated();
  auto dir = pp::test::temp_dir();
  const std::string cfg = write_config(dir, opts, R"(
cameras { id: "remote0" kind: DDS width: 224 height: 224 }
encoder { model_dir: ")" + shared_golden("dinov2_tiny_sizeinterp") + R"(" threads: 1
  preprocessing { shortest_edge: 0 crop_height: 224 crop_width: 224 } }
rate_hz: 20
status_period_s: 0.3
)");
  pp::dds::Participant p(opts);
  pp::dds::Reader<pp_msg_PatchFeatures> features(p);
  pp::dds::Reader<pp_msg_ServiceStatus> status(p);
  pp::dds::Writer<pp_msg_CameraFrame> frames(p);
  pp::dds::WaitSet ws(p);
  int got = 0;
  std::string degraded;
  uint64_t dropped = 0;
  ws.on_data(features, [&] { got += static_cast<int>(features.take_each([](const pp_msg_PatchFeatures&, const dds_sample_info_t&) {})); });
  ws.on_data(status, [&] {
    status.take_each([&](const pp_msg_ServiceStatus& s, const dds_sample_info_t&) {
      if (s.state == pp_msg_SERVICE_STATE_DEGRADED) degraded = s.message;
      for (uint32_t i = 0; i < s.counters._length; ++i) {
        if (std::string(s.counters._buffer[i].name) == "frame_sets_dropped") dropped = s.counters._buffer[i].value;
      }
    });
  });
  pp::ChildProcess svc({PP_TEST_CAMERA_ENCODER, "--config", cfg}, dir + "/log.txt");
  ASSERT_TRUE(frames.wait_for_readers(1, 20 * pp::kNsPerS));
  auto send = [&](int w, int h, uint64_t seq) {
    std::vector<uint8_t> px(static_cast<size_t>(w * h * 3), 90);
    pp_msg_CameraFrame f{};
    pp::msgs::set_header(f.header, "camera-host", seq, pp::wall_ns());
    pp::msgs::set_string(f.camera_id, "remote0");
    f.capture_ns = pp::wall_ns();
    f.width = static_cast<uint32_t>(w);
    f.height = static_cast<uint32_t>(h);
    f.encoding = pp_msg_IMAGE_ENCODING_RAW_RGB8;
    pp::msgs::borrow(f.data, px.data(), px.size());
    frames.write(f);
  };
  uint64_t seq = 0;
  // 100x100 frames: smaller than the 224 crop without a resize.
  const int64_t t1 = pp::mono_ns() + 15 * pp::kNsPerS;
  while ((dropped == 0 || degraded.empty()) && pp::mono_ns() < t1) {
    send(100, 100, ++seq);
    pp::test::dispatch_until(ws, [] { return false; }, 50 * pp::kNsPerMs);
  }
  EXPECT_GE(dropped, 1u);
  EXPECT_NE(degraded.find("camera remote0: 100x100 frame resizes to 100x100, smaller than the 224x224 crop"), std::string::npos) << degraded;
  EXPECT_EQ(got, 0);
  EXPECT_TRUE(svc.running()) << "the service must survive unusable frames";
  // Frames of the configured size: features again.
  const int64_t t2 = pp::mono_ns() + 15 * pp::kNsPerS;
  while (got < 2 && pp::mono_ns() < t2) {
    send(224, 224, ++seq);
    pp::test::dispatch_until(ws, [] { return false; }, 50 * pp::kNsPerMs);
  }
  EXPECT_GE(got, 2);
  svc.signal(SIGTERM);
  ASSERT_TRUE(svc.wait_for(10000));
  EXPECT_EQ(svc.exit_code(), 0);
  std::filesystem::remove_all(dir);
}
}  // namespace

namespace {
// The hot-swap tests' service: one synthetic camera, the register model
// first; swaps may load from the goldens, the encoder fixtures and `dir`.
std::string write_swap_config(const std::string& dir, const pp::dds::ParticipantOptions& opts) {
  return write_config(dir, opts, R"(
cameras { id: "cam0" width: 320 height: 240 fps: 30 seed: 1 }
encoder { model_dir: ")" + shared_golden("dinov2_tiny_reg4") + R"(" threads: 1 }
swap_model_roots: ")" + shared_golden("") + R"("
swap_model_roots: ")" + pp::test::source_dir() + R"(/tests/data/encoders"
swap_model_roots: ")" + dir + R"("
rate_hz: 20
status_period_s: 0.2
)");
}

// Hot swap through `ppctl encoder swap`: the new model loads and warms in
// the background while the old one keeps publishing; the switch happens at
// a frame boundary (no frame lost); a failing swap keeps the old model.
TEST(CameraEncoder, HotSwapsTheEncoderAtAFrameBoundary) {
  auto opts = pp::test::isolated();
  auto dir = pp::test::temp_dir();
  const std::string cfg = write_swap_config(dir, opts);
  pp::dds::Participant p(opts);
  pp::dds::QosSpec deep = pp::dds::profile("features");
  deep.depth = 512;
  pp::dds::Reader<pp_msg_PatchFeatures> features(p, deep);
  pp::dds::Reader<pp_msg_ServiceStatus> status(p);
  pp::dds::WaitSet ws(p);
  struct Seen {
    uint64_t seq, fingerprint;
    std::string encoder;
    int64_t publish_ns;
  };
  std::vector<Seen> seen;
  ws.on_data(features, [&] {
    features.take_each([&](const pp_msg_PatchFeatures& s, const dds_sample_info_t&) {
      seen.push_back({s.frame_seq, s.encoder_fingerprint, s.encoder_id, s.header.publish_ns});
    });
  });
  std::map<std::string, uint64_t> counters;
  ws.on_data(status, [&] {
    status.take_each([&](const pp_msg_ServiceStatus& s, const dds_sample_info_t&) {
      for (uint32_t i = 0; i < s.counters._length; ++i) counters[s.counters._buffer[i].name] = s.counters._buffer[i].value;
    });
  });
  pp::ChildProcess svc({PP_TEST_CAMERA_ENCODER, "--config", cfg}, dir + "/log.txt");
  ASSERT_TRUE(pp::test::dispatch_until(ws, [&] { return seen.size() >= 5; }, 30 * pp::kNsPerS));
  std::string out;
  const std::string swiglu = shared_golden("dinov2_tiny_swiglu");
  // (a trailing slash: the encoder id is still the folder's name)
  ASSERT_EQ(pp::test::ppctl(opts, "encoder swap --target enc_test --model " +
                                      swiglu + "/ --timeout-s 60",
                                  &out),
            0)
      << out;
  EXPECT_NE(out.find("switched after"), std::string::npos) << out;
  ASSERT_TRUE(pp::test::dispatch_until(
      ws, [&] { return !seen.empty() && seen.back().encoder == "dinov2_tiny_swiglu" && seen.size() >= 8; },
      10 * pp::kNsPerS));
  // A swap that cannot load: reported as failed, the current model keeps serving.
  std::filesystem::create_directories(dir + "/broken-model");
  std::ofstream(dir + "/broken-model/config.json") << "{\"model_type\": \"dinov2\", \"hidden_size\": 1e999}";
  ASSERT_EQ(pp::test::ppctl(opts, "encoder swap --target enc_test --model " + dir + "/broken-model --timeout-s 30", &out), 1)
      << out;
  EXPECT_NE(out.find("failed; still serving dinov2_tiny_swiglu"), std::string::npos) << out;
  // Outside swap_model_roots, or not a folder: rejected before anything loads
  // (issue 20: any participant could point the encoder at any folder).
  const std::string outside = pp::test::temp_dir();
  std::filesystem::create_directories(outside + "/dinov2_tiny_reg4");
  ASSERT_EQ(pp::test::ppctl(opts, "encoder swap --target enc_test --model " + outside + "/dinov2_tiny_reg4 --timeout-s 30", &out),
            1)
      << out;
  EXPECT_NE(out.find("is outside swap_model_roots"), std::string::npos) << out;
  ASSERT_EQ(pp::test::ppctl(opts, "encoder swap --target enc_test --model " + dir + "/../" +
                                      std::filesystem::path(outside).filename().string() + "/dinov2_tiny_reg4 --timeout-s 30",
                                  &out),
            1)
      << out;
  EXPECT_NE(out.find("is outside swap_model_roots"), std::string::npos) << "'..' leads out of no root: " << out;
  ASSERT_EQ(pp::test::ppctl(opts, "encoder swap --target enc_test --model " + dir + "/no-such-model --timeout-s 30", &out), 1)
      << out;
  EXPECT_NE(out.find("is not an existing folder"), std::string::npos) << out;
  std::filesystem::remove_all(outside);
  // Nothing pending: a cancel is answered (rejected) at once.
  EXPECT_EQ(pp::test::ppctl(opts, "encoder cancel --target enc_test --timeout-s 20", &out),
            1)
      << out;
  EXPECT_NE(out.find("nothing to cancel"), std::string::npos) << out;
  const size_t n = seen.size();
  ASSERT_TRUE(pp::test::dispatch_until(ws, [&] { return seen.size() >= n + 4 && counters["encoder_swap_failures"] >= 1; },
                                       10 * pp::kNsPerS));
  svc.signal(SIGTERM);
  ASSERT_TRUE(svc.wait_for(10000));
  // Every frame arrived, old model then new: one switch, at a frame boundary.
  int switches = 0;
  int64_t max_gap = 0;
  for (size_t i = 1; i < seen.size(); ++i) {
    EXPECT_EQ(seen[i].seq, seen[i - 1].seq + 1) << "frame lost or reordered at " << i;
    if (seen[i].encoder != seen[i - 1].encoder) {
      ++switches;
      EXPECT_EQ(seen[i - 1].encoder, "dinov2_tiny_reg4");
      EXPECT_NE(seen[i].fingerprint, seen[i - 1].fingerprint);
    }
    max_gap = std::max(max_gap, seen[i].publish_ns - seen[i - 1].publish_ns);
  }
  EXPECT_EQ(switches, 1);
  EXPECT_EQ(seen.back().encoder, "dinov2_tiny_swiglu");
  EXPECT_LT(max_gap, 1000 * pp::kNsPerMs) << "the stream stalled during the swap";
  std::printf("feature stream: %zu frames, largest gap between frames %.1f ms (period 50 ms)\n", seen.size(),
              static_cast<double>(max_gap) / 1e6);
  EXPECT_EQ(counters["encoder_swaps"], 1u);
}
}  // namespace

namespace {
// The paper's five encoder families through one camera-encoder, hot-swapped
// one after another (DINOv2 -> WebSSL-style SwiGLU -> DINOv3 -> SigLIP ->
// V-JEPA 2 -> DINOv2): each publishes its own grid, width and identity, with
// its own preprocessing (the fixtures' processor files, or the family's
// defaults), and no frame is lost across the switches.
TEST(CameraEncoder, HotSwapsAmongAllFiveEncoderFamilies) {
  auto opts = pp::test::isolated();
  auto dir = pp::test::temp_dir();
  const std::string cfg = write_swap_config(dir, opts);
  pp::dds::Participant p(opts);
  pp::dds::QosSpec deep = pp::dds::profile("features");
  deep.depth = 1024;
  pp::dds::Reader<pp_msg_PatchFeatures> features(p, deep);
  pp::dds::WaitSet ws(p);
  struct Seen {
    uint64_t seq, fingerprint;
    std::string encoder;
    int grid_h, grid_w, dim;
    size_t cls_bytes;
    bool payload_ok;
  };
  std::vector<Seen> seen;
  ws.on_data(features, [&] {
    features.take_each([&](const pp_msg_PatchFeatures& s, const dds_sample_info_t&) {
      bool ok = s.dtype == pp_msg_TENSOR_DTYPE_F32 &&
                s.payload._length == static_cast<size_t>(s.grid_h) * s.grid_w * s.token_dim * 4u;
      for (uint32_t i = 0; ok && i < s.payload._length / 4; ++i) {
        float v;
        std::memcpy(&v, s.payload._buffer + 4 * i, 4);
        ok = std::isfinite(v);
      }
      seen.push_back({s.frame_seq, s.encoder_fingerprint, s.encoder_id, s.grid_h, s.grid_w, s.token_dim,
                      static_cast<size_t>(s.cls._length), ok});
    });
  });
  pp::ChildProcess svc({PP_TEST_CAMERA_ENCODER, "--config", cfg}, dir + "/log.txt");
  ASSERT_TRUE(pp::test::dispatch_until(ws, [&] { return seen.size() >= 3; }, 30 * pp::kNsPerS));
  const std::string data = pp::test::source_dir() + "/tests/data/encoders/";
  struct Step {
    std::string dir, id;
    int grid_h, grid_w, dim;
    bool cls;
  };
  // Grids: DINOv2 crops 224 (16x16 at patch 14); the small fixtures'
  // processors resize to 112x160 (DINOv3) and 64x64 (SigLIP), or crop 64
  // (V-JEPA 2), at patch 16.
  const Step steps[] = {
      {shared_golden("dinov2_tiny_swiglu"), "dinov2_tiny_swiglu", 16, 16, 96, true},
      {data + "dinov3_gated", "dinov3_gated", 7, 10, 128, true},
      {data + "siglip", "siglip", 4, 4, 128, false},
      {data + "vjepa2", "vjepa2", 4, 4, 128, false},
      {shared_golden("dinov2_tiny_reg4"), "dinov2_tiny_reg4", 16, 16, 96, true},
  };
  for (const Step& st : steps) {
    std::string out;
    ASSERT_EQ(pp::test::ppctl(opts, "encoder swap --target enc_test --model " + st.dir + " --timeout-s 60", &out), 0)
        << st.id << ": " << out;
    ASSERT_TRUE(pp::test::dispatch_until(
        ws, [&] { return !seen.empty() && seen.back().encoder == st.id; }, 15 * pp::kNsPerS))
        << st.id;
    const size_t n = seen.size();
    ASSERT_TRUE(pp::test::dispatch_until(ws, [&] { return seen.size() >= n + 2; }, 10 * pp::kNsPerS)) << st.id;
    const Seen& s = seen.back();
    EXPECT_EQ(s.grid_h, st.grid_h) << st.id;
    EXPECT_EQ(s.grid_w, st.grid_w) << st.id;
    EXPECT_EQ(s.dim, st.dim) << st.id;
    EXPECT_EQ(s.cls_bytes > 0, st.cls) << st.id << ": a CLS vector only from families that have one";
  }
  svc.signal(SIGTERM);
  ASSERT_TRUE(svc.wait_for(10000));
  EXPECT_EQ(svc.exit_code(), 0);
  int switches = 0;
  std::set<uint64_t> fingerprints;
  for (size_t i = 0; i < seen.size(); ++i) {
    EXPECT_TRUE(seen[i].payload_ok) << "sample " << i << " (" << seen[i].encoder << "): bad size or non-finite";
    fingerprints.insert(seen[i].fingerprint);
    if (i == 0) continue;
    EXPECT_EQ(seen[i].seq, seen[i - 1].seq + 1) << "frame lost or reordered at " << i;
    if (seen[i].encoder != seen[i - 1].encoder) ++switches;
  }
  EXPECT_EQ(switches, 5);
  EXPECT_EQ(fingerprints.size(), 5u) << "one identity per encoder (the first and last are the same model)";
  std::filesystem::remove_all(dir);
}
}  // namespace

namespace {
// One camera-encoder serving two robot cells (a shared GPU host): the views
// of both cells are encoded as one batch and published per cell, each with
// its own cell_id, frame_seq and views; the features equal a separate
// encoding of each cell's images; a cell whose camera goes quiet does not
// stop the other's stream.
TEST(CameraEncoder, ServesSeveralCellsAsOneBatch) {
  auto opts = pp::test::isolated();
  auto dir = pp::test::temp_dir();
  const std::string model = shared_golden("dinov2_tiny_reg4");
  const std::string cfg = write_config(dir, opts, R"(
cells {
  cell_id: "left"
  cameras { id: "left_wrist" kind: DDS width: 320 height: 240 }
  cameras { id: "left_front" kind: DDS width: 320 height: 240 }
}
cells {
  cell_id: "right"
  cameras { id: "right_front" kind: DDS width: 320 height: 240 }
}
encoder { model_dir: ")" + model + R"(" threads: 1 }
rate_hz: 10
max_view_skew_ms: 500
max_batch_wait_ms: 40
status_period_s: 0.3
)");
  // Each camera shows its own still image, so every sample of a cell has the
  // same expected features, whichever frames the service took.
  const char* cams[3] = {"left_wrist", "left_front", "right_front"};
  const cv::Mat images[3] = {scene(3), scene(9), scene(15)};

  // The expected features: each cell encoded on its own, here.
  auto backend = pp::engine::make_cpu_backend(1);
  pp::models::VitOptions vo;
  vo.max_batch = 2;
  pp::models::VisionEncoder vit(model, vo, *backend);
  pp::vision::Preprocessor pre(pp::vision::PreprocessConfig::for_model(model));
  const auto [ih, iw] = pre.config().output_size(240, 320);
  std::vector<float> pixels(2 * 3 * static_cast<size_t>(ih * iw));
  std::map<std::string, std::vector<float>> expected;
  for (const auto& [cell, first, n] : {std::make_tuple(std::string("left"), 0, 2), std::make_tuple(std::string("right"), 2, 1)}) {
    for (int v = 0; v < n; ++v) {
      pre.run(images[first + v].data, 240, 320, pp::vision::ChannelOrder::kBGR, pixels.data() + v * 3 * ih * iw);
    }
    const auto out = vit.forward(pixels.data(), n, ih, iw);
    expected[cell].assign(out.patch_tokens, out.patch_tokens + n * out.patches * out.dim);
  }

  pp::dds::Participant p(opts);
  pp::dds::Reader<pp_msg_PatchFeatures> features(p);
  pp::dds::Reader<pp_msg_ServiceStatus> status(p);
  pp::dds::Writer<pp_msg_CameraFrame> frames(p);
  pp::dds::WaitSet ws(p);
  struct Seen {
    uint64_t seq = 0;
    int64_t publish_ns = 0;
  };
  std::map<std::string, std::vector<Seen>> seen;
  std::map<std::string, double> worst;
  std::string bad;
  ws.on_data(features, [&] {
    features.take_each([&](const pp_msg_PatchFeatures& s, const dds_sample_info_t&) {
      const std::string cell = s.cell_id;
      if (!expected.count(cell)) {
        bad = "unexpected cell '" + cell + "'";
        return;
      }
      const uint32_t views = cell == "left" ? 2 : 1;
      const std::vector<std::string> ids = cell == "left" ? std::vector<std::string>{"left_wrist", "left_front"}
                                                           : std::vector<std::string>{"right_front"};
      bool ids_ok = s.view_ids._length == views;
      for (uint32_t v = 0; ids_ok && v < views; ++v) ids_ok = std::string(s.view_ids._buffer[v]) == ids[v];
      if (s.num_views != views || !ids_ok || s.capture_ns._length != views ||
          s.dtype != pp_msg_TENSOR_DTYPE_F32 || s.payload._length != expected[cell].size() * 4 ||
          std::string(s.header.source_id) != "enc_test") {
        bad = "cell " + cell + ": wrong views, ids or shape";
        return;
      }
      const float* got = reinterpret_cast<const float*>(s.payload._buffer);
      double w = 0;
      for (size_t i = 0; i < expected[cell].size(); ++i) w = std::max(w, std::fabs(double(got[i]) - expected[cell][i]));
      worst[cell] = std::max(worst[cell], w);
      seen[cell].push_back({s.frame_seq, pp::mono_ns()});
    });
  });
  std::map<std::string, uint64_t> counters;
  ws.on_data(status, [&] {
    status.take_each([&](const pp_msg_ServiceStatus& s, const dds_sample_info_t&) {
      for (uint32_t i = 0; i < s.counters._length; ++i) counters[s.counters._buffer[i].name] = s.counters._buffer[i].value;
    });
  });
  pp::ChildProcess svc({PP_TEST_CAMERA_ENCODER, "--config", cfg}, dir + "/log.txt");
  // Play the three cameras at ~25 Hz (raw BGR frames) until `done`.
  uint64_t seq = 0;
  auto play_until = [&](int ncams, const std::function<bool()>& done, int64_t timeout_ns) {
    const int64_t end = pp::mono_ns() + timeout_ns;
    while (!done() && pp::mono_ns() < end && svc.running()) {
      ++seq;
      for (int c = 0; c < ncams; ++c) {
        pp_msg_CameraFrame f{};
        pp::msgs::set_header(f.header, "camera-host", seq, pp::wall_ns());
        pp::msgs::set_string(f.camera_id, cams[c]);
        f.capture_ns = pp::wall_ns();
        f.width = 320;
        f.height = 240;
        f.encoding = pp_msg_IMAGE_ENCODING_RAW_BGR8;
        pp::msgs::borrow(f.data, images[c].data, 320 * 240 * 3);
        frames.write(f);
      }
      pp::test::dispatch_until(ws, [] { return false; }, 40 * pp::kNsPerMs);
    }
    return done();
  };
  auto log_text = [&] {
    std::ifstream log(dir + "/log.txt");
    return std::string((std::istreambuf_iterator<char>(log)), std::istreambuf_iterator<char>());
  };
  ASSERT_TRUE(play_until(3, [&] { return seen["left"].size() >= 5 && seen["right"].size() >= 5 && counters["largest_batch_views"] == 3; },
                         40 * pp::kNsPerS))
      << "left " << seen["left"].size() << " right " << seen["right"].size() << " largest batch "
      << counters["largest_batch_views"] << "\n" << log_text();
  EXPECT_EQ(bad, "");
  // One batch of both cells, and the same features as each cell on its own.
  EXPECT_LT(worst["left"], 1e-4);
  EXPECT_LT(worst["right"], 1e-4);
  for (const auto& cell : {"left", "right"}) {
    const auto& v = seen[cell];
    for (size_t i = 1; i < v.size(); ++i) EXPECT_GT(v[i].seq, v[i - 1].seq) << cell;
  }
  std::printf("two cells, one batch: worst |diff| left %.2e right %.2e; %llu batches, %llu views\n", worst["left"],
              worst["right"], static_cast<unsigned long long>(counters["encode_batches"]),
              static_cast<unsigned long long>(counters["views_encoded"]));

  // The right cell's camera goes quiet: the left cell keeps its stream.
  const size_t left_before = seen["left"].size(), right_before = seen["right"].size();
  const uint64_t quiet_before = counters["right_ticks_without_fresh_views"];
  ASSERT_TRUE(play_until(2, [&] { return seen["left"].size() >= left_before + 8 && counters["right_ticks_without_fresh_views"] >= quiet_before + 3; },
                         30 * pp::kNsPerS))
      << "left " << seen["left"].size() - left_before << " new samples\n" << log_text();
  EXPECT_LE(seen["right"].size(), right_before + 1) << "the quiet camera's cell published on";
  // The left cell's samples keep the service's 10 Hz, not a timeout's pace.
  const auto& l = seen["left"];
  const int64_t span = l.back().publish_ns - l[left_before + 1].publish_ns;
  EXPECT_LT(span / static_cast<int64_t>(l.size() - left_before - 2), 250 * pp::kNsPerMs);
  EXPECT_GE(counters["batches_without_every_cell"], 3u);
  svc.signal(SIGTERM);
  ASSERT_TRUE(svc.wait_for(10000));
  EXPECT_EQ(svc.exit_code(), 0) << log_text();
  std::filesystem::remove_all(dir);
}

// The batch window of one tick (pp/camera_encoder/batcher.hpp): open until
// every cell has been heard from, the tick's deadline, or max_wait after
// the first cell joined; a dropped set ends the wait for its cell but does
// not join; cells never heard from are what is left silent.
TEST(BatchWindow, ClosesOnEveryCellTheDeadlineOrMaxWaitAfterTheFirstJoin) {
  using pp::camera_encoder::BatchWindow;
  BatchWindow w(3, 5);  // 3 cells, max_wait 5 ns
  w.start(100);
  EXPECT_TRUE(w.open(0));
  EXPECT_FALSE(w.open(100)) << "the tick's deadline";
  EXPECT_EQ(w.deadline(), 100);
  w.join(1, 10);
  EXPECT_EQ(w.deadline(), 15) << "max_wait after the first join";
  w.join(2, 12);
  EXPECT_EQ(w.deadline(), 15) << "a later join does not extend it";
  EXPECT_TRUE(w.open(14));
  EXPECT_FALSE(w.open(15));
  EXPECT_TRUE(w.waiting(0));
  EXPECT_EQ(w.silent(), 1u);
  EXPECT_TRUE(w.joined(1) && w.joined(2) && !w.joined(0));
  // Joining or dropping again is no change.
  w.join(1, 13);
  w.drop(2);
  EXPECT_TRUE(w.joined(2));
  EXPECT_EQ(w.silent(), 1u);

  // Every cell heard from closes it at once; a dropped set is not in it.
  w.start(200);
  EXPECT_EQ(w.silent(), 3u) << "a new tick forgets the last";
  EXPECT_FALSE(w.joined(1));
  w.drop(0);
  EXPECT_EQ(w.deadline(), 200) << "a drop does not start the max_wait clock";
  w.join(1, 150);
  w.join(2, 151);
  EXPECT_FALSE(w.open(152));
  EXPECT_EQ(w.silent(), 0u);
  EXPECT_FALSE(w.joined(0));
  EXPECT_FALSE(w.waiting(0));

  // max_wait 0: the first join closes the window for the others.
  BatchWindow now(2, 0);
  now.start(50);
  now.join(0, 7);
  EXPECT_FALSE(now.open(7));
  EXPECT_EQ(now.silent(), 1u);
}

}  // namespace
