// The safetensors reader on arbitrary files: header length, JSON header,
// dtypes, shapes, offsets; then every tensor read and converted to float32.
#include <vector>

#include "fuzz_support.hpp"
#include "pp/engine/safetensors.hpp"
#include "pp/util/error.hpp"

PP_FUZZ_TARGET {
  const std::string path = pp::fuzz::write_scratch("model.safetensors", data, size);
  try {
    pp::engine::SafeTensorsFile f(path);
    for (const auto& name : f.names()) {
      const pp::engine::Tensor t = f.read(name);
      volatile float sink = pp::engine::numel(t.shape()) > 0 ? t.data()[pp::engine::numel(t.shape()) - 1] : 0.0f;
      (void)sink;
    }
  } catch (const pp::Error&) {
  }
  return 0;
}
