# Model definitions over the engine's backend seam: the encoders (DINOv2
# family) and the policy (trunk + VQ-BeT / Diffusion heads).
find_package(nlohmann_json REQUIRED)
add_library(pp_models STATIC src/dinov2.cpp src/dinov2_random.cpp src/policy_config.cpp src/policy.cpp)
add_library(pp::models ALIAS pp_models)
target_include_directories(pp_models PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(pp_models PUBLIC pp::engine PRIVATE nlohmann_json::nlohmann_json pp::warnings)
