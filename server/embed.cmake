# Writes OUTPUT, a C++ source defining loopid::server::openapi_document()
# with the bytes of INPUT, so the binary serves its API description without
# reading files at run time.
file(READ "${INPUT}" content HEX)
string(LENGTH "${content}" hex_length)
math(EXPR byte_count "${hex_length} / 2")
string(REGEX REPLACE "([0-9a-f][0-9a-f])" "'\\\\x\\1'," bytes "${content}")
string(REGEX REPLACE "(('\\\\x[0-9a-f][0-9a-f]',){16})" "\\1\n    " bytes "${bytes}")
file(WRITE "${OUTPUT}.tmp"
"// Generated from api/openapi.yaml by server/embed.cmake. Do not edit.\n"
"#include <string>\n"
"namespace loopid::server {\n"
"namespace {\n"
"const char kOpenApi[${byte_count} + 1] = {\n    ${bytes}'\\0'};\n"
"}  // namespace\n"
"const std::string& openapi_document() {\n"
"  static const std::string document(kOpenApi, ${byte_count});\n"
"  return document;\n"
"}\n"
"}  // namespace loopid::server\n")
execute_process(COMMAND "${CMAKE_COMMAND}" -E copy_if_different "${OUTPUT}.tmp" "${OUTPUT}")
file(REMOVE "${OUTPUT}.tmp")
