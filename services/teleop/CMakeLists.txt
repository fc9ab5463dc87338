add_subdirectory(config)   # pp::teleop_config: schema of deploy/teleop.pbtxt

# Teleoperation (evdev SpaceMouse / gamepad / keyboard) as a chunk producer:
# the library (mapping, state machine, service; linked by the tests) and
# the thin pp_teleop. docs/TELEOP.md.
find_package(Eigen3 REQUIRED NO_MODULE)
add_library(pp_teleop STATIC src/evdev.cpp src/mapping.cpp src/teleop.cpp src/service.cpp)
add_library(pp::teleop ALIAS pp_teleop)
target_include_directories(pp_teleop PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(pp_teleop PUBLIC pp::teleop_config pp::service pp::dds pp::msgs pp::log pp::util
  PRIVATE Eigen3::Eigen pp::warnings)

add_executable(pp_teleop_main src/main.cpp)
set_target_properties(pp_teleop_main PROPERTIES OUTPUT_NAME pp_teleop)
target_link_libraries(pp_teleop_main PRIVATE pp::teleop pp::config pp::warnings)
