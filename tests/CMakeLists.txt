# C unit tests: one executable per module, each run by ctest.
function(cs_add_test name)
  add_executable(${name} ${name}.c ${ARGN})
  target_include_directories(${name} PRIVATE ${PROJECT_SOURCE_DIR}/src ${CMAKE_CURRENT_SOURCE_DIR})
  target_compile_options(${name} PRIVATE ${CS_WARNINGS} ${CS_FP_FLAGS})
  target_link_libraries(${name} PRIVATE coneslam_core m)
  add_test(NAME ${name} COMMAND ${name})
endfunction()

# Synthetic scenes shared by the tests and the benchmark.
add_library(cs_scene STATIC cs_scene.c)
target_include_directories(cs_scene PUBLIC ${CMAKE_CURRENT_SOURCE_DIR} PRIVATE ${PROJECT_SOURCE_DIR}/src)
target_compile_options(cs_scene PRIVATE ${CS_WARNINGS} ${CS_FP_FLAGS})
target_link_libraries(cs_scene PUBLIC coneslam_core m)

if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/test_math.c)
  cs_add_test(test_math)
endif()
cs_add_test(test_motion)
cs_add_test(test_sync)
cs_add_test(test_assoc)
cs_add_test(test_resample)
cs_add_test(test_slam)
target_link_libraries(test_slam PRIVATE cs_scene)

# The node's config file reader (firmware/); checks the shipped config/coneslam.ini against the defaults.
if(TARGET coneslam_fwconfig)
  cs_add_test(test_config_file)
  target_link_libraries(test_config_file PRIVATE coneslam_fwconfig)
  target_compile_definitions(test_config_file PRIVATE
    CS_CONFIG_INI_PATH="${PROJECT_SOURCE_DIR}/config/coneslam.ini")
endif()
