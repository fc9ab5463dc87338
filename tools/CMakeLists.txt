# Command-line tools: ppctl, the loopback demo, the DDS benchmark.
find_package(nlohmann_json REQUIRED)
add_library(pp_tool_common INTERFACE)
target_compile_definitions(pp_tool_common INTERFACE
  PP_DEFAULT_CYCLONE_CONFIG="${PP_SOURCE_DIR}/deploy/dds/loopback.xml")
target_link_libraries(pp_tool_common INTERFACE pp::dds pp::msgs pp::util pp::log pp::warnings)

# The DDS monitor of a running system (pp_launch, the demo, ppctl top/latency).
add_library(pp_monitor STATIC launch/monitor.cpp)
target_include_directories(pp_monitor PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/launch)
target_link_libraries(pp_monitor PUBLIC pp_tool_common)

add_executable(ppctl ppctl/ppctl.cpp ppctl/top.cpp)
target_link_libraries(ppctl PRIVATE pp_tool_common pp_monitor)
target_compile_definitions(ppctl PRIVATE PP_PLOT_LATENCY="${PP_SOURCE_DIR}/tools/plot_latency.py")

# The launcher: deployment schema, starting/stopping services, the DDS
# monitor of a running deployment, the demo models.
pp_add_config_proto(pp_deployment_config launch/deployment.proto)
target_include_directories(pp_deployment_config PUBLIC ${CMAKE_CURRENT_BINARY_DIR}/launch)
add_library(pp_launcher STATIC launch/launcher.cpp launch/demo_models.cpp)
target_include_directories(pp_launcher PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/launch)
target_link_libraries(pp_launcher PUBLIC pp_deployment_config pp_tool_common pp_monitor pp::models pp::vision pp::config)
target_compile_definitions(pp_launcher PRIVATE
  PP_BIN_CAMERA_ENCODER="$<TARGET_FILE:pp_camera_encoder_main>"
  PP_BIN_POLICY_TRUNK="$<TARGET_FILE:pp_policy_trunk_main>"
  PP_BIN_FRANKA_BRIDGE="$<TARGET_FILE:pp_franka_bridge_main>"
  PP_BIN_SIM_WORLD="$<TARGET_FILE:pp_sim_world_main>"
  PP_BIN_SIM_EXPERT="$<TARGET_FILE:pp_sim_expert_main>")

add_executable(pp_launch launch/pp_launch.cpp)
target_link_libraries(pp_launch PRIVATE pp_launcher)
add_dependencies(pp_launch pp_camera_encoder_main pp_policy_trunk_main pp_franka_bridge_main pp_sim_world_main
  pp_sim_expert_main)

# Demo models (random weights in dinov2-small's format, a policy for them),
# written at build time.
add_executable(pp_make_demo_models launch/make_demo_models.cpp)
target_link_libraries(pp_make_demo_models PRIVATE pp_launcher)
set(PP_DEMO_MODELS_DIR ${CMAKE_BINARY_DIR}/demo_models)
add_custom_command(OUTPUT ${PP_DEMO_MODELS_DIR}/vqbet-demo/model.safetensors
  COMMAND pp_make_demo_models ${PP_DEMO_MODELS_DIR}
  DEPENDS pp_make_demo_models
  COMMENT "Writing the demo models (random weights) into ${PP_DEMO_MODELS_DIR}")
add_custom_target(pp_demo_models ALL DEPENDS ${PP_DEMO_MODELS_DIR}/vqbet-demo/model.safetensors)

add_executable(pp_loopback_demo demo/loopback_demo.cpp)
target_link_libraries(pp_loopback_demo PRIVATE pp_launcher)
target_compile_definitions(pp_loopback_demo PRIVATE PP_DEMO_MODELS_DIR="${PP_DEMO_MODELS_DIR}"
  PP_BIN_RECORD="$<TARGET_FILE:pp_record>" PP_PLOT_LATENCY="${PP_SOURCE_DIR}/tools/plot_latency.py")
add_dependencies(pp_loopback_demo pp_camera_encoder_main pp_policy_trunk_main pp_franka_bridge_main pp_demo_models
  pp_sim_world_main pp_sim_expert_main pp_record)

# Closed-loop evaluation of a checkpoint in the simulated cell (success rate, CI).
add_executable(pp_eval eval/pp_eval.cpp)
target_link_libraries(pp_eval PRIVATE pp_launcher nlohmann_json::nlohmann_json)
target_compile_definitions(pp_eval PRIVATE PP_DEMO_MODELS_DIR="${PP_DEMO_MODELS_DIR}" PP_SOURCE_DIR="${PP_SOURCE_DIR}")
target_link_libraries(pp_eval PRIVATE pp::opencv)
add_dependencies(pp_eval pp_camera_encoder_main pp_policy_trunk_main pp_franka_bridge_main pp_sim_world_main pp_demo_models)

add_executable(pp_dds_bench bench/dds_bench.cpp)
target_link_libraries(pp_dds_bench PRIVATE pp_tool_common)

add_executable(pp_bench_encoder bench/encoder_bench.cpp)
target_link_libraries(pp_bench_encoder PRIVATE pp::models pp::engine pp::util pp::warnings)

# Preprocessing of a camera frame to the ViT input: CPU, and GPU with --backend cuda.
add_executable(pp_bench_preprocess bench/preprocess_bench.cpp)
target_link_libraries(pp_bench_preprocess PRIVATE pp::vision pp::engine pp::util pp::warnings)

add_executable(pp_encode encode/pp_encode.cpp)
target_link_libraries(pp_encode PRIVATE pp::models pp::vision pp::engine pp::opencv pp::h5 pp::util nlohmann_json::nlohmann_json pp::warnings)

# Demonstrations into HDF5 datasets (docs/DATASETS.md).
add_executable(pp_record record/pp_record.cpp)
target_link_libraries(pp_record PRIVATE pp_tool_common pp::recorder)

# A camera's images as CameraFrames (cameras on another host, the recorder).
add_executable(pp_camera_publish camera/pp_camera_publish.cpp)
target_link_libraries(pp_camera_publish PRIVATE pp_tool_common pp::camera_encoder pp::opencv)

add_executable(pp_bench_record bench/record_bench.cpp)
target_link_libraries(pp_bench_record PRIVATE pp_tool_common pp::h5)
target_compile_definitions(pp_bench_record PRIVATE PP_BENCH_RECORD="$<TARGET_FILE:pp_record>")
add_dependencies(pp_bench_record pp_record)

add_executable(pp_policy_run policy/pp_policy_run.cpp)
target_link_libraries(pp_policy_run PRIVATE pp::models pp::engine pp::util pp::warnings)

add_executable(pp_bench_policy bench/policy_bench.cpp)
target_link_libraries(pp_bench_policy PRIVATE pp::models pp::engine pp::util pp::warnings)

# Hostile and valid chunks at a running franka-bridge, with an independent
# check of every RobotState against the limits (tests and BENCHMARKS.md).
add_executable(pp_bridge_adversary adversary/pp_bridge_adversary.cpp)
target_link_libraries(pp_bridge_adversary PRIVATE pp_tool_common pp::franka_bridge)

add_executable(pp_bench_bridge bench/bridge_bench.cpp)
target_link_libraries(pp_bench_bridge PRIVATE pp::franka_bridge pp::util pp::warnings)

# The simulated cell: pictures of its views, and its benchmark.
add_executable(pp_sim_render sim/pp_sim_render.cpp)
target_link_libraries(pp_sim_render PRIVATE pp::sim_world pp::opencv pp::util pp::warnings)
add_executable(pp_sim_frames sim/pp_sim_frames.cpp)
target_link_libraries(pp_sim_frames PRIVATE pp::sim_world pp::franka_bridge pp::h5 pp::util pp::warnings)
add_executable(pp_bench_world bench/world_bench.cpp)
target_link_libraries(pp_bench_world PRIVATE pp::sim_world pp::util pp::warnings)
