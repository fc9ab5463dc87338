// pp_encode: run an encoder (DINOv2 family, DINOv3, SigLIP, V-JEPA 2) on
// pixel tensors or images, offline.
//
//   pp_encode --model DIR [--pos-embed-interp size|offset] [--antialias auto|on|off] [--rope-grid actual|config]
//             [--threads N] (--pixels IN.safetensors | --images FILE... | --video FILE [--every N])
//             --out OUT.safetensors
//   pp_encode --model DIR --dataset DATASET_DIR/dataset.hdf5 [--encoder-id ID] [--out FEATURES.hdf5] [--force]
//
// --pixels: `pixel_values` [B, 3, H, W] float32, already normalised.
// --images / --video: 8-bit images (any OpenCV-readable format) or the frames
// of a video, through the model folder's preprocessing
// (preprocessor_config.json, else the family's defaults), encoded one at a
// time: feature precompute for training. OUT gets `patch_tokens` [B, N, D],
// `pooled` [B, D], `cls_token` [B, D] for models with a CLS token and, for
// register models, `register_tokens`
// [B, R, D], plus metadata naming the model, its fingerprint, the
// interpolation and the inputs.
//
// --dataset: every camera image of a recorded dataset (docs/DATASETS.md) is
// encoded into a features file next to it, features_<ID>.hdf5 (float16
// patch tokens, CLS, pooled per demo and camera), tagged with the encoder id
// and the fingerprint the camera-encoder publishes for this model folder
// (weights, position settings and preprocessing), so training and serving
// cannot silently disagree. An existing file is not overwritten without --force.
//
// The fingerprint in either output is the camera-encoder's: the model's and
// the preprocessing's, hashed together.

#include <cstdio>
#include <cstring>
#include <sstream>

#include <filesystem>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/videoio.hpp>

#include "pp/engine/backend.hpp"
#include "pp/engine/safetensors.hpp"
#include "pp/models/vit.hpp"
#include <nlohmann/json.hpp>

#include "pp/h5/h5.hpp"
#include "pp/models/encoder_identity.hpp"
#include "pp/util/args.hpp"
#include "pp/util/error.hpp"
#include "pp/util/half.hpp"
#include "pp/util/time.hpp"
#include "pp/vision/preprocess.hpp"

namespace {

std::string hex16(uint64_t v) {
  char b[24];
  std::snprintf(b, sizeof b, "0x%016llx", static_cast<unsigned long long>(v));
  return b;
}

int demo_number(const std::string& name) {
  if (name.rfind("demo_", 0) != 0) return -1;
  try {
    return std::stoi(name.substr(5));
  } catch (...) {
    return -1;
  }
}

// --dataset: encodes every image of a recorded dataset into a features file.
int encode_dataset(const pp::Args& args, pp::models::VitOptions opt, const std::string& interp, const std::string& grid) {
  namespace fs = std::filesystem;
  using pp::h5::Type;
  const std::string path = args.get("dataset");
  pp::h5::File ds(path, pp::h5::File::Mode::kRead);
  const pp::h5::Group root = ds.root();
  if (!root.has("data")) throw pp::Error(path + ": /data: missing (not a dataset in robomimic's layout)");
  const pp::h5::Group data = root.open_group("data");
  if (!data.has_attr("pp_format") || data.attr_string("pp_format") != "pp_dataset") {
    throw pp::Error(path + ": data: attribute pp_format: expected 'pp_dataset', found " +
                    (data.has_attr("pp_format") ? "'" + data.attr_string("pp_format") + "'" : std::string("none")));
  }
  std::vector<std::string> cameras;
  try {
    cameras = nlohmann::json::parse(data.attr_string("cameras")).get<std::vector<std::string>>();
  } catch (const nlohmann::json::exception& e) {
    throw pp::Error(path + ": data: attribute cameras: expected a JSON list of names: " + e.what());
  }
  std::vector<std::pair<int, std::string>> demos;
  for (const auto& c : data.children()) {
    if (demo_number(c) >= 0) demos.emplace_back(demo_number(c), c);
  }
  std::sort(demos.begin(), demos.end());
  if (demos.empty()) throw pp::Error(path + ": data: no demo_N episodes");
  const std::string model_dir = args.get("model");
  const std::string id = args.get("encoder-id", pp::models::encoder_id_of(model_dir));
  if (id.empty() || id.size() > 63) throw pp::ConfigError("--encoder-id: expected 1..63 characters, got '" + id + "'");
  const std::string out = args.get("out", (fs::path(path).parent_path() / ("features_" + id + ".hdf5")).string());
  if (fs::exists(out) && !args.has("force")) {
    throw pp::Error(out + ": exists (pass --force to overwrite it)");
  }
  // Sizes from the first image.
  const std::string first = "data/" + demos[0].second + "/obs/" + cameras[0] + "_image";
  const pp::h5::DatasetInfo fi = ds.info(first);
  if (fi.dims.size() != 4 || fi.dims[3] != 3 || fi.type != Type::kU8) {
    throw pp::Error(path + ": " + first + ": expected uint8 [N, H, W, 3], got rank " + std::to_string(fi.dims.size()));
  }
  pp::vision::Preprocessor pre(pp::vision::PreprocessConfig::for_model(model_dir));
  const auto size = pre.config().output_size(fi.dims[1], fi.dims[2]);
  opt.max_batch = 8;
  opt.image_h = size.first;
  opt.image_w = size.second;
  auto backend = pp::engine::make_cpu_backend(static_cast<int>(args.get_int("threads", 0)));
  pp::models::VisionEncoder model(model_dir, opt, *backend);
  const uint64_t fp = pp::models::served_fingerprint(model.fingerprint(), pre.fingerprint());
  const int64_t plane = 3 * size.first * size.second;
  std::vector<float> px(static_cast<size_t>(8 * plane));
  int64_t images = 0;
  const int64_t t0 = pp::mono_ns();
  pp::h5::write_atomically(out, [&](const std::string& tmp) {
    pp::h5::File f(tmp, pp::h5::File::Mode::kCreate);
    pp::h5::Group r = f.root();
    pp::h5::Group od = r.create_group("data");
    int64_t gh = 0, gw = 0, dim = 0;
    for (const auto& [n, name] : demos) {
      const pp::h5::Group demo = data.open_group(name);
      const int64_t N = demo.attr_int("num_samples");
      pp::h5::Group og = od.create_group(name);
      og.set_attr("num_samples", N);
      for (const std::string& cam : cameras) {
        const std::string img = "data/" + name + "/obs/" + cam + "_image";
        const pp::h5::DatasetInfo ii = ds.info(img);
        if (ii.dims.size() != 4 || ii.dims[0] != N || ii.dims[1] != fi.dims[1] || ii.dims[2] != fi.dims[2] || ii.dims[3] != 3) {
          std::string got;
          for (int64_t d : ii.dims) got += (got.empty() ? "" : ", ") + std::to_string(d);
          throw pp::Error(path + ": " + img + ": expected shape [" + std::to_string(N) + ", " + std::to_string(fi.dims[1]) +
                          ", " + std::to_string(fi.dims[2]) + ", 3] (num_samples and the first image's size), got [" + got + "]");
        }
        pp::h5::Group cg = og.create_group(cam);
        pp::h5::RowWriter pt, cl, po;
        for (int64_t b0 = 0; b0 < N; b0 += 8) {
          const int64_t nb = std::min<int64_t>(8, N - b0);
          const std::vector<uint8_t> raw = ds.read_rows(img, Type::kU8, b0, nb);
          const int64_t frame = fi.dims[1] * fi.dims[2] * 3;
          for (int64_t i = 0; i < nb; ++i) {
            pre.run(raw.data() + i * frame, static_cast<int>(fi.dims[1]), static_cast<int>(fi.dims[2]),
                    pp::vision::ChannelOrder::kRGB, px.data() + i * plane);
          }
          const auto o = model.forward(px.data(), nb, size.first, size.second);
          if (!pt.path().size()) {
            gh = o.grid_h, gw = o.grid_w, dim = o.dim;
            pt = pp::h5::RowWriter(cg, "patch_tokens", Type::kF16, {o.patches, o.dim}, 1);
            if (o.cls != nullptr) cl = pp::h5::RowWriter(cg, "cls", Type::kF16, {o.dim}, 64);
            po = pp::h5::RowWriter(cg, "pooled", Type::kF16, {o.dim}, 64);
          }
          std::vector<uint16_t> h(static_cast<size_t>(o.patches * o.dim));
          for (int64_t i = 0; i < nb; ++i) {
            for (int64_t k = 0; k < o.patches * o.dim; ++k) h[static_cast<size_t>(k)] = pp::float_to_half(o.patch_tokens[i * o.patches * o.dim + k]);
            pt.append(h.data());
            if (o.cls != nullptr) {
              for (int64_t k = 0; k < o.dim; ++k) h[static_cast<size_t>(k)] = pp::float_to_half(o.cls[i * o.dim + k]);
              cl.append(h.data());
            }
            for (int64_t k = 0; k < o.dim; ++k) h[static_cast<size_t>(k)] = pp::float_to_half(o.pooled[i * o.dim + k]);
            po.append(h.data());
          }
          images += nb;
        }
      }
      std::printf("\rpp_encode: %s (%lld samples x %zu cameras), %lld images, %.1f images/s   ", name.c_str(),
                  static_cast<long long>(N), cameras.size(), static_cast<long long>(images),
                  static_cast<double>(images) / std::max(1e-9, static_cast<double>(pp::mono_ns() - t0) * 1e-9));
      std::fflush(stdout);
    }
    od.set_attr("pp_format", std::string("pp_features"));
    od.set_attr("pp_format_version", int64_t{1});
    r.set_attr("pp_format", std::string("pp_features"));
    r.set_attr("pp_format_version", int64_t{1});
    r.set_attr("encoder_id", id);
    r.set_attr("encoder_fingerprint", hex16(fp));
    r.set_attr("encoder_model_dir", fs::absolute(model_dir).string());
    r.set_attr("model_type", model.config().model_type);
    r.set_attr("pos_embed_interpolation", interp);
    r.set_attr("rope_grid", grid);
    r.set_attr("grid_h", gh);
    r.set_attr("grid_w", gw);
    r.set_attr("token_dim", dim);
    r.set_attr("image_h", size.first);
    r.set_attr("image_w", size.second);
    r.set_attr("has_cls", static_cast<int64_t>(model.config().cls ? 1 : 0));
    r.set_attr("cameras", nlohmann::json(cameras).dump());
    r.set_attr("dataset", fs::absolute(path).string());
    r.set_attr("dataset_id", data.attr_string("pp_dataset_id"));
    od = {};
    r = {};
    f.close();
  });
  const double s = static_cast<double>(pp::mono_ns() - t0) * 1e-9;
  std::printf("\npp_encode: %zu demos, %lld images in %.1f s (%.1f images/s) -> %s (encoder %s, fingerprint %s)\n",
              demos.size(), static_cast<long long>(images), s, static_cast<double>(images) / std::max(s, 1e-9), out.c_str(),
              id.c_str(), hex16(fp).c_str());
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  try {
    pp::Args args(argc, argv,
                  {"model", "pos-embed-interp", "antialias", "rope-grid", "threads", "pixels", "images", "video", "every", "out",
                   "dataset", "encoder-id"},
                  {"help", "force"});
    const int inputs = args.has("pixels") + args.has("images") + args.has("video") + args.has("dataset");
    if (args.has("help") || !args.has("model") || inputs != 1 || (!args.has("out") && !args.has("dataset"))) {
      std::printf(
          "usage: pp_encode --model DIR [--pos-embed-interp size|offset] [--antialias auto|on|off] [--rope-grid actual|config]\n"
          "                 [--threads N]\n"
          "                 (--pixels IN.safetensors | --images FILE [--images FILE]... | --video FILE [--every N])\n"
          "                 --out OUT.safetensors\n"
          "       pp_encode --model DIR --dataset DATASET_DIR/dataset.hdf5 [--encoder-id ID] [--out FEATURES.hdf5] [--force]\n");
      return args.has("help") ? 0 : 2;
    }
    pp::models::VitOptions opt;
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
    const std::string grid = args.get("rope-grid", "actual");
    if (grid != "actual" && grid != "config") {
      throw pp::ConfigError("--rope-grid: expected actual or config, got '" + grid + "'");
    }
    opt.rope_grid = grid == "actual" ? pp::models::RopeGrid::kActual : pp::models::RopeGrid::kConfig;
    if (args.has("dataset")) return encode_dataset(args, opt, interp, grid);
    // Inputs: normalised pixel tensors, or 8-bit images run through the
    // model's preprocessing.
    pp::engine::Tensor px;
    std::string source;
    uint64_t pre_fp = 0;  // the preprocessing's fingerprint (images and videos)
    if (args.has("pixels")) {
      pp::engine::SafeTensorsFile in(args.get("pixels"));
      if (!in.has("pixel_values")) throw pp::Error(in.path() + ": no tensor 'pixel_values' [B, 3, H, W]");
      px = in.read("pixel_values");
      if (px.rank() != 4 || px.dim(1) != 3) {
        throw pp::Error(in.path() + ": pixel_values: expected shape [B, 3, H, W], got " + pp::engine::to_string(px.shape()));
      }
      source = args.get("pixels");
    } else {
      pp::vision::Preprocessor pre(pp::vision::PreprocessConfig::for_model(args.get("model")));
      pre_fp = pre.fingerprint();
      std::vector<cv::Mat> images;
      if (args.has("images")) {
        for (const auto& f : args.values("images")) {
          cv::Mat m = cv::imread(f, cv::IMREAD_COLOR);
          if (m.empty()) throw pp::Error(f + ": cannot read image (missing, or not an image OpenCV can decode)");
          images.push_back(m);
        }
        source = std::to_string(images.size()) + " images";
      } else {
        cv::VideoCapture cap(args.get("video"));
        if (!cap.isOpened()) throw pp::Error(args.get("video") + ": cannot open video");
        const long long every = std::max<long long>(1, args.get_int("every", 1));
        cv::Mat m;
        for (long long i = 0; cap.read(m); ++i) {
          if (i % every == 0) images.push_back(m.clone());
        }
        if (images.empty()) throw pp::Error(args.get("video") + ": no frames");
        source = args.get("video") + " (" + std::to_string(images.size()) + " frames)";
      }
      const auto size0 = pre.config().output_size(images[0].rows, images[0].cols);
      px = pp::engine::Tensor({static_cast<int64_t>(images.size()), 3, size0.first, size0.second});
      const int64_t plane = 3 * size0.first * size0.second;
      for (size_t i = 0; i < images.size(); ++i) {
        const cv::Mat& m = images[i];
        if (pre.config().output_size(m.rows, m.cols) != size0) {
          throw pp::Error("input " + std::to_string(i) + ": " + std::to_string(m.cols) + "x" + std::to_string(m.rows) +
                          " preprocesses to another size than the first input");
        }
        cv::Mat c = m.isContinuous() ? m : m.clone();
        pre.run(c.data, c.rows, c.cols, pp::vision::ChannelOrder::kBGR, px.data() + static_cast<int64_t>(i) * plane);
      }
    }
    // Encoded in batches of up to 8 (activation buffers sized for 8).
    const int64_t B = px.dim(0), chunk = std::min<int64_t>(B, 8);
    opt.max_batch = chunk;
    opt.image_h = px.dim(2);
    opt.image_w = px.dim(3);
    auto backend = pp::engine::make_cpu_backend(static_cast<int>(args.get_int("threads", 0)));
    pp::models::VisionEncoder model(args.get("model"), opt, *backend);
    const int64_t plane = 3 * px.dim(2) * px.dim(3);
    const int64_t t0 = pp::mono_ns();
    pp::engine::Tensor patches, cls, pooled, regs;
    pp::models::VisionEncoder::Output o;
    for (int64_t b0 = 0; b0 < B; b0 += chunk) {
      const int64_t n = std::min(chunk, B - b0);
      o = model.forward(px.data() + b0 * plane, n, px.dim(2), px.dim(3));
      if (b0 == 0) {
        patches = pp::engine::Tensor({B, o.patches, o.dim});
        cls = pp::engine::Tensor({B, o.dim});
        pooled = pp::engine::Tensor({B, o.dim});
        if (o.registers > 0) regs = pp::engine::Tensor({B, o.registers, o.dim});
      }
      std::memcpy(patches.data() + b0 * o.patches * o.dim, o.patch_tokens, static_cast<size_t>(n * o.patches * o.dim) * 4);
      if (o.cls != nullptr) std::memcpy(cls.data() + b0 * o.dim, o.cls, static_cast<size_t>(n * o.dim) * 4);
      std::memcpy(pooled.data() + b0 * o.dim, o.pooled, static_cast<size_t>(n * o.dim) * 4);
      if (o.registers > 0)
        std::memcpy(regs.data() + b0 * o.registers * o.dim, o.register_tokens, static_cast<size_t>(n * o.registers * o.dim) * 4);
    }
    o.batch = B;
    const double ms = static_cast<double>(pp::mono_ns() - t0) / 1e6;

    std::vector<std::pair<std::string, const pp::engine::Tensor*>> outs = {
        {"patch_tokens", &patches}, {"pooled", &pooled}};
    if (model.config().cls) outs.emplace_back("cls_token", &cls);
    if (o.registers > 0) outs.emplace_back("register_tokens", &regs);
    std::ostringstream fp;
    // Images and videos: the fingerprint the camera-encoder publishes (model
    // and preprocessing); --pixels (already preprocessed): the model's alone.
    if (pre_fp != 0) {
      fp << std::hex << pp::models::served_fingerprint(model.fingerprint(), pre_fp);
    } else {
      fp << std::hex << model.fingerprint();
    }
    pp::engine::write_safetensors(args.get("out"), outs,
                                  {{"model_dir", args.get("model")},
                                   {"model_type", model.config().model_type},
                                   {"encoder_fingerprint", fp.str()},
                                   {"pos_embed_interpolation", interp},
                                   {"antialias", model.antialias() ? "True" : "False"},
                                   {"rope_grid", grid},
                                   {"grid", std::to_string(o.grid_h) + "x" + std::to_string(o.grid_w)},
                                   {"source", source}});
    std::printf("pp_encode: %lld x %lldx%lld -> %lld x %lld x %lld tokens in %.1f ms -> %s\n",
                static_cast<long long>(o.batch), static_cast<long long>(px.dim(2)), static_cast<long long>(px.dim(3)),
                static_cast<long long>(o.batch), static_cast<long long>(o.patches), static_cast<long long>(o.dim), ms,
                args.get("out").c_str());
    return 0;
  } catch (const pp::Error& e) {
    std::fprintf(stderr, "pp_encode: %s\n", e.what());
    return 2;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "pp_encode: unexpected error: %s\n", e.what());
    return 3;
  }
}
