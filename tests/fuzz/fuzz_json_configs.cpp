// config.json and the processor configs of a model folder, and a policy
// checkpoint's config.json, on arbitrary text. The first byte picks the
// file the rest becomes: 0 config.json (VitConfig, then the preprocessing
// it implies), 1 preprocessor_config.json, 2 a policy config.json.
#include <filesystem>

#include "fuzz_support.hpp"
#include "pp/models/policy.hpp"
#include "pp/models/vit.hpp"
#include "pp/util/error.hpp"
#include "pp/vision/preprocess.hpp"

PP_FUZZ_TARGET {
  if (size < 1) return 0;
  const uint8_t which = data[0] % 3;
  ++data;
  --size;
  const std::string& dir = pp::fuzz::scratch_dir();
  try {
    if (which == 0) {
      std::filesystem::remove(dir + "/preprocessor_config.json");
      pp::fuzz::write_scratch("config.json", data, size);
      const pp::models::VitConfig c = pp::models::VitConfig::load(dir);
      (void)c;
      const auto p = pp::vision::PreprocessConfig::for_model(dir);
      (void)p.output_size(480, 640);
    } else if (which == 1) {
      const std::string path = pp::fuzz::write_scratch("preprocessor_config.json", data, size);
      const auto p = pp::vision::PreprocessConfig::from_hf(path);
      (void)p.output_size(480, 640);
      (void)p.output_size(1, 1);
    } else {
      const auto c = pp::models::PolicyConfig::parse(std::string(reinterpret_cast<const char*>(data), size),
                                                     "fuzz/config.json");
      (void)c;
    }
  } catch (const pp::Error&) {
  }
  return 0;
}
