pp_add_config_proto(pp_sim_world_config sim_world.proto)
add_library(pp::sim_world_config ALIAS pp_sim_world_config)
