#pragma once
/// @file
/// Bicubic resampling with PyTorch's semantics
/// (torch.nn.functional.interpolate(mode="bicubic", align_corners=False)):
///
/// - without antialias: Keys cubic with A = -0.75 on the 4 nearest source
///   samples, source coordinate (dst + 0.5) * scale - 0.5, taps clamped to the
///   border;
/// - with antialias (PyTorch's separable AA path, as PIL): the cubic kernel
///   with A = -0.5 stretched by the scale when downsampling, weights
///   normalised over the taps inside the image.
///
/// `bilinear` selects the triangle filter of PyTorch's antialiased bilinear
/// path (PIL's BILINEAR), support 1 stretched by the downscale factor.
///
/// `scale` maps output to input coordinates: in/out when resizing to a size;
/// 1/scale_factor when PyTorch is given a scale_factor (it keeps the factor
/// for the coordinate mapping, and the output size is floor(in * factor)).

#include <cstdint>
#include <memory>
#include <vector>

namespace pp::engine {

struct ResampleSpec {
  int64_t out_h = 0, out_w = 0;
  /// Output-to-input scale per axis; <= 0: in / out (resize to a size).
  double scale_h = 0.0, scale_w = 0.0;
  bool antialias = false;
  /// Triangle (bilinear) filter instead of the cubic one; antialiased only
  /// (PyTorch's bilinear AA path, which is PIL's BILINEAR resize).
  bool bilinear = false;
};

/// The spec PyTorch uses for interpolate(size=(out_h, out_w)).
ResampleSpec resample_to_size(int64_t out_h, int64_t out_w, bool antialias);
/// The spec PyTorch uses for interpolate(scale_factor=(fh, fw)).
ResampleSpec resample_by_factor(int64_t in_h, int64_t in_w, double factor_h, double factor_w, bool antialias);

/// Resamples C planes of [in_h, in_w] (src, contiguous) to [out_h, out_w]
/// (dst, contiguous). Allocates its tables; for per-frame use keep a
/// BicubicResampler.
void bicubic_resample(const float* src, int64_t C, int64_t in_h, int64_t in_w, const ResampleSpec& spec, float* dst);

/// The taps of one axis of a separable resampling: output sample i is
/// sum_j weights[i * max_taps + j] * input[start[i] + j] for j < count[i],
/// accumulated in that order from 0. Indices are in range (0 <= start,
/// start + count <= in); weights past count are 0.
struct ResampleTaps {
  int64_t in = 0, out = 0, max_taps = 0;
  std::vector<int32_t> start, count;
  std::vector<float> weights;  ///< [out * max_taps]
};

/// Both axes of a resampling: horizontal first (rows of in_w -> out_w), then
/// vertical (in_h -> out_h), as BicubicResampler computes.
struct ResampleTables {
  ResampleTaps vertical, horizontal;
};

/// The tables that reproduce BicubicResampler(in_h, in_w, spec) when applied
/// in float32, horizontal pass first: the antialiased (and bilinear) tables
/// as the resampler uses them; the plain bicubic's 4 border-clamped taps
/// merged where clamping makes indices coincide (weights added; only the
/// rounding of those sums differs from the resampler's, ~1e-7 relative) and
/// exact zero weights trimmed from both ends (no effect on finite inputs);
/// identity taps (count 1, weight 1) for an
/// axis the resampler copies (antialiased: out == in on that axis; plain:
/// both axes unchanged). Throws pp::Error as the resampler's constructor
/// does, and when a size does not fit int32.
ResampleTables resample_taps(int64_t in_h, int64_t in_w, const ResampleSpec& spec);

/// A resampling of one input size, with its tap tables and scratch built
/// once: run() allocates nothing. Not thread-safe (owns its scratch).
class BicubicResampler {
 public:
  /// `max_channels`: the most planes one run() will get.
  BicubicResampler(int64_t in_h, int64_t in_w, const ResampleSpec& spec, int64_t max_channels);
  ~BicubicResampler();
  BicubicResampler(BicubicResampler&&) noexcept;
  BicubicResampler& operator=(BicubicResampler&&) noexcept;
  void run(const float* src, int64_t channels, float* dst);
  int64_t in_h() const noexcept;
  int64_t in_w() const noexcept;
  int64_t out_h() const noexcept;
  int64_t out_w() const noexcept;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace pp::engine
