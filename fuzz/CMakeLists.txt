# libFuzzer targets (docs/hardening.md "Fuzzing"); built with LOOPID_FUZZ=ON
# by scripts/fuzz.sh, which also replays fuzz/regressions/ and runs them.
# The top-level CMakeLists.txt adds the sanitizer and coverage flags.

add_custom_target(loopid_fuzzers)

function(loopid_fuzz_target name)
  add_executable(${name} ${name}.cpp)
  target_link_libraries(${name} PRIVATE ${ARGN})
  target_link_options(${name} PRIVATE -fsanitize=fuzzer)
  target_compile_options(${name} PRIVATE ${LOOPID_WARNINGS})
  add_dependencies(loopid_fuzzers ${name})
endfunction()

loopid_fuzz_target(fuzz_csv loopid_api)
loopid_fuzz_target(fuzz_job_spec loopid_api)
loopid_fuzz_target(fuzz_model_json loopid_api)

if(TARGET loopid_server)
  # One in-process server for both HTTP targets.
  add_library(loopid_fuzz_http STATIC http_harness.cpp)
  target_link_libraries(loopid_fuzz_http PUBLIC loopid_server)
  target_compile_options(loopid_fuzz_http PRIVATE ${LOOPID_WARNINGS})
  loopid_fuzz_target(fuzz_http loopid_fuzz_http)
  loopid_fuzz_target(fuzz_multipart loopid_fuzz_http)
endif()
