cmake_minimum_required(VERSION 3.22)
project(patch_policy VERSION 0.1.0 LANGUAGES C CXX)

# ---------------------------------------------------------------- options
option(PP_NATIVE "Compile for this CPU (-march=native); the benchmark build turns it on" OFF)
option(PP_BUILD_TESTS "Build the GoogleTest suite" ON)
option(PP_FASTDDS_INTEROP "Build the Fast DDS interoperability check when fastddsgen and Fast DDS are installed" ON)
option(PP_WERROR "Treat warnings as errors" OFF)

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

# Warnings for our own targets (generated code gets none of these).
add_library(pp_warnings INTERFACE)
add_library(pp::warnings ALIAS pp_warnings)
target_compile_options(pp_warnings INTERFACE "$<$<COMPILE_LANGUAGE:CXX>:-Wall;-Wextra;-Wshadow;-Wnon-virtual-dtor;-Wpedantic>")
if(PP_WERROR)
  target_compile_options(pp_warnings INTERFACE "$<$<COMPILE_LANGUAGE:CXX>:-Werror>")
endif()
if(PP_NATIVE)
  add_compile_options(-march=native)
endif()

# ---------------------------------------------------------------- packages
find_package(Threads REQUIRED)
find_package(CycloneDDS REQUIRED)
find_package(Protobuf REQUIRED)
find_package(spdlog REQUIRED)

set(PP_SOURCE_DIR ${CMAKE_CURRENT_SOURCE_DIR})

# ---------------------------------------------------------------- tree
add_subdirectory(idl)        # pp::msgs_idl   generated C types (idlc)
add_subdirectory(common)     # pp::util, pp::log, pp::dds, pp::msgs, pp::config
add_subdirectory(services)   # per-service libraries and mains
add_subdirectory(tools)      # ppctl, the loopback demo, benchmarks

if(PP_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
