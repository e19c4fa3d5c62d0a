# node
find_package(PkgConfig REQUIRED)
pkg_check_modules(INIH REQUIRED IMPORTED_TARGET inih)

# ---- config file reader: INI (inih) -> cs_node_config_t, at start-up only ---------------------------
add_library(coneslam_fwconfig STATIC cs_config_file.c)
target_include_directories(coneslam_fwconfig PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_compile_options(coneslam_fwconfig PRIVATE ${CS_WARNINGS} ${CS_FP_FLAGS})
target_link_libraries(coneslam_fwconfig PUBLIC coneslam_core PRIVATE PkgConfig::INIH)

# ---- the node -------------------------------------------------------------------------------------
# The CAN codec generated from the DBC (scripts/gen_can_codec.py; committed, regenerated and diffed by
# a test). Generated code keeps its own warnings policy: it is not ours to edit.
add_library(coneslam_cancodec STATIC can/gen/adsdv_2021_vcu_ai_interface_v2.c)
target_include_directories(coneslam_cancodec PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_compile_options(coneslam_cancodec PRIVATE -Wall -Wextra -Werror ${CS_FP_FLAGS})
target_link_libraries(coneslam_cancodec PUBLIC m)

add_library(coneslam_fw STATIC cs_json.c cs_can_odom.c cs_latency.c cs_node_loop.c cs_replay.c cs_outputs.c)
target_include_directories(coneslam_fw PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_compile_options(coneslam_fw PRIVATE ${CS_WARNINGS} ${CS_FP_FLAGS})
target_link_libraries(coneslam_fw PUBLIC coneslam_core coneslam_cancodec m)

add_executable(coneslam-node coneslam_node.c)
target_compile_options(coneslam-node PRIVATE ${CS_WARNINGS} ${CS_FP_FLAGS})
target_link_libraries(coneslam-node PRIVATE coneslam_fw coneslam_fwconfig)
