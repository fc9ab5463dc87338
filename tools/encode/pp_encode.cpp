// pp_encode: run a DINOv2-family encoder on pixel tensors, offline.
//
//   pp_encode --model DIR [--pos-embed-interp size|offset] [--antialias auto|on|off]
//             [--threads N] --pixels IN.safetensors --out OUT.safetensors
//
// IN holds `pixel_values` [B, 3, H, W] float32, already normalised. OUT gets
// `patch_tokens` [B, N, D], `cls_token` [B, D], `pooled` [B, D] and, for
// register models, `register_tokens` [B, R, D], plus metadata naming the
// model, its fingerprint and the interpolation used.

#include <cstdio>
#include <cstring>
#include <sstream>

#include "pp/engine/backend.hpp"
#include "pp/engine/safetensors.hpp"
#include "pp/models/dinov2.hpp"
#include "pp/util/args.hpp"
#include "pp/util/error.hpp"
#include "pp/util/time.hpp"

int main(int argc, char** argv) {
  try {
    pp::Args args(argc, argv, {"model", "pos-embed-interp", "antialias", "threads", "pixels", "out"}, {"help"});
    if (args.has("help") || !args.has("model") || !args.has("pixels") || !args.has("out")) {
      std::printf(
          "usage: pp_encode --model DIR [--pos-embed-interp size|offset] [--antialias auto|on|off] [--threads N]\n"
          "                 --pixels IN.safetensors --out OUT.safetensors\n");
      return args.has("help") ? 0 : 2;
    }
    pp::models::Dinov2Options opt;
    const std::string interp = args.get("pos-embed-interp", "size");
    if (interp == "size") {
      opt.interpolation = pp::models::PosEmbedInterpolation::kSize;
    } else if (interp == "offset") {
      opt.interpolation = pp::models::PosEmbedInterpolation::kOffset;
    } else {
      throw pp::ConfigError("--pos-embed-interp: expected size or offset, got '" + interp + "'");
    }
    const std::string aa = args.get("antialias", "auto");
    if (aa == "auto") {
      opt.antialias = -1;
    } else if (aa == "on" || aa == "off") {
      opt.antialias = aa == "on" ? 1 : 0;
    } else {
      throw pp::ConfigError("--antialias: expected auto, on or off, got '" + aa + "'");
    }
    pp::engine::SafeTensorsFile in(args.get("pixels"));
    if (!in.has("pixel_values")) throw pp::Error(in.path() + ": no tensor 'pixel_values' [B, 3, H, W]");
    pp::engine::Tensor px = in.read("pixel_values");
    if (px.rank() != 4 || px.dim(1) != 3) {
      throw pp::Error(in.path() + ": pixel_values: expected shape [B, 3, H, W], got " + pp::engine::to_string(px.shape()));
    }
    opt.max_batch = px.dim(0);
    opt.image_h = px.dim(2);
    opt.image_w = px.dim(3);
    auto backend = pp::engine::make_cpu_backend(static_cast<int>(args.get_int("threads", 0)));
    pp::models::Dinov2 model(args.get("model"), opt, *backend);
    const int64_t t0 = pp::mono_ns();
    auto o = model.forward(px.data(), px.dim(0), px.dim(2), px.dim(3));
    const double ms = static_cast<double>(pp::mono_ns() - t0) / 1e6;

    auto copy = [](const float* src, pp::engine::Shape shape) {
      pp::engine::Tensor t(std::move(shape));
      std::memcpy(t.data(), src, static_cast<size_t>(t.size()) * sizeof(float));
      return t;
    };
    pp::engine::Tensor patches = copy(o.patch_tokens, {o.batch, o.patches, o.dim});
    pp::engine::Tensor cls = copy(o.cls, {o.batch, o.dim});
    pp::engine::Tensor pooled = copy(o.pooled, {o.batch, o.dim});
    pp::engine::Tensor regs;
    std::vector<std::pair<std::string, const pp::engine::Tensor*>> outs = {
        {"patch_tokens", &patches}, {"cls_token", &cls}, {"pooled", &pooled}};
    if (o.registers > 0) {
      regs = copy(o.register_tokens, {o.batch, o.registers, o.dim});
      outs.emplace_back("register_tokens", &regs);
    }
    std::ostringstream fp;
    fp << std::hex << model.fingerprint();
    pp::engine::write_safetensors(args.get("out"), outs,
                                  {{"model_dir", args.get("model")},
                                   {"model_type", model.config().model_type},
                                   {"encoder_fingerprint", fp.str()},
                                   {"pos_embed_interpolation", interp},
                                   {"antialias", model.antialias() ? "True" : "False"},
                                   {"grid", std::to_string(o.grid_h) + "x" + std::to_string(o.grid_w)}});
    std::printf("pp_encode: %lld x %lldx%lld -> %lld x %lld x %lld tokens in %.1f ms -> %s\n",
                static_cast<long long>(o.batch), static_cast<long long>(px.dim(2)), static_cast<long long>(px.dim(3)),
                static_cast<long long>(o.batch), static_cast<long long>(o.patches), static_cast<long long>(o.dim), ms,
                args.get("out").c_str());
    return 0;
  } catch (const pp::Error& e) {
    std::fprintf(stderr, "pp_encode: %s\n", e.what());
    return 2;
  }
}
