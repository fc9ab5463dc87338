add_subdirectory(config)   # pp::sim_world_config: schema of deploy/sim_world.pbtxt

# The simulated cell: World (MuJoCo physics, the Panda's joint impedance
# controller, tasks), Renderer (EGL offscreen cameras) and WorldService
# (DDS) as a library (tests and tools link it), and the thin pp_sim_world.
# MuJoCo from Debian: its CMake package names a qhull include folder the
# -dev package does not install, so the library is found directly.
find_path(PP_MUJOCO_INCLUDE mujoco/mujoco.h REQUIRED)
find_library(PP_MUJOCO_LIB mujoco REQUIRED)
find_library(PP_EGL_LIB EGL REQUIRED)
find_library(PP_OPENGL_LIB OpenGL REQUIRED)
add_library(pp_sim_world STATIC src/world.cpp src/tasks.cpp src/renderer.cpp src/service.cpp)
add_library(pp::sim_world ALIAS pp_sim_world)
target_include_directories(pp_sim_world PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_include_directories(pp_sim_world SYSTEM PRIVATE ${PP_MUJOCO_INCLUDE})
target_compile_definitions(pp_sim_world PRIVATE PP_SIM_MJCF_DIR="${CMAKE_CURRENT_SOURCE_DIR}/mjcf")
target_link_libraries(pp_sim_world PUBLIC pp::sim_world_config pp::service pp::dds pp::msgs pp::log pp::util
  PRIVATE ${PP_MUJOCO_LIB} ${PP_EGL_LIB} ${PP_OPENGL_LIB} pp::opencv pp::warnings)

add_executable(pp_sim_world_main src/main.cpp)
set_target_properties(pp_sim_world_main PROPERTIES OUTPUT_NAME pp_sim_world)
target_link_libraries(pp_sim_world_main PRIVATE pp::sim_world pp::config pp::warnings)
