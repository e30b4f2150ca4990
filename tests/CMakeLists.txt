find_package(Catch2 2 REQUIRED)
include(Catch)

# One Catch2 binary; one source file per module (tests/test_*.cpp), plus shared
# helpers (the closed-loop experiment generator) in tests/support/.
file(GLOB LOOPID_TEST_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/test_*.cpp)
file(GLOB LOOPID_TEST_SUPPORT CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/support/*.cpp)
add_executable(loopid_tests main.cpp ${LOOPID_TEST_SOURCES} ${LOOPID_TEST_SUPPORT})
target_include_directories(loopid_tests PRIVATE ${CMAKE_CURRENT_SOURCE_DIR} ${CMAKE_SOURCE_DIR})
target_link_libraries(loopid_tests PRIVATE loopid_api Catch2::Catch2)
target_compile_options(loopid_tests PRIVATE ${LOOPID_WARNINGS})
target_compile_definitions(loopid_tests PRIVATE
  LOOPID_SOURCE_DIR="${CMAKE_SOURCE_DIR}"
  LOOPID_DATA_DIR="${CMAKE_SOURCE_DIR}/data"
  LOOPID_BINARY_DIR="${CMAKE_BINARY_DIR}")
catch_discover_tests(loopid_tests)

# Tests of the loopid CLI and the service run real processes (see tests/cli, tests/service).
if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/cli/CMakeLists.txt)
  add_subdirectory(cli)
endif()
if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/service/CMakeLists.txt)
  add_subdirectory(service)
endif()

# docs/options.md lists every options field with the default its header sets.
find_package(Python3 COMPONENTS Interpreter REQUIRED)
add_test(NAME docs.options COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/repo/check_options_doc.py)
set_tests_properties(docs.options PROPERTIES LABELS docs)
# The layering of docs/architecture.md and a repository that stands alone.
add_test(NAME docs.layers COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/repo/check_layers.py)
set_tests_properties(docs.layers PROPERTIES LABELS docs)
# api/openapi.yaml: no error or warning of the pinned Redocly CLI's recommended
# rules (installed into tests/.node by scripts/install-test-deps.sh).
add_test(NAME api.openapi_lint COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/repo/check_openapi_lint.py)
set_tests_properties(api.openapi_lint PROPERTIES LABELS docs TIMEOUT 60)

# The fuzz regressions (fuzz/regressions/, and the seeds of fuzz/corpus/)
# replayed through the libFuzzer targets: scripts/fuzz.sh builds them with
# clang-15 in a folder of their own inside this build folder when needed.
# The targets link this build's core library to save its compile, except in
# a sanitizer build: GCC's AddressSanitizer instrumentation and clang's
# runtime do not mix (the array-new cookie of GCC's code is poisoned memory
# to clang's ASan: false heap-buffer-overflow and bad-free reports), so there
# fuzz.sh compiles core with clang too.
if(LOOPID_SANITIZE OR LOOPID_TSAN)
  set(LOOPID_FUZZ_ENV "FUZZ_BUILD_DIR=${CMAKE_BINARY_DIR}/fuzz-build")
else()
  set(LOOPID_FUZZ_ENV "FUZZ_BUILD_DIR=${CMAKE_BINARY_DIR}/fuzz-build;FUZZ_CORE_LIBRARY=$<TARGET_FILE:loopid_core>")
endif()
add_test(NAME fuzz.regressions COMMAND bash ${CMAKE_SOURCE_DIR}/scripts/fuzz.sh --replay-only)
set_tests_properties(fuzz.regressions PROPERTIES
  ENVIRONMENT "${LOOPID_FUZZ_ENV}"
  TIMEOUT 1800
  LABELS fuzz)

# Catch2's main instantiates std::regex; GCC 12 with -fsanitize reports a false
# -Wmaybe-uninitialized inside libstdc++'s regex automaton (GCC bug 105562),
# which -Werror would turn into a build failure of the sanitizer build.
if(LOOPID_SANITIZE AND CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
  set_source_files_properties(main.cpp PROPERTIES COMPILE_OPTIONS -Wno-maybe-uninitialized)
endif()
