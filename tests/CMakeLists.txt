# C unit tests: one executable per module, each run by ctest.
# cs_add_test(NAME [SOURCE FILE] [LIBS LIB...]): the executable NAME from FILE (default NAME.c), run by
# ctest as NAME. LIBS replaces the default core (coneslam_core m): a test against a core built otherwise
# (small capacities, CS_ASSERTS) must not link coneslam_core as well.
function(cs_add_test name)
  cmake_parse_arguments(PARSE_ARGV 1 arg "" "SOURCE" "LIBS")
  if(NOT arg_SOURCE)
    set(arg_SOURCE ${name}.c)
  endif()
  if(NOT arg_LIBS)
    set(arg_LIBS coneslam_core m)
  endif()
  add_executable(${name} ${arg_SOURCE})
  target_include_directories(${name} PRIVATE ${PROJECT_SOURCE_DIR}/src ${CMAKE_CURRENT_SOURCE_DIR})
  target_compile_options(${name} PRIVATE ${CS_WARNINGS} ${CS_FP_FLAGS})
  target_link_libraries(${name} PRIVATE ${arg_LIBS})
  add_test(NAME ${name} COMMAND ${name})
endfunction()

# A probe the harness drives (harness/tests/...), a build target and not a ctest.
function(cs_add_probe name)
  add_executable(${name} ${name}.c)
  target_include_directories(${name} PRIVATE ${PROJECT_SOURCE_DIR}/src)
  target_compile_options(${name} PRIVATE ${CS_WARNINGS} ${CS_FP_FLAGS})
  target_link_libraries(${name} PRIVATE ${ARGN})
endfunction()

# Synthetic scenes shared by the tests and the benchmark, for a given core library.
function(cs_scene_library name core)
  add_library(${name} STATIC cs_scene.c)
  target_include_directories(${name} PUBLIC ${CMAKE_CURRENT_SOURCE_DIR} PRIVATE ${PROJECT_SOURCE_DIR}/src)
  target_compile_options(${name} PRIVATE ${CS_WARNINGS} ${CS_FP_FLAGS})
  target_link_libraries(${name} PUBLIC ${core} m)
endfunction()
cs_scene_library(cs_scene coneslam_core)

cs_add_test(test_math)
cs_add_test(test_motion)
cs_add_test(test_calib)
cs_add_test(test_sync)
cs_add_test(test_assoc)
cs_add_test(test_resample)
# The copy-on-write pool's invariants under resampling every frame (the resampling copies only the
# blocks below hi_block; docs/performance.md).
cs_add_test(test_perf_cow)
target_link_libraries(test_perf_cow PRIVATE cs_scene)
# The exact symmetry of the motion covariance, which the proposal's arithmetic relies on.
cs_add_test(test_perf_symmetry)
cs_add_test(test_slam)
cs_add_test(test_backend)
target_link_libraries(test_backend PRIVATE cs_scene)
target_link_libraries(test_slam PRIVATE cs_scene)
# EKF SLAM: Joseph-form numerics, frozen landmarks beyond the joint state (1000 cones), map adoption.
cs_add_test(test_ekf)
target_link_libraries(test_ekf PRIVATE cs_scene)
if(CS_SANITIZE)
  target_compile_definitions(test_ekf PRIVATE CS_TEST_SANITIZED)
endif()

# Known maps and re-localisation (cs_slam_load_map): the search, its verification, the known-map pose RMSE.
cs_add_test(test_reloc)
target_link_libraries(test_reloc PRIVATE cs_scene)
if(CS_SANITIZE)
  target_compile_definitions(test_reloc PRIVATE CS_TEST_SANITIZED)
endif()

# Zero heap calls from init to the end of a long run (the sanitizers own the allocator: skip there).
if(NOT CS_SANITIZE)
  cs_add_test(test_noheap)
  target_link_libraries(test_noheap PRIVATE cs_scene)
endif()

# Every overflow path, against a core with tiny capacities.
cs_core_library(coneslam_core_small CS_MAX_LANDMARKS=32 CS_EKF_MAX_LANDMARKS=16 CS_MAX_CONES_PER_FRAME=4
  CS_MAX_PARTICLES=8 CS_ODOM_RING_LEN=8)
cs_scene_library(cs_scene_small coneslam_core_small)
cs_add_test(test_capacity LIBS cs_scene_small)

# The node's config file reader (firmware/config/); checks the shipped config/coneslam.ini against the defaults.
if(TARGET coneslam_fwconfig)
  cs_add_test(test_config_file)
  target_link_libraries(test_config_file PRIVATE coneslam_fwconfig)
  target_compile_definitions(test_config_file PRIVATE
    CS_CONFIG_INI_PATH="${PROJECT_SOURCE_DIR}/config/coneslam.ini")
endif()

# The EKF shim driven from numpy (harness/tests/test_ekf_reference.py runs it).
cs_add_probe(ekf_probe coneslam_core)

# The back-end smoother driven from scipy (harness/tests/test_backend_reference.py runs it).
cs_add_probe(backend_probe coneslam_core)

# ---- dds (firmware/dds/cs_dds.c) ------------------------------------------------------------------------
if(TARGET coneslam_dds)
  # The cone-sample decoder and validation, against samples serialised by Cyclone itself (in-process
  # loopback) and by hand (XCDR2, big-endian, truncations).
  cs_add_test(test_dds)
  target_link_libraries(test_dds PRIVATE coneslam_dds)
  # The wire format against rosbags' CDR (rosbags-serialised samples into the decoder; the adapter's
  # publications are plain CDR); also the probe harness/tests/test_bags.py drives (decode / publish).
  cs_add_test(test_cdr_wire)
  target_link_libraries(test_cdr_wire PRIVATE coneslam_dds)
  # The interop probe driven by harness/tests/test_dds.py (a build target, not a ctest).
  cs_add_probe(dds_probe coneslam_dds)
  if(CS_SANITIZE)
    # The sanitizers own the allocator: no malloc interposition (the probe then reports no counts).
    target_compile_definitions(dds_probe PRIVATE CS_PROBE_NO_ALLOC_COUNT)
  endif()
endif()

# The map file and checkpoints (firmware/persist/cs_mapfile.c, cs_checkpoint.c): round trips, truncations, bit
# flips, versions, oversize, track CSVs, the atomic write, the writer thread; prints 1000-cone figures.
if(TARGET coneslam_fw)
  cs_add_test(test_mapfile)
  target_link_libraries(test_mapfile PRIVATE coneslam_fw)
  target_compile_options(test_mapfile PRIVATE -Wno-unused-function) # one source, two case lists
  target_compile_definitions(test_mapfile PRIVATE CS_TRACKS_DIR="${PROJECT_SOURCE_DIR}/tracks")
  # The checkpoint writer thread's case, on its own: threads spin without progress under qemu-user
  # (docs/platform.md), so scripts/cross-build.sh leaves this one out of the aarch64 run, as test_dds.
  cs_add_test(test_checkpoint SOURCE test_mapfile.c LIBS coneslam_core m coneslam_fw)
  target_compile_options(test_checkpoint PRIVATE -Wno-unused-function)
  target_compile_definitions(test_checkpoint PRIVATE CS_TRACKS_DIR="${PROJECT_SOURCE_DIR}/tracks" CS_TEST_THREAD_ONLY=1)
endif()

# The public API's error contract (every "Returns:" code provoked), against a core with CS_ASSERT
# compiled in (src/cs_assert.h): the checked build the assert policy names.
cs_core_library(coneslam_core_checked CS_ASSERTS=1)
cs_add_test(test_contract LIBS coneslam_core_checked m)

# The clip counters (pool exhaustion, candidate and visible-set truncation) against the checked core.
cs_scene_library(cs_scene_checked coneslam_core_checked)
cs_add_test(test_clip_counters LIBS cs_scene_checked)

# Status.lap as cs_dds_status_fill sets it (firmware/dds/cs_dds.c): 0 before the lap closure, 1 after.
if(TARGET coneslam_dds)
  cs_add_test(test_status_lap)
  target_link_libraries(test_status_lap PRIVATE coneslam_dds cs_scene)
endif()
