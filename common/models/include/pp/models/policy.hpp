#pragma once
/// @file
/// The Patch Policy: a GPT trunk over all patch tokens of a window of T
/// frames (block-causal mask: full attention inside a frame, causal across
/// frames) and a VQ-BeT or Diffusion Policy action head. One model
/// definition over the engine's Backend seam; loaded from a checkpoint
/// folder (config.json + model.safetensors, docs/POLICY_CHECKPOINT.md). The
/// PyTorch reference of exactly this computation is tools/patch_policy.
///
/// Memory: weights, workspaces and precomputed tables are allocated in the
/// constructor; run() allocates nothing. Thread-safety: one run() at a time.
/// Inputs and outputs are host memory (the CPU backend's memory).

#include <cstdint>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "pp/engine/backend.hpp"
#include "pp/engine/tensor.hpp"

namespace pp::engine {
class WeightStore;
class GraphCache;
}

namespace pp::models {

enum class TrunkMask { kBlockCausal, kFull, kTokenCausal };
enum class GoalKind { kNone, kImage, kVector };
/// What a frame's tokens are: every patch of every view, or one global token
/// per view (the paper's CLS / average-pool baselines, P = views).
enum class ObsTokens { kPatches, kCls, kPooled };
/// Feature compression before the trunk (the paper's compression study).
enum class CompressKind { kNone, kAvgPool, kConv };
enum class ActionSpaceKind { kEeDeltaPose, kEeAbsolutePose, kJointPosition, kJointVelocity };
enum class HeadKind { kVqBet, kDiffusion };
enum class SchedulerKind { kDdpm, kDdim };

const char* to_string(TrunkMask m) noexcept;
const char* to_string(GoalKind g) noexcept;
const char* to_string(ObsTokens t) noexcept;
const char* to_string(CompressKind k) noexcept;
const char* to_string(ActionSpaceKind a) noexcept;
const char* to_string(SchedulerKind s) noexcept;

/// The checkpoint's config.json, validated. Field meanings are in
/// docs/POLICY_CHECKPOINT.md.
struct PolicyConfig {
  std::string policy_id;
  std::string encoder_id;
  uint64_t encoder_fingerprint = 0;  ///< 0: any encoder with encoder_id
  bool random_weights = false;       ///< "pp_random_weights": demo/benchmark weights

  struct Observation {
    int64_t frames = 1, views = 1, grid_h = 1, grid_w = 1, token_dim = 0;
    ObsTokens tokens = ObsTokens::kPatches;
    GoalKind goal = GoalKind::kNone;
    int64_t goal_dim = 0;  ///< vector goals
    int64_t proprio_dim = 0;
    /// Each view's grid_h x grid_w x token_dim patch grid (and an image goal
    /// alike) average-pooled to out_h x out_w (adaptive_avg_pool2d bins) or
    /// through a learned Conv2d(token_dim, channels, kernel, stride) (+ GELU
    /// when `gelu`) whose weights are trunk.compress.conv.{weight,bias}.
    struct Compress {
      CompressKind kind = CompressKind::kNone;
      int64_t out_h = 0, out_w = 0;  ///< avg_pool
      int64_t kernel = 0, stride = 0, channels = 0;
      bool gelu = false;
    } compress;
    /// Tokens per frame as the encoder publishes them (before compression).
    int64_t tokens_per_frame() const noexcept;
    int64_t goal_width() const noexcept;  ///< per-token goal channels, as published
    /// What the trunk sees after compression: patch grid, tokens per frame, channels.
    std::pair<int64_t, int64_t> trunk_grid() const noexcept;
    int64_t trunk_tokens_per_frame() const noexcept;
    int64_t trunk_token_dim() const noexcept;
    int64_t input_dim() const noexcept;   ///< the trunk's per-token input: goal + features + proprio
  } obs;

  struct Action {
    int64_t dim = 0, chunk = 0;  ///< action dimension, actions per chunk (executed from the newest frame)
    double dt_s = 0.1;           ///< time between actions
    ActionSpaceKind space = ActionSpaceKind::kEeDeltaPose;
    /// normalized = action * scale + offset (the head works in normalized units).
    std::vector<float> scale, offset;
  } action;

  struct Trunk {
    int64_t d_model = 0, layers = 0, heads = 1, mlp_hidden = 0, max_positions = 0;
    int64_t output_dim = 0;  ///< > 0: a bias-free lm_head to this width
    engine::Activation activation = engine::Activation::kGeluTanh;
    double eps = 1e-5;
    TrunkMask mask = TrunkMask::kBlockCausal;
    bool final_norm = true;
    int64_t out_dim() const noexcept { return output_dim > 0 ? output_dim : d_model; }
  } trunk;

  HeadKind head = HeadKind::kVqBet;

  struct VqBet {
    int64_t groups = 2, codes = 16, latent = 512;
    double act_scale = 1.0;
    bool sequential_select = false;
    std::vector<int64_t> bin_hidden{1024, 1024}, bin1_hidden{512, 512}, bin2_hidden{512};
    std::vector<int64_t> offset_hidden{1024, 1024}, decoder_hidden{128, 128};
  } vqbet;

  struct Diffusion {
    int64_t d_model = 0, layers = 0, heads = 1, mlp_hidden = 0, horizon = 0, action_start = 0;
    bool causal_attn = true;
    bool cond_mlp = true;      ///< "cond_encoder": "mlp" (Linear-Mish-Linear) or "none"
    bool cond_obs_emb = true;  ///< Linear from the trunk's width to d_model
    int64_t train_steps = 100, inference_steps = 10;
    SchedulerKind scheduler = SchedulerKind::kDdim;
    bool clip_sample = true;
    double eps = 1e-5;
  } diffusion;

  /// Reads `<dir>/config.json`. Throws pp::Error naming the file, the key,
  /// what was expected and what was found.
  static PolicyConfig load(const std::string& dir);
  /// Parses JSON text; `origin` names it in errors.
  static PolicyConfig parse(const std::string& json, const std::string& origin);
  /// The config.json text of this config.
  std::string to_json() const;
  /// Every tensor of model.safetensors with its shape, in a stable order.
  std::vector<std::pair<std::string, engine::Shape>> tensors() const;
};

/// One inference. Arrays are row-major float32 unless noted.
struct PolicyInput {
  const float* features = nullptr;  ///< [frames, P, token_dim], oldest first
  int64_t frames = 0;               ///< 1..T; fewer than T: the first frame is repeated (episode start)
  const float* goal = nullptr;      ///< image goal [P, token_dim] or vector goal [goal_dim]
  const float* proprio = nullptr;   ///< [frames, proprio_dim]
  const int64_t* codes = nullptr;   ///< VQ-BeT: [groups] codes to use instead of choosing
  const float* noise = nullptr;     ///< Diffusion: [1 + steps, horizon, dim] (initial sample, then per step)
};

struct SampleOptions {
  bool argmax = false;        ///< VQ-BeT: most likely code instead of sampling
  double temperature = 1.0;   ///< VQ-BeT: softmax(logits / temperature)
  int64_t steps = 0;          ///< Diffusion: 0 = the checkpoint's inference_steps
  int scheduler = -1;         ///< Diffusion: -1 = the checkpoint's, else SchedulerKind
};

struct PolicyOutput {
  const float* actions = nullptr;  ///< [chunk, dim], un-normalized, for the newest frame
  int64_t chunk = 0, dim = 0;
  const float* code_logits = nullptr;  ///< VQ-BeT: [groups, codes] (bin2 row given the first code)
  const int64_t* codes = nullptr;      ///< VQ-BeT: [groups]
  int64_t groups = 0, codes_per_group = 0;
};

class Policy {
 public:
  /// Loads and validates a checkpoint folder: every tensor of
  /// PolicyConfig::tensors() with its shape (errors name the file, the key,
  /// expected and actual shape), NaN/Inf weights refused.
  Policy(const std::string& checkpoint_dir, engine::Backend& backend, uint64_t seed = 0);
  ~Policy();
  Policy(const Policy&) = delete;
  Policy& operator=(const Policy&) = delete;

  /// Throws pp::Error on inputs that do not fit the checkpoint (frames out of
  /// range, missing goal or proprio, codes out of range, steps out of range).
  /// Pointers in the output stay valid until the next run().
  PolicyOutput run(const PolicyInput& in, const SampleOptions& options = {});

  /// Restarts the sampling / noise generator.
  void reseed(uint64_t seed) noexcept;
  /// One inference on zero inputs, so first-use work (reduced-precision
  /// weight conversion, scratch growth, kernel loading on a GPU) happens at
  /// load, not on the first real frame; on a device backend with graphs on,
  /// a second one records them. The generator is restored after.
  void warm_up();
  /// Graphs (engine::GraphCache, backends that have them: CUDA): the device
  /// work between host round trips runs as recorded graphs, one per region
  /// (trunk, VQ-BeT read-out / bin2 / decoder, diffusion condition, each
  /// denoiser timestep), eager the first time, recorded the second,
  /// replayed after. On by default; no effect on the CPU. Changing it drops
  /// the graphs recorded so far. Results and last_run_flops() are the same
  /// either way.
  void set_graphs(bool on);
  /// Counts and, when graphs are not used, why.
  const engine::GraphCache& graphs() const noexcept;
  const PolicyConfig& config() const noexcept;
  /// Hash of the weights and the config.
  uint64_t fingerprint() const noexcept;
  /// Floating-point operations of the last run() (multiply-add = 2), as
  /// executed: attention blocks a causal mask hides and last-layer rows no
  /// output needs are not computed, so not counted.
  double last_run_flops() const noexcept;
  /// The same network computed densely (every attention score, every row of
  /// every layer; the diffusion condition still encoded once per run).
  double dense_flops(const SampleOptions& options = {}) const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

/// Writes a checkpoint folder with random weights (normal, std 1/sqrt(fan-in);
/// norms 1/0) for demos, benchmarks and tests; config.json says so
/// ("pp_random_weights": true).
void write_random_policy(const std::string& dir, const PolicyConfig& config, uint64_t seed);

/// The paper's configurations (../shared/reference/MODELS.md): VQ-BeT real robot (d 384, 8/8,
/// T=2, two views x 16x16 DINOv2 patches), VQ-BeT Push-T (d 512, 8/8, T=5,
/// 256 patches), Diffusion Policy Push-T (trunk and denoiser d 256, 8 layers,
/// 4 heads, T=2, 256 patches, horizon 16).
PolicyConfig vqbet_real_robot_config();
PolicyConfig vqbet_pusht_config();
PolicyConfig diffusion_pusht_config();

}  // namespace pp::models
