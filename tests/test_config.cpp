// Config loading: the deploy/ files load and validate; typos, unknown enum
// values, out-of-range values, missing blocks and paths, and bad overrides
// give errors that name the file, line or field path, expected and actual.

#include <gtest/gtest.h>

#include "deployment.pb.h"

#include <filesystem>
#include <fstream>

#include "camera_encoder.pb.h"
#include "franka_bridge.pb.h"
#include "policy_trunk.pb.h"
#include "pp/config/config.hpp"
#include "support.hpp"

namespace {

using pp::test::error_of;
namespace fs = std::filesystem;
using pp::config::CameraEncoderConfig;
using pp::config::FrankaBridgeConfig;
using pp::config::PolicyTrunkConfig;

std::string write_config(const std::string& dir, const std::string& name, const std::string& text) {
  std::string path = dir + "/" + name;
  std::ofstream(path) << text;
  return path;
}

const char* kMinimalEncoder = R"(
identity { service_id: "enc" }
cameras { id: "cam0" }
encoder { model_dir: "." }
)";

TEST(Config, DeployFilesLoadAndValidate) {
  const std::string deploy = pp::test::source_dir() + "/deploy";
  CameraEncoderConfig enc;
  ASSERT_NO_THROW(pp::config::load(deploy + "/camera_encoder.pbtxt", {}, enc));
  EXPECT_EQ(enc.cameras_size(), 2);
  EXPECT_TRUE(fs::path(enc.dds().cyclone_config()).is_absolute()) << "paths are resolved against the config file";
  EXPECT_TRUE(fs::exists(enc.dds().cyclone_config()));
  CameraEncoderConfig cells;
  ASSERT_NO_THROW(pp::config::load(deploy + "/camera_encoder_gpu_cells.pbtxt", {}, cells));
  EXPECT_EQ(cells.cells_size(), 2);
  EXPECT_EQ(cells.cells(1).cameras_size(), 2);
  PolicyTrunkConfig pol;
  ASSERT_NO_THROW(pp::config::load(deploy + "/policy_trunk.pbtxt", {}, pol));
  FrankaBridgeConfig br;
  ASSERT_NO_THROW(pp::config::load(deploy + "/franka_bridge.pbtxt", {}, br));
  for (const char* d : {"/loopback.deploy.pbtxt", "/multihost.deploy.pbtxt"}) {
    pp::config::Deployment dep;
    ASSERT_NO_THROW(pp::config::load(deploy + d, {}, dep)) << d;
    EXPECT_EQ(dep.services_size(), 3) << d;
  }
  EXPECT_EQ(br.control_rate_hz(), 1000.0);
}

TEST(Config, DefaultsComeFromTheSchema) {
  auto dir = pp::test::temp_dir();
  CameraEncoderConfig c;
  pp::config::load(write_config(dir, "c.pbtxt", kMinimalEncoder), {}, c);
  EXPECT_EQ(c.rate_hz(), 30.0);
  EXPECT_EQ(c.identity().cell_id(), "cell0");
  EXPECT_EQ(c.dds().max_sample_bytes(), 16777216u);
  EXPECT_EQ(c.cameras(0).width(), 640u);
  EXPECT_FALSE(c.has_dds()) << "validation must not create absent blocks";
  fs::remove_all(dir);
}

TEST(Config, MisspeltFieldNamesLineAndSuggestion) {
  auto dir = pp::test::temp_dir();
  auto path = write_config(dir, "typo.pbtxt", std::string(kMinimalEncoder) + "rat_hz: 10\n");
  CameraEncoderConfig c;
  std::string e = error_of([&] { pp::config::load(path, {}, c); });
  EXPECT_NE(e.find(path + ":5:"), std::string::npos) << e;
  EXPECT_NE(e.find("rat_hz"), std::string::npos) << e;
  EXPECT_NE(e.find("did you mean 'rate_hz'"), std::string::npos) << e;
  fs::remove_all(dir);
}

TEST(Config, UnknownEnumValueIsAnError) {
  auto dir = pp::test::temp_dir();
  auto path = write_config(dir, "enum.pbtxt", std::string(kMinimalEncoder) + "output_dtype: F17\n");
  CameraEncoderConfig c;
  std::string e = error_of([&] { pp::config::load(path, {}, c); });
  EXPECT_NE(e.find("F17"), std::string::npos) << e;
  EXPECT_NE(e.find("did you mean 'F16'"), std::string::npos) << e;
  fs::remove_all(dir);
}

TEST(Config, RangeViolationsNameFieldPathExpectedAndActual) {
  auto dir = pp::test::temp_dir();
  auto path = write_config(dir, "range.pbtxt", R"(
identity { service_id: "enc" }
dds { domain_id: 300 }
cameras { id: "cam0" }
cameras { id: "cam1" fps: 0 }
encoder { model_dir: "." }
rate_hz: 5000
)");
  CameraEncoderConfig c;
  std::string e = error_of([&] { pp::config::load(path, {}, c); });
  EXPECT_NE(e.find(path + ": dds.domain_id: expected <= 232, got 300"), std::string::npos) << e;
  EXPECT_NE(e.find(path + ": cameras[1].fps: expected >= 0.1, got 0"), std::string::npos) << e;
  EXPECT_NE(e.find(path + ": rate_hz: expected <= 1000, got 5000"), std::string::npos) << e;
  fs::remove_all(dir);
}

TEST(Config, MissingBlocksEntriesAndPaths) {
  auto dir = pp::test::temp_dir();
  auto path = write_config(dir, "missing.pbtxt", R"(
encoder { model_dir: "no/such/model" }
)");
  CameraEncoderConfig c;
  std::string e = error_of([&] { pp::config::load(path, {}, c); });
  EXPECT_NE(e.find("identity: expected a 'identity { ... }' block, got none"), std::string::npos) << e;
  EXPECT_NE(e.find("identity.service_id: expected a non-empty string"), std::string::npos) << e;
  EXPECT_NE(e.find("encoder.model_dir: expected an existing path, got \"no/such/model\""), std::string::npos) << e;
  fs::remove_all(dir);
}

TEST(Config, MissingFileAndSyntaxError) {
  CameraEncoderConfig c;
  std::string e = error_of([&] { pp::config::load("/nonexistent/x.pbtxt", {}, c); });
  EXPECT_NE(e.find("/nonexistent/x.pbtxt: cannot open config file"), std::string::npos) << e;
  auto dir = pp::test::temp_dir();
  auto path = write_config(dir, "syntax.pbtxt", "identity { service_id: \"enc\"\n");
  e = error_of([&] { pp::config::load(path, {}, c); });
  EXPECT_NE(e.find(path + ":"), std::string::npos) << e;
  fs::remove_all(dir);
}

TEST(Config, CommandLineOverrides) {
  auto dir = pp::test::temp_dir();
  auto path = write_config(dir, "c.pbtxt", kMinimalEncoder);
  CameraEncoderConfig c;
  pp::config::load(path,
                   {"rate_hz=12.5", "dds.domain_id=7", "cameras[0].kind=VIDEO_CAPTURE", "cameras[1].id=cam9",
                    "identity.service_id=enc \"two\"", "output_dtype=F16"},
                   c);
  EXPECT_EQ(c.rate_hz(), 12.5);
  EXPECT_EQ(c.dds().domain_id(), 7u);
  EXPECT_EQ(c.cameras(0).kind(), pp::config::CameraSource::VIDEO_CAPTURE);
  ASSERT_EQ(c.cameras_size(), 2);
  EXPECT_EQ(c.cameras(1).id(), "cam9");
  EXPECT_EQ(c.identity().service_id(), "enc \"two\"");
  EXPECT_EQ(c.output_dtype(), CameraEncoderConfig::F16);

  CameraEncoderConfig d;
  EXPECT_NE(error_of([&] { pp::config::load(path, {"rate_hz=fast"}, d); })
                .find("--set rate_hz=fast: field 'rate_hz': expected a value of type double, got 'fast'"),
            std::string::npos);
  EXPECT_NE(error_of([&] { pp::config::load(path, {"dds.domian_id=3"}, d); }).find("did you mean 'domain_id'"),
            std::string::npos);
  EXPECT_NE(error_of([&] { pp::config::load(path, {"cameras.fps=3"}, d); }).find("is repeated"), std::string::npos);
  EXPECT_NE(error_of([&] { pp::config::load(path, {"cameras[5].fps=3"}, d); }).find("out of range"),
            std::string::npos);
  EXPECT_NE(error_of([&] { pp::config::load(path, {"cameras[-1].fps=3"}, d); }).find("malformed index"),
            std::string::npos);
  EXPECT_NE(error_of([&] { pp::config::load(path, {"dds.domain_id=1 max_sample_bytes: 5"}, d); })
                .find("field 'dds.domain_id': expected a value of type uint32"),
            std::string::npos);
  EXPECT_NE(error_of([&] { pp::config::load(path, {"rate_hz"}, d); }).find("expected field.path=value"),
            std::string::npos);
  EXPECT_NE(error_of([&] { pp::config::load(path, {"output_dtype=F8"}, d); }).find("pp.config.CameraEncoderConfig.OutputDtype"),
            std::string::npos);
  // Overrides are validated like the file.
  EXPECT_NE(error_of([&] { pp::config::load(path, {"rate_hz=0"}, d); }).find("rate_hz: expected >= 0.1, got 0"),
            std::string::npos);
  fs::remove_all(dir);
}

}  // namespace
