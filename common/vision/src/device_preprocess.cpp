#include "pp/vision/device_preprocess.hpp"

#include <algorithm>
#include <cstring>
#include <map>
#include <string>
#include <vector>

#include "preprocess_detail.hpp"
#include "pp/util/error.hpp"

namespace pp::vision {

namespace {

// Rows [first, first + n) of one axis's taps (indices unchanged).
engine::ResampleTaps slice(const engine::ResampleTaps& t, int64_t first, int64_t n) {
  engine::ResampleTaps s;
  s.in = t.in;
  s.out = n;
  s.max_taps = t.max_taps;
  s.start.assign(t.start.begin() + first, t.start.begin() + first + n);
  s.count.assign(t.count.begin() + first, t.count.begin() + first + n);
  s.weights.assign(t.weights.begin() + first * t.max_taps, t.weights.begin() + (first + n) * t.max_taps);
  return s;
}

// The kernels cannot check indices: every window must lie inside the input.
void check_taps(const engine::ResampleTaps& t, const char* axis) {
  for (int64_t i = 0; i < t.out; ++i) {
    const int64_t s = t.start[static_cast<size_t>(i)], n = t.count[static_cast<size_t>(i)];
    if (s < 0 || n < 1 || n > t.max_taps || s + n > t.in) {
      throw Error(std::string("device preprocess: ") + axis + " tap window " + std::to_string(i) + " [" +
                  std::to_string(s) + ", " + std::to_string(s + n) + ") outside the input's " + std::to_string(t.in) +
                  " (max " + std::to_string(t.max_taps) + " taps)");
    }
  }
}

}  // namespace

PreprocessTables PreprocessTables::build(const PreprocessConfig& config, int64_t h, int64_t w) {
  detail::check_input(config, h, w);
  const auto [rh, rw] = config.resized_size(h, w);
  const auto [oh, ow] = config.output_size(h, w);
  const bool resized = rh != h || rw != w;
  // Not resized: the plain path's identity taps on both axes (the CPU path
  // copies the planes).
  const engine::ResampleTables full =
      engine::resample_taps(h, w, resized ? detail::resample_spec(config, rh, rw) : engine::resample_to_size(h, w, false));
  PreprocessTables t;
  t.in_h = h;
  t.in_w = w;
  t.out_h = oh;
  t.out_w = ow;
  // HF center_crop: top = (h - crop) // 2, left = (w - crop) // 2 (as Preprocessor::run).
  const int64_t top = (rh - oh) / 2, left = (rw - ow) / 2;
  t.cols = slice(full.horizontal, left, ow);
  t.row_taps = slice(full.vertical, top, oh);
  int64_t lo = h, hi = 0;
  for (int64_t y = 0; y < oh; ++y) {
    const int64_t s = t.row_taps.start[static_cast<size_t>(y)];
    lo = std::min(lo, s);
    hi = std::max(hi, s + t.row_taps.count[static_cast<size_t>(y)]);
  }
  t.row0 = lo;
  t.rows = hi - lo;
  for (auto& s : t.row_taps.start) s = static_cast<int32_t>(s - lo);
  t.row_taps.in = t.rows;
  check_taps(t.cols, "column");
  check_taps(t.row_taps, "row");
  t.round_to_uint8 = config.round_to_uint8 && resized;
  for (int k = 0; k < 3; ++k) detail::channel_affine(config, k, &t.scale[k], &t.shift[k]);
  return t;
}

engine::ResizePlan PreprocessTables::host_plan(ChannelOrder order) const {
  engine::ResizePlan p;
  p.in_h = in_h;
  p.in_w = in_w;
  p.row0 = row0;
  p.rows = rows;
  p.out_h = out_h;
  p.out_w = out_w;
  p.col_start = cols.start.data();
  p.col_count = cols.count.data();
  p.col_weights = cols.weights.data();
  p.col_taps = cols.max_taps;
  p.row_start = row_taps.start.data();
  p.row_count = row_taps.count.data();
  p.row_weights = row_taps.weights.data();
  p.row_taps = row_taps.max_taps;
  p.bgr = order == ChannelOrder::kBGR;
  p.round_to_uint8 = round_to_uint8;
  for (int k = 0; k < 3; ++k) {
    p.scale[k] = scale[k];
    p.shift[k] = shift[k];
  }
  return p;
}

void PreprocessTables::run_on_host(const uint8_t* images, int64_t n, ChannelOrder order, float* dst) const {
  const engine::ResizePlan p = host_plan(order);
  std::vector<float> tmp(static_cast<size_t>(std::max<int64_t>(p.tmp_size(n), 0)));
  engine::resize_normalize_host(p, images, n, tmp.data(), dst);
}

struct DevicePreprocessor::Impl {
  // One input size: host tables, their device copy, the plan pointing into it.
  struct Size {
    PreprocessTables tables;
    engine::Buffer device_tables;
    engine::ResizePlan plan;
  };

  explicit Impl(engine::CudaBackend& b) : be(b), upload_done(b) {}
  ~Impl() {
    // Kernels and the upload may still use the buffers freed after this.
    try {
      be.synchronize();
    } catch (...) {  // NOLINT(bugprone-empty-catch): nothing to report to in a destructor
    }
  }

  Size& size(const PreprocessConfig& config, int64_t h, int64_t w) {
    const auto key = std::make_pair(h, w);
    auto it = sizes.find(key);
    if (it != sizes.end()) return it->second;
    Size s;
    s.tables = PreprocessTables::build(config, h, w);
    const PreprocessTables& t = s.tables;
    // One device block, 4-byte elements: col start, count, weights, row start, count, weights.
    const int64_t ow = t.out_w, oh = t.out_h;
    const int64_t sizes_of[6] = {ow, ow, ow * t.cols.max_taps, oh, oh, oh * t.row_taps.max_taps};
    const void* parts[6] = {t.cols.start.data(),     t.cols.count.data(),     t.cols.weights.data(),
                            t.row_taps.start.data(), t.row_taps.count.data(), t.row_taps.weights.data()};
    int64_t total = 0;
    for (int64_t n : sizes_of) total += n;
    std::vector<float> packed(static_cast<size_t>(total));
    int64_t offset[6], o = 0;
    for (int k = 0; k < 6; ++k) {
      offset[k] = o;
      std::memcpy(packed.data() + o, parts[k], static_cast<size_t>(sizes_of[k]) * 4);
      o += sizes_of[k];
    }
    s.device_tables = be.allocate(total);
    ++allocations;
    be.upload_bytes(s.device_tables.data(), packed.data(), packed.size() * sizeof(float));
    float* d = s.device_tables.data();
    s.plan = t.host_plan(ChannelOrder::kRGB);
    s.plan.col_start = reinterpret_cast<const int32_t*>(d + offset[0]);
    s.plan.col_count = reinterpret_cast<const int32_t*>(d + offset[1]);
    s.plan.col_weights = d + offset[2];
    s.plan.row_start = reinterpret_cast<const int32_t*>(d + offset[3]);
    s.plan.row_count = reinterpret_cast<const int32_t*>(d + offset[4]);
    s.plan.row_weights = d + offset[5];
    return sizes.emplace(key, std::move(s)).first->second;
  }

  engine::CudaBackend& be;
  engine::CudaEvent upload_done;  // the last upload from `staging`
  std::map<std::pair<int64_t, int64_t>, Size> sizes;
  engine::PinnedBuffer staging;  // bytes, in floats
  engine::Buffer src, tmp;       // device: source bytes (in floats), pass-1 output
  int64_t allocations = 0;
};

DevicePreprocessor::DevicePreprocessor(PreprocessConfig config, engine::CudaBackend& backend)
    : config_(config), impl_(std::make_unique<Impl>(backend)) {}

DevicePreprocessor::~DevicePreprocessor() = default;

int64_t DevicePreprocessor::allocations() const noexcept { return impl_->allocations; }

void DevicePreprocessor::run(const uint8_t* const* images, int64_t n, int64_t h, int64_t w, ChannelOrder order,
                             float* device_dst) {
  if (n < 1) throw Error("device preprocess: expected at least one image, got " + std::to_string(n));
  if (images == nullptr || device_dst == nullptr) throw Error("device preprocess: null image list or destination");
  for (int64_t i = 0; i < n; ++i) {
    if (images[i] == nullptr) throw Error("device preprocess: image " + std::to_string(i) + " is null");
  }
  detail::check_input(config_, h, w);
  Impl& m = *impl_;
  Impl::Size& s = m.size(config_, h, w);
  engine::ResizePlan plan = s.plan;
  plan.bgr = order == ChannelOrder::kBGR;

  const int64_t image_bytes = h * w * 3, bytes = n * image_bytes;
  const int64_t words = (bytes + 3) / 4;
  // The previous upload read the staging buffer: it must be done before the
  // buffer is refilled (or replaced).
  m.upload_done.wait();
  if (m.staging.size() < words) {
    m.staging = engine::PinnedBuffer();  // free before allocating the larger one
    m.staging = engine::PinnedBuffer(words);
    ++m.allocations;
  }
  if (m.src.size() < words || m.tmp.size() < plan.tmp_size(n)) {
    m.be.synchronize();  // earlier kernels may still read the buffers replaced here
    if (m.src.size() < words) {
      m.src = engine::Buffer();  // free before allocating the larger one
      m.src = m.be.allocate(words);
      ++m.allocations;
    }
    if (m.tmp.size() < plan.tmp_size(n)) {
      m.tmp = engine::Buffer();
      m.tmp = m.be.allocate(plan.tmp_size(n));
      ++m.allocations;
    }
  }
  auto* staged = reinterpret_cast<uint8_t*>(m.staging.data());
  for (int64_t i = 0; i < n; ++i) std::memcpy(staged + i * image_bytes, images[i], static_cast<size_t>(image_bytes));
  auto* src = reinterpret_cast<uint8_t*>(m.src.data());
  engine::cuda_upload_async(m.be, src, staged, static_cast<size_t>(bytes));
  m.upload_done.record();
  engine::cuda_resize_normalize(m.be, plan, src, n, m.tmp.data(), device_dst);
}

}  // namespace pp::vision
