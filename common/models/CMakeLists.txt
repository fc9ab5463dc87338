# Model definitions over the engine's backend seam.
add_library(pp_models STATIC src/dinov2.cpp src/dinov2_random.cpp)
add_library(pp::models ALIAS pp_models)
target_include_directories(pp_models PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(pp_models PUBLIC pp::engine PRIVATE pp::warnings)
