add_subdirectory(config)   # pp::franka_bridge_config: schema of deploy/franka_bridge.pbtxt

# The bridge as a library (tests link it) and a thin main. The libfranka
# backend is built only where libfranka is installed (PP_LIBFRANKA=AUTO: when
# found; ON: required; OFF: never).
set(PP_LIBFRANKA AUTO CACHE STRING "Build the libfranka robot backend: AUTO, ON or OFF")
find_package(Eigen3 REQUIRED NO_MODULE)
add_library(pp_franka_bridge STATIC src/kinematics.cpp src/controller.cpp src/sim_franka.cpp src/chunk_gate.cpp src/estop_latch.cpp
  src/sim_world_backend.cpp src/service.cpp)
add_library(pp::franka_bridge ALIAS pp_franka_bridge)
target_include_directories(pp_franka_bridge PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(pp_franka_bridge PUBLIC pp::franka_bridge_config pp::service pp::dds pp::msgs pp::log pp::util
  PRIVATE Eigen3::Eigen pp::warnings)
if(NOT PP_LIBFRANKA STREQUAL "OFF")
  if(PP_LIBFRANKA STREQUAL "ON")
    find_package(Franka REQUIRED)
  else()
    find_package(Franka QUIET)
  endif()
  if(Franka_FOUND)
    target_sources(pp_franka_bridge PRIVATE src/libfranka_backend.cpp)
    target_link_libraries(pp_franka_bridge PRIVATE Franka::Franka)
    target_compile_definitions(pp_franka_bridge PRIVATE PP_HAVE_LIBFRANKA=1)
    message(STATUS "franka-bridge: libfranka backend enabled")
  else()
    message(STATUS "franka-bridge: libfranka not found; SimFranka only")
  endif()
endif()

add_executable(pp_franka_bridge_main src/main.cpp)
set_target_properties(pp_franka_bridge_main PROPERTIES OUTPUT_NAME pp_franka_bridge)
target_link_libraries(pp_franka_bridge_main PRIVATE pp::franka_bridge pp::config pp::warnings)
