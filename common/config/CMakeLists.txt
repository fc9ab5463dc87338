# Shared config schema pieces (proto/) and the loader/validator.
set(PP_CONFIG_PROTO_DIR ${CMAKE_CURRENT_SOURCE_DIR}/proto CACHE INTERNAL "import root of pp/config/*.proto")
add_subdirectory(proto)

add_library(pp_config STATIC src/config.cpp)
add_library(pp::config ALIAS pp_config)
target_include_directories(pp_config PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(pp_config PUBLIC pp_config_proto protobuf::libprotobuf pp::util PRIVATE pp::warnings)

# pp_add_config_proto(<target> <file.proto>): a library with one service's
# config schema (importing pp/config/common.proto). Call it from the folder
# that holds the .proto: the header is then "<file>.pb.h".
function(pp_add_config_proto target proto)
  add_library(${target} STATIC ${proto})
  protobuf_generate(TARGET ${target} LANGUAGE cpp
    IMPORT_DIRS ${PP_CONFIG_PROTO_DIR}
    PROTOC_OUT_DIR ${CMAKE_CURRENT_BINARY_DIR})
  target_include_directories(${target} PUBLIC ${CMAKE_CURRENT_BINARY_DIR})
  target_link_libraries(${target} PUBLIC pp::config)
endfunction()
