# What every service process does the same way: DDS set-up from its config
# (participant, QoS profiles with the config's overrides) and ServiceStatus.
add_library(pp_service STATIC src/service.cpp)
add_library(pp::service ALIAS pp_service)
target_include_directories(pp_service PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(pp_service PUBLIC pp::config pp::dds pp::msgs pp::log pp::util PRIVATE pp::warnings)
