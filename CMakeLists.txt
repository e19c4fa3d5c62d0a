cmake_minimum_required(VERSION 3.20)
project(coneslam VERSION 0.1.0 LANGUAGES C CXX)

option(CS_SANITIZE "Build with AddressSanitizer + UndefinedBehaviorSanitizer" OFF)
option(CS_BUILD_TESTS "Build the C unit tests" ON)
option(CS_BUILD_BENCH "Build the benchmarks" ON)
option(CS_BUILD_FIRMWARE "Build the node (coneslam-node)" ON)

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
  add_compile_options(-fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=all)
  add_link_options(-fsanitize=address,undefined)
endif()

find_package(Eigen3 3.3 REQUIRED NO_MODULE)

# ---- core: pure C11 + the Eigen shim -------------------------------------------------------------
add_library(coneslam_core STATIC
  src/cs_math.c
  src/cs_rng.c
  src/cs_params.c
  src/cs_motion.c
  src/cs_sync.c
  src/cs_grid.c
  src/cs_assoc.c
  src/cs_fastslam.c
  src/cs_ekf.c
  src/cs_ekf_shim.cpp
  src/cs_slam.c)
target_include_directories(coneslam_core PUBLIC include PRIVATE src)
target_compile_options(coneslam_core PRIVATE ${CS_WARNINGS} ${CS_FP_FLAGS}
  $<$<COMPILE_LANGUAGE:CXX>:-fno-exceptions -fno-rtti>)
target_compile_definitions(coneslam_core PRIVATE
  $<$<COMPILE_LANGUAGE:CXX>:EIGEN_NO_MALLOC EIGEN_DONT_VECTORIZE EIGEN_MAX_ALIGN_BYTES=0 EIGEN_NO_DEBUG>)
target_link_libraries(coneslam_core PRIVATE Eigen3::Eigen)
set_target_properties(coneslam_core PROPERTIES POSITION_INDEPENDENT_CODE ON)

if(CS_BUILD_FIRMWARE)
  add_subdirectory(firmware)
endif()
if(CS_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
if(CS_BUILD_BENCH)
  add_subdirectory(bench)
endif()
