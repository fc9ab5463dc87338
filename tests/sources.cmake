# The test sources, listed once for both builds: the engine-only build
# (PP_ENGINE_ONLY, tools/gpu-check.sh) compiles the engine part alone; the
# full build all of them into pp_tests. Paths are relative to tests/.
set(PP_ENGINE_TEST_SOURCES
  test_cuda.cpp test_engine.cpp test_encoders.cpp test_policy.cpp test_graphs.cpp test_vision.cpp
  device_emulation.cpp alloc_counter.cpp support_core.cpp)
set(PP_SERVICE_TEST_SOURCES
  support.cpp test_util.cpp test_dds.cpp test_msgs.cpp test_config.cpp test_tools.cpp test_camera_encoder.cpp test_policy_trunk.cpp
  test_franka_bridge.cpp test_pipeline.cpp test_hostile_input.cpp test_security.cpp test_sim_world.cpp
  test_recorder.cpp test_training.cpp test_teleop.cpp)
