# Benchmarks: programs that print figures; budgets are checked elsewhere with margins.
add_executable(bench_core bench_core.c)
target_include_directories(bench_core PRIVATE ${PROJECT_SOURCE_DIR}/src ${PROJECT_SOURCE_DIR}/tests)
target_compile_options(bench_core PRIVATE ${CS_WARNINGS} ${CS_FP_FLAGS})
target_link_libraries(bench_core PRIVATE cs_scene)

# The same program on a core whose capacities cover every sweep (--sweep landmarks: 4000 landmarks,
# particles: 1000 particles, ekf: 600 EKF landmarks). Only the capacities differ from the node's
# core, so its figures are the same code on bigger arrays; its .bss is larger (static state).
cs_core_library(coneslam_core_sweep CS_MAX_LANDMARKS=4608 CS_MAX_PARTICLES=1024 CS_EKF_MAX_LANDMARKS=640)
# (cs_scene_library names cs_scene.c relative to tests/, so the scene is built here by its path.)
add_library(cs_scene_sweep STATIC ${PROJECT_SOURCE_DIR}/tests/cs_scene.c)
target_include_directories(cs_scene_sweep PUBLIC ${PROJECT_SOURCE_DIR}/tests PRIVATE ${PROJECT_SOURCE_DIR}/src)
target_compile_options(cs_scene_sweep PRIVATE ${CS_WARNINGS} ${CS_FP_FLAGS})
target_link_libraries(cs_scene_sweep PUBLIC coneslam_core_sweep m)
add_executable(bench_core_sweep bench_core.c)
target_include_directories(bench_core_sweep PRIVATE ${PROJECT_SOURCE_DIR}/src ${PROJECT_SOURCE_DIR}/tests)
target_compile_options(bench_core_sweep PRIVATE ${CS_WARNINGS} ${CS_FP_FLAGS})
target_link_libraries(bench_core_sweep PRIVATE cs_scene_sweep)

# The state's size by capacity (what mlockall makes resident in live mode).
add_executable(bench_memory bench_memory.c)
target_include_directories(bench_memory PRIVATE ${PROJECT_SOURCE_DIR}/include)
target_compile_options(bench_memory PRIVATE ${CS_WARNINGS})
