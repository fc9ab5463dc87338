# The generated C types are compiled once, here; consumers get their headers.
add_library(pp_msgs STATIC src/msgs.cpp src/sim_msgs.cpp src/synthetic.cpp src/tensor.cpp)
add_library(pp::msgs ALIAS pp_msgs)
get_target_property(_idl_dir pp_msgs_idl INTERFACE_INCLUDE_DIRECTORIES)
target_include_directories(pp_msgs PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include ${_idl_dir})
target_link_libraries(pp_msgs PUBLIC pp::dds PRIVATE pp_msgs_idl pp::warnings)
