# node
find_package(PkgConfig REQUIRED)
pkg_check_modules(INIH REQUIRED IMPORTED_TARGET inih)

# ---- config file reader: INI (inih) -> cs_node_config_t, at start-up only ---------------------------
add_library(coneslam_fwconfig STATIC cs_config_file.c)
target_include_directories(coneslam_fwconfig PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_compile_options(coneslam_fwconfig PRIVATE ${CS_WARNINGS} ${CS_FP_FLAGS})
target_link_libraries(coneslam_fwconfig PUBLIC coneslam_core PRIVATE PkgConfig::INIH)
