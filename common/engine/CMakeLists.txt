# The inference engine: tensors, safetensors and config.json readers, bicubic
# resampling, and the backend seam with its CPU implementation. Eigen stays
# inside src/ (no Eigen in public headers) to keep dependants fast to build.
find_package(Eigen3 REQUIRED NO_MODULE)
find_package(OpenMP REQUIRED)
find_package(nlohmann_json REQUIRED)

add_library(pp_engine STATIC src/tensor.cpp src/safetensors.cpp src/json_config.cpp src/interpolate.cpp
  src/cpu_backend.cpp)
add_library(pp::engine ALIAS pp_engine)
target_include_directories(pp_engine PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(pp_engine PUBLIC pp::util OpenMP::OpenMP_CXX
  PRIVATE Eigen3::Eigen nlohmann_json::nlohmann_json pp::warnings)
