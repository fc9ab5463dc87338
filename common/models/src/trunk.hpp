#pragma once
// Private to pp::models: the policy's trunk. The observation window (patch
// features, optional compression, proprioception, goal) through the GPT
// blocks with their causal mask, to the rows an action head reads.
// tools/patch_policy/model.py (Trunk) is its reference.

#include <cstdint>
#include <functional>
#include <vector>

#include "policy_parts.hpp"
#include "pp/models/policy.hpp"

namespace pp::models::detail {

class Trunk {
 public:
  // Takes the trunk.* weights from `w`; workspaces for the whole window.
  Trunk(const PolicyConfig& cfg, Runtime& rt, Weights& w);
  Trunk(const Trunk&) = delete;
  Trunk& operator=(const Trunk&) = delete;

  // Uploads the window (and compresses it) and runs the trunk's region;
  // returns its output rows in backend memory: all N rows, or only the
  // newest token's (`last_only`, the last layer pruned to that row), which
  // are output(last_only) until the next run.
  const float* run(const PolicyInput& in, bool last_only);
  const float* output(bool last_only) const;

  int64_t tokens() const noexcept { return N; }            // N = frames x tokens per frame
  int64_t tokens_per_frame() const noexcept { return P; }  // as the trunk sees them (after compression)
  int64_t out_width() const noexcept { return R; }         // width of an output row
  // Executed-when-dense flops of the trunk (every score, every row).
  double dense_flops() const;

 private:
  void compress(const float* src, int64_t frames, Work& dst, int64_t col_row0);
  void compress_conv(int64_t frames, Work& dst, int64_t col_row0);
  void layers(bool last_only);  // the region's operators

  const PolicyConfig& cfg;
  Runtime& rt_;
  // sizes: P tokens of D channels per frame as the trunk sees them; Pin x
  // Din as the encoder publishes them (different with compression)
  int64_t T = 0, P = 0, N = 0, D = 0, E = 0, R = 0, Hm = 0, Pin = 0, Din = 0;

  // observation.compress
  Tensor raw, conv_w, conv_b;
  Work cols;
  const float *d_conv_w = nullptr, *d_conv_b = nullptr;
  struct Bin {
    int64_t begin, end;
  };
  std::vector<Bin> bins_h, bins_w;  // avg_pool: adaptive_avg_pool2d bins

  Tensor in_goal, in_feat, in_prop, in_b, pos;
  const float *d_in_goal = nullptr, *d_in_feat = nullptr, *d_in_prop = nullptr, *d_in_b = nullptr, *d_pos = nullptr;
  struct Block {
    LayerNormW ln1, ln2;
    Lin qkv, proj, fc, cproj;
    PreNormBlock pre;  // the same weights as a shared block (blocks.hpp)
  };
  std::vector<Block> blocks;
  LayerNormW ln_f;
  Lin lm_head;

  // workspaces (Work: backend memory, with a host side where noted)
  Work feats, prop, goal_in;  // host side: the window, proprio and goal as given
  Work x, h, qkv, att, y, mlp, goal_rows, prop_rows, out;

  // The region's operators (all rows, last row only), made once: a
  // std::function per call would allocate.
  std::function<void()> ops_[2];
  const float* goal_ = nullptr;  // the region's goal rows (backend memory)
};

}  // namespace pp::models::detail
