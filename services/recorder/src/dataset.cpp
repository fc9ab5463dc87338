#include "pp/recorder/dataset.hpp"

#include <cinttypes>
#include <cstdio>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <random>
#include <regex>

#include "pp/h5/h5.hpp"
#include "pp/log/log.hpp"
#include "pp/util/error.hpp"

namespace pp::recorder {

namespace fs = std::filesystem;
using h5::Type;

namespace {

const char* kAlignment =
    "samples at the first camera's capture stamps; other cameras: nearest frame within sync_tolerance; state: nearest "
    "RobotState within state_tolerance; action: the chunk named by that state's active_chunk_seq, rows interpolated "
    "linearly at the sample's stamp (held past its end; the previous action while no chunk executes); docs/DATASETS.md";

std::string json_list(const std::vector<std::string>& v) { return nlohmann::json(v).dump(); }

}  // namespace

// --------------------------------------------------------- EpisodeWriter

struct EpisodeWriter::Impl {
  std::string path;
  int index;
  std::vector<std::string> cameras;
  int gzip;
  std::unique_ptr<h5::File> file;
  h5::Group data, demo, obs, stamps;
  std::vector<h5::RowWriter> images, cam_stamps;
  h5::RowWriter joint_pos, joint_vel, gripper, eef_pos, eef_quat, actions, capture, state_ns, chunk_seq;
  bool started = false;
  uint64_t bytes = 0;
};

EpisodeWriter::EpisodeWriter(const std::string& path, int index, const std::vector<std::string>& cameras, int gzip)
    : impl_(std::make_unique<Impl>()) {
  Impl& m = *impl_;
  m.path = path;
  m.index = index;
  m.cameras = cameras;
  m.gzip = gzip;
  m.file = std::make_unique<h5::File>(path, h5::File::Mode::kCreateExclusive);
  m.data = m.file->root().create_group("data");
  m.demo = m.data.create_group("demo_" + std::to_string(index));
  m.obs = m.demo.create_group("obs");
  m.stamps = m.demo.create_group("stamps");
}

EpisodeWriter::~EpisodeWriter() = default;

void EpisodeWriter::append(const Sample& s) {
  Impl& m = *impl_;
  if (!m.started) {
    for (size_t c = 0; c < m.cameras.size(); ++c) {
      const Frame& f = *s.frames[c];
      m.images.emplace_back(m.obs, m.cameras[c] + "_image", Type::kU8,
                            std::vector<int64_t>{f.height, f.width, 3}, 1, m.gzip);
      m.cam_stamps.emplace_back(m.stamps, m.cameras[c] + "_capture_ns", Type::kI64, std::vector<int64_t>{}, 256);
    }
    m.joint_pos = h5::RowWriter(m.obs, "robot0_joint_pos", Type::kF64, {7}, 256);
    m.joint_vel = h5::RowWriter(m.obs, "robot0_joint_vel", Type::kF64, {7}, 256);
    m.gripper = h5::RowWriter(m.obs, "robot0_gripper_width", Type::kF64, {1}, 256);
    m.eef_pos = h5::RowWriter(m.obs, "robot0_eef_pos", Type::kF64, {3}, 256);
    m.eef_quat = h5::RowWriter(m.obs, "robot0_eef_quat", Type::kF64, {4}, 256);
    m.actions = h5::RowWriter(m.demo, "actions", Type::kF32, {static_cast<int64_t>(s.action.size())}, 256);
    m.capture = h5::RowWriter(m.stamps, "capture_ns", Type::kI64, {}, 256);
    m.state_ns = h5::RowWriter(m.stamps, "state_ns", Type::kI64, {}, 256);
    m.chunk_seq = h5::RowWriter(m.stamps, "chunk_seq", Type::kU64, {}, 256);
    m.started = true;
  }
  for (size_t c = 0; c < m.cameras.size(); ++c) {
    const Frame& f = *s.frames[c];
    m.images[c].append(f.rgb.data());
    m.cam_stamps[c].append(&f.capture_ns);
    m.bytes += f.rgb.size();
  }
  const State& st = s.state;
  m.joint_pos.append(st.q);
  m.joint_vel.append(st.dq);
  m.gripper.append(&st.gripper_width_m);
  const double* T = st.O_T_EE;
  const double pos[3] = {T[12], T[13], T[14]};
  m.eef_pos.append(pos);
  // Rotation (column-major R: R(i,j) = T[j*4+i]) as a quaternion x y z w.
  const double r00 = T[0], r11 = T[5], r22 = T[10], r21 = T[6], r12 = T[9], r02 = T[8], r20 = T[2], r10 = T[1],
               r01 = T[4];
  double q[4];
  const double tr = r00 + r11 + r22;
  if (tr > 0) {
    const double k = 0.5 / std::sqrt(tr + 1.0);
    q[3] = 0.25 / k, q[0] = (r21 - r12) * k, q[1] = (r02 - r20) * k, q[2] = (r10 - r01) * k;
  } else if (r00 > r11 && r00 > r22) {
    const double k = 2.0 * std::sqrt(1.0 + r00 - r11 - r22);
    q[3] = (r21 - r12) / k, q[0] = 0.25 * k, q[1] = (r01 + r10) / k, q[2] = (r02 + r20) / k;
  } else if (r11 > r22) {
    const double k = 2.0 * std::sqrt(1.0 + r11 - r00 - r22);
    q[3] = (r02 - r20) / k, q[0] = (r01 + r10) / k, q[1] = 0.25 * k, q[2] = (r12 + r21) / k;
  } else {
    const double k = 2.0 * std::sqrt(1.0 + r22 - r00 - r11);
    q[3] = (r10 - r01) / k, q[0] = (r02 + r20) / k, q[1] = (r12 + r21) / k, q[2] = 0.25 * k;
  }
  m.eef_quat.append(q);
  m.actions.append(s.action.data());
  m.capture.append(&s.t_ns);
  m.state_ns.append(&st.stamp_ns);
  m.chunk_seq.append(&s.chunk_seq);
  m.bytes += 8 * (7 + 7 + 1 + 3 + 4 + 4) + 4 * s.action.size();
}

int64_t EpisodeWriter::samples() const noexcept { return impl_->started ? impl_->actions.rows() : 0; }
uint64_t EpisodeWriter::bytes() const noexcept { return impl_->bytes; }
const std::string& EpisodeWriter::path() const noexcept { return impl_->path; }

void EpisodeWriter::finish(const EpisodeMeta& meta, const std::vector<const Chunk*>& chunks) {
  Impl& m = *impl_;
  const int64_t n = samples();
  std::vector<float> rewards(static_cast<size_t>(n), 0.0f);
  std::vector<uint8_t> dones(static_cast<size_t>(n), 0);
  if (n > 0) {
    dones.back() = 1;
    if (meta.success) rewards.back() = 1.0f;
  }
  m.demo.write("rewards", Type::kF32, {n}, rewards.data());
  m.demo.write("dones", Type::kU8, {n}, dones.data());
  // The chunks that supplied actions (padded to the first chunk's horizon).
  h5::Group cg = m.demo.create_group("chunks");
  const int64_t K = static_cast<int64_t>(chunks.size());
  const int64_t H = K > 0 ? chunks[0]->horizon : 0, A = K > 0 ? chunks[0]->dim : 0;
  std::vector<uint64_t> seq;
  std::vector<int64_t> t0, dt;
  std::vector<float> pay(static_cast<size_t>(K * H * A));
  for (int64_t k = 0; k < K; ++k) {
    const Chunk& c = *chunks[static_cast<size_t>(k)];
    seq.push_back(c.seq);
    t0.push_back(c.t0_ns);
    dt.push_back(c.dt_ns);
    for (int64_t h = 0; h < H; ++h) {
      const int64_t src = std::min<int64_t>(h, static_cast<int64_t>(c.horizon) - 1);
      for (int64_t a = 0; a < A && a < c.dim; ++a) {
        pay[static_cast<size_t>((k * H + h) * A + a)] = c.payload[static_cast<size_t>(src * c.dim + a)];
      }
    }
  }
  cg.write("seq", Type::kU64, {K}, seq.data());
  cg.write("t0_ns", Type::kI64, {K}, t0.data());
  cg.write("dt_ns", Type::kI64, {K}, dt.data());
  cg.write("actions", Type::kF32, {K, H, A}, pay.data());
  m.demo.set_attr("num_samples", n);
  m.demo.set_attr("task", meta.task);
  m.demo.set_attr("seed", static_cast<int64_t>(meta.seed));
  m.demo.set_attr("episode_id", static_cast<int64_t>(meta.episode_id));
  m.demo.set_attr("success", static_cast<int64_t>(meta.success ? 1 : 0));
  m.demo.set_attr("reason", meta.reason);
  m.demo.set_attr("start_ns", meta.start_ns);
  m.demo.set_attr("end_ns", meta.end_ns);
  m.demo.set_attr("producer", meta.producer);
  m.demo.set_attr("policy_id", meta.policy_id);
  m.demo.set_attr("action_space", meta.action_space);
  m.demo.set_attr("action_dt_s", meta.action_dt_s);
  m.demo.set_attr("alignment", std::string(kAlignment));
  m.images.clear();
  m.cam_stamps.clear();
  m.joint_pos = {}, m.joint_vel = {}, m.gripper = {}, m.eef_pos = {}, m.eef_quat = {}, m.actions = {}, m.capture = {},
  m.state_ns = {}, m.chunk_seq = {};
  m.obs = {}, m.stamps = {}, m.demo = {}, m.data = {};
  m.file->close_and_sync();
}

// --------------------------------------------------------------- Dataset

Dataset::Dataset(const std::string& dir, const CellDescription& cell) : dir_(dir), cell_(cell) {
  std::error_code ec;
  fs::create_directories(fs::path(dir) / "episodes", ec);
  if (ec) throw Error(dir + "/episodes: cannot create: " + ec.message());
  fs::create_directories(fs::path(dir) / "discarded", ec);
  if (ec) throw Error(dir + "/discarded: cannot create: " + ec.message());
  index_ = (fs::path(dir) / "dataset.hdf5").string();
  if (fs::exists(index_)) {
    h5::File f(index_, h5::File::Mode::kRead);
    const h5::Group root = f.root();
    if (!root.has("data")) throw Error(index_ + ": not a recorder dataset: no group /data");
    const h5::Group d = root.open_group("data");
    if (!d.has_attr("pp_format") || d.attr_string("pp_format") != "pp_dataset") {
      throw Error(index_ + ": data: attribute pp_format: expected 'pp_dataset', found " +
                  (d.has_attr("pp_format") ? "'" + d.attr_string("pp_format") + "'" : std::string("none")) +
                  " (not written by pp_record; choose another --out)");
    }
    const std::string cams = d.attr_string("cameras");
    if (cams != json_list(cell.cameras)) {
      throw Error(index_ + ": data: attribute cameras: the dataset has " + cams + ", this recording " +
                  json_list(cell.cameras) + " (record into another --out)");
    }
    id_ = d.attr_string("pp_dataset_id");
  } else {
    std::random_device rd;
    const uint64_t v = (static_cast<uint64_t>(rd()) << 32) ^ rd();
    char b[24];
    std::snprintf(b, sizeof b, "%016" PRIx64, v);
    id_ = b;
  }
  const std::regex done(R"(demo_(\d+)\.hdf5)"), partial(R"(\.demo_(\d+)\.hdf5\.partial)");
  for (const auto& e : fs::directory_iterator(fs::path(dir) / "episodes")) {
    const std::string name = e.path().filename().string();
    std::smatch mm;
    if (std::regex_match(name, mm, done)) {
      const int n = std::stoi(mm[1]);
      next_ = std::max(next_, n + 1);
      try {
        h5::File f(e.path().string(), h5::File::Mode::kRead);
        samples_[n] = f.root().open_group("data").open_group("demo_" + std::to_string(n)).attr_int("num_samples");
      } catch (const Error& err) {
        spdlog::error("{} (not linked into the index)", err.what());
      }
    } else if (std::regex_match(name, mm, partial)) {
      const int n = std::stoi(mm[1]);
      next_ = std::max(next_, n + 1);
      spdlog::warn("{}: an episode a stopped recorder did not finish: not linked, left for inspection",
                   e.path().string());
    }
  }
  for (const auto& e : fs::directory_iterator(fs::path(dir) / "discarded")) {
    std::smatch mm;
    const std::string name = e.path().filename().string();
    if (std::regex_match(name, mm, done)) next_ = std::max(next_, std::stoi(mm[1]) + 1);
  }
  rewrite_index();
}

std::string Dataset::partial_path(int n) const {
  return (fs::path(dir_) / "episodes" / (".demo_" + std::to_string(n) + ".hdf5.partial")).string();
}

std::string Dataset::episode_path(int n) const {
  return (fs::path(dir_) / "episodes" / ("demo_" + std::to_string(n) + ".hdf5")).string();
}

int64_t Dataset::total_samples() const noexcept {
  int64_t t = 0;
  for (const auto& [n, s] : samples_) t += s;
  return t;
}

void Dataset::commit(int n, int64_t samples) {
  if (std::rename(partial_path(n).c_str(), episode_path(n).c_str()) != 0) {
    throw Error(episode_path(n) + ": rename from " + partial_path(n) + ": " + std::strerror(errno));
  }
  samples_[n] = samples;
  next_ = std::max(next_, n + 1);
  rewrite_index();
}

void Dataset::discard(int n, const std::string& reason) {
  const std::string to = (fs::path(dir_) / "discarded" / ("demo_" + std::to_string(n) + ".hdf5")).string();
  try {
    h5::File f(partial_path(n), h5::File::Mode::kReadWrite);
    f.root().set_attr("pp_discarded", reason);
    f.close_and_sync();
  } catch (const Error& e) {
    spdlog::warn("{}", e.what());
  }
  if (std::rename(partial_path(n).c_str(), to.c_str()) != 0) {
    throw Error(to + ": rename from " + partial_path(n) + ": " + std::strerror(errno));
  }
  next_ = std::max(next_, n + 1);
}

void Dataset::drop(int n) {
  std::error_code ec;
  fs::remove(partial_path(n), ec);
  next_ = std::max(next_, n + 1);
}

void Dataset::rewrite_index() {
  h5::write_atomically(index_, [&](const std::string& tmp) {
    h5::File f(tmp, h5::File::Mode::kCreate);
    h5::Group d = f.root().create_group("data");
    nlohmann::json env = {{"env_name", cell_.env_name},
                          {"type", cell_.env_type},
                          {"env_kwargs",
                           {{"cell_id", cell_.cell_id},
                            {"cameras", nlohmann::json::parse(cell_.cameras_json)},
                            {"sample_rate_hz", cell_.sample_rate_hz}}}};
    d.set_attr("total", total_samples());
    d.set_attr("env_args", env.dump());
    d.set_attr("pp_format", std::string("pp_dataset"));
    d.set_attr("pp_format_version", int64_t{1});
    d.set_attr("pp_dataset_id", id_);
    d.set_attr("cameras", json_list(cell_.cameras));
    for (const auto& [n, s] : samples_) {
      const std::string name = "demo_" + std::to_string(n);
      d.link_external(name, "episodes/" + name + ".hdf5", "/data/" + name);
    }
    d = {};
    f.close();
  });
}

}  // namespace pp::recorder
