# The inference engine: tensors, safetensors and config.json readers, bicubic
# resampling, and the backend seam with its CPU implementation. Eigen stays
# inside src/ (no Eigen in public headers) to keep dependants fast to build.
find_package(Eigen3 REQUIRED NO_MODULE)
find_package(OpenMP REQUIRED)
find_package(nlohmann_json REQUIRED)
# OpenBLAS built with OpenMP (Debian libopenblas-openmp-dev), so its threads
# are our OpenMP threads; pinned by path: the pthread build is the default
# alternative and would oversubscribe the cores.
find_path(PP_OPENBLAS_INCLUDE cblas.h PATHS /usr/include/x86_64-linux-gnu/openblas-openmp
  /usr/include/aarch64-linux-gnu/openblas-openmp NO_DEFAULT_PATH REQUIRED)
find_library(PP_OPENBLAS_LIB openblas PATHS /usr/lib/x86_64-linux-gnu/openblas-openmp
  /usr/lib/aarch64-linux-gnu/openblas-openmp NO_DEFAULT_PATH REQUIRED)

add_library(pp_engine STATIC src/tensor.cpp src/safetensors.cpp src/json_config.cpp src/interpolate.cpp
  src/cpu_backend.cpp)
add_library(pp::engine ALIAS pp_engine)
target_include_directories(pp_engine PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_include_directories(pp_engine PRIVATE ${PP_OPENBLAS_INCLUDE})
target_link_libraries(pp_engine PUBLIC pp::util OpenMP::OpenMP_CXX ${PP_OPENBLAS_LIB}
  PRIVATE Eigen3::Eigen nlohmann_json::nlohmann_json pp::warnings)
