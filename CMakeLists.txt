cmake_minimum_required(VERSION 3.18)
project(loopid VERSION 0.1.0 LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

option(LOOPID_WERROR "Treat warnings as errors" OFF)
option(LOOPID_SANITIZE "Build with AddressSanitizer and UndefinedBehaviorSanitizer" OFF)
option(LOOPID_TSAN "Build with ThreadSanitizer (the service tests: scripts/sanitize.sh tsan)" OFF)
option(LOOPID_BUILD_SERVER "Build loopid-server (needs cpp-httplib, spdlog, sqlite3)" ON)
option(LOOPID_BUILD_TESTS "Build the Catch2 test suite" ON)
option(LOOPID_BUILD_BENCH "Build the benchmark programs in bench/ (run by bench/run.sh)" OFF)
option(LOOPID_FUZZ "Build the libFuzzer targets in fuzz/ (clang only; scripts/fuzz.sh, docs/hardening.md)" OFF)

set(LOOPID_WARNINGS -Wall -Wextra -Wpedantic)
if(LOOPID_WERROR)
  list(APPEND LOOPID_WARNINGS -Werror)
endif()
if(LOOPID_SANITIZE)
  add_compile_options(-fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=undefined)
  add_link_options(-fsanitize=address,undefined)
endif()
if(LOOPID_TSAN)
  if(LOOPID_SANITIZE)
    message(FATAL_ERROR "LOOPID_TSAN and LOOPID_SANITIZE cannot be combined")
  endif()
  add_compile_options(-fsanitize=thread -fno-omit-frame-pointer)
  add_link_options(-fsanitize=thread)
endif()
if(LOOPID_FUZZ)
  if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
    message(FATAL_ERROR "LOOPID_FUZZ=ON needs clang (libFuzzer is part of clang), but the compiler is "
                        "${CMAKE_CXX_COMPILER_ID} (${CMAKE_CXX_COMPILER}); configure with "
                        "-DCMAKE_CXX_COMPILER=clang++-15, or run scripts/fuzz.sh")
  endif()
  if(LOOPID_SANITIZE)
    message(FATAL_ERROR "LOOPID_FUZZ=ON already builds with AddressSanitizer and UBSan: leave LOOPID_SANITIZE off")
  endif()
  # Every library the targets link gets coverage instrumentation and the
  # sanitizers; -O1 keeps the build short and the stacks readable (it comes
  # after the build type's -O flag, so it wins).
  add_compile_options(-fsanitize=fuzzer-no-link,address,undefined -fno-sanitize-recover=undefined
                      -fno-omit-frame-pointer -O1 -g)
  add_link_options(-fsanitize=address,undefined)
endif()

find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(nlohmann_json 3.10 REQUIRED)
find_package(Threads REQUIRED)

# ---- core: the identification library (Eigen + standard library only) ----
# With LOOPID_FUZZ the fuzz targets reach core only through the option
# checks, the data and model types and c2d_zoh (no job runs): a core
# library built before (LOOPID_CORE_LIBRARY, e.g. build/libloopid_core.a of
# the Release build; GCC and clang share libstdc++) can be linked instead of
# compiling core again. It is then not instrumented (docs/hardening.md).
set(LOOPID_CORE_LIBRARY "" CACHE FILEPATH "LOOPID_FUZZ only: link this prebuilt libloopid_core.a instead of building core")
if(LOOPID_FUZZ AND LOOPID_CORE_LIBRARY)
  add_library(loopid_core STATIC IMPORTED)
  set_target_properties(loopid_core PROPERTIES IMPORTED_LOCATION ${LOOPID_CORE_LIBRARY}
                        INTERFACE_INCLUDE_DIRECTORIES ${CMAKE_CURRENT_SOURCE_DIR})
  target_link_libraries(loopid_core INTERFACE Eigen3::Eigen Threads::Threads)
else()
  file(GLOB_RECURSE LOOPID_CORE_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/core/*.cpp)
  add_library(loopid_core STATIC ${LOOPID_CORE_SOURCES})
  target_include_directories(loopid_core PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
  target_link_libraries(loopid_core PUBLIC Eigen3::Eigen Threads::Threads)
  target_compile_options(loopid_core PRIVATE ${LOOPID_WARNINGS})
  if(LOOPID_FUZZ)
    # Instrumented, at -O0 with line tables: it builds in well under half the time.
    target_compile_options(loopid_core PRIVATE -O0 -gline-tables-only)
  endif()
endif()

# ---- api: wire formats (CSV, JSON), job spec, result JSON ----
file(GLOB LOOPID_API_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/api/*.cpp)
add_library(loopid_api STATIC ${LOOPID_API_SOURCES})
target_link_libraries(loopid_api PUBLIC loopid_core nlohmann_json::nlohmann_json)
target_compile_options(loopid_api PRIVATE ${LOOPID_WARNINGS})

# ---- the loopid command-line program ----
if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/tools/loopid_main.cpp)
  add_executable(loopid ${CMAKE_CURRENT_SOURCE_DIR}/tools/loopid_main.cpp)
  target_link_libraries(loopid PRIVATE loopid_api)
  target_compile_options(loopid PRIVATE ${LOOPID_WARNINGS})
  set_target_properties(loopid PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR})
endif()

if(LOOPID_BUILD_SERVER AND EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/server/CMakeLists.txt)
  add_subdirectory(server)
endif()

if(LOOPID_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()

if(LOOPID_BUILD_BENCH)
  add_subdirectory(bench)
endif()

if(LOOPID_FUZZ)
  add_subdirectory(fuzz)
endif()
