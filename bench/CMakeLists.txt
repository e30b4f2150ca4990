# Benchmarks against peer tools (bench/README.md).
# Built only with -DLOOPID_BUILD_BENCH=ON; run by bench/run.sh, never by ctest.
add_executable(bench_gen_closed_loop gen_closed_loop.cpp)
target_link_libraries(bench_gen_closed_loop PRIVATE loopid_core)
target_compile_options(bench_gen_closed_loop PRIVATE ${LOOPID_WARNINGS})

add_executable(bench_core core_bench.cpp)
target_link_libraries(bench_core PRIVATE loopid_api)
target_compile_options(bench_core PRIVATE ${LOOPID_WARNINGS})

set_target_properties(bench_gen_closed_loop bench_core PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bench)
