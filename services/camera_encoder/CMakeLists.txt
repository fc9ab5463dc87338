add_subdirectory(config)   # pp::camera_encoder_config: schema of deploy/camera_encoder.pbtxt
