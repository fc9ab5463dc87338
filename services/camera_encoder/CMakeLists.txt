add_subdirectory(config)   # pp::camera_encoder_config: schema of deploy/camera_encoder.pbtxt

# OpenCV (Debian's split -dev packages; no CMake config without libopencv-dev).
find_path(PP_OPENCV_INCLUDE opencv2/videoio.hpp PATH_SUFFIXES opencv4 REQUIRED)
add_library(pp_opencv INTERFACE)
add_library(pp::opencv ALIAS pp_opencv)
target_include_directories(pp_opencv SYSTEM INTERFACE ${PP_OPENCV_INCLUDE})
foreach(_m core imgproc imgcodecs videoio)
  find_library(PP_OPENCV_${_m} opencv_${_m} REQUIRED)
  target_link_libraries(pp_opencv INTERFACE ${PP_OPENCV_${_m}})
endforeach()

# The service as a library (tests link it) and a thin main.
add_library(pp_camera_encoder STATIC src/camera.cpp src/opencv_cameras.cpp src/service.cpp src/model_roots.cpp
  src/batcher.cpp)

add_library(pp::camera_encoder ALIAS pp_camera_encoder)
target_include_directories(pp_camera_encoder PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(pp_camera_encoder PUBLIC pp::camera_encoder_config pp::vision pp::models pp::service pp::dds pp::msgs
  pp::log pp::util PRIVATE pp::opencv pp::warnings)

add_executable(pp_camera_encoder_main src/main.cpp)
set_target_properties(pp_camera_encoder_main PROPERTIES OUTPUT_NAME pp_camera_encoder)
target_link_libraries(pp_camera_encoder_main PRIVATE pp::camera_encoder pp::config pp::warnings)
