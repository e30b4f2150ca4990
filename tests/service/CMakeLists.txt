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
