# Image preprocessing for the encoders (HF image-processor semantics), on the
# CPU and on a CUDA backend (through pp::engine's cuda_image.hpp, which says
# "built without CUDA" in a build without the toolkit).
add_library(pp_vision STATIC src/preprocess.cpp src/device_preprocess.cpp)
add_library(pp::vision ALIAS pp_vision)
target_include_directories(pp_vision PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(pp_vision PUBLIC pp::engine PRIVATE pp::warnings)
