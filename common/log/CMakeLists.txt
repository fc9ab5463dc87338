add_library(pp_log STATIC src/log.cpp)
add_library(pp::log ALIAS pp_log)
target_include_directories(pp_log PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(pp_log PUBLIC spdlog::spdlog PRIVATE pp::util pp::warnings)
