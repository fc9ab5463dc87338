// Camera sources built on OpenCV (videoio, imgcodecs) and the DDS camera.

#include <dirent.h>
#include <time.h>

#include <algorithm>
#include <filesystem>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/videoio.hpp>

#include "pp/camera_encoder/camera.hpp"
#include "pp/dds/waitset.hpp"
#include "pp/msgs/types.hpp"
#include "pp/util/error.hpp"
#include "pp/util/time.hpp"

namespace pp::camera_encoder {

namespace {

void sleep_until_mono(int64_t t) {
  timespec ts{static_cast<time_t>(t / kNsPerS), static_cast<long>(t % kNsPerS)};
  clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, nullptr);
}

// Paces a replayed source at `fps`; devices and streams pace themselves.
class Pacer {
 public:
  explicit Pacer(double fps) : period_(fps > 0 ? static_cast<int64_t>(1e9 / fps) : 0) {}
  /// False when the next frame is due later than `timeout_ns` from now.
  bool wait(int64_t timeout_ns) {
    if (period_ == 0) return true;
    const int64_t now = mono_ns();
    if (next_ == 0) next_ = now;
    if (next_ - now > timeout_ns) {
      sleep_until_mono(now + timeout_ns);  // no busy loop at low rates
      return false;
    }
    sleep_until_mono(next_);
    next_ = std::max(next_ + period_, mono_ns() - period_);
    return true;
  }

 private:
  int64_t period_;
  int64_t next_ = 0;
};

// False (frame untouched) unless the image is, or converts to, 8-bit BGR.
bool to_frame(const cv::Mat& bgr, uint64_t seq, Frame& out) {
  cv::Mat m = bgr;
  if (m.depth() != CV_8U) return false;
  if (m.channels() == 1) cv::cvtColor(bgr, m, cv::COLOR_GRAY2BGR);
  if (m.channels() == 4) cv::cvtColor(bgr, m, cv::COLOR_BGRA2BGR);
  if (m.type() != CV_8UC3) return false;
  out.width = m.cols;
  out.height = m.rows;
  out.order = vision::ChannelOrder::kBGR;  // OpenCV's order; the preprocessor swaps
  out.capture_ns = wall_ns();
  out.seq = seq;
  out.pixels.resize(static_cast<size_t>(m.cols * m.rows * 3));
  for (int y = 0; y < m.rows; ++y) {
    std::memcpy(out.pixels.data() + static_cast<size_t>(y) * m.cols * 3, m.ptr(y), static_cast<size_t>(m.cols) * 3);
  }
  return true;
}

// OpenCV VideoCapture: /dev/videoN or an index, a video file, a GStreamer
// pipeline or an RTSP/HTTP URL. Devices and streams reconnect with backoff;
// files end (or loop).
class VideoCaptureCamera final : public CameraSource {
 public:
  explicit VideoCaptureCamera(const config::CameraSource& cfg)
      : cfg_(cfg), is_file_(std::filesystem::is_regular_file(cfg.uri())), pacer_(is_file_ ? cfg.fps() : 0) {
    if (cfg.uri().empty()) throw ConfigError("camera '" + cfg.id() + "': VIDEO_CAPTURE needs a uri (device, file or URL)");
    if (!open()) {
      if (is_file_) throw Error("camera '" + cfg.id() + "': cannot open video file '" + cfg.uri() + "'");
      // Devices and streams may come (back) later: keep retrying, report it.
      // Anything else is a typo in the config.
      const std::string& u = cfg.uri();
      const bool stream = u.find("://") != std::string::npos || u.find('!') != std::string::npos;
      const bool device = u.rfind("/dev/", 0) == 0 || all_digits(u);
      if (!stream && !device) {
        throw ConfigError("camera '" + cfg.id() + "': uri '" + u +
                          "' is no existing video file, /dev device, camera index, URL or GStreamer pipeline");
      }
      error_ = "cannot open '" + u + "'; retrying";
    }
  }
  const std::string& id() const noexcept override { return cfg_.id(); }
  std::string last_error() const override { return error_; }

  GrabResult grab(Frame& out, int64_t timeout_ns) override {
    if (!cap_.isOpened()) {
      // Reconnect with exponential backoff.
      const int64_t now = mono_ns();
      if (now < retry_at_) {
        sleep_until_mono(std::min(retry_at_, now + timeout_ns));
        return GrabResult::kTimeout;
      }
      if (!open()) {
        backoff_s_ = backoff_s_ == 0 ? cfg_.reconnect_min_s() : std::min(backoff_s_ * 2, cfg_.reconnect_max_s());
        retry_at_ = mono_ns() + static_cast<int64_t>(backoff_s_ * 1e9);
        error_ = "cannot open '" + cfg_.uri() + "'; retrying in " + std::to_string(backoff_s_) + " s";
        return GrabResult::kError;
      }
    }
    if (!pacer_.wait(timeout_ns)) return GrabResult::kTimeout;
    if (!cap_.read(mat_) || mat_.empty()) {
      if (is_file_) {
        if (cfg_.loop() && reopened_for_loop_ < 2) {
          ++reopened_for_loop_;
          cap_.set(cv::CAP_PROP_POS_FRAMES, 0);
          if (!cap_.read(mat_) || mat_.empty()) {
            if (!open() || !cap_.read(mat_) || mat_.empty()) {
              error_ = "video file '" + cfg_.uri() + "' cannot be replayed";
              return GrabResult::kEnd;
            }
          }
        } else {
          error_ = "end of video file '" + cfg_.uri() + "'";
          return GrabResult::kEnd;
        }
      } else {
        cap_.release();
        error_ = "'" + cfg_.uri() + "' stopped delivering frames; reconnecting";
        retry_at_ = mono_ns();
        return GrabResult::kError;
      }
    }
    reopened_for_loop_ = 0;
    backoff_s_ = 0;
    if (!to_frame(mat_, seq_ + 1, out)) {
      error_ = "'" + cfg_.uri() + "' delivers frames of OpenCV type " + std::to_string(mat_.type()) +
               ", expected 8-bit gray, BGR or BGRA";
      return GrabResult::kError;
    }
    ++seq_;
    return GrabResult::kFrame;
  }

 private:
  static bool all_digits(const std::string& s) {
    return !s.empty() && std::all_of(s.begin(), s.end(), [](char c) { return c >= '0' && c <= '9'; });
  }
  bool open() {
    const std::string& uri = cfg_.uri();
    if (all_digits(uri)) {
      cap_.open(std::stoi(uri), cv::CAP_ANY);
    } else {
      cap_.open(uri, cv::CAP_ANY);
    }
    if (cap_.isOpened() && !is_file_) {
      cap_.set(cv::CAP_PROP_FRAME_WIDTH, static_cast<double>(cfg_.width()));
      cap_.set(cv::CAP_PROP_FRAME_HEIGHT, static_cast<double>(cfg_.height()));
      cap_.set(cv::CAP_PROP_FPS, cfg_.fps());
    }
    return cap_.isOpened();
  }
  config::CameraSource cfg_;
  bool is_file_;
  Pacer pacer_;
  cv::VideoCapture cap_;
  cv::Mat mat_;
  uint64_t seq_ = 0;
  int reopened_for_loop_ = 0;
  double backoff_s_ = 0;
  int64_t retry_at_ = 0;
  std::string error_;
};

// The images of a folder (sorted by name), replayed at fps.
class ImageFolderCamera final : public CameraSource {
 public:
  explicit ImageFolderCamera(const config::CameraSource& cfg) : cfg_(cfg), pacer_(cfg.fps()) {
    namespace fs = std::filesystem;
    if (!fs::is_directory(cfg.uri())) {
      throw ConfigError("camera '" + cfg.id() + "': IMAGE_FOLDER uri '" + cfg.uri() + "' is not a folder");
    }
    for (const auto& e : fs::directory_iterator(cfg.uri())) {
      std::string ext = e.path().extension().string();
      std::transform(ext.begin(), ext.end(), ext.begin(), ::tolower);
      if (ext == ".png" || ext == ".jpg" || ext == ".jpeg" || ext == ".bmp" || ext == ".ppm") files_.push_back(e.path());
    }
    std::sort(files_.begin(), files_.end());
    if (files_.empty()) throw ConfigError("camera '" + cfg.id() + "': no .png/.jpg/.bmp/.ppm images in '" + cfg.uri() + "'");
  }
  const std::string& id() const noexcept override { return cfg_.id(); }
  std::string last_error() const override { return error_; }
  GrabResult grab(Frame& out, int64_t timeout_ns) override {
    if (next_ >= files_.size()) {
      if (!cfg_.loop()) {
        error_ = "all " + std::to_string(files_.size()) + " images of '" + cfg_.uri() + "' replayed";
        return GrabResult::kEnd;
      }
      next_ = 0;
    }
    if (!pacer_.wait(timeout_ns)) return GrabResult::kTimeout;
    const auto& path = files_[next_++];
    cv::Mat m = cv::imread(path.string(), cv::IMREAD_COLOR);
    if (m.empty()) {
      error_ = "cannot decode '" + path.string() + "'";
      return GrabResult::kError;
    }
    if (!to_frame(m, seq_ + 1, out)) {
      error_ = "'" + path.string() + "' is not an 8-bit image";
      return GrabResult::kError;
    }
    ++seq_;
    return GrabResult::kFrame;
  }

 private:
  config::CameraSource cfg_;
  Pacer pacer_;
  std::vector<std::filesystem::path> files_;
  size_t next_ = 0;
  uint64_t seq_ = 0;
  std::string error_;
};

// CameraFrame samples of camera `id` from another host (raw RGB/BGR or JPEG).
class DdsCamera final : public CameraSource {
 public:
  DdsCamera(const config::CameraSource& cfg, dds::Participant& participant)
      : cfg_(cfg), reader_(participant), ws_(participant) {
    ws_.on_data(reader_, [this] {
      reader_.take_each([this](const pp_msg_CameraFrame& s, const dds_sample_info_t&) {
        if (cfg_.id() != s.camera_id) return;  // another camera on the same topic
        // take_each is noexcept: nothing may escape this callback.
        try {
          receive(s);
        } catch (const std::exception& e) {
          error_pending_ = true;
          error_ = std::string("cannot use a frame from ") + s.header.source_id + ": " + e.what();
        }
      });
    });
  }

  const std::string& id() const noexcept override { return cfg_.id(); }
  std::string last_error() const override { return error_; }
  GrabResult grab(Frame& out, int64_t timeout_ns) override {
    const int64_t end = mono_ns() + timeout_ns;
    while (!have_) {
      if (error_pending_) {
        error_pending_ = false;
        return GrabResult::kError;  // counted and shown in the view's status
      }
      const int64_t left = end - mono_ns();
      if (left <= 0) return GrabResult::kTimeout;
      ws_.dispatch(left);
    }
    have_ = false;
    std::swap(out, pending_);
    return GrabResult::kFrame;
  }

 private:
  void receive(const pp_msg_CameraFrame& s) {
    if (s.encoding == pp_msg_IMAGE_ENCODING_JPEG) {
      cv::Mat buf(1, static_cast<int>(s.data._length), CV_8UC1, s.data._buffer);
      cv::Mat m = cv::imdecode(buf, cv::IMREAD_COLOR);
      if (m.empty()) {
        error_pending_ = true;
        error_ = "undecodable JPEG from " + std::string(s.header.source_id);
        return;
      }
      if (!to_frame(m, seq_ + 1, pending_)) {
        error_pending_ = true;
        error_ = "JPEG from " + std::string(s.header.source_id) + " is not an 8-bit color image";
        return;
      }
    } else {
      pending_.width = s.width;
      pending_.height = s.height;
      pending_.order = s.encoding == pp_msg_IMAGE_ENCODING_RAW_BGR8 ? vision::ChannelOrder::kBGR
                                                                      : vision::ChannelOrder::kRGB;
      pending_.pixels.assign(s.data._buffer, s.data._buffer + s.data._length);
    }
    // Our own count: a restarted sender starts its header.seq again at 1.
    pending_.seq = ++seq_;
    pending_.capture_ns = s.capture_ns;  // the sender's exposure stamp
    have_ = true;
  }

  config::CameraSource cfg_;
  dds::Reader<pp_msg_CameraFrame> reader_;
  dds::WaitSet ws_;
  Frame pending_;
  bool have_ = false;
  uint64_t seq_ = 0;
  bool error_pending_ = false;  // an unusable frame arrived: the next grab reports kError
  std::string error_;
};

}  // namespace

std::unique_ptr<CameraSource> make_camera(const config::CameraSource& cfg, dds::Participant* participant) {
  switch (cfg.kind()) {
    case config::CameraSource::SYNTHETIC:
      return std::make_unique<SyntheticCamera>(cfg.id(), cfg.width(), cfg.height(), cfg.fps(), cfg.seed());
    case config::CameraSource::VIDEO_CAPTURE: return std::make_unique<VideoCaptureCamera>(cfg);
    case config::CameraSource::IMAGE_FOLDER: return std::make_unique<ImageFolderCamera>(cfg);
    case config::CameraSource::DDS:
      if (participant == nullptr) throw ConfigError("camera '" + cfg.id() + "': kind DDS needs a DDS participant");
      return std::make_unique<DdsCamera>(cfg, *participant);
  }
  throw ConfigError("camera '" + cfg.id() + "': unknown kind " + std::to_string(cfg.kind()));
}

}  // namespace pp::camera_encoder
