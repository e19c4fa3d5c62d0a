# Fuzz targets for every decoder of outside data: CAN log lines, cones.jsonl lines, the config file and
# raw CAN frames into the core, map files / checkpoints (and track CSVs as start maps). Each builds two ways:
#  - always: with standalone_main.c, run by ctest over the seed corpus in fuzz/corpus/<name>/ (and so
#    under ASan+UBSan in the sanitizer build);
#  - with -DCS_FUZZ=ON and clang: as libFuzzer binaries (scripts/fuzz.sh runs them for a while).
set(CS_FUZZ_TARGETS can_line cones_line config can_frame dds_cones mapfile)
foreach(t ${CS_FUZZ_TARGETS})
  if(CS_FUZZ)
    add_executable(fuzz_${t} fuzz_${t}.c)
    target_compile_options(fuzz_${t} PRIVATE -fsanitize=fuzzer,address,undefined -g)
    target_link_options(fuzz_${t} PRIVATE -fsanitize=fuzzer,address,undefined)
  else()
    add_executable(fuzz_${t} fuzz_${t}.c standalone_main.c)
    if(CS_BUILD_TESTS)
      add_test(NAME fuzz_corpus_${t} COMMAND fuzz_${t} ${CMAKE_CURRENT_SOURCE_DIR}/corpus/${t})
    endif()
  endif()
  target_compile_options(fuzz_${t} PRIVATE ${CS_WARNINGS} ${CS_FP_FLAGS})
  target_link_libraries(fuzz_${t} PRIVATE coneslam_fw coneslam_fwconfig coneslam_dds)
endforeach()
