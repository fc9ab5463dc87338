add_subdirectory(config)   # pp::policy_trunk_config: schema of deploy/policy_trunk.pbtxt

# The service as a library (tests link it) and a thin main.
add_library(pp_policy_trunk STATIC src/window.cpp src/admission.cpp src/service.cpp)
add_library(pp::policy_trunk ALIAS pp_policy_trunk)
target_include_directories(pp_policy_trunk PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(pp_policy_trunk PUBLIC pp::policy_trunk_config pp::models pp::service pp::dds pp::msgs
  pp::log pp::util PRIVATE pp::warnings)

add_executable(pp_policy_trunk_main src/main.cpp)
set_target_properties(pp_policy_trunk_main PROPERTIES OUTPUT_NAME pp_policy_trunk)
target_link_libraries(pp_policy_trunk_main PRIVATE pp::policy_trunk pp::config pp::warnings)
