# The node, one sub-folder per part (docs/architecture.md, "The parts"):
#   config/     coneslam_fwconfig    the config file reader (INI via inih), at start-up only
#   can/        coneslam_cancodec    the DBCs and the codec generated from them (can/gen/)
#               coneslam_fw          + cs_can_odom: CAN frame -> odometry sample
#   loop/       coneslam_fw          the one loop body (live and replay), latency histograms, health word
#   replay/     coneslam_fw          the replay adapter (can.log, cones.jsonl, meta.json) and its JSON reader
#   output/     coneslam_fw          the file outputs (map.csv, poses.csv, ..., stats.json)
#   persist/    coneslam_fw          the map file / checkpoint format and the checkpoint writer thread
#   socketcan/  coneslam_socketcan   the live CAN adapter
#   dds/        coneslam_dds(_types) the Cyclone DDS adapter and the types generated from dds/idl/
#   node/       coneslam-node        main, the node's static state and the live loop
# Each target exports the folders of the headers it offers, so sources include "cs_<part>.h" by name.
find_package(PkgConfig REQUIRED)
pkg_check_modules(INIH REQUIRED IMPORTED_TARGET inih)

# ---- config/: INI (inih) -> cs_node_config_t, at start-up only ------------------------------------
# Its header uses the health word's config type (loop/cs_health.h), hence loop/ too.
add_library(coneslam_fwconfig STATIC config/cs_config_file.c)
target_include_directories(coneslam_fwconfig PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/config ${CMAKE_CURRENT_SOURCE_DIR}/loop)
target_compile_options(coneslam_fwconfig PRIVATE ${CS_WARNINGS} ${CS_FP_FLAGS})
target_link_libraries(coneslam_fwconfig PUBLIC coneslam_core PRIVATE PkgConfig::INIH)

# ---- can/gen/: the CAN codec generated from the DBC -----------------------------------------------
# scripts/gen_can_codec.py; committed, regenerated and diffed by a test. Generated code keeps its own
# warnings policy: it is not ours to edit.
add_library(coneslam_cancodec STATIC can/gen/adsdv_2021_vcu_ai_interface_v2.c)
target_include_directories(coneslam_cancodec PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/can/gen)
target_compile_options(coneslam_cancodec PRIVATE -Wall -Wextra -Werror ${CS_FP_FLAGS})
target_link_libraries(coneslam_cancodec PUBLIC m)

# ---- the node's library: CAN decoding, the loop, replay, outputs, persistence ----------------------
# persist/: cs_mapfile, the map file / checkpoint format (docs/persistence.md); cs_checkpoint, its writer thread.
find_package(Threads REQUIRED)
add_library(coneslam_fw STATIC
  can/cs_can_odom.c
  loop/cs_node_loop.c loop/cs_latency.c loop/cs_health.c
  replay/cs_replay.c replay/cs_json.c
  output/cs_outputs.c
  persist/cs_mapfile.c persist/cs_checkpoint.c)
target_include_directories(coneslam_fw PUBLIC
  ${CMAKE_CURRENT_SOURCE_DIR}/can ${CMAKE_CURRENT_SOURCE_DIR}/loop ${CMAKE_CURRENT_SOURCE_DIR}/replay
  ${CMAKE_CURRENT_SOURCE_DIR}/output ${CMAKE_CURRENT_SOURCE_DIR}/persist)
target_compile_options(coneslam_fw PRIVATE ${CS_WARNINGS} ${CS_FP_FLAGS})
target_link_libraries(coneslam_fw PUBLIC coneslam_core coneslam_cancodec m Threads::Threads)

# ---- socketcan/: the live CAN adapter (raw socket, kernel filters, stamps, drop counter, health) -----
# Linux API; it builds on any Linux host, and a kernel without AF_CAN only makes the open fail (clearly).
add_library(coneslam_socketcan STATIC socketcan/cs_socketcan.c)
target_include_directories(coneslam_socketcan PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/socketcan)
target_compile_options(coneslam_socketcan PRIVATE ${CS_WARNINGS} ${CS_FP_FLAGS})
target_link_libraries(coneslam_socketcan PUBLIC coneslam_core)

# The probe the live pytest drives (harness/tests/test_socketcan.py): a build target, not a ctest.
add_executable(socketcan_probe ${PROJECT_SOURCE_DIR}/tests/socketcan_probe.c)
target_compile_options(socketcan_probe PRIVATE ${CS_WARNINGS} ${CS_FP_FLAGS})
target_link_libraries(socketcan_probe PRIVATE coneslam_socketcan coneslam_fw)
set_target_properties(socketcan_probe PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/tests)

# The map-changes probe harness/tests/test_map_updates.py drives (a build target, not a ctest): the live
# node's drain of cs_slam_changes through a replayed lap closure.
add_executable(changes_probe ${PROJECT_SOURCE_DIR}/tests/changes_probe.c)
target_compile_options(changes_probe PRIVATE ${CS_WARNINGS} ${CS_FP_FLAGS})
target_link_libraries(changes_probe PRIVATE coneslam_fw)
set_target_properties(changes_probe PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/tests)

# ---- dds/: Cyclone DDS adapter (cs_dds.{h,c}) and the C types generated from dds/idl/ --------------
# The types are generated at build time by the host's idlc (also when cross-compiling: the generated C
# uses offsetof, so it is the same for every target) with -t: no type information in the descriptors,
# so endpoints match by name only, as with ROS 2 (cs_dds.h explains why). -x final: ROS 2's types are
# final (plain CDR).
find_package(CycloneDDS REQUIRED)
find_program(CS_IDLC idlc NO_CMAKE_FIND_ROOT_PATH)
if(NOT CS_IDLC)
  message(FATAL_ERROR "idlc not found: install cyclonedds-tools")
endif()
set(CS_IDL_DIR ${CMAKE_CURRENT_SOURCE_DIR}/dds/idl)
set(CS_IDL_FILES builtin_interfaces std_msgs geometry_msgs nav_msgs eufs_msgs coneslam_msgs)
set(CS_IDL_GEN_DIR ${CMAKE_CURRENT_BINARY_DIR}/dds_gen)
set(CS_IDL_ALL)
foreach(f ${CS_IDL_FILES})
  list(APPEND CS_IDL_ALL ${CS_IDL_DIR}/${f}.idl)
endforeach()
set(CS_IDL_SOURCES)
foreach(f ${CS_IDL_FILES})
  add_custom_command(
    OUTPUT ${CS_IDL_GEN_DIR}/${f}.c ${CS_IDL_GEN_DIR}/${f}.h
    COMMAND ${CMAKE_COMMAND} -E make_directory ${CS_IDL_GEN_DIR}
    COMMAND ${CS_IDLC} -t -x final -I ${CS_IDL_DIR} -o ${CS_IDL_GEN_DIR} ${CS_IDL_DIR}/${f}.idl
    DEPENDS ${CS_IDL_ALL}
    COMMENT "idlc -t ${f}.idl"
    VERBATIM)
  list(APPEND CS_IDL_SOURCES ${CS_IDL_GEN_DIR}/${f}.c)
endforeach()
# Generated code keeps its own warnings policy: it is not ours to edit.
add_library(coneslam_dds_types STATIC ${CS_IDL_SOURCES})
target_include_directories(coneslam_dds_types PUBLIC ${CS_IDL_GEN_DIR})
target_link_libraries(coneslam_dds_types PUBLIC CycloneDDS::ddsc)
set_target_properties(coneslam_dds_types PROPERTIES POSITION_INDEPENDENT_CODE ON)

add_library(coneslam_dds STATIC dds/cs_dds.c)
target_include_directories(coneslam_dds PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/dds)
target_compile_options(coneslam_dds PRIVATE ${CS_WARNINGS} ${CS_FP_FLAGS})
target_link_libraries(coneslam_dds PUBLIC coneslam_dds_types coneslam_core CycloneDDS::ddsc m)

# ---- node/: the node executable, replay and live (SocketCAN + DDS) through one loop body -----------
# It stays at build/firmware/coneslam-node, where scripts, the harness and the docs look for it.
add_executable(coneslam-node node/coneslam_node.c node/cs_live.c)
target_include_directories(coneslam-node PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/node)
target_compile_options(coneslam-node PRIVATE ${CS_WARNINGS} ${CS_FP_FLAGS})
target_link_libraries(coneslam-node PRIVATE coneslam_fw coneslam_fwconfig coneslam_socketcan coneslam_dds)
