cmake_minimum_required(VERSION 3.22)
project(patch_policy VERSION 0.1.0 LANGUAGES C CXX)

# ---------------------------------------------------------------- options
option(PP_PORTABLE "Compile for any x86-64 CPU (packages for other machines) instead of for this one (-march=native, the default)" OFF)
option(PP_BUILD_TESTS "Build the GoogleTest suite" ON)
option(PP_FASTDDS_INTEROP "Build the Fast DDS interoperability check when fastddsgen and Fast DDS are installed" ON)
option(PP_WERROR "Treat warnings as errors" OFF)
option(PP_FUZZ "Build tests/fuzz with libFuzzer (clang; tools/fuzz.sh)" OFF)
set(PP_CUDA AUTO CACHE STRING "CUDA backend (pp::engine): AUTO = when nvcc is found, ON = required, OFF = never")
set_property(CACHE PP_CUDA PROPERTY STRINGS AUTO ON OFF)
option(PP_ENGINE_ONLY "Build only pp::util, pp::engine and the CUDA parity tests (pp_cuda_tests): for a GPU host without the DDS / protobuf / OpenCV stack" OFF)

if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()
set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_C_STANDARD 11)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
set(CMAKE_CXX_FLAGS_RELEASE "-O3 -DNDEBUG")
set(CMAKE_C_FLAGS_RELEASE "-O3 -DNDEBUG")

find_program(PP_CCACHE ccache)
if(PP_CCACHE)
  set(CMAKE_C_COMPILER_LAUNCHER ${PP_CCACHE})
  set(CMAKE_CXX_COMPILER_LAUNCHER ${PP_CCACHE})
endif()

# ---------------------------------------------------------------- CUDA
# The CUDA backend (common/engine/src/cuda_backend.cu) is compiled when nvcc is
# found (PP_CUDA=AUTO) or required (ON); otherwise src/cuda_absent.cpp reports
# "built without CUDA" at run time. PP_HAVE_CUDA says which.
set(PP_HAVE_CUDA OFF)
if(NOT PP_CUDA MATCHES "^(AUTO|ON|OFF)$")
  message(FATAL_ERROR "PP_CUDA must be AUTO, ON or OFF, not '${PP_CUDA}'")
endif()
if(NOT PP_CUDA STREQUAL "OFF")
  # nvcc is often not on PATH (/usr/local/cuda/bin): point CMake at it.
  if(NOT DEFINED CMAKE_CUDA_COMPILER AND "$ENV{CUDACXX}" STREQUAL "")
    find_program(PP_NVCC_ON_PATH nvcc)
    if(NOT PP_NVCC_ON_PATH AND EXISTS /usr/local/cuda/bin/nvcc)
      set(ENV{CUDACXX} /usr/local/cuda/bin/nvcc)
    endif()
  endif()
  include(CheckLanguage)
  check_language(CUDA)
  if(CMAKE_CUDA_COMPILER)
    set(PP_HAVE_CUDA ON)
  elseif(PP_CUDA STREQUAL "ON")
    message(FATAL_ERROR "PP_CUDA=ON but no working CUDA compiler was found "
      "(install the CUDA toolkit, or set CUDACXX / -DCMAKE_CUDA_COMPILER=/path/to/nvcc)")
  endif()
endif()
if(PP_HAVE_CUDA)
  if(NOT DEFINED CMAKE_CUDA_ARCHITECTURES)
    set(CMAKE_CUDA_ARCHITECTURES "80;90")  # A100, H100/H200 (SASS + PTX for each)
  endif()
  # CMake before 3.26 knows no C++20 for nvcc; the .cu code is C++17.
  set(CMAKE_CUDA_STANDARD 17)
  set(CMAKE_CUDA_STANDARD_REQUIRED ON)
  set(CMAKE_CUDA_EXTENSIONS OFF)
  set(CMAKE_CUDA_RUNTIME_LIBRARY Shared)
  set(CMAKE_CUDA_FLAGS_RELEASE "-O3 -DNDEBUG")
  if(PP_CCACHE)
    set(CMAKE_CUDA_COMPILER_LAUNCHER ${PP_CCACHE})
  endif()
  enable_language(CUDA)
  find_package(CUDAToolkit REQUIRED)
  message(STATUS "CUDA backend: on (nvcc ${CMAKE_CUDA_COMPILER_VERSION}, architectures ${CMAKE_CUDA_ARCHITECTURES})")
else()
  message(STATUS "CUDA backend: off (PP_CUDA=${PP_CUDA})")
endif()

# Warnings for our own targets (generated code gets none of these).
add_library(pp_warnings INTERFACE)
add_library(pp::warnings ALIAS pp_warnings)
target_compile_options(pp_warnings INTERFACE "$<$<COMPILE_LANGUAGE:CXX>:-Wall;-Wextra;-Wshadow;-Wnon-virtual-dtor;-Wpedantic>"
  "$<$<COMPILE_LANGUAGE:CUDA>:-Xcompiler=-Wall,-Wextra>")
if(PP_WERROR)
  target_compile_options(pp_warnings INTERFACE "$<$<COMPILE_LANGUAGE:CXX>:-Werror>")
endif()
# GCC 12 reports "'__Y' may be used uninitialized" inside its own AVX-512
# intrinsics header wherever Eigen or libstdc++ code is inlined into it
# (-march=native on an AVX-512 host): the intrinsic writes the value, the
# warning is a false positive of that header, and it buried real ones.
if(NOT PP_PORTABLE AND CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
  target_compile_options(pp_warnings INTERFACE "$<$<COMPILE_LANGUAGE:CXX>:-Wno-maybe-uninitialized>")
endif()
# The default build is for the CPU it runs on: the engine's own kernels
# (attention, norms, activations, conversions) use AVX-512 where the host has
# it, so the README's build is the benchmark build. PP_PORTABLE=ON builds for
# the x86-64 baseline instead (a package run elsewhere): OpenBLAS and oneDNN
# still pick their kernels at run time, our own code is then 1.3-1.6x slower
# (BENCHMARKS.md). nvcc takes the flag for its host compiler.
# ccache hashes the flag "-march=native", not what it expands to on this
# CPU (ccache issue 824), so a cache shared with another machine could hand
# out objects built for instructions this one lacks: a define naming the
# expansion (a hash of the compiler's resolved target options) makes the
# objects of different CPUs differ in ccache's eyes.
if(NOT PP_PORTABLE)
  execute_process(COMMAND ${CMAKE_CXX_COMPILER} -march=native -Q --help=target
                  OUTPUT_VARIABLE pp_native_target ERROR_QUIET RESULT_VARIABLE pp_native_rc)
  if(NOT pp_native_rc EQUAL 0 OR pp_native_target STREQUAL "")
    execute_process(COMMAND ${CMAKE_CXX_COMPILER} -march=native -### -c -x c++ /dev/null
                    ERROR_VARIABLE pp_native_target OUTPUT_QUIET)
  endif()
  string(MD5 pp_native_id "${pp_native_target}")
  string(SUBSTRING "${pp_native_id}" 0 16 pp_native_id)
  message(STATUS "patch_policy: -march=native (this CPU's target options: ${pp_native_id})")
  add_compile_options("$<$<COMPILE_LANGUAGE:C,CXX>:-march=native;-DPP_NATIVE_TARGET=${pp_native_id}>"
                      "$<$<COMPILE_LANGUAGE:CUDA>:-Xcompiler=-march=native;-DPP_NATIVE_TARGET=${pp_native_id}>")
endif()

# Sanitizer builds (docs/SAFETY.md, "Sanitizers"): PP_SANITIZE=address,undefined
# or thread, for the whole build (C and C++; configure with -DPP_CUDA=OFF).
# Undefined behaviour aborts (no recovery), so a test that reaches it fails.
# Run-time options and the named suppressions of third-party reports:
# tests/sanitizers/ (tools/sanitize.sh sets them).
set(PP_SANITIZE "" CACHE STRING "Sanitizers: empty, address,undefined, address, undefined or thread")
if(PP_SANITIZE)
  if(NOT PP_SANITIZE MATCHES "^(address|undefined|address,undefined|undefined,address|thread)$")
    message(FATAL_ERROR "PP_SANITIZE must be address,undefined, address, undefined or thread, not '${PP_SANITIZE}'")
  endif()
  set(pp_san_flags -fsanitize=${PP_SANITIZE} -fno-omit-frame-pointer -g)
  if(PP_SANITIZE MATCHES "undefined")
    list(APPEND pp_san_flags -fno-sanitize-recover=undefined)
  endif()
  add_compile_options("$<$<COMPILE_LANGUAGE:C,CXX>:${pp_san_flags}>")
  add_link_options(-fsanitize=${PP_SANITIZE})
  message(STATUS "Sanitizers: ${PP_SANITIZE}")
endif()

if(PP_FUZZ)
  if(NOT CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
    message(FATAL_ERROR "PP_FUZZ=ON needs clang (libFuzzer): CC=clang CXX=clang++ cmake ... (tools/fuzz.sh does this)")
  endif()
  if(NOT PP_SANITIZE OR PP_BUILD_TESTS)
    message(FATAL_ERROR "PP_FUZZ=ON needs PP_SANITIZE (e.g. address,undefined) and PP_BUILD_TESTS=OFF: the coverage "
      "instrumentation links only with a sanitizer runtime (tools/fuzz.sh sets both)")
  endif()
  add_compile_options("$<$<COMPILE_LANGUAGE:C,CXX>:-fsanitize=fuzzer-no-link>")
endif()

# ---------------------------------------------------------------- packages
find_package(Threads REQUIRED)
set(PP_SOURCE_DIR ${CMAKE_CURRENT_SOURCE_DIR})

if(PP_ENGINE_ONLY)
  # The engine, the model definitions and preprocessing with their tests
  # (the CUDA parity tests among them) alone: tools/gpu-check.sh on a GPU
  # host that lacks the rest of the build's packages (DDS, protobuf,
  # spdlog, OpenCV). The test files are the full build's; only tests that
  # start a service or tool are left out (#ifdef on their program's path).
  add_subdirectory(common/util)
  add_subdirectory(common/engine)
  add_subdirectory(common/models)
  add_subdirectory(common/vision)
  if(PP_BUILD_TESTS)
    find_package(GTest REQUIRED)
    include(tests/sources.cmake)
    list(TRANSFORM PP_ENGINE_TEST_SOURCES PREPEND tests/)
    add_executable(pp_cuda_tests ${PP_ENGINE_TEST_SOURCES})
    target_link_libraries(pp_cuda_tests PRIVATE pp::engine pp::models pp::vision GTest::gtest GTest::gtest_main
      pp::warnings)
    target_compile_definitions(pp_cuda_tests PRIVATE PP_TEST_SOURCE_DIR="${PP_SOURCE_DIR}")
  endif()
  # The benchmarks that need nothing else, where the full build puts them.
  foreach(b encoder policy preprocess)
    add_executable(pp_bench_${b} tools/bench/${b}_bench.cpp)
    target_link_libraries(pp_bench_${b} PRIVATE pp::models pp::vision pp::engine pp::util pp::warnings)
    set_target_properties(pp_bench_${b} PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/tools)
  endforeach()
  return()
endif()

find_package(CycloneDDS REQUIRED)
find_package(Protobuf REQUIRED)
find_package(spdlog REQUIRED)

# ---------------------------------------------------------------- tree
add_subdirectory(idl)        # pp::msgs_idl   generated C types (idlc)
add_subdirectory(common)     # pp::util, pp::log, pp::dds, pp::msgs, pp::config
add_subdirectory(services)   # per-service libraries and mains
add_subdirectory(tools)      # ppctl, the loopback demo, benchmarks

if(PP_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
elseif(PP_FUZZ)
  add_subdirectory(tests/fuzz)
endif()
