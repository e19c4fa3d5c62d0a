# Benchmarks: programs that print figures; budgets are checked elsewhere with margins.
add_executable(bench_core bench_core.c)
target_include_directories(bench_core PRIVATE ${PROJECT_SOURCE_DIR}/src ${PROJECT_SOURCE_DIR}/tests)
target_compile_options(bench_core PRIVATE ${CS_WARNINGS} ${CS_FP_FLAGS})
target_link_libraries(bench_core PRIVATE cs_scene)
