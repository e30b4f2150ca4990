# Service tests: real loopid-server processes on random loopback ports with
# temporary SQLite stores, driven by Python (standard library + the
# project's client). Plus known-answer checks of the server's SHA-256.

if(NOT TARGET loopid-server)
  return()
endif()

add_executable(loopid_server_unit sha256_test.cpp)
target_link_libraries(loopid_server_unit PRIVATE loopid_server)
target_compile_options(loopid_server_unit PRIVATE ${LOOPID_WARNINGS})
add_test(NAME server.sha256_and_encodings COMMAND loopid_server_unit)
set_tests_properties(server.sha256_and_encodings PROPERTIES LABELS service)

add_executable(loopid_store_test store_test.cpp)
target_link_libraries(loopid_store_test PRIVATE loopid_server)
target_compile_options(loopid_store_test PRIVATE ${LOOPID_WARNINGS})
add_test(NAME server.sqlite_store COMMAND loopid_store_test)
set_tests_properties(server.sqlite_store PROPERTIES LABELS service)

find_package(Python3 COMPONENTS Interpreter REQUIRED)
foreach(name api bad_input auth lifecycle load client container diagnosis hostile report_browser)
  add_test(NAME service.${name}
           COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/test_${name}.py)
  set_tests_properties(service.${name} PROPERTIES
    ENVIRONMENT "LOOPID_SERVER=$<TARGET_FILE:loopid-server>;PYTHONDONTWRITEBYTECODE=1"
    TIMEOUT 300
    LABELS service)
endforeach()
# Each service test starts its own servers on port 0: they may run in parallel,
# but the long-job ones use a core each.
set_tests_properties(service.lifecycle service.load PROPERTIES RUN_SERIAL TRUE)
# `method: recursive` and `method: frequency` over HTTP.
add_test(NAME service.methods COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/test_methods.py)
set_tests_properties(service.methods PROPERTIES
  ENVIRONMENT "LOOPID_SERVER=$<TARGET_FILE:loopid-server>;PYTHONDONTWRITEBYTECODE=1"
  TIMEOUT 300
  LABELS service)

# A throwaway PostgreSQL 15 cluster (scripts/pg-cluster.sh) for the tests of
# the PostgreSQL store: the fixture `pg` starts it before the tests that
# require it and stops it after them; those tests find its URL in
# $LOOPID_TEST_PG_DIR/url.
set(LOOPID_TEST_PG_DIR ${CMAKE_BINARY_DIR}/pg-test)
add_test(NAME pg.start
         COMMAND bash ${CMAKE_SOURCE_DIR}/scripts/pg-cluster.sh start --fresh ${LOOPID_TEST_PG_DIR})
set_tests_properties(pg.start PROPERTIES FIXTURES_SETUP pg TIMEOUT 120 LABELS service)
add_test(NAME pg.stop COMMAND bash ${CMAKE_SOURCE_DIR}/scripts/pg-cluster.sh stop ${LOOPID_TEST_PG_DIR})
set_tests_properties(pg.stop PROPERTIES FIXTURES_CLEANUP pg TIMEOUT 120 LABELS service)
add_test(NAME pg.cluster COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/test_pg_cluster.py)
set_tests_properties(pg.cluster PROPERTIES
  FIXTURES_REQUIRED pg
  ENVIRONMENT "LOOPID_TEST_PG_DIR=${LOOPID_TEST_PG_DIR};PYTHONDONTWRITEBYTECODE=1"
  TIMEOUT 60
  LABELS service)

# The PostgreSQL store's own semantics (tests/service/pg_store_test.cpp).
add_executable(loopid_pg_store_test pg_store_test.cpp)
target_link_libraries(loopid_pg_store_test PRIVATE loopid_server)
target_compile_options(loopid_pg_store_test PRIVATE ${LOOPID_WARNINGS})
add_test(NAME server.pg_store COMMAND loopid_pg_store_test)
set_tests_properties(server.pg_store PROPERTIES
  FIXTURES_REQUIRED pg ENVIRONMENT "LOOPID_TEST_PG_DIR=${LOOPID_TEST_PG_DIR}" TIMEOUT 120 LABELS service)
# The service suite again on PostgreSQL (service_common.py: each test's store
# a database of the fixture's cluster); the tests of the SQLite file itself
# skip there, saying why.
foreach(name api bad_input auth lifecycle client diagnosis hostile methods)
  add_test(NAME service_pg.${name}
           COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/test_${name}.py)
  set_tests_properties(service_pg.${name} PROPERTIES
    FIXTURES_REQUIRED pg
    ENVIRONMENT "LOOPID_SERVER=$<TARGET_FILE:loopid-server>;PYTHONDONTWRITEBYTECODE=1;LOOPID_TEST_STORE=postgresql;LOOPID_TEST_PG_DIR=${LOOPID_TEST_PG_DIR}"
    TIMEOUT 300
    LABELS service)
endforeach()
set_tests_properties(service_pg.lifecycle PROPERTIES RUN_SERIAL TRUE)
# Replicas on one PostgreSQL database, with its own cluster (it restarts
# PostgreSQL): migration race, cross-replica wake-up, kill -9, SIGSTOP,
# database restart under load (tests/service/test_replicas.py).
add_test(NAME service_pg.replicas COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/test_replicas.py)
set_tests_properties(service_pg.replicas PROPERTIES
  ENVIRONMENT "LOOPID_SERVER=$<TARGET_FILE:loopid-server>;PYTHONDONTWRITEBYTECODE=1"
  TIMEOUT 600
  RUN_SERIAL TRUE
  LABELS service)
