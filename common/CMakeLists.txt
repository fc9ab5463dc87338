# Shared libraries of all three services. Each folder: include/pp/<name>/ is
# the public, documented interface; src/ is private.
add_subdirectory(util)     # pp::util    clocks, hashing, stats, processes, signals
add_subdirectory(log)      # pp::log     spdlog set-up, rate-limited summaries
add_subdirectory(dds)      # pp::dds     RAII layer over the Cyclone DDS C API
add_subdirectory(msgs)     # pp::msgs    topic registry, message helpers and checks
add_subdirectory(config)   # pp::config  protobuf text configs, validation, overrides
add_subdirectory(engine)   # pp::engine  tensors, safetensors, config.json, resampling, backend seam (CPU)
add_subdirectory(models)   # pp::models  model definitions (DINOv2 family, the policy)
add_subdirectory(vision)   # pp::vision  image preprocessing (resize, crop, normalise)
add_subdirectory(service)  # pp::service DDS set-up from a service config, ServiceStatus reports
add_subdirectory(h5)       # pp::h5      RAII over the HDF5 C API (datasets of demonstrations, features files)
