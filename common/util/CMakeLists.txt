add_library(pp_util STATIC src/args.cpp src/checksum.cpp src/stats.cpp src/process.cpp src/half.cpp src/json.cpp)
add_library(pp::util ALIAS pp_util)
target_include_directories(pp_util PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(pp_util PUBLIC Threads::Threads PRIVATE pp::warnings xxhash)
