# protobuf_generate places outputs relative to this folder, which is also the
# import root, so generated headers are included as "pp/config/<name>.pb.h".
add_library(pp_config_proto STATIC pp/config/options.proto pp/config/common.proto)
protobuf_generate(TARGET pp_config_proto LANGUAGE cpp PROTOC_OUT_DIR ${CMAKE_CURRENT_BINARY_DIR})
target_include_directories(pp_config_proto PUBLIC ${CMAKE_CURRENT_BINARY_DIR})
target_link_libraries(pp_config_proto PUBLIC protobuf::libprotobuf)
