add_subdirectory(config)   # pp::policy_trunk_config: schema of deploy/policy_trunk.pbtxt
