add_subdirectory(config)   # pp::sim_expert_config: schema of deploy/sim_expert.pbtxt

# The simulated cell's scripted expert (privileged: reads SimWorldState) as
# a library and the thin pp_sim_expert.
find_package(Eigen3 REQUIRED NO_MODULE)
add_library(pp_sim_expert STATIC src/expert.cpp src/service.cpp)
add_library(pp::sim_expert ALIAS pp_sim_expert)
target_include_directories(pp_sim_expert PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(pp_sim_expert PUBLIC pp::sim_expert_config pp::service pp::dds pp::msgs pp::log pp::util
  PRIVATE Eigen3::Eigen pp::warnings)

add_executable(pp_sim_expert_main src/main.cpp)
set_target_properties(pp_sim_expert_main PROPERTIES OUTPUT_NAME pp_sim_expert)
target_link_libraries(pp_sim_expert_main PRIVATE pp::sim_expert pp::config pp::warnings)
