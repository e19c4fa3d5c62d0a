cmake_minimum_required(VERSION 3.20)
project(coneslam VERSION 0.1.0 LANGUAGES C CXX)

option(CS_SANITIZE "Build with AddressSanitizer + UndefinedBehaviorSanitizer" OFF)
option(CS_BUILD_TESTS "Build the C unit tests" ON)
option(CS_BUILD_BENCH "Build the benchmarks" ON)
option(CS_BUILD_FIRMWARE "Build the node (coneslam-node)" ON)
option(CS_FUZZ "Build the fuzz targets as libFuzzer binaries (needs clang)" OFF)

set(CMAKE_C_STANDARD 11)
set(CMAKE_C_STANDARD_REQUIRED ON)
set(CMAKE_C_EXTENSIONS OFF)
set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE RelWithDebInfo)
endif()

# Our own code: warnings are errors; no FMA contraction, so x86 and aarch64 give the same bits.
set(CS_WARNINGS -Wall -Wextra -Wpedantic -Wshadow -Wconversion -Wdouble-promotion -Werror)
set(CS_FP_FLAGS -ffp-contract=off -fno-fast-math)
if(CS_SANITIZE)
  # -O1: unoptimised Eigen is ~100x slower (the EKF's joint-state updates), and -O1 is what ASan's own
  # documentation recommends; asserts stay on (Debug, no NDEBUG).
  add_compile_options(-O1 -fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=all)
  add_link_options(-fsanitize=address,undefined)
endif()

find_package(Eigen3 3.3 REQUIRED NO_MODULE)

# ---- core: pure C11 + the Eigen shim -------------------------------------------------------------
set(CS_CORE_SOURCES
  ${PROJECT_SOURCE_DIR}/src/cs_math.c
  ${PROJECT_SOURCE_DIR}/src/cs_rng.c
  ${PROJECT_SOURCE_DIR}/src/cs_params.c
  ${PROJECT_SOURCE_DIR}/src/cs_calib.c
  ${PROJECT_SOURCE_DIR}/src/cs_motion.c
  ${PROJECT_SOURCE_DIR}/src/cs_sync.c
  ${PROJECT_SOURCE_DIR}/src/cs_grid.c
  ${PROJECT_SOURCE_DIR}/src/cs_assoc.c
  ${PROJECT_SOURCE_DIR}/src/cs_fastslam.c
  ${PROJECT_SOURCE_DIR}/src/cs_ekf.c
  ${PROJECT_SOURCE_DIR}/src/cs_ekf_shim.cpp
  ${PROJECT_SOURCE_DIR}/src/cs_slam.c
  ${PROJECT_SOURCE_DIR}/src/backend/cs_sky.c
  ${PROJECT_SOURCE_DIR}/src/backend/cs_be.c
  ${PROJECT_SOURCE_DIR}/src/backend/cs_be_record.c
  ${PROJECT_SOURCE_DIR}/src/backend/cs_be_closure.c
  ${PROJECT_SOURCE_DIR}/src/backend/cs_be_factors.c
  ${PROJECT_SOURCE_DIR}/src/backend/cs_be_solve.c
  ${PROJECT_SOURCE_DIR}/src/backend/cs_reloc.c)

# cs_core_library(NAME [DEFINE ...]): the core, optionally with capacities overridden (tests build a
# small-capacity variant to drive every overflow path).
function(cs_core_library name)
  add_library(${name} STATIC ${CS_CORE_SOURCES})
  target_include_directories(${name} PUBLIC ${PROJECT_SOURCE_DIR}/include PRIVATE ${PROJECT_SOURCE_DIR}/src)
  target_compile_definitions(${name} PUBLIC ${ARGN})
  target_compile_options(${name} PRIVATE ${CS_WARNINGS} ${CS_FP_FLAGS}
    $<$<COMPILE_LANGUAGE:CXX>:-fno-exceptions -fno-rtti>)
  target_compile_definitions(${name} PRIVATE
    $<$<COMPILE_LANGUAGE:CXX>:EIGEN_NO_MALLOC EIGEN_DONT_VECTORIZE EIGEN_MAX_ALIGN_BYTES=0>)
  target_link_libraries(${name} PRIVATE Eigen3::Eigen)
  set_target_properties(${name} PROPERTIES POSITION_INDEPENDENT_CODE ON)
endfunction()

cs_core_library(coneslam_core)

# enable_testing() before fuzz/ and tests/: both register ctest tests (fuzz/ its corpus replays).
if(CS_BUILD_TESTS)
  enable_testing()
endif()

# ---- the node (firmware/), its fuzz targets, and what the package installs -----------------------
# fuzz/ builds on the node's decoders, so it comes with the node. install + package: CPack .deb; the
# arm64 one is what goes on the Jetson.
include(GNUInstallDirs)
if(CS_BUILD_FIRMWARE)
  add_subdirectory(firmware)
  add_subdirectory(fuzz)
  install(TARGETS coneslam-node RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
  install(FILES config/coneslam.ini DESTINATION /etc/coneslam)
  install(FILES firmware/can/ADSDV_2021_VCU_AI_interface_v2.dbc firmware/can/PCAN-GPS_for_ADS-DV.dbc
                firmware/can/LICENSE firmware/can/README.md
          DESTINATION ${CMAKE_INSTALL_DATADIR}/coneslam/can)
  install(FILES deploy/coneslam.service deploy/coneslam-can.service DESTINATION /lib/systemd/system)
  install(PROGRAMS deploy/can-up DESTINATION /usr/lib/coneslam)
  install(FILES README.md DESTINATION ${CMAKE_INSTALL_DOCDIR})
endif()
# tests/ after firmware/: it adds the node's tests only where the node's targets exist.
if(CS_BUILD_TESTS)
  add_subdirectory(tests)
endif()
if(CS_BUILD_BENCH)
  add_subdirectory(bench)
endif()

set(CPACK_GENERATOR DEB)
set(CPACK_PACKAGE_NAME coneslam)
set(CPACK_PACKAGE_VERSION ${PROJECT_VERSION})
set(CPACK_PACKAGE_CONTACT "coneslam maintainers <coneslam@localhost>")
set(CPACK_PACKAGE_DESCRIPTION_SUMMARY "Cone SLAM node for Formula Student Driverless (FastSLAM 2.0, EKF SLAM)")
set(CPACK_DEBIAN_FILE_NAME DEB-DEFAULT)
set(CPACK_DEBIAN_PACKAGE_SECTION misc)
set(CPACK_DEBIAN_PACKAGE_DEPENDS "libddsc0debian (>= 0.10.2), libinih1, iproute2, libstdc++6")
set(CPACK_PACKAGING_INSTALL_PREFIX /usr)
# conffiles: dpkg keeps a local edit of /etc/coneslam/coneslam.ini across upgrades and reinstalls (and asks,
# or follows --force-conf*, when the packaged one changed too), and remove leaves it for purge to delete.
set(CPACK_DEBIAN_PACKAGE_CONTROL_EXTRA "${PROJECT_SOURCE_DIR}/deploy/postinst;${PROJECT_SOURCE_DIR}/deploy/prerm;${PROJECT_SOURCE_DIR}/deploy/postrm;${PROJECT_SOURCE_DIR}/deploy/conffiles")
set(CPACK_DEBIAN_PACKAGE_CONTROL_STRICT_PERMISSION ON)
if(CMAKE_CROSSCOMPILING AND CMAKE_SYSTEM_PROCESSOR STREQUAL "aarch64")
  set(CPACK_DEBIAN_PACKAGE_ARCHITECTURE arm64)
endif()
include(CPack)
