# C unit tests: one executable per module, each run by ctest.
function(cs_add_test name)
  add_executable(${name} ${name}.c ${ARGN})
  target_include_directories(${name} PRIVATE ${PROJECT_SOURCE_DIR}/src ${CMAKE_CURRENT_SOURCE_DIR})
  target_compile_options(${name} PRIVATE ${CS_WARNINGS} ${CS_FP_FLAGS})
  target_link_libraries(${name} PRIVATE coneslam_core m)
  add_test(NAME ${name} COMMAND ${name})
endfunction()

cs_add_test(test_math)
