#include "pp/engine/interpolate.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <utility>
#include <vector>

#include "pp/util/error.hpp"

namespace pp::engine {

namespace {

// Keys cubic convolution, |x| <= 1 and 1 < |x| < 2.
inline float cubic1(float x, float A) { return ((A + 2) * x - (A + 3)) * x * x + 1; }
inline float cubic2(float x, float A) { return ((A * x - 5 * A) * x + 8 * A) * x - 4 * A; }

// PyTorch's area_pixel_compute_scale for align_corners = false.
float axis_scale(int64_t in, int64_t out, double spec_scale) {
  if (spec_scale > 0) return static_cast<float>(spec_scale);
  return static_cast<float>(in) / static_cast<float>(out);
}

// Tap tables of the plain (non-AA) kernel along one axis: first tap and
// 4 coefficients per output sample, taps clamped to the border later.
struct PlainAxis {
  std::vector<int64_t> first;
  std::vector<float> coef;  // out x 4
};

PlainAxis plain_axis(int64_t out, float scale) {
  constexpr float A = -0.75f;
  PlainAxis ax;
  ax.first.resize(static_cast<size_t>(out));
  ax.coef.resize(static_cast<size_t>(out) * 4);
  for (int64_t i = 0; i < out; ++i) {
    const float real = scale * (static_cast<float>(i) + 0.5f) - 0.5f;
    const float fl = std::floor(real);
    const float t = real - fl;
    ax.first[static_cast<size_t>(i)] = static_cast<int64_t>(fl) - 1;
    float* c = &ax.coef[static_cast<size_t>(i) * 4];
    c[0] = cubic2(t + 1, A);
    c[1] = cubic1(t, A);
    c[2] = cubic1(1 - t, A);
    c[3] = cubic2(2 - t, A);
  }
  return ax;
}

// Antialiased weights along one axis (PyTorch's _compute_weights_aa with the
// bicubic AA filter, A = -0.5, interp_size 4, or the triangle filter,
// interp_size 2).
struct AxisWeights {
  std::vector<int64_t> start, count;
  std::vector<float> w;  // out x max_taps
  int64_t max_taps = 0;
};

AxisWeights aa_weights(int64_t in, int64_t out, float scale, bool bilinear) {
  constexpr float A = -0.5f;
  auto filter = [bilinear](float x) {
    x = std::fabs(x);
    if (bilinear) return x < 1.0f ? 1.0f - x : 0.0f;
    if (x < 1.0f) return cubic1(x, A);
    if (x < 2.0f) return cubic2(x, A);
    return 0.0f;
  };
  const float base = bilinear ? 1.0f : 2.0f;
  const float support = scale >= 1.0f ? base * scale : base;
  const float invscale = scale >= 1.0f ? 1.0f / scale : 1.0f;
  AxisWeights aw;
  aw.max_taps = static_cast<int64_t>(std::ceil(support)) * 2 + 1;
  aw.start.resize(static_cast<size_t>(out));
  aw.count.resize(static_cast<size_t>(out));
  aw.w.assign(static_cast<size_t>(out * aw.max_taps), 0.0f);
  for (int64_t i = 0; i < out; ++i) {
    const float center = scale * (static_cast<float>(i) + 0.5f);
    const int64_t xmin = std::max(static_cast<int64_t>(center - support + 0.5f), int64_t{0});
    const int64_t xsize = std::min(static_cast<int64_t>(center + support + 0.5f), in) - xmin;
    float* w = &aw.w[static_cast<size_t>(i * aw.max_taps)];
    float total = 0.0f;
    for (int64_t j = 0; j < xsize; ++j) {
      w[j] = filter((static_cast<float>(j + xmin) - center + 0.5f) * invscale);
      total += w[j];
    }
    if (total != 0.0f) {
      for (int64_t j = 0; j < xsize; ++j) w[j] /= total;
    }
    aw.start[static_cast<size_t>(i)] = xmin;
    aw.count[static_cast<size_t>(i)] = xsize;
  }
  return aw;
}

}  // namespace

struct BicubicResampler::Impl {
  int64_t ih, iw, oh, ow, max_channels;
  bool aa;
  PlainAxis py, px;    // plain
  AxisWeights ay, ax;  // antialiased
  std::vector<float> tmp;

  void run_plain(const float* src, int64_t C, float* dst) const {
    auto clampi = [](int64_t v, int64_t hi) { return std::min(std::max<int64_t>(v, 0), hi - 1); };
    for (int64_t c = 0; c < C; ++c) {
      const float* plane = src + c * ih * iw;
      float* out = dst + c * oh * ow;
      for (int64_t y = 0; y < oh; ++y) {
        const float* cy = &py.coef[static_cast<size_t>(y) * 4];
        const int64_t y0 = py.first[static_cast<size_t>(y)];
        const float* rows[4];
        for (int k = 0; k < 4; ++k) rows[k] = plane + clampi(y0 + k, ih) * iw;
        for (int64_t x = 0; x < ow; ++x) {
          const float* cx = &px.coef[static_cast<size_t>(x) * 4];
          const int64_t x0 = px.first[static_cast<size_t>(x)];
          const int64_t xs[4] = {clampi(x0, iw), clampi(x0 + 1, iw), clampi(x0 + 2, iw), clampi(x0 + 3, iw)};
          float col[4];
          for (int k = 0; k < 4; ++k) {
            const float* r = rows[k];
            col[k] = r[xs[0]] * cx[0] + r[xs[1]] * cx[1] + r[xs[2]] * cx[2] + r[xs[3]] * cx[3];
          }
          out[y * ow + x] = col[0] * cy[0] + col[1] * cy[1] + col[2] * cy[2] + col[3] * cy[3];
        }
      }
    }
  }

  void run_aa(const float* src, int64_t C, float* dst) {
    // Horizontal pass first (as PyTorch), into [C, ih, ow]; then vertical.
    const float* h_out = src;
    if (ow != iw) {
      for (int64_t r = 0; r < C * ih; ++r) {
        const float* in = src + r * iw;
        float* out = tmp.data() + r * ow;
        for (int64_t x = 0; x < ow; ++x) {
          const float* w = &ax.w[static_cast<size_t>(x * ax.max_taps)];
          const float* p = in + ax.start[static_cast<size_t>(x)];
          float acc = 0.0f;
          for (int64_t j = 0; j < ax.count[static_cast<size_t>(x)]; ++j) acc += p[j] * w[j];
          out[x] = acc;
        }
      }
      h_out = tmp.data();
    }
    if (oh == ih) {
      std::memcpy(dst, h_out, static_cast<size_t>(C * oh * ow) * sizeof(float));
      return;
    }
    for (int64_t c = 0; c < C; ++c) {
      const float* plane = h_out + c * ih * ow;
      float* out = dst + c * oh * ow;
      for (int64_t y = 0; y < oh; ++y) {
        const float* w = &ay.w[static_cast<size_t>(y * ay.max_taps)];
        const int64_t y0 = ay.start[static_cast<size_t>(y)];
        for (int64_t x = 0; x < ow; ++x) {
          float acc = 0.0f;
          for (int64_t j = 0; j < ay.count[static_cast<size_t>(y)]; ++j) acc += plane[(y0 + j) * ow + x] * w[j];
          out[y * ow + x] = acc;
        }
      }
    }
  }
};

BicubicResampler::BicubicResampler(int64_t in_h, int64_t in_w, const ResampleSpec& spec, int64_t max_channels)
    : impl_(std::make_unique<Impl>()) {
  if (spec.out_h <= 0 || spec.out_w <= 0 || in_h <= 0 || in_w <= 0 || max_channels <= 0) {
    throw Error("bicubic resample: expected positive sizes, got C=" + std::to_string(max_channels) + " in " +
                std::to_string(in_h) + "x" + std::to_string(in_w) + " out " + std::to_string(spec.out_h) + "x" +
                std::to_string(spec.out_w));
  }
  Impl& m = *impl_;
  m.ih = in_h;
  m.iw = in_w;
  m.oh = spec.out_h;
  m.ow = spec.out_w;
  m.aa = spec.antialias;
  m.max_channels = max_channels;
  if (spec.bilinear && !spec.antialias) {
    throw Error("resample: the bilinear filter is only implemented antialiased (PIL BILINEAR), got antialias = false");
  }
  const float sh = axis_scale(in_h, spec.out_h, spec.scale_h);
  const float sw = axis_scale(in_w, spec.out_w, spec.scale_w);
  if (m.aa) {
    m.ay = aa_weights(in_h, m.oh, sh, spec.bilinear);
    m.ax = aa_weights(in_w, m.ow, sw, spec.bilinear);
    m.tmp.resize(static_cast<size_t>(max_channels * in_h * m.ow));
  } else {
    m.py = plain_axis(m.oh, sh);
    m.px = plain_axis(m.ow, sw);
  }
}

namespace {

ResampleTaps identity_taps(int64_t n) {
  ResampleTaps t;
  t.in = t.out = n;
  t.max_taps = 1;
  t.start.resize(static_cast<size_t>(n));
  for (int64_t i = 0; i < n; ++i) t.start[static_cast<size_t>(i)] = static_cast<int32_t>(i);
  t.count.assign(static_cast<size_t>(n), 1);
  t.weights.assign(static_cast<size_t>(n), 1.0f);
  return t;
}

ResampleTaps aa_taps(int64_t in, int64_t out, float scale, bool bilinear) {
  AxisWeights aw = aa_weights(in, out, scale, bilinear);
  ResampleTaps t;
  t.in = in;
  t.out = out;
  t.max_taps = aw.max_taps;
  t.start.assign(aw.start.begin(), aw.start.end());
  t.count.assign(aw.count.begin(), aw.count.end());
  t.weights = std::move(aw.w);
  // aa_weights leaves weights past count at 0 (assign) and may give
  // count <= 0 only for an empty window, which the filter's support rules out.
  return t;
}

// The plain kernel's 4 taps at clamped indices y0-1+k, merged into one
// contiguous in-range window per output sample.
ResampleTaps plain_taps(int64_t in, int64_t out, float scale) {
  const PlainAxis ax = plain_axis(out, scale);
  ResampleTaps t;
  t.in = in;
  t.out = out;
  t.max_taps = 4;
  t.start.resize(static_cast<size_t>(out));
  t.count.resize(static_cast<size_t>(out));
  t.weights.assign(static_cast<size_t>(out) * 4, 0.0f);
  for (int64_t i = 0; i < out; ++i) {
    const int64_t first = ax.first[static_cast<size_t>(i)];
    const float* c = &ax.coef[static_cast<size_t>(i) * 4];
    int64_t idx[4];
    for (int k = 0; k < 4; ++k) idx[k] = std::min(std::max<int64_t>(first + k, 0), in - 1);
    float w[4] = {0.0f, 0.0f, 0.0f, 0.0f};
    for (int k = 0; k < 4; ++k) w[idx[k] - idx[0]] += c[k];  // idx is non-decreasing, steps of 0 or 1
    int64_t lo = 0, hi = idx[3] - idx[0];  // inclusive window within w
    while (lo < hi && w[lo] == 0.0f) ++lo;
    while (hi > lo && w[hi] == 0.0f) --hi;
    t.start[static_cast<size_t>(i)] = static_cast<int32_t>(idx[0] + lo);
    t.count[static_cast<size_t>(i)] = static_cast<int32_t>(hi - lo + 1);
    for (int64_t j = lo; j <= hi; ++j) t.weights[static_cast<size_t>(i * 4 + (j - lo))] = w[j];
  }
  // Narrow the rows to the widest window (1 for an unchanged axis: identity).
  const int64_t widest = *std::max_element(t.count.begin(), t.count.end());
  if (widest < 4) {
    for (int64_t i = 0; i < out; ++i) {
      for (int64_t j = 0; j < widest; ++j) {
        t.weights[static_cast<size_t>(i * widest + j)] = t.weights[static_cast<size_t>(i * 4 + j)];
      }
    }
    t.weights.resize(static_cast<size_t>(out * widest));
    t.max_taps = widest;
  }
  return t;
}

}  // namespace

ResampleTables resample_taps(int64_t in_h, int64_t in_w, const ResampleSpec& spec) {
  if (spec.out_h <= 0 || spec.out_w <= 0 || in_h <= 0 || in_w <= 0) {
    throw Error("resample taps: expected positive sizes, got in " + std::to_string(in_h) + "x" + std::to_string(in_w) +
                " out " + std::to_string(spec.out_h) + "x" + std::to_string(spec.out_w));
  }
  if (spec.bilinear && !spec.antialias) {
    throw Error("resample: the bilinear filter is only implemented antialiased (PIL BILINEAR), got antialias = false");
  }
  constexpr int64_t kMax = 0x7fffffff;
  if (in_h > kMax || in_w > kMax || spec.out_h > kMax || spec.out_w > kMax) {
    throw Error("resample taps: sizes in " + std::to_string(in_h) + "x" + std::to_string(in_w) + " out " +
                std::to_string(spec.out_h) + "x" + std::to_string(spec.out_w) + " do not fit int32");
  }
  const float sh = axis_scale(in_h, spec.out_h, spec.scale_h);
  const float sw = axis_scale(in_w, spec.out_w, spec.scale_w);
  ResampleTables t;
  if (spec.antialias) {
    // BicubicResampler::run_aa skips the pass of an axis whose size is kept.
    t.horizontal = spec.out_w == in_w ? identity_taps(in_w) : aa_taps(in_w, spec.out_w, sw, spec.bilinear);
    t.vertical = spec.out_h == in_h ? identity_taps(in_h) : aa_taps(in_h, spec.out_h, sh, spec.bilinear);
  } else if (spec.out_h == in_h && spec.out_w == in_w) {
    // The plain path copies when neither size changes (whatever the scale).
    t.horizontal = identity_taps(in_w);
    t.vertical = identity_taps(in_h);
  } else {
    t.horizontal = plain_taps(in_w, spec.out_w, sw);
    t.vertical = plain_taps(in_h, spec.out_h, sh);
  }
  return t;
}

BicubicResampler::~BicubicResampler() = default;
BicubicResampler::BicubicResampler(BicubicResampler&&) noexcept = default;
BicubicResampler& BicubicResampler::operator=(BicubicResampler&&) noexcept = default;
int64_t BicubicResampler::in_h() const noexcept { return impl_->ih; }
int64_t BicubicResampler::in_w() const noexcept { return impl_->iw; }
int64_t BicubicResampler::out_h() const noexcept { return impl_->oh; }
int64_t BicubicResampler::out_w() const noexcept { return impl_->ow; }

void BicubicResampler::run(const float* src, int64_t channels, float* dst) {
  Impl& m = *impl_;
  if (m.aa && static_cast<size_t>(channels * m.ih * m.ow) > m.tmp.size()) {
    throw Error("bicubic resample: " + std::to_string(channels) + " planes, more than the resampler was built for");
  }
  if (m.ih == m.oh && m.iw == m.ow && !m.aa) {
    // PyTorch copies when the size does not change.
    std::memcpy(dst, src, static_cast<size_t>(channels * m.ih * m.iw) * sizeof(float));
  } else if (m.aa) {
    m.run_aa(src, channels, dst);
  } else {
    m.run_plain(src, channels, dst);
  }
}

ResampleSpec resample_to_size(int64_t out_h, int64_t out_w, bool antialias) {
  return ResampleSpec{out_h, out_w, 0.0, 0.0, antialias};
}

ResampleSpec resample_by_factor(int64_t in_h, int64_t in_w, double factor_h, double factor_w, bool antialias) {
  if (factor_h <= 0 || factor_w <= 0) throw Error("bicubic resample: scale factors must be > 0");
  ResampleSpec s;
  s.out_h = static_cast<int64_t>(std::floor(static_cast<double>(in_h) * factor_h));
  s.out_w = static_cast<int64_t>(std::floor(static_cast<double>(in_w) * factor_w));
  // PyTorch keeps the given factor for the coordinate mapping: 1 / factor,
  // computed in double, used as float.
  s.scale_h = 1.0 / factor_h;
  s.scale_w = 1.0 / factor_w;
  s.antialias = antialias;
  return s;
}

void bicubic_resample(const float* src, int64_t C, int64_t in_h, int64_t in_w, const ResampleSpec& spec, float* dst) {
  BicubicResampler r(in_h, in_w, spec, C);
  r.run(src, C, dst);
}

}  // namespace pp::engine
