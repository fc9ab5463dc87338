add_subdirectory(config)   # pp::franka_bridge_config: schema of deploy/franka_bridge.pbtxt
