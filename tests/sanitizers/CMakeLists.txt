# Preloaded by tools/sanitize.sh (see no_dlclose.c); built uninstrumented.
add_library(pp_no_dlclose SHARED no_dlclose.c)
set_target_properties(pp_no_dlclose PROPERTIES LIBRARY_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR})
target_compile_options(pp_no_dlclose PRIVATE -fno-sanitize=all)
target_link_options(pp_no_dlclose PRIVATE -fno-sanitize=all)
