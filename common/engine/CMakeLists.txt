# The inference engine: tensors, safetensors and config.json readers, bicubic
# resampling, and the backend seam with its CPU implementation (and its CUDA
# one when the toolkit is found). Eigen stays inside src/ (no Eigen in public
# headers) to keep dependants fast to build.
find_package(Eigen3 REQUIRED NO_MODULE)
find_package(OpenMP REQUIRED COMPONENTS CXX)  # CXX only: newer CMake would also probe CUDA
find_package(nlohmann_json REQUIRED)
find_package(dnnl CONFIG REQUIRED)  # oneDNN (Debian libdnnl-dev): the CPU backend's bf16 products
# OpenBLAS built with OpenMP (Debian libopenblas-openmp-dev), so its threads
# are our OpenMP threads; pinned by path: the pthread build is the default
# alternative and would oversubscribe the cores.
find_path(PP_OPENBLAS_INCLUDE cblas.h PATHS /usr/include/x86_64-linux-gnu/openblas-openmp
  /usr/include/aarch64-linux-gnu/openblas-openmp NO_DEFAULT_PATH REQUIRED)
find_library(PP_OPENBLAS_LIB openblas PATHS /usr/lib/x86_64-linux-gnu/openblas-openmp
  /usr/lib/aarch64-linux-gnu/openblas-openmp NO_DEFAULT_PATH REQUIRED)

add_library(pp_engine STATIC src/tensor.cpp src/safetensors.cpp src/json_config.cpp src/interpolate.cpp
  src/backend_ops.cpp src/cpu_backend.cpp src/cpu_bf16.cpp src/backend_select.cpp src/image_resize.cpp
  src/graph_cache.cpp)
add_library(pp::engine ALIAS pp_engine)
# The host reference of the image kernels must not fuse multiply-adds (GCC
# contracts by default in C++, also in ISO mode, when -march=native offers
# FMA): the kernels round every product and sum, and the GPU tests compare
# the two bit for bit.
set_source_files_properties(src/image_resize.cpp PROPERTIES COMPILE_OPTIONS -ffp-contract=off)
target_include_directories(pp_engine PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_include_directories(pp_engine PRIVATE ${PP_OPENBLAS_INCLUDE})
target_link_libraries(pp_engine PUBLIC pp::util OpenMP::OpenMP_CXX ${PP_OPENBLAS_LIB}
  PRIVATE Eigen3::Eigen nlohmann_json::nlohmann_json DNNL::dnnl pp::warnings)
# GraphCache logs a failed recording with spdlog; the engine-only build (no
# spdlog there, PP_ENGINE_ONLY) writes that line to stderr instead.
if(TARGET spdlog::spdlog)
  target_link_libraries(pp_engine PRIVATE spdlog::spdlog)
  target_compile_definitions(pp_engine PRIVATE PP_ENGINE_HAVE_SPDLOG=1)
endif()

# The CUDA backend (pp/engine/cuda_backend.hpp) and the image preprocessing
# kernels (pp/engine/cuda_image.hpp) when the toolkit was found
# (top-level PP_CUDA), else the entry points that say "built without CUDA".
if(PP_HAVE_CUDA)
  target_sources(pp_engine PRIVATE src/cuda_backend.cu src/cuda_image.cu)
  string(REPLACE ";" "," pp_cuda_archs "${CMAKE_CUDA_ARCHITECTURES}")
  set_source_files_properties(src/cuda_backend.cu PROPERTIES COMPILE_DEFINITIONS "PP_CUDA_ARCHS=\"${pp_cuda_archs}\"")
  target_compile_definitions(pp_engine PUBLIC PP_HAVE_CUDA=1)
  target_link_libraries(pp_engine PRIVATE CUDA::cudart CUDA::cublas)
else()
  target_sources(pp_engine PRIVATE src/cuda_absent.cpp)
endif()
