# Command-line tools: ppctl, the loopback demo, the DDS benchmark.
add_library(pp_tool_common INTERFACE)
target_compile_definitions(pp_tool_common INTERFACE
  PP_DEFAULT_CYCLONE_CONFIG="${PP_SOURCE_DIR}/deploy/dds/loopback.xml")
target_link_libraries(pp_tool_common INTERFACE pp::dds pp::msgs pp::util pp::log pp::warnings)

add_executable(ppctl ppctl/ppctl.cpp)
target_link_libraries(ppctl PRIVATE pp_tool_common)

add_executable(pp_loopback_demo demo/loopback_demo.cpp)
target_link_libraries(pp_loopback_demo PRIVATE pp_tool_common)

add_executable(pp_dds_bench bench/dds_bench.cpp)
target_link_libraries(pp_dds_bench PRIVATE pp_tool_common)

add_executable(pp_bench_encoder bench/encoder_bench.cpp)
target_link_libraries(pp_bench_encoder PRIVATE pp::models pp::engine pp::util pp::warnings)

add_executable(pp_encode encode/pp_encode.cpp)
target_link_libraries(pp_encode PRIVATE pp::models pp::vision pp::engine pp::opencv pp::util pp::warnings)

add_executable(pp_policy_run policy/pp_policy_run.cpp)
target_link_libraries(pp_policy_run PRIVATE pp::models pp::engine pp::util pp::warnings)

add_executable(pp_bench_policy bench/policy_bench.cpp)
target_link_libraries(pp_bench_policy PRIVATE pp::models pp::engine pp::util pp::warnings)

add_executable(pp_bench_bridge bench/bridge_bench.cpp)
target_link_libraries(pp_bench_bridge PRIVATE pp::franka_bridge pp::util pp::warnings)
