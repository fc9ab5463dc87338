#include "pp/camera_encoder/service.hpp"

#include <time.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <functional>
#include <map>
#include <mutex>
#include <optional>
#include <set>
#include <system_error>
#include <thread>

#include "pp/camera_encoder/batcher.hpp"
#include "pp/camera_encoder/camera.hpp"
#include "pp/camera_encoder/model_roots.hpp"
#include "pp/dds/endpoint.hpp"
#include "pp/dds/waitset.hpp"
#include "pp/engine/backend.hpp"
#include "pp/engine/cuda_backend.hpp"
#include "pp/log/log.hpp"
#include "pp/models/encoder_identity.hpp"
#include "pp/models/vit.hpp"
#include "pp/vision/device_preprocess.hpp"
#include "pp/msgs/sample.hpp"
#include "pp/msgs/tensor.hpp"
#include "pp/msgs/types.hpp"
#include "pp/service/service.hpp"
#include "pp/util/checksum.hpp"
#include "pp/util/error.hpp"
#include "pp/util/stats.hpp"
#include "pp/util/time.hpp"

namespace pp::camera_encoder {

// One encoder, ready to serve: its backend (each loaded encoder has its own,
// so a new one can be loaded and warmed while the old one serves), model,
// preprocessing, identity and the per-frame buffers its shapes need.
struct LoadedEncoder {
  std::unique_ptr<engine::Backend> backend;
  std::unique_ptr<models::VisionEncoder> model;
  std::unique_ptr<vision::Preprocessor> preprocess;
  // On a CUDA backend with preprocess_on_device: the same preprocessing on
  // the GPU, writing into the model's input buffer.
  std::unique_ptr<vision::DevicePreprocessor> device_preprocess;
  std::vector<const uint8_t*> images;  // per view of a batch, for device_preprocess
  std::string model_dir, encoder_id;
  uint64_t fingerprint = 0;
  int64_t image_h = 0, image_w = 0;
  pp_msg_TensorDtype dtype = pp_msg_TENSOR_DTYPE_F32;
  // Preprocessed views; page-locked on a device backend, so the upload of
  // every frame runs at full bus speed.
  std::vector<float> host_pixels;
  engine::PinnedBuffer pinned_pixels;
  float* pixels = nullptr;
  int64_t load_ns = 0, warm_ns = 0;
};

namespace {

// The settings a load uses: the spec, less (on a hot swap to another
// family) the configured preprocessing and position settings, which were
// written for the configured model; the new folder's own apply instead. A
// folder that cannot be read fails the load later.
config::EncoderSpec load_settings(const config::EncoderSpec& spec, const config::CameraEncoderConfig& cfg) {
  config::EncoderSpec enc = spec;
  if (enc.model_dir() == cfg.encoder().model_dir()) return enc;
  std::optional<models::VitFamily> now, configured;
  try {
    now = models::VitConfig::load(enc.model_dir()).family;
    configured = models::VitConfig::load(cfg.encoder().model_dir()).family;
  } catch (const Error& err) {
    if (now) spdlog::warn("swap to {}: configured model unreadable ({}); keeping its settings", enc.model_dir(), err.what());
  }
  if (now && configured && *now != *configured) {
    spdlog::info("swap to {} ({} after {}): using its own preprocessing and position settings, not the configured "
                 "ones",
                 enc.model_dir(), models::to_string(*now), models::to_string(*configured));
    enc.clear_preprocessing();
    enc.clear_pos_embed_interpolation();
    enc.clear_rope_grid();
  }
  return enc;
}

// Preprocessing: the model folder's preprocessor_config.json, else the
// configured `preprocessing`, else the family's defaults.
vision::PreprocessConfig preprocess_config(const config::EncoderSpec& enc) {
  const std::string pp_json = enc.model_dir() + "/preprocessor_config.json";
  const std::string video_json = enc.model_dir() + "/video_preprocessor_config.json";
  vision::PreprocessConfig pc;
  if (std::filesystem::exists(pp_json) || std::filesystem::exists(video_json) || !enc.has_preprocessing()) {
    pc = vision::PreprocessConfig::for_model(enc.model_dir());
  } else {
    const auto& pr = enc.preprocessing();
    if (pr.resize_height() > 0 || pr.resize_width() > 0) {
      if (pr.resize_height() == 0 || pr.resize_width() == 0)
        throw ConfigError("encoder.preprocessing: resize_height and resize_width go together, got " +
                          std::to_string(pr.resize_height()) + " and " + std::to_string(pr.resize_width()));
      pc.resize = vision::PreprocessConfig::Resize::kFixed;
      pc.resize_h = pr.resize_height();
      pc.resize_w = pr.resize_width();
    } else if (pr.shortest_edge() > 0) {
      pc.shortest_edge = pr.shortest_edge();
    } else {
      pc.resize = vision::PreprocessConfig::Resize::kNone;
    }
    pc.center_crop = pr.crop_height() > 0 && pr.crop_width() > 0;
    pc.crop_h = pr.crop_height();
    pc.crop_w = pr.crop_width();
    pc.antialias = pr.antialias();
    pc.bilinear = pr.bilinear();
    if (pc.bilinear && !pc.antialias) {
      throw ConfigError("encoder.preprocessing: bilinear resizing is PIL's (antialiased); antialias: false needs bicubic");
    }
    for (const auto* list : {&pr.mean(), &pr.std()}) {
      if (!list->empty() && list->size() != 3)
        throw ConfigError("encoder.preprocessing: mean and std take 3 values each, got " + std::to_string(list->size()));
    }
    for (int k = 0; k < 3 && pr.mean_size() == 3; ++k) pc.mean[k] = pr.mean(k);
    for (int k = 0; k < 3 && pr.std_size() == 3; ++k) {
      if (pr.std(k) <= 0) throw ConfigError("encoder.preprocessing.std: expected values > 0");
      pc.std[k] = pr.std(k);
    }
  }
  return pc;
}

// Every view of every cell is one image of the batch: all must give the
// same input size. Returns it (height, width) and the number of views.
std::pair<std::pair<int64_t, int64_t>, int64_t> batch_input(const vision::PreprocessConfig& pc,
                                                             const config::CameraEncoderConfig& cfg) {
  const config::CameraSource& cam0 = cfg.cells(0).cameras(0);
  const auto out0 = pc.output_size(cam0.height(), cam0.width());
  int64_t views = 0;
  for (const auto& cell : cfg.cells()) {
    for (const auto& cam : cell.cameras()) {
      ++views;
      const auto rs = pc.resized_size(cam.height(), cam.width());
      if (pc.center_crop && (rs.first < pc.crop_h || rs.second < pc.crop_w)) {
        throw ConfigError("camera '" + cam.id() + "': " + std::to_string(cam.width()) + "x" +
                          std::to_string(cam.height()) + " resizes to " + std::to_string(rs.second) + "x" +
                          std::to_string(rs.first) + ", smaller than the " + std::to_string(pc.crop_w) + "x" +
                          std::to_string(pc.crop_h) + " crop");
      }
      if (pc.output_size(cam.height(), cam.width()) != out0) {
        throw ConfigError("camera '" + cam.id() + "' (cell " + cell.cell_id() + "): " + std::to_string(cam.width()) +
                          "x" + std::to_string(cam.height()) + " preprocesses to another size than camera '" +
                          cam0.id() + "' (" + std::to_string(cam0.width()) + "x" + std::to_string(cam0.height()) +
                          "); all views one encoder serves are encoded as one batch and must give the same input size");
      }
    }
  }
  return {out0, views};
}

// Buffers for the worst case (all `views`), once: on a CUDA backend with
// preprocess_on_device the device preprocessor (its tables of every camera
// size built now, not at the first frame), else host pixels (page-locked on
// a device backend).
void allocate_inputs(LoadedEncoder& e, const vision::PreprocessConfig& pc, const config::EncoderSpec& enc,
                     const config::CameraEncoderConfig& cfg, size_t V) {
  const size_t n_pixels = V * 3 * static_cast<size_t>(e.image_h * e.image_w);
  e.images.reserve(V);
  if (!e.backend->host_memory() && enc.preprocess_on_device()) {
    // Tables of every camera size built and uploaded now, not at the first frame.
    auto* cuda = dynamic_cast<engine::CudaBackend*>(e.backend.get());
    if (cuda == nullptr) throw ConfigError("encoder.preprocess_on_device: needs the cuda backend");
    e.device_preprocess = std::make_unique<vision::DevicePreprocessor>(pc, *cuda);
    // With as many images as views of that size, so the staging buffers
    // have their final size too.
    std::map<std::pair<int64_t, int64_t>, int64_t> sizes;
    for (const auto& cell : cfg.cells())
      for (const auto& cam : cell.cameras()) ++sizes[{cam.height(), cam.width()}];
    for (const auto& [hw, n] : sizes) {
      const std::vector<uint8_t> blank(static_cast<size_t>(hw.first * hw.second * 3), 0);
      const std::vector<const uint8_t*> images(static_cast<size_t>(n), blank.data());
      e.device_preprocess->run(images.data(), n, hw.first, hw.second, vision::ChannelOrder::kRGB,
                                e.model->input_buffer());
      e.backend->synchronize();
    }
  } else if (e.backend->host_memory()) {
    e.host_pixels.assign(n_pixels, 0.0f);
    e.pixels = e.host_pixels.data();
  } else {
    e.pinned_pixels = engine::PinnedBuffer(static_cast<int64_t>(n_pixels));
    e.pixels = e.pinned_pixels.data();
    std::fill(e.pixels, e.pixels + n_pixels, 0.0f);
  }
}

// Warm-up: the full batch (page faults, scratch). On a device backend every
// batch size a subset of ready cells can give, twice: the second pass
// records its graph, so no frame waits for a recording.
void warm_up(LoadedEncoder& e, size_t V) {
  const int64_t b0 = e.backend->host_memory() ? static_cast<int64_t>(V) : 1;
  for (int64_t b = b0; b <= static_cast<int64_t>(V); ++b) {
    for (int pass = 0; pass < (e.backend->host_memory() ? 1 : 2); ++pass) {
      if (e.device_preprocess) {
        e.model->forward_input(b, e.image_h, e.image_w);
      } else {
        e.model->forward(e.pixels, b, e.image_h, e.image_w);
      }
    }
  }
}

// Loads `enc` for the configured cameras and warms it with one forward
// pass. Throws pp::Error / ConfigError naming what is wrong.
std::unique_ptr<LoadedEncoder> load_encoder(const config::EncoderSpec& spec, const config::CameraEncoderConfig& cfg,
                                            pp_msg_TensorDtype dtype, const std::function<bool()>& keep_going = {},
                                            const std::function<void()>& on_warming = {}) {
  auto e = std::make_unique<LoadedEncoder>();
  const int64_t t_load = mono_ns();
  const config::EncoderSpec enc = load_settings(spec, cfg);
  e->encoder_id = models::encoder_id_of(enc.model_dir());
  if (e->encoder_id.empty() || e->encoder_id.size() > pp_msg_MAX_ID_LEN) {
    throw ConfigError("encoder.model_dir: the folder name is the encoder id and must be 1..63 characters, got \"" +
                      e->encoder_id + "\" (" + enc.model_dir() + ")");
  }
  e->backend = engine::make_backend(enc.backend(), static_cast<int>(enc.device()), static_cast<int>(enc.threads()),
                                    enc.precision(), "encoder.");
  const vision::PreprocessConfig pc = preprocess_config(enc);
  e->preprocess = std::make_unique<vision::Preprocessor>(pc);
  const auto [input, views] = batch_input(pc, cfg);
  e->image_h = input.first;
  e->image_w = input.second;

  models::VitOptions mo;
  mo.interpolation = enc.pos_embed_interpolation() == config::EncoderSpec::OFFSET ? models::PosEmbedInterpolation::kOffset
                                                                                   : models::PosEmbedInterpolation::kSize;
  mo.rope_grid = enc.rope_grid() == config::EncoderSpec::CONFIG ? models::RopeGrid::kConfig : models::RopeGrid::kActual;
  mo.max_batch = views;
  mo.graphs = enc.cuda_graphs();
  mo.image_h = e->image_h;
  mo.image_w = e->image_w;
  e->model = std::make_unique<models::VisionEncoder>(enc.model_dir(), mo, *e->backend);
  // Encoder identity = weights + interpolation (model) + preprocessing.
  e->fingerprint = models::served_fingerprint(e->model->fingerprint(), e->preprocess->fingerprint());
  e->model_dir = enc.model_dir();
  e->dtype = dtype;
  const size_t V = static_cast<size_t>(views);
  allocate_inputs(*e, pc, enc, cfg, V);
  e->load_ns = mono_ns() - t_load;
  if (keep_going && !keep_going()) throw Error("cancelled");
  if (on_warming) on_warming();
  const int64_t t_warm = mono_ns();
  warm_up(*e, V);
  e->warm_ns = mono_ns() - t_warm;
  const int64_t D = e->model->config().hidden;
  spdlog::info("loaded {} ({}, {} layers, D={}, {} prefix tokens) from {} in {:.0f} ms, warmed in {:.0f} ms, fingerprint {:016x}",
               e->encoder_id, e->model->config().model_type, e->model->config().layers, D,
               e->model->config().prefix_tokens(), enc.model_dir(),
               static_cast<double>(e->load_ns) / 1e6, static_cast<double>(e->warm_ns) / 1e6, e->fingerprint);
  return e;
}

}  // namespace

// A served robot cell: its cameras (the views of its samples), the newest
// view set taken from them, and its output buffers and counters.
struct CellState {
  std::string cell_id;
  std::unique_ptr<MultiViewCapture> capture;
  size_t views = 0;
  int64_t max_skew_ns = 0;
  std::vector<Frame> frames;
  std::vector<uint64_t> last_seq;
  std::vector<int64_t> capture_ns;
  std::vector<char> view_ids;  // pp_msg_Id per view
  std::vector<uint8_t> payload, cls, pooled;
  uint64_t frame_seq = 0, published = 0, ticks_without_views = 0;
};

struct EncoderService::Impl {
  config::CameraEncoderConfig cfg;
  std::unique_ptr<LoadedEncoder> enc;  // serving
  std::unique_ptr<dds::Participant> participant;
  std::unique_ptr<dds::Writer<pp_msg_PatchFeatures>> features_writer;
  std::unique_ptr<dds::Writer<pp_msg_ServiceStatus>> status_writer;
  std::unique_ptr<dds::Reader<pp_msg_EncoderCommand>> command_reader;
  std::unique_ptr<dds::Writer<pp_msg_EncoderStatus>> encoder_status_writer;
  // Notified by every camera thread on each frame: the encode loop waits on
  // it for a view set (declared before the cells, so it outlives their threads).
  FrameSignal frames_signal;
  // One per served cell, after the participant: destroyed (camera threads
  // joined) before it, as DDS cameras use its readers.
  std::vector<std::unique_ptr<CellState>> cells;
  std::atomic<bool> stop{false};

  // Hot swap: a loader thread builds the next encoder; the encode loop
  // switches to it at a frame boundary.
  std::thread loader;
  std::mutex swap_mutex;                 // guards next, swap_error, pending_* (never held while encoding)
  std::unique_ptr<LoadedEncoder> next;   // loaded and warmed, waiting for the switch
  std::string swap_error;
  bool loading = false, warming = false, cancelled = false;
  std::string pending_dir, pending_id;
  uint64_t failed_command = 0;
  std::string failed_dir;
  uint64_t pending_command = 0, last_command = 0;
  pp_msg_CommandResult last_result = pp_msg_COMMAND_RESULT_NONE;
  std::string last_message;
  int64_t switched_ns = 0, last_load_ns = 0, last_warm_ns = 0;
  uint64_t status_seq = 0, swaps = 0, swap_failures = 0;

  // statistics
  LatencyWindow lat_preprocess{1024}, lat_encode{1024}, lat_capture_to_publish{1024};
  RateMeter rate_out;
  uint64_t published = 0, write_failures = 0, skew_waits = 0, bad_frames = 0;
  uint64_t batches = 0, views_encoded = 0, largest_batch = 0, partial_batches = 0;
  std::string last_problem;
  service::StatusReport report;
  ModelRoots swap_roots;  // where a swap may load from (swap_model_roots)
  explicit Impl(const config::CameraEncoderConfig& c)
      : cfg(c), report(c.identity().service_id(), "camera_encoder", c.identity().cell_id()), swap_roots(roots_of(c)) {}
  static std::vector<std::string> roots_of(const config::CameraEncoderConfig& c) {
    if (c.swap_model_roots_size() > 0) return {c.swap_model_roots().begin(), c.swap_model_roots().end()};
    return {std::filesystem::path(c.encoder().model_dir()).lexically_normal().parent_path().string()};
  }
  ~Impl() {
    if (loader.joinable()) loader.join();
  }

  void publish_encoder_status();
  void on_command(const pp_msg_EncoderCommand& c);
  void maybe_switch();
  // Why `cell`'s newest view set cannot be encoded by `e` (empty: it can).
  std::string check_frames(const CellState& cell, const LoadedEncoder& e) const;
  // One tick of run(): the views of every cell that has a fresh, usable set
  // by the window's close (BatchWindow), preprocessed, encoded as one batch
  // and published per cell; then, when due, the ServiceStatus report.
  void collect(BatchWindow& window, LoadedEncoder& e, log::RateLimiter& warn_limit);
  void preprocess(const BatchWindow& window, LoadedEncoder& e);
  void encode_and_publish(const BatchWindow& window, LoadedEncoder& e, size_t views, log::RateLimiter& warn_limit);
  void report_status(int64_t status_period);
  void publish(CellState& cell, const LoadedEncoder& e, const models::VisionEncoder::Output& out, size_t first_view,
               int64_t enc_start_wall, int64_t enc_end_wall, log::RateLimiter& warn_limit);
};

namespace {

// `cameras` (one cell: identity.cell_id) or `cells`, as a list of cells;
// throws ConfigError on neither or both, and on camera ids used twice.
config::CameraEncoderConfig with_cells(const config::CameraEncoderConfig& in) {
  config::CameraEncoderConfig c = in;
  if (c.cameras_size() > 0 && c.cells_size() > 0) {
    throw ConfigError("cameras and cells: give the views of one cell as `cameras` or several cells as `cells`, not both "
                      "(got " + std::to_string(c.cameras_size()) + " cameras and " + std::to_string(c.cells_size()) +
                      " cells)");
  }
  if (c.cameras_size() == 0 && c.cells_size() == 0) {
    throw ConfigError("cameras: expected at least 1 entry (or a `cells` list), got 0");
  }
  if (c.cells_size() == 0) {
    auto* cell = c.add_cells();
    cell->set_cell_id(c.identity().cell_id());
    *cell->mutable_cameras() = c.cameras();
    c.clear_cameras();
  }
  std::map<std::string, std::string> camera_cell;
  std::set<std::string> cell_ids;
  for (int i = 0; i < c.cells_size(); ++i) {
    const auto& cell = c.cells(i);
    if (cell.cell_id().size() > pp_msg_MAX_ID_LEN) {
      throw ConfigError("cells[" + std::to_string(i) + "].cell_id: longer than " + std::to_string(pp_msg_MAX_ID_LEN) +
                        " characters");
    }
    if (!cell_ids.insert(cell.cell_id()).second) {
      throw ConfigError("cells[" + std::to_string(i) + "].cell_id: \"" + cell.cell_id() + "\" is given twice");
    }
    for (const auto& cam : cell.cameras()) {
      auto [it, fresh] = camera_cell.emplace(cam.id(), cell.cell_id());
      if (!fresh) {
        throw ConfigError("camera id \"" + cam.id() + "\" is used in cell " + it->second + " and in cell " +
                          cell.cell_id() + "; camera ids are unique across the cells of one service");
      }
    }
  }
  return c;
}

}  // namespace

EncoderService::EncoderService(const config::CameraEncoderConfig& config)
    : impl_(std::make_unique<Impl>(with_cells(config))) {
  Impl& m = *impl_;
  const config::CameraEncoderConfig& cfg = m.cfg;
  m.enc = load_encoder(cfg.encoder(), cfg,
                       cfg.output_dtype() == config::CameraEncoderConfig::F16 ? pp_msg_TENSOR_DTYPE_F16
                                                                               : pp_msg_TENSOR_DTYPE_F32);
  m.last_load_ns = m.enc->load_ns;
  m.last_warm_ns = m.enc->warm_ns;

  m.participant = std::make_unique<dds::Participant>(service::participant_options(cfg.identity(), cfg.dds()));
  const dds::EndpointOptions eo = service::endpoint_options(cfg.dds());
  const dds::QosSpec fq = service::qos(cfg.dds(), "features");
  m.features_writer = std::make_unique<dds::Writer<pp_msg_PatchFeatures>>(*m.participant, fq, eo);
  m.status_writer = std::make_unique<dds::Writer<pp_msg_ServiceStatus>>(*m.participant);
  m.command_reader = std::make_unique<dds::Reader<pp_msg_EncoderCommand>>(*m.participant, service::qos(cfg.dds(), "commands"), eo);
  m.encoder_status_writer = std::make_unique<dds::Writer<pp_msg_EncoderStatus>>(*m.participant);

  for (const auto& cc : cfg.cells()) {
    auto cell = std::make_unique<CellState>();
    cell->cell_id = cc.cell_id();
    cell->views = static_cast<size_t>(cc.cameras_size());
    cell->max_skew_ns =
        static_cast<int64_t>((cc.has_max_view_skew_ms() ? cc.max_view_skew_ms() : cfg.max_view_skew_ms()) * 1e6);
    cell->capture_ns.resize(cell->views);
    cell->view_ids.assign(cell->views * sizeof(pp_msg_Id), '\0');
    cell->last_seq.assign(cell->views, 0);
    for (size_t i = 0; i < cell->views; ++i) {
      if (!msgs::set_string(reinterpret_cast<pp_msg_Id*>(cell->view_ids.data())[i], cc.cameras(static_cast<int>(i)).id())) {
        throw ConfigError("camera id \"" + cc.cameras(static_cast<int>(i)).id() + "\": longer than " +
                          std::to_string(pp_msg_MAX_ID_LEN) + " characters");
      }
    }
    std::vector<std::unique_ptr<CameraSource>> cams;
    for (const auto& cam : cc.cameras()) cams.push_back(make_camera(cam, m.participant.get()));
    cell->capture = std::make_unique<MultiViewCapture>(std::move(cams), &m.frames_signal);
    m.cells.push_back(std::move(cell));
  }
}

void EncoderService::Impl::publish_encoder_status() {
  pp_msg_EncoderStatus st{};
  msgs::set_header(st.header, cfg.identity().service_id(), ++status_seq, wall_ns());
  msgs::set_string(st.service_id, cfg.identity().service_id());
  std::lock_guard<std::mutex> lock(swap_mutex);
  st.state = loading && !cancelled ? (warming ? pp_msg_ENCODER_STATE_WARMING : pp_msg_ENCODER_STATE_LOADING)
             : last_result == pp_msg_COMMAND_RESULT_FAILED ? pp_msg_ENCODER_STATE_FAILED
                                                          : pp_msg_ENCODER_STATE_SERVING;
  msgs::set_string(st.encoder_id, enc->encoder_id);
  st.encoder_fingerprint = enc->fingerprint;
  msgs::set_string(st.model_dir, enc->model_dir.substr(0, 1023));
  msgs::set_string(st.pending_encoder_id, loading && !cancelled ? pending_id : std::string());
  st.last_command_id = last_command;
  st.last_result = last_result;
  msgs::set_string(st.message, last_message.substr(0, 1023));
  st.load_ns = last_load_ns;
  st.warm_ns = last_warm_ns;
  st.switched_ns = switched_ns;
  encoder_status_writer->write(st);
}

// Longer than 80 lines: one case per EncoderCommand kind under the swap
// lock, each with its reply.
void EncoderService::Impl::on_command(const pp_msg_EncoderCommand& c) {
  if (cfg.identity().service_id() != c.target_service_id) return;
  maybe_switch();  // a finished load (or failure) is reported before a new command is taken
  std::unique_ptr<LoadedEncoder> dropped;  // freed outside the lock
  std::unique_lock<std::mutex> lock(swap_mutex);
  switch (c.kind) {
    case pp_msg_ENCODER_COMMAND_REPORT:
      break;
    case pp_msg_ENCODER_COMMAND_CANCEL:
      last_command = c.command_id;
      if (loading && !cancelled) {
        cancelled = true;
        if (next) {  // loaded but not switched yet: drop it now
          dropped = std::move(next);
          loading = false;
        }
        last_result = pp_msg_COMMAND_RESULT_SUCCEEDED;
        last_message = "swap to " + pending_id + " cancelled; serving " + enc->encoder_id;
      } else {
        last_result = pp_msg_COMMAND_RESULT_REJECTED;
        last_message = "nothing to cancel";
      }
      break;
    case pp_msg_ENCODER_COMMAND_SWAP: {
      last_command = c.command_id;
      if (loading) {
        last_result = pp_msg_COMMAND_RESULT_REJECTED;
        last_message = cancelled ? "the cancelled load of " + pending_id + " is still finishing; try again"
                                 : "a swap to " + pending_id + " is in progress (cancel it first)";
        spdlog::warn("encoder command {}: {}", c.command_id, last_message);
        break;
      }
      std::string resolved, outside;
      if (!swap_roots.allows(c.model_dir, &resolved, &outside)) {
        last_result = pp_msg_COMMAND_RESULT_REJECTED;
        last_message = outside;
        spdlog::warn("encoder command {} from '{}' rejected: {}", c.command_id, c.header.source_id, outside);
        break;
      }
      const std::string id = models::encoder_id_of(c.model_dir);
      if (id.empty() || id.size() > pp_msg_MAX_ID_LEN) {
        last_result = pp_msg_COMMAND_RESULT_REJECTED;
        last_message = "model_dir \"" + std::string(c.model_dir) + "\": its folder name (the encoder id) must be 1..63 characters";
        break;
      }
      config::EncoderSpec spec = cfg.encoder();
      // Loaded by the name that was sent (the encoder id is its folder name,
      // also through a symbolic link): the roots are trusted folders, and
      // whoever can change links inside them can put any model there anyway.
      spec.set_model_dir(c.model_dir);
      const pp_msg_TensorDtype dtype = c.output_dtype == pp_msg_TENSOR_DTYPE_F16 ? pp_msg_TENSOR_DTYPE_F16
                                                                                 : pp_msg_TENSOR_DTYPE_F32;
      loading = true;
      warming = false;
      cancelled = false;
      pending_dir = c.model_dir;
      pending_id = id;
      pending_command = c.command_id;
      last_result = pp_msg_COMMAND_RESULT_ACCEPTED;
      last_message = "loading " + pending_dir;
      spdlog::info("encoder command {}: swap to {} (loading in the background)", c.command_id, pending_dir);
      if (loader.joinable()) loader.join();  // the previous loader has finished (loading was false)
      const uint64_t command = c.command_id;
      const std::string dir = pending_dir;
      try {
        loader = std::thread([this, spec, dtype, command, dir] {
          std::unique_ptr<LoadedEncoder> e;
          std::string error;
          try {
            e = load_encoder(
                spec, cfg, dtype,
                [this] {
                  std::lock_guard<std::mutex> l(swap_mutex);
                  return !cancelled && !stop.load();
                },
                [this] {
                  std::lock_guard<std::mutex> l(swap_mutex);
                  warming = true;
                });
          } catch (const std::exception& ex) {
            error = ex.what();
          }
          std::unique_ptr<LoadedEncoder> unused;
          std::lock_guard<std::mutex> l(swap_mutex);
          if (cancelled || stop.load()) {
            loading = false;
            unused = std::move(e);
            return;
          }
          if (!e) {
            loading = false;
            swap_error = error.empty() ? "unknown error" : error;
            failed_command = command;
            failed_dir = dir;
            return;
          }
          next = std::move(e);  // switched by the encode loop at the next frame boundary
        });
      } catch (const std::system_error& e) {
        loading = false;
        last_result = pp_msg_COMMAND_RESULT_FAILED;
        last_message = std::string("cannot start the loader thread: ") + e.what();
      }
      break;
    }
  }
  lock.unlock();
  dropped.reset();
  publish_encoder_status();
}

void EncoderService::Impl::maybe_switch() {
  std::unique_ptr<LoadedEncoder> old;
  {
    std::lock_guard<std::mutex> lock(swap_mutex);
    if (!swap_error.empty()) {
      ++swap_failures;
      last_command = failed_command;
      last_result = pp_msg_COMMAND_RESULT_FAILED;
      last_message = "swap to " + failed_dir + " failed; still serving " + enc->encoder_id + ": " + swap_error;
      spdlog::error("{}", last_message);
      swap_error.clear();
    } else if (next) {
      old = std::move(enc);
      enc = std::move(next);
      loading = false;
      warming = false;
      last_command = pending_command;
      ++swaps;
      switched_ns = wall_ns();
      last_load_ns = enc->load_ns;
      last_warm_ns = enc->warm_ns;
      last_result = pp_msg_COMMAND_RESULT_SUCCEEDED;
      last_message = "serving " + enc->encoder_id + " (was " + old->encoder_id + ")";
      spdlog::info("encoder switched: {} (fingerprint {:016x})", last_message, enc->fingerprint);
    } else {
      return;
    }
  }
  publish_encoder_status();
  // `old` (its weights and buffers) is freed here, between frames.
}

EncoderService::~EncoderService() = default;

uint64_t EncoderService::fingerprint() const noexcept {
  std::lock_guard<std::mutex> lock(impl_->swap_mutex);
  return impl_->enc->fingerprint;
}

void EncoderService::stop() noexcept { impl_->stop = true; }

std::string EncoderService::Impl::check_frames(const CellState& cell, const LoadedEncoder& e) const {
  for (size_t v = 0; v < cell.views; ++v) {
    const Frame& f = cell.frames[v];
    // The message is built only on failure: this runs for every view of every frame.
    const auto who = [&] {
      return "camera " + cell.capture->view_id(v) + (cells.size() > 1 ? " (cell " + cell.cell_id + ")" : "");
    };
    if (f.width <= 0 || f.height <= 0 || f.pixels.size() != static_cast<size_t>(f.width * f.height * 3)) {
      return who() + ": frame of " + std::to_string(f.pixels.size()) + " bytes for " + std::to_string(f.width) + "x" +
             std::to_string(f.height) + "x3";
    }
    if (e.preprocess->config().output_size(f.height, f.width) != std::make_pair(e.image_h, e.image_w)) {
      return who() + ": " + std::to_string(f.width) + "x" + std::to_string(f.height) +
             " frame preprocesses to another size than the configured " + std::to_string(e.image_w) + "x" +
             std::to_string(e.image_h) + " input";
    }
    const auto rs = e.preprocess->config().resized_size(f.height, f.width);
    if (rs.first < e.image_h || rs.second < e.image_w) {
      return who() + ": " + std::to_string(f.width) + "x" + std::to_string(f.height) + " frame resizes to " +
             std::to_string(rs.second) + "x" + std::to_string(rs.first) + ", smaller than the " +
             std::to_string(e.image_w) + "x" + std::to_string(e.image_h) + " crop";
    }
  }
  return {};
}

void EncoderService::Impl::publish(CellState& cell, const LoadedEncoder& e, const models::VisionEncoder::Output& out,
                                   size_t first_view, int64_t enc_start_wall, int64_t enc_end_wall,
                                   log::RateLimiter& warn_limit) {
  const size_t V = cell.views;
  const size_t D = static_cast<size_t>(out.dim), N = static_cast<size_t>(out.patches);
  const size_t tokens = V * N * D, vec = V * D;
  const size_t es = e.dtype == pp_msg_TENSOR_DTYPE_F32 ? 4 : 2;
  // Sized for the serving encoder (grows only after a swap to a larger one).
  if (cell.payload.size() < tokens * es) cell.payload.resize(tokens * es);
  if (cell.cls.size() < vec * es) cell.cls.resize(vec * es);
  if (cell.pooled.size() < vec * es) cell.pooled.resize(vec * es);
  msgs::encode_tensor(out.patch_tokens + first_view * N * D, tokens, e.dtype, cell.payload.data());
  // SigLIP and V-JEPA 2 have no CLS token: their samples carry none.
  const bool with_cls = cfg.publish_cls() && out.cls != nullptr;
  if (with_cls) msgs::encode_tensor(out.cls + first_view * D, vec, e.dtype, cell.cls.data());
  if (cfg.publish_pooled()) msgs::encode_tensor(out.pooled + first_view * D, vec, e.dtype, cell.pooled.data());

  pp_msg_PatchFeatures s{};
  int64_t oldest = cell.capture_ns[0];
  for (size_t v = 1; v < V; ++v) oldest = std::min(oldest, cell.capture_ns[v]);
  msgs::set_header(s.header, cfg.identity().service_id(), ++cell.frame_seq, oldest);
  msgs::set_string(s.cell_id, cell.cell_id);
  s.frame_seq = cell.frame_seq;
  msgs::borrow(s.capture_ns, cell.capture_ns.data(), V);
  msgs::borrow(s.view_ids, reinterpret_cast<pp_msg_Id*>(cell.view_ids.data()), V);
  s.encode_start_ns = enc_start_wall;
  s.encode_end_ns = enc_end_wall;
  msgs::set_string(s.encoder_id, e.encoder_id);
  s.encoder_fingerprint = e.fingerprint;
  s.num_views = static_cast<uint16_t>(V);
  s.grid_h = static_cast<uint16_t>(out.grid_h);
  s.grid_w = static_cast<uint16_t>(out.grid_w);
  s.token_dim = static_cast<uint16_t>(out.dim);
  s.dtype = e.dtype;
  msgs::borrow(s.payload, cell.payload.data(), tokens * es);
  msgs::borrow(s.cls, cell.cls.data(), with_cls ? vec * es : 0);
  msgs::borrow(s.pooled, cell.pooled.data(), cfg.publish_pooled() ? vec * es : 0);
  const dds::Status st = features_writer->write(s);
  if (st == dds::Status::kOk) {
    ++published;
    ++cell.published;
    rate_out.tick(mono_ns(), s.payload._length);
    lat_capture_to_publish.record(wall_ns() - oldest);
  } else {
    ++write_failures;
    if (warn_limit.admit(mono_ns())) {
      spdlog::warn("PatchFeatures write failed for cell {}: {} ({} failures so far)", cell.cell_id, dds::to_string(st),
                   write_failures);
    }
  }
}

void EncoderService::Impl::collect(BatchWindow& window, LoadedEncoder& e, log::RateLimiter& warn_limit) {
  while (!stop && window.open(mono_ns())) {
    const uint64_t frames_seen = frames_signal.count();  // before looking: a frame arriving meanwhile wakes the wait
    for (size_t i = 0; i < cells.size(); ++i) {
      CellState& c = *cells[i];
      if (!window.waiting(i) || !c.capture->latest(c.frames, c.last_seq, c.max_skew_ns)) continue;
      for (size_t v = 0; v < c.views; ++v) c.last_seq[v] = c.frames[v].seq;
      // A frame that cannot be used (wrong size or channel count, a camera
      // that changed its resolution) is dropped and counted; the service
      // keeps publishing what it can and reports why in ServiceStatus.
      const std::string bad = check_frames(c, e);
      if (!bad.empty()) {
        window.drop(i);
        ++bad_frames;
        last_problem = bad;
        if (warn_limit.admit(mono_ns())) spdlog::warn("dropping frame set: {} ({} so far)", bad, bad_frames);
        continue;
      }
      window.join(i, mono_ns());
    }
    if (window.silent() == 0) break;
    frames_signal.wait_past(frames_seen, window.deadline());  // the next frame of any camera, or the deadline
  }
}

void EncoderService::Impl::preprocess(const BatchWindow& window, LoadedEncoder& e) {
  const size_t plane = static_cast<size_t>(3 * e.image_h * e.image_w);
  size_t b = 0;
  for (size_t i = 0; i < cells.size(); ++i) {
    if (!window.joined(i)) continue;
    CellState& c = *cells[i];
    for (size_t v = 0; v < c.views; ++v, ++b) {
      const Frame& f = c.frames[v];
      if (!e.device_preprocess) e.preprocess->run(f.pixels.data(), f.height, f.width, f.order, e.pixels + b * plane);
      c.capture_ns[v] = f.capture_ns;
    }
  }
  if (!e.device_preprocess) return;
  // On the GPU, into the model's input: one call per run of views of the
  // same size and channel order (the kernels follow on the stream the
  // forward pass runs on).
  e.images.clear();
  const Frame* run0 = nullptr;
  size_t first = 0;
  auto flush = [&] {
    if (e.images.empty()) return;
    e.device_preprocess->run(e.images.data(), static_cast<int64_t>(e.images.size()), run0->height, run0->width,
                             run0->order, e.model->input_buffer() + first * plane);
    first += e.images.size();
    e.images.clear();
  };
  for (size_t i = 0; i < cells.size(); ++i) {
    if (!window.joined(i)) continue;
    for (const Frame& f : cells[i]->frames) {
      if (run0 != nullptr && (f.height != run0->height || f.width != run0->width || f.order != run0->order)) flush();
      if (e.images.empty()) run0 = &f;
      e.images.push_back(f.pixels.data());
    }
  }
  flush();
}

void EncoderService::Impl::encode_and_publish(const BatchWindow& window, LoadedEncoder& e, size_t views,
                                              log::RateLimiter& warn_limit) {
  const int64_t t_pre = mono_ns();
  preprocess(window, e);
  const int64_t t_enc = mono_ns();
  const int64_t enc_start_wall = wall_ns();
  const auto B = static_cast<int64_t>(views);
  const auto out = e.device_preprocess ? e.model->forward_input(B, e.image_h, e.image_w)
                                       : e.model->forward(e.pixels, B, e.image_h, e.image_w);
  const int64_t enc_end_wall = wall_ns();
  lat_preprocess.record(t_enc - t_pre);
  lat_encode.record(mono_ns() - t_enc);
  ++batches;
  views_encoded += views;
  largest_batch = std::max<uint64_t>(largest_batch, views);
  size_t all_views = 0;
  for (const auto& c : cells) all_views += c->views;
  if (views < all_views) ++partial_batches;
  size_t first = 0;
  for (size_t i = 0; i < cells.size(); ++i) {
    if (!window.joined(i)) continue;
    publish(*cells[i], e, out, first, enc_start_wall, enc_end_wall, warn_limit);
    first += cells[i]->views;
  }
}

void EncoderService::Impl::report_status(int64_t status_period) {
  auto& r = report;
  r.rate("features_out", rate_out.take(mono_ns()).hz);
  r.latency("preprocess", lat_preprocess);
  r.latency("encode", lat_encode);
  r.latency("capture_to_publish", lat_capture_to_publish);
  r.counter("features_published", published);
  r.counter("write_failures", write_failures);
  r.counter("ticks_without_fresh_views", skew_waits);
  r.counter("frame_sets_dropped", bad_frames);
  r.counter("encode_batches", batches);
  r.counter("views_encoded", views_encoded);
  r.counter("largest_batch_views", largest_batch);
  r.counter("batches_without_every_cell", partial_batches);
  std::string problem = last_problem;
  last_problem.clear();  // reported once per window
  for (auto& c : cells) {
    if (cells.size() > 1) {
      r.counter(c->cell_id + "_features_published", c->published);
      r.counter(c->cell_id + "_ticks_without_fresh_views", c->ticks_without_views);
    }
    for (size_t v = 0; v < c->views; ++v) {
      auto vc = c->capture->counters(v);
      r.counter(c->capture->view_id(v) + "_frames", vc.frames);
      r.counter(c->capture->view_id(v) + "_errors", vc.errors);
      if (vc.ended || vc.errors) problem = "camera " + c->capture->view_id(v) + ": " + vc.last_error;
    }
  }
  r.counter("encoder_swaps", swaps);
  r.counter("encoder_swap_failures", swap_failures);
  r.publish(*status_writer, problem.empty() ? pp_msg_SERVICE_STATE_RUNNING : pp_msg_SERVICE_STATE_DEGRADED, problem,
            status_period);
  publish_encoder_status();
}

int EncoderService::run() {
  Impl& m = *impl_;
  const auto& cfg = m.cfg;
  const int64_t period = static_cast<int64_t>(1e9 / cfg.rate_hz());
  const int64_t status_period = static_cast<int64_t>(cfg.status_period_s() * 1e9);
  size_t total_views = 0;
  for (const auto& c : m.cells) total_views += c->views;
  log::RateLimiter warn_limit(5 * kNsPerS);
  BatchWindow window(m.cells.size(), static_cast<int64_t>(cfg.max_batch_wait_ms() * 1e6));
  int64_t next = mono_ns();
  int64_t next_status = next + status_period;
  spdlog::info("publishing {} views of {} cell{} at {:.1f} Hz as {} ({}x{} input), fingerprint {:016x}", total_views,
               m.cells.size(), m.cells.size() > 1 ? "s" : "", cfg.rate_hz(),
               m.enc->dtype == pp_msg_TENSOR_DTYPE_F16 ? "f16" : "f32", m.enc->image_h, m.enc->image_w,
               m.enc->fingerprint);
  m.publish_encoder_status();

  while (!m.stop) {
    // Wait for the next tick; then for a fresh, consistent set of views of
    // every cell (bounded by the tick period, and by max_batch_wait_ms once
    // one cell is ready; a cell without one is counted and goes next time).
    timespec ts{static_cast<time_t>(next / kNsPerS), static_cast<long>(next % kNsPerS)};
    clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, nullptr);
    next += period;
    if (next < mono_ns()) next = mono_ns();  // fell behind: skip ticks, do not burst
    // Hot swap: commands, then (at this frame boundary) a loaded encoder.
    m.command_reader->take_each([&](const pp_msg_EncoderCommand& c, const dds_sample_info_t&) { m.on_command(c); });
    m.maybe_switch();
    LoadedEncoder& e = *m.enc;
    window.start(next);
    m.collect(window, e, warn_limit);
    size_t views = 0;
    for (size_t i = 0; i < m.cells.size(); ++i) {
      if (window.joined(i)) {
        views += m.cells[i]->views;
      } else if (window.waiting(i)) {
        ++m.cells[i]->ticks_without_views;
        ++m.skew_waits;
      }
    }
    if (views > 0) m.encode_and_publish(window, e, views, warn_limit);  // every ready cell's views, one batch
    if (mono_ns() >= next_status) {
      next_status += status_period;
      m.report_status(status_period);
    }
  }
  spdlog::info("stopping: {} feature samples published, {} write failures", m.published, m.write_failures);
  return 0;
}

}  // namespace pp::camera_encoder
