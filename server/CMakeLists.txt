# loopid-server: HTTP routes, job queue and worker pool, job store, auth,
# limits, metrics, report page.

find_package(PkgConfig REQUIRED)
# Debian's split cpp-httplib: declarations in the header, code in
# libcpp-httplib.so. Its pkg-config Cflags carry the feature definitions
# (OpenSSL, zlib, brotli) the library was built with; they change its ABI.
pkg_check_modules(HTTPLIB REQUIRED IMPORTED_TARGET cpp-httplib)
find_package(spdlog REQUIRED)
find_package(SQLite3 REQUIRED)
# SHA-256 (libcrypto uses the CPU's SHA instructions).
find_package(OpenSSL REQUIRED COMPONENTS Crypto)
# The PostgreSQL store (Debian's libpq-dev).
pkg_check_modules(LIBPQ REQUIRED IMPORTED_TARGET libpq)

# api/openapi.yaml is compiled into the binary (GET /v1/openapi.yaml).
set(LOOPID_OPENAPI_SOURCE ${CMAKE_SOURCE_DIR}/api/openapi.yaml)
set(LOOPID_OPENAPI_CPP ${CMAKE_CURRENT_BINARY_DIR}/openapi_document.cpp)
add_custom_command(
  OUTPUT ${LOOPID_OPENAPI_CPP}
  COMMAND ${CMAKE_COMMAND} -DINPUT=${LOOPID_OPENAPI_SOURCE} -DOUTPUT=${LOOPID_OPENAPI_CPP}
          -P ${CMAKE_CURRENT_SOURCE_DIR}/embed.cmake
  DEPENDS ${LOOPID_OPENAPI_SOURCE} ${CMAKE_CURRENT_SOURCE_DIR}/embed.cmake
  COMMENT "Embedding api/openapi.yaml"
  VERBATIM)

add_library(loopid_server STATIC
  auth.cpp
  config.cpp
  connections.cpp
  http.cpp
  jobs.cpp
  log.cpp
  metrics.cpp
  problem.cpp
  sha256.cpp
  upload.cpp
  pg_store.cpp
  sqlite_store.cpp
  util.cpp
  ${LOOPID_OPENAPI_CPP})
target_include_directories(loopid_server PUBLIC ${CMAKE_SOURCE_DIR})
target_link_libraries(loopid_server PUBLIC loopid_api PkgConfig::HTTPLIB spdlog::spdlog SQLite::SQLite3 PkgConfig::LIBPQ OpenSSL::Crypto Threads::Threads)
target_compile_options(loopid_server PRIVATE ${LOOPID_WARNINGS})

add_executable(loopid-server main.cpp)
target_link_libraries(loopid-server PRIVATE loopid_server)
target_compile_options(loopid-server PRIVATE ${LOOPID_WARNINGS})
set_target_properties(loopid-server PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR})
