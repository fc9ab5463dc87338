// Hostile files and messages (issue 20): inputs found by fuzzing that used to
// escape the error handling or crash the process. Each must give a pp::Error
// that names the file, or a defined result, whatever its size or depth.

#include <gtest/gtest.h>

#include <climits>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>

#include "camera_encoder.pb.h"
#include "pp/config/config.hpp"
#include "pp/engine/json_config.hpp"
#include "pp/engine/safetensors.hpp"
#include "pp/models/policy.hpp"
#include "pp/models/vit.hpp"
#include "pp/msgs/registry.hpp"
#include "pp/msgs/synthetic.hpp"
#include "pp/msgs/types.hpp"
#include "pp/util/json.hpp"
#include "support.hpp"

namespace {

namespace fs = std::filesystem;
using pp::test::error_of;

std::string write(const std::string& dir, const std::string& name, const std::string& bytes) {
  const std::string p = dir + "/" + name;
  std::ofstream(p, std::ios::binary) << bytes;
  return p;
}
std::string nested(size_t depth) { return std::string(depth, '[') + std::string(depth, ']'); }
std::string safetensors(const std::string& header) {
  uint64_t n = header.size();
  return std::string(reinterpret_cast<const char*>(&n), 8) + header;
}

TEST(HostileInput, JsonNumberOverflowIsAnErrorNamingTheFile) {
  auto dir = pp::test::temp_dir();
  const auto p = write(dir, "config.json", R"({"hidden_size": 1e999})");
  const std::string e = error_of([&] { pp::engine::JsonConfig c(p); });
  EXPECT_NE(e.find(p + ": invalid JSON"), std::string::npos) << e;
  EXPECT_NE(e.find("1e999"), std::string::npos) << e;
  const auto st = write(dir, "m.safetensors", safetensors(R"({"w":{"dtype":"F32","shape":[1e999],"data_offsets":[0,4]}})"));
  EXPECT_NE(error_of([&] { pp::engine::SafeTensorsFile f(st); }).find(st + ": header: invalid JSON"), std::string::npos);
  const std::string pe = error_of([&] { pp::models::PolicyConfig::parse(R"({"format": 1e999})", "ckpt/config.json"); });
  EXPECT_NE(pe.find("ckpt/config.json: invalid JSON"), std::string::npos) << pe;
  fs::remove_all(dir);
}

TEST(HostileInput, DeeplyNestedJsonIsRefusedBeforeParsing) {
  auto dir = pp::test::temp_dir();
  // 400 KB of brackets: dumping it into an error message used to overflow the stack.
  const auto p = write(dir, "config.json", R"({"model_type": )" + nested(200000) + "}");
  std::string e = error_of([&] { pp::engine::JsonConfig c(p); });
  EXPECT_NE(e.find(p + ": invalid JSON: nested deeper than 64 levels at byte"), std::string::npos) << e;
  const auto st = write(dir, "m.safetensors", safetensors(R"({"w":)" + nested(100000) + "}"));
  e = error_of([&] { pp::engine::SafeTensorsFile f(st); });
  EXPECT_NE(e.find("nested deeper than 64"), std::string::npos) << e;
  e = error_of([&] { pp::models::PolicyConfig::parse(nested(100000), "ckpt/config.json"); });
  EXPECT_NE(e.find("ckpt/config.json: invalid JSON: nested deeper"), std::string::npos) << e;
  // Brackets inside strings do not count; 64 levels are fine.
  EXPECT_NO_THROW(pp::json::parse(R"({"a": ")" + std::string(1000, '[') + R"("})", "x"));
  EXPECT_NO_THROW(pp::json::parse(nested(64), "x"));
  EXPECT_THROW(pp::json::parse(nested(65), "x"), pp::Error);
  fs::remove_all(dir);
}

TEST(HostileInput, InvalidUtf8AndLongValuesGiveShortErrorsNamingTheFile) {
  auto dir = pp::test::temp_dir();
  auto p = write(dir, "bad_utf8.json", "{\"hidden_size\": \"\xff\xfe\"}");
  std::string e = error_of([&] { pp::engine::JsonConfig c(p); });
  EXPECT_NE(e.find(p + ": invalid JSON"), std::string::npos) << e;
  p = write(dir, "long.json", "{\"hidden_size\": \"" + std::string(100000, 'x') + "\"}");
  pp::engine::JsonConfig c(p);
  e = error_of([&] { c.get_int("hidden_size"); });
  EXPECT_NE(e.find(p + ": key 'hidden_size': expected an integer, got \"xxx"), std::string::npos) << e.substr(0, 300);
  EXPECT_LT(e.size(), 400u) << "a long value is cut in the message";
  EXPECT_EQ(pp::json::excerpt(nlohmann::json(std::string(1000, 'a'))).size(), 163u);
  fs::remove_all(dir);
}

TEST(HostileInput, HugeUnknownFieldOrEnumNameInATextprotoIsAConfigError) {
  auto dir = pp::test::temp_dir();
  const std::string base = "identity { service_id: \"enc\" }\ncameras { id: \"cam0\" }\nencoder { model_dir: \".\" }\n";
  pp::config::CameraEncoderConfig c;
  // The did-you-mean regex overflowed the stack at about 25k characters.
  auto p = write(dir, "field.pbtxt", base + std::string(100000, 'z') + ": 1\n");
  std::string e = error_of([&] { pp::config::load(p, {}, c); });
  EXPECT_NE(e.find(p + ":4:"), std::string::npos) << e.substr(0, 300);
  p = write(dir, "enum.pbtxt", base + "output_dtype: " + std::string(100000, 'F') + "\n");
  e = error_of([&] { pp::config::load(p, {}, c); });
  EXPECT_EQ(e.rfind(p + ":", 0), 0u) << e.substr(0, 300);
  EXPECT_NE(e.find("Unknown enumeration value"), std::string::npos) << e.substr(0, 300);
  // Short typos still get their suggestion.
  p = write(dir, "typo.pbtxt", base + "rat_hz: 10\n");
  EXPECT_NE(error_of([&] { pp::config::load(p, {}, c); }).find("did you mean 'rate_hz'"), std::string::npos);
  fs::remove_all(dir);
}

TEST(HostileInput, ModelConfigWithABadEpsilonOrSizesIsRefused) {
  auto dir = pp::test::temp_dir();
  // Every other field as a real DINOv2 folder has it; eps -1 made NaN features.
  write(dir, "config.json", R"({"model_type": "dinov2", "hidden_size": 96, "num_hidden_layers": 2,
    "num_attention_heads": 3, "mlp_ratio": 4, "patch_size": 14, "image_size": 518, "layer_norm_eps": -1})");
  const std::string e = error_of([&] { pp::models::VitConfig::load(dir); });
  EXPECT_NE(e.find("config.json: key 'layer_norm_eps': expected a finite number > 0"), std::string::npos) << e;
  // Found by the fuzz run of CI: a huge mlp_ratio overflowed the conversion of the MLP width.
  write(dir, "config.json", R"({"model_type": "dinov2", "hidden_size": 96, "num_hidden_layers": 2,
    "num_attention_heads": 3, "mlp_ratio": 1e110, "patch_size": 14, "image_size": 518})");
  const std::string m = error_of([&] { pp::models::VitConfig::load(dir); });
  EXPECT_NE(m.find("config.json: key 'mlp_ratio': 96 x "), std::string::npos) << m;
  write(dir, "config.json", R"({"model_type": "dinov2", "hidden_size": 4611686018427387904, "num_hidden_layers": 2,
    "num_attention_heads": 3, "mlp_ratio": 4, "patch_size": 14, "image_size": 518})");
  EXPECT_THROW(pp::models::VitConfig::load(dir), pp::Error);
  fs::remove_all(dir);
}

TEST(HostileInput, SummariesOfExtremeStampsAreDefined) {
  pp::msgs::Synthetic s("x", "k");
  pp_msg_PatchFeatures f = s.patch_features(1);
  f.encode_start_ns = INT64_MIN;
  f.encode_end_ns = INT64_MAX;
  const auto* info = pp::msgs::find_topic("PatchFeatures");
  ASSERT_NE(info, nullptr);
  EXPECT_NE(info->summary(&f).find("encode=overflow us"), std::string::npos) << info->summary(&f);
  pp_msg_ActionChunk a = s.action_chunk(1);
  a.t0_ns = INT64_MAX;
  a.source_capture_ns = -2;
  const auto* ci = pp::msgs::find_topic("ActionChunk");
  EXPECT_NE(ci->summary(&a).find("t0-capture=overflow us"), std::string::npos) << ci->summary(&a);
  a.t0_ns = 5'000'000;
  a.source_capture_ns = 1'000'000;
  EXPECT_NE(ci->summary(&a).find("t0-capture=4000 us"), std::string::npos) << ci->summary(&a);
}

}  // namespace
