// pp_camera_publish: publishes a camera's images as CameraFrame samples
// (pp/camera_frame), for a camera on another host than the camera-encoder
// and for the recorder (pp_record reads CameraFrames). The sources are the
// camera-encoder's (OpenCV VideoCapture devices, files and streams with
// reconnection, image folders, the synthetic scene).
//
//   pp_camera_publish --camera-id cell0/front (--device /dev/video0 | --uri URI | --folder DIR | --synthetic)
//                     [--width 640] [--height 480] [--fps 30] [--jpeg QUALITY] [--count N]
//                     [--domain N] [--partition P] [--cyclone FILE]
//
// Raw RGB8 by default (what the simulated cell publishes); --jpeg 90 sends
// JPEG files (a tenth of the bandwidth; the recorder and the camera-encoder
// decode them). Stamps: the capture time of each frame (CLOCK_REALTIME).

#include <atomic>
#include <cstdio>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "../common/dds_flags.hpp"
#include "camera_encoder.pb.h"
#include "pp/camera_encoder/camera.hpp"
#include "pp/dds/endpoint.hpp"
#include "pp/dds/participant.hpp"
#include "pp/log/log.hpp"
#include "pp/msgs/sample.hpp"
#include "pp/msgs/types.hpp"
#include "pp/util/args.hpp"
#include "pp/util/process.hpp"
#include "pp/util/time.hpp"

namespace {
std::atomic<bool> g_stop{false};
}

int main(int argc, char** argv) {
  try {
    pp::Args args(argc, argv,
                  {"camera-id", "device", "uri", "folder", "width", "height", "fps", "jpeg", "count", "domain",
                   "partition", "cyclone", "topic-names", "log-level"},
                  {"help", "synthetic", "loop"});
    const int sources = args.has("device") + args.has("uri") + args.has("folder") + args.has("synthetic");
    if (args.has("help") || !args.has("camera-id") || sources != 1) {
      std::printf(
          "usage: pp_camera_publish --camera-id CELL/NAME (--device /dev/videoN | --uri URI | --folder DIR | --synthetic)\n"
          "                         [--width 640] [--height 480] [--fps 30] [--jpeg QUALITY] [--count N] [--loop]\n%s%s",
          pp::tools::kDdsFlagsHelp, pp::tools::kTopicNamesHelp);
      return args.has("help") ? 0 : 2;
    }
    pp::log::init("pp_camera_publish", args.get("log-level", "info"));
    pp::ShutdownSignal signals([](int) { g_stop = true; });
    pp::config::CameraSource cs;
    cs.set_id(args.get("camera-id"));
    if (cs.id().size() > 63) throw pp::ConfigError("--camera-id: expected 1..63 characters, got '" + cs.id() + "'");
    if (args.has("synthetic")) {
      cs.set_kind(pp::config::CameraSource::SYNTHETIC);
    } else if (args.has("folder")) {
      cs.set_kind(pp::config::CameraSource::IMAGE_FOLDER);
      cs.set_uri(args.get("folder"));
    } else {
      cs.set_kind(pp::config::CameraSource::VIDEO_CAPTURE);
      cs.set_uri(args.has("device") ? args.get("device") : args.get("uri"));
    }
    cs.set_width(static_cast<uint32_t>(args.get_int("width", 640)));
    cs.set_height(static_cast<uint32_t>(args.get_int("height", 480)));
    cs.set_fps(args.get_double("fps", 30));
    cs.set_loop(args.has("loop"));
    const long long jpeg = args.get_int("jpeg", 0);
    if (jpeg < 0 || jpeg > 100) throw pp::ConfigError("--jpeg: expected a quality 1..100 (0: raw RGB8), got " + std::to_string(jpeg));
    const long long count = args.get_int("count", 0);
    auto cam = pp::camera_encoder::make_camera(cs, nullptr);
    pp::dds::Participant part(pp::tools::dds_options(args, "pp_camera_publish"));
    pp::dds::Writer<pp_msg_CameraFrame> w(part, pp::dds::profile("frames"));
    pp::camera_encoder::Frame f;
    std::vector<uint8_t> buf;
    uint64_t seq = 0, errors = 0;
    int64_t last_note = pp::mono_ns();
    std::printf("pp_camera_publish: %s -> pp/camera_frame as %s (%s)\n", cs.uri().empty() ? "synthetic" : cs.uri().c_str(),
                cs.id().c_str(), jpeg > 0 ? ("JPEG q" + std::to_string(jpeg)).c_str() : "RGB8");
    std::fflush(stdout);
    while (!g_stop && (count == 0 || static_cast<long long>(seq) < count)) {
      const auto r = cam->grab(f, 500 * pp::kNsPerMs);
      if (r == pp::camera_encoder::GrabResult::kEnd) break;
      if (r != pp::camera_encoder::GrabResult::kFrame) {
        ++errors;
        if (pp::mono_ns() - last_note > 5 * pp::kNsPerS) {
          spdlog::warn("camera {}: {}", cs.id(), r == pp::camera_encoder::GrabResult::kTimeout ? "no frame for 0.5 s"
                                                                                             : cam->last_error());
          last_note = pp::mono_ns();
        }
        continue;
      }
      pp_msg_CameraFrame m{};
      pp::msgs::set_header(m.header, "pp_camera_publish", ++seq, f.capture_ns);
      pp::msgs::set_string(m.camera_id, cs.id());
      m.capture_ns = f.capture_ns;
      m.width = static_cast<uint32_t>(f.width);
      m.height = static_cast<uint32_t>(f.height);
      if (jpeg > 0) {
        cv::Mat img(static_cast<int>(f.height), static_cast<int>(f.width), CV_8UC3, f.pixels.data());
        cv::Mat bgr;
        if (f.order == pp::vision::ChannelOrder::kRGB) {
          cv::cvtColor(img, bgr, cv::COLOR_RGB2BGR);
        } else {
          bgr = img;
        }
        cv::imencode(".jpg", bgr, buf, {cv::IMWRITE_JPEG_QUALITY, static_cast<int>(jpeg)});
        m.encoding = pp_msg_IMAGE_ENCODING_JPEG;
        pp::msgs::borrow(m.data, buf.data(), buf.size());
      } else {
        m.encoding = f.order == pp::vision::ChannelOrder::kRGB ? pp_msg_IMAGE_ENCODING_RAW_RGB8 : pp_msg_IMAGE_ENCODING_RAW_BGR8;
        pp::msgs::borrow(m.data, f.pixels.data(), f.pixels.size());
      }
      w.write(m);
    }
    std::printf("pp_camera_publish: %llu frames published, %llu grab errors or timeouts\n",
                static_cast<unsigned long long>(seq), static_cast<unsigned long long>(errors));
    return 0;
  } catch (const pp::ConfigError& e) {
    std::fprintf(stderr, "pp_camera_publish: %s\n", e.what());
    return 2;
  } catch (const pp::Error& e) {
    std::fprintf(stderr, "pp_camera_publish: %s\n", e.what());
    return 1;
  }
}
