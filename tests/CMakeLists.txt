# One test binary (fast to build on two cores) plus the helper process that
# plays the other side of the cross-process tests.
find_package(GTest REQUIRED)
include(GoogleTest)

if(PP_FASTDDS_INTEROP)
  add_subdirectory(interop)
endif()
add_subdirectory(fuzz)  # fuzz targets; here they replay the committed corpora (Fuzz.*)
add_subdirectory(sanitizers)  # the no-dlclose preload of sanitizer runs (tools/sanitize.sh)

add_executable(pp_test_peer peer.cpp)
target_link_libraries(pp_test_peer PRIVATE pp_tool_common)

include(sources.cmake)  # one list of test sources for this build and the engine-only one
add_executable(pp_tests ${PP_ENGINE_TEST_SOURCES} ${PP_SERVICE_TEST_SOURCES})
target_link_libraries(pp_tests PRIVATE pp::dds pp::msgs pp::config pp::log pp::util pp::engine pp::models pp::vision pp::camera_encoder pp::policy_trunk pp::franka_bridge pp::sim_world pp::sim_expert pp::recorder pp::h5 pp::teleop pp_launcher
  pp::camera_encoder_config pp::policy_trunk_config pp::franka_bridge_config
  GTest::gtest GTest::gtest_main pp::warnings)
target_compile_definitions(pp_tests PRIVATE
  PP_TEST_CYCLONE_CONFIG="${PP_SOURCE_DIR}/deploy/dds/loopback.xml"
  PP_TEST_PEER="$<TARGET_FILE:pp_test_peer>"
  PP_TEST_PPCTL="$<TARGET_FILE:ppctl>"
  PP_TEST_DEMO="$<TARGET_FILE:pp_loopback_demo>"
  PP_TEST_PP_ENCODE="$<TARGET_FILE:pp_encode>"
  PP_TEST_CAMERA_ENCODER="$<TARGET_FILE:pp_camera_encoder_main>"
  PP_TEST_POLICY_RUN="$<TARGET_FILE:pp_policy_run>"
  PP_TEST_POLICY_TRUNK="$<TARGET_FILE:pp_policy_trunk_main>"
  PP_TEST_FRANKA_BRIDGE="$<TARGET_FILE:pp_franka_bridge_main>"
  PP_TEST_ADVERSARY="$<TARGET_FILE:pp_bridge_adversary>"
  PP_TEST_SIM_WORLD="$<TARGET_FILE:pp_sim_world_main>"
  PP_TEST_SIM_EXPERT="$<TARGET_FILE:pp_sim_expert_main>"
  PP_TEST_RECORD="$<TARGET_FILE:pp_record>"
  PP_TEST_CAMERA_PUBLISH="$<TARGET_FILE:pp_camera_publish>"
  PP_TEST_EVAL="$<TARGET_FILE:pp_eval>"
  PP_TEST_DEMO_MODELS_DIR="${CMAKE_BINARY_DIR}/demo_models"
  PP_TEST_TELEOP="$<TARGET_FILE:pp_teleop_main>"
  PP_TEST_SOURCE_DIR="${PP_SOURCE_DIR}")
add_dependencies(pp_tests pp_test_peer ppctl pp_loopback_demo pp_encode pp_camera_encoder_main pp_policy_run pp_policy_trunk_main pp_franka_bridge_main pp_bridge_adversary
  pp_sim_world_main pp_sim_expert_main pp_record pp_camera_publish pp_eval pp_teleop_main pp_demo_models)
if(PP_HAVE_FASTDDS_INTEROP)
  target_compile_definitions(pp_tests PRIVATE PP_TEST_FASTDDS_LISTEN="$<TARGET_FILE:pp_fastdds_listen>")
  add_dependencies(pp_tests pp_fastdds_listen)
endif()

target_link_libraries(pp_tests PRIVATE pp::opencv)
gtest_add_tests(TARGET pp_tests TEST_LIST pp_test_names)
if(NOT PP_HAVE_FASTDDS_INTEROP)
  list(FILTER pp_test_names EXCLUDE REGEX "^Interop\\.")
  set_tests_properties(Interop.FastDdsSubscriberDecodesEveryTopicFromCyclone
    Interop.FastDdsProfileReceivesNinetyNinePercentOfCameraEncoderFeatures
    Interop.FastDdsProfileReceivesTwoMegabyteFeaturesAt30Hz Interop.FastDdsReadsEveryTopicUnderRos2Names
    Interop.ShippedFastDdsProfilesParseAndSetTheDocumentedValues PROPERTIES DISABLED TRUE)
endif()
set_tests_properties(${pp_test_names} PROPERTIES TIMEOUT 120)
# The zero-loss stream and the timing-sensitive event tests run alone, so a
# parallel ctest does not starve them of the two cores.
set_tests_properties(FeaturesStream.TwoMegabytesAt30HzZeroLoss Events.DeadlineMissedFiresWhenWriterStops
  Interop.FastDdsProfileReceivesNinetyNinePercentOfCameraEncoderFeatures Interop.FastDdsProfileReceivesTwoMegabyteFeaturesAt30Hz
  PpctlTop.ShowsEveryServiceInATerminalUpdatesAndQuitsOnQOrCtrlC PpctlLatency.WritesTheReportOfARunningDemoAndTheDemoWritesItsOwn
  Events.LivelinessLostWhenWriterProcessIsKilled
  CameraEncoder.PublishesFeaturesFromSyntheticCamerasAndStopsOnSigterm CameraEncoder.VideoFileImageFolderAndDdsCameras
  CameraEncoder.HotSwapsTheEncoderAtAFrameBoundary
  PolicyTrunk.PublishesChunksFromFeaturesAndRefusesMismatchedEncodersAndShapes
  FrankaBridge.DrivesSimFrankaFromPublishedChunksAndHoldsWhenTheyStop FrankaBridge.RealTimeRequiredAndDeniedFailsLoudly
  FrankaBridge.AdversarialPublisherBreaksNoLimitAndAnotherCellCausesNoHold FrankaBridge.OnlyConfiguredProducersDriveAndTakeoverNeedsTheOperator
  Demo.LoopbackDemoRunsThePipelineEndToEnd Pipeline.KilledEncoderMakesTheBridgeHoldAndARestartResumes
  Pipeline.HotSwapToAnUnregisteredEncoderHoldsAndSwappingBackResumes Pipeline.KilledPolicyMakesTheBridgeHoldAndARestartResumes
  Pipeline.HotSwapToARegisteredEncoderSwitchesThePolicyWithoutARestart Pipeline.RoguePublisherIsCountedAndChangesNothing
  MultiHost.NamespacesLinkDownHoldsLinkUpResumes
  SimCell.ExpertPushesTheCubeInSimulatedTime SimCell.ExpertPicksAndPlacesInSimulatedTime SimCell.ExpertStacksInSimulatedTime
  SimCell.ExpertPushesTheCubeInRealTime SimCell.SameSeedGivesIdenticalTrajectoriesInSimulatedTime
  Teleop.DrivesTheBridgeFromAFifoHoldsOnReleaseAndOnEof Security.OnlyPermittedIdentitiesReadFeaturesAndGetChunksExecuted
  SimCell.KilledProducerMakesTheBridgeHoldAndTheArmStops SimCell.CamerasPublishFramesOnTheSimulationClockWithIntrinsics
  Demo.WorldModeRunsTheExpertInTheSimulatedCellAndPrintsSuccess Demo.WorldModeRunsCameraEncoderAndPolicyOnTheRenderedViews
  PROPERTIES RUN_SERIAL TRUE)
# Record, encode, train both heads, export and serve (about N minutes here).
set_tests_properties(Training.RecordEncodeTrainExportAndServeInTheSimulatedCell PROPERTIES RUN_SERIAL TRUE TIMEOUT 900)
# 20 episodes of a task through three processes (about a minute each here).
set_tests_properties(SimCell.ExpertPushesTheCubeInSimulatedTime SimCell.ExpertPicksAndPlacesInSimulatedTime
  SimCell.ExpertStacksInSimulatedTime SimCell.ExpertPushesTheCubeInRealTime PROPERTIES TIMEOUT 360)

# The converters of official checkpoints (Python + torch), against an
# official-style computation and pp_policy_run. Skipped (exit 77) without
# Debian's python3-torch.
add_test(NAME Converters.OfficialVqBetAndDiffusionPolicyCheckpoints
  COMMAND /usr/bin/python3 ${PP_SOURCE_DIR}/tools/test_converters.py)
set_tests_properties(Converters.OfficialVqBetAndDiffusionPolicyCheckpoints PROPERTIES
  ENVIRONMENT "PP_POLICY_RUN=$<TARGET_FILE:pp_policy_run>" SKIP_RETURN_CODE 77 TIMEOUT 300)

# DINOv3 ViT-S/16 against the values Hugging Face publishes for the real
# checkpoint; runs when PP_DINOV3_VITS16_DIR and PP_COCO_CATS_IMAGE point at
# the weights and the image (they cannot be downloaded here), else skipped
# (exit 77) with a message.
# Training (Python + torch): losses, resume, export, bad datasets and
# features files, parity with pp_policy_run, on synthetic fixtures.
add_test(NAME Training.TrainerUnitTests COMMAND /usr/bin/python3 ${PP_SOURCE_DIR}/tools/test_training.py)
set_tests_properties(Training.TrainerUnitTests PROPERTIES TIMEOUT 300
  ENVIRONMENT "PP_POLICY_RUN=$<TARGET_FILE:pp_policy_run>")
# The encoder made here for the simulated tasks (issue 17): the Python
# DINOv2 against the goldens, pp_sim_frames, a short pretraining whose folder
# pp_encode serves with the Python numbers, the probes.
add_test(NAME Encoders.PretrainedHereServedAndProbed COMMAND /usr/bin/python3 ${PP_SOURCE_DIR}/tools/test_pretraining.py)
set_tests_properties(Encoders.PretrainedHereServedAndProbed PROPERTIES TIMEOUT 300 SKIP_RETURN_CODE 77
  ENVIRONMENT "PP_SIM_FRAMES=$<TARGET_FILE:pp_sim_frames>;PP_ENCODE=$<TARGET_FILE:pp_encode>;PP_GOLDEN=${PP_SOURCE_DIR}/../shared/golden;EGL_PLATFORM=surfaceless")
add_test(NAME Encoders.Dinov3PublishedReferenceValues
  COMMAND /usr/bin/python3 ${PP_SOURCE_DIR}/tools/check_dinov3_reference.py)
set_tests_properties(Encoders.Dinov3PublishedReferenceValues PROPERTIES
  ENVIRONMENT "PP_ENCODE=$<TARGET_FILE:pp_encode>" SKIP_RETURN_CODE 77 TIMEOUT 120)
