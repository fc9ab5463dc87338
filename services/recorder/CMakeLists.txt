# The recorder (pp_record in tools/record): demonstrations of a cell over DDS
# into HDF5 datasets in robomimic's layout (docs/DATASETS.md).
find_package(nlohmann_json REQUIRED)
add_library(pp_recorder STATIC src/aligner.cpp src/dataset.cpp src/recorder.cpp)
add_library(pp::recorder ALIAS pp_recorder)
target_include_directories(pp_recorder PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(pp_recorder PUBLIC pp::dds pp::msgs pp::h5 pp::log pp::util
  PRIVATE pp::opencv nlohmann_json::nlohmann_json pp::warnings)
