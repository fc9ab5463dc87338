add_library(pp_dds STATIC src/core.cpp src/endpoint.cpp src/waitset.cpp src/discovery.cpp)
add_library(pp::dds ALIAS pp_dds)
target_include_directories(pp_dds PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(pp_dds PUBLIC CycloneDDS::ddsc pp::util PRIVATE pp::warnings)
