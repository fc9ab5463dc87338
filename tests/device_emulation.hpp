#pragma once
// A CPU backend that behaves like a device backend, so that the device code
// paths of the models and graphs (Backend::record / replay) are tested on a
// machine without a GPU.
//
// DeviceLikeBackend wraps the CPU backend (make_cpu_backend) and:
// - says host_memory() == false, so the models upload inputs, download
//   outputs and keep host sides as they do on CUDA;
// - allocate() returns host memory filled with NaN, so reading memory that
//   nothing wrote shows up in the results;
// - upload / download / upload_bytes are memcpy, refused (pp::Error) while
//   recording, as are allocate, synchronize, reserve_*, prepare_weight;
// - record() does not run the operators `enqueue` issues: it stores each
//   call with its arguments by value (pointers, sizes, scalars, the
//   AttentionMask) and returns a graph that replay() runs again, exactly
//   as a CUDA graph bakes in what it was captured with. So a region that
//   reads host values which change between calls, or issues a copy, gives
//   wrong results or an error here as it would on the GPU.
// Counters tell eager operator calls from replayed ones.

#include <cstdint>
#include <functional>
#include <memory>
#include <vector>

#include "pp/engine/backend.hpp"

namespace pp::test {

class DeviceLikeBackend final : public pp::engine::Backend {
 public:
  explicit DeviceLikeBackend(int threads = 1);
  ~DeviceLikeBackend() override;

  const char* name() const noexcept override { return "device-like"; }
  int threads() const noexcept override;
  bool host_memory() const noexcept override { return false; }
  pp::engine::Buffer allocate(int64_t n) override;
  void upload(float* dst, const float* src_host, int64_t n) override;
  void download(float* dst_host, const float* src, int64_t n) override;
  void upload_bytes(void* dst, const void* src_host, size_t bytes) override;
  void prepare_weight(const float* W, int64_t N, int64_t K) override;
  void reserve_linear(int64_t max_rows, int64_t max_k) override;
  void synchronize() override;
  void reserve_attention(int64_t max_batch, int64_t max_heads, int64_t max_tokens) override;

  std::unique_ptr<pp::engine::Graph> record(const std::function<void()>& enqueue) override;
  void replay(pp::engine::Graph& g) override;

  bool recording() const noexcept { return recording_; }
  /// Operator calls run directly, recorded, and run by replays.
  int64_t eager_ops() const noexcept { return eager_ops_; }
  int64_t recorded_ops() const noexcept { return recorded_ops_; }
  int64_t replayed_ops() const noexcept { return replayed_ops_; }
  int64_t uploads() const noexcept { return uploads_; }
  int64_t downloads() const noexcept { return downloads_; }

 protected:
  void do_linear(pp::engine::ConstMatrixView x, pp::engine::ConstMatrixView w, const float* b,
                 pp::engine::MatrixView y, pp::engine::Activation act) override;
  void do_layernorm(pp::engine::ConstMatrixView x, const pp::engine::Norm& n, pp::engine::MatrixView y) override;
  void do_add_scaled_layernorm(pp::engine::MatrixView x, pp::engine::ConstMatrixView y, const float* scale,
                               const pp::engine::Norm& n, pp::engine::MatrixView out) override;
  void do_add_rows(pp::engine::MatrixView x, pp::engine::ConstMatrixView y, pp::engine::RowBroadcast r) override;
  void do_copy(float* dst, const float* src, int64_t n) override;
  void do_activate(float* x, int64_t n, pp::engine::Activation act) override;
  void do_swiglu(pp::engine::ConstMatrixView x, pp::engine::MatrixView y) override;
  void do_add_scaled(pp::engine::MatrixView x, pp::engine::ConstMatrixView y, const float* scale) override;
  void do_attention(pp::engine::ConstMatrixView q, pp::engine::ConstMatrixView k, pp::engine::ConstMatrixView v,
                    const pp::engine::AttentionParams& p, pp::engine::MatrixView out) override;
  void do_rope(pp::engine::MatrixView x, const pp::engine::RopeParams& p) override;
  void do_patch_embed(const pp::engine::ImageBatch& images, int64_t patch, pp::engine::ConstMatrixView weight,
                      const float* bias, float* scratch, pp::engine::MatrixView out) override;
  void do_sampler_step(float* x, const float* eps, int64_t n, const pp::engine::SamplerStep& k,
                       const float* noise) override;

 private:
  void refuse_while_recording(const char* what) const;
  // Runs `op` now (no allocation), or stores it when recording.
  template <class F>
  void issue(F&& op);

  std::unique_ptr<pp::engine::Backend> cpu_;
  bool recording_ = false;
  std::vector<std::function<void()>> recorded_;
  int64_t eager_ops_ = 0, recorded_ops_ = 0, replayed_ops_ = 0, uploads_ = 0, downloads_ = 0;
  const uint64_t id_;
};

}  // namespace pp::test
