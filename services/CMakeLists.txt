# One folder per service: its config schema now; its library (the service
# logic, linked by tests) and thin main as the service issues land.
add_subdirectory(camera_encoder)
add_subdirectory(policy_trunk)
add_subdirectory(franka_bridge)
add_subdirectory(sim_world)       # the simulated cell (MuJoCo); uses pp::opencv from camera_encoder
add_subdirectory(sim_expert)
add_subdirectory(recorder)        # pp::recorder: demonstrations into HDF5 datasets (pp_record)
add_subdirectory(teleop)          # pp_teleop: SpaceMouse / gamepad / keyboard (evdev) as a chunk producer
