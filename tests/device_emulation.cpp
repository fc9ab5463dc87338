// DeviceLikeBackend (device_emulation.hpp): the CPU backend with a device's
// memory discipline and recorded graphs.

#include "device_emulation.hpp"

#include <atomic>
#include <cstring>
#include <limits>
#include <string>
#include <utility>

#include "pp/util/error.hpp"

namespace pp::test {

using pp::engine::Activation;
using pp::engine::SamplerStep;

namespace {
std::atomic<uint64_t> next_id{1};

// The recorded operator calls of one DeviceLikeBackend.
class RecordedGraph final : public pp::engine::Graph {
 public:
  RecordedGraph(std::vector<std::function<void()>> recorded, uint64_t by) : ops(std::move(recorded)), owner(by) {}
  std::vector<std::function<void()>> ops;
  uint64_t owner;
};
}  // namespace

DeviceLikeBackend::DeviceLikeBackend(int threads) : cpu_(pp::engine::make_cpu_backend(threads)), id_(next_id++) {}
DeviceLikeBackend::~DeviceLikeBackend() = default;

int DeviceLikeBackend::threads() const noexcept { return cpu_->threads(); }

void DeviceLikeBackend::refuse_while_recording(const char* what) const {
  if (recording_) {
    throw pp::Error(std::string("device-like ") + what +
                    ": not allowed while recording a graph (inside Backend::record only operators may be called)");
  }
}

pp::engine::Buffer DeviceLikeBackend::allocate(int64_t n) {
  refuse_while_recording("allocate");
  const int64_t count = n > 0 ? n : 1;
  std::shared_ptr<float> owner(new float[static_cast<size_t>(count)], std::default_delete<float[]>());
  std::fill(owner.get(), owner.get() + count, std::numeric_limits<float>::quiet_NaN());
  float* p = owner.get();
  return pp::engine::Buffer(p, n, std::move(owner));
}

void DeviceLikeBackend::upload(float* dst, const float* src_host, int64_t n) {
  refuse_while_recording("upload");
  ++uploads_;
  if (n > 0) std::memcpy(dst, src_host, static_cast<size_t>(n) * sizeof(float));
}
void DeviceLikeBackend::download(float* dst_host, const float* src, int64_t n) {
  refuse_while_recording("download");
  ++downloads_;
  if (n > 0) std::memcpy(dst_host, src, static_cast<size_t>(n) * sizeof(float));
}
void DeviceLikeBackend::upload_bytes(void* dst, const void* src_host, size_t bytes) {
  refuse_while_recording("upload_bytes");
  ++uploads_;
  if (bytes > 0) std::memcpy(dst, src_host, bytes);
}
void DeviceLikeBackend::prepare_weight(const float* W, int64_t N, int64_t K) {
  refuse_while_recording("prepare_weight");
  cpu_->prepare_weight(W, N, K);
}
void DeviceLikeBackend::reserve_linear(int64_t max_rows, int64_t max_k) {
  refuse_while_recording("reserve_linear");
  cpu_->reserve_linear(max_rows, max_k);
}
void DeviceLikeBackend::synchronize() {
  refuse_while_recording("synchronize");
  cpu_->synchronize();
}
void DeviceLikeBackend::reserve_attention(int64_t max_batch, int64_t max_heads, int64_t max_tokens) {
  refuse_while_recording("reserve_attention");
  cpu_->reserve_attention(max_batch, max_heads, max_tokens);
}

std::unique_ptr<pp::engine::Graph> DeviceLikeBackend::record(const std::function<void()>& enqueue) {
  refuse_while_recording("record (recordings do not nest)");
  recorded_.clear();
  recording_ = true;
  try {
    enqueue();
  } catch (const std::exception& e) {
    recording_ = false;
    recorded_.clear();
    throw pp::Error(std::string("device-like record: nothing was recorded or run: ") + e.what());
  }
  recording_ = false;
  recorded_ops_ += static_cast<int64_t>(recorded_.size());
  return std::make_unique<RecordedGraph>(std::move(recorded_), id_);
}

void DeviceLikeBackend::replay(pp::engine::Graph& g) {
  refuse_while_recording("replay");
  auto* r = dynamic_cast<RecordedGraph*>(&g);
  if (r == nullptr || r->owner != id_) throw pp::Error("device-like replay: the graph was not recorded by this backend");
  for (const auto& op : r->ops) op();
  replayed_ops_ += static_cast<int64_t>(r->ops.size());
}



template <class F>
void DeviceLikeBackend::issue(F&& op) {
  if (recording_) {
    recorded_.emplace_back(std::forward<F>(op));
  } else {
    ++eager_ops_;
    op();
  }
}

// Every operator: the CPU backend's, with its (checked) operands captured by
// value: views, parameter structs and the mask, as a graph bakes them in.
using pp::engine::ConstMatrixView;
using pp::engine::ImageBatch;
using pp::engine::MatrixView;
using pp::engine::Norm;
using pp::engine::RopeParams;
using pp::engine::RowBroadcast;

void DeviceLikeBackend::do_linear(ConstMatrixView x, ConstMatrixView w, const float* b, MatrixView y, Activation act) {
  auto* c = cpu_.get();
  issue([=] { c->linear(x, w, b, y, act); });
}
void DeviceLikeBackend::do_layernorm(ConstMatrixView x, const Norm& n, MatrixView y) {
  auto* c = cpu_.get();
  issue([=] { c->layernorm(x, n, y); });
}
void DeviceLikeBackend::do_add_scaled_layernorm(MatrixView x, ConstMatrixView y, const float* scale, const Norm& n,
                                                MatrixView out) {
  auto* c = cpu_.get();
  issue([=] { c->add_scaled_layernorm(x, y, scale, n, out); });
}
void DeviceLikeBackend::do_add_rows(MatrixView x, ConstMatrixView y, RowBroadcast r) {
  auto* c = cpu_.get();
  issue([=] { c->add_rows(x, y, r); });
}
void DeviceLikeBackend::do_copy(float* dst, const float* src, int64_t n) {
  auto* c = cpu_.get();
  issue([=] { c->copy(dst, src, n); });
}
void DeviceLikeBackend::do_activate(float* x, int64_t n, Activation act) {
  auto* c = cpu_.get();
  issue([=] { c->activate(x, n, act); });
}
void DeviceLikeBackend::do_swiglu(ConstMatrixView x, MatrixView y) {
  auto* c = cpu_.get();
  issue([=] { c->swiglu(x, y); });
}
void DeviceLikeBackend::do_add_scaled(MatrixView x, ConstMatrixView y, const float* scale) {
  auto* c = cpu_.get();
  issue([=] { c->add_scaled(x, y, scale); });
}
void DeviceLikeBackend::do_attention(ConstMatrixView q, ConstMatrixView k, ConstMatrixView v,
                                     const pp::engine::AttentionParams& p, MatrixView out) {
  auto* c = cpu_.get();
  const pp::engine::AttentionParams params = p;  // by value: the caller's mask may change or go
  issue([=] { c->attention(q, k, v, params, out); });
}
void DeviceLikeBackend::do_rope(MatrixView x, const RopeParams& p) {
  auto* c = cpu_.get();
  const RopeParams params = p;
  issue([=] { c->rope(x, params); });
}
void DeviceLikeBackend::do_patch_embed(const ImageBatch& images, int64_t patch, ConstMatrixView weight,
                                       const float* bias, float* scratch, MatrixView out) {
  auto* c = cpu_.get();
  const ImageBatch im = images;
  issue([=] { c->patch_embed(im, patch, weight, bias, scratch, out); });
}
void DeviceLikeBackend::do_sampler_step(float* x, const float* eps, int64_t n, const SamplerStep& k,
                                        const float* noise) {
  auto* c = cpu_.get();
  issue([=] { c->sampler_step(x, eps, n, k, noise); });
}

}  // namespace pp::test
