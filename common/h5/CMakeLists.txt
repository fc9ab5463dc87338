# pp::h5: RAII over the HDF5 C API (recorder datasets, features files).
find_package(HDF5 REQUIRED COMPONENTS C)
add_library(pp_h5 STATIC src/h5.cpp)
add_library(pp::h5 ALIAS pp_h5)
target_include_directories(pp_h5 PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include PRIVATE ${HDF5_INCLUDE_DIRS})
target_link_libraries(pp_h5 PUBLIC pp::util PRIVATE ${HDF5_C_LIBRARIES} pp::warnings)
target_compile_definitions(pp_h5 PRIVATE ${HDF5_DEFINITIONS})
