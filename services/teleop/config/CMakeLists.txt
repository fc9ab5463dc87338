pp_add_config_proto(pp_teleop_config teleop.proto)
add_library(pp::teleop_config ALIAS pp_teleop_config)
