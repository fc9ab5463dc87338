# Model definitions over the engine's backend seam: the ViT encoders (DINOv2,
# DINOv3, SigLIP, V-JEPA 2) and the policy (trunk + VQ-BeT / Diffusion heads).
find_package(nlohmann_json REQUIRED)
add_library(pp_models STATIC src/vit.cpp src/vit_random.cpp src/policy_config.cpp src/policy.cpp src/policy_parts.cpp
  src/blocks.cpp src/trunk.cpp src/vqbet_head.cpp src/diffusion_head.cpp)
add_library(pp::models ALIAS pp_models)
target_include_directories(pp_models PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(pp_models PUBLIC pp::engine PRIVATE nlohmann_json::nlohmann_json pp::warnings)
