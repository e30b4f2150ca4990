#include "server/problem.hpp"

namespace loopid::server {

const char* status_title(int status) {
  switch (status) {
    case 400: return "Bad Request";
    case 401: return "Unauthorized";
    case 403: return "Forbidden";
    case 404: return "Not Found";
    case 405: return "Method Not Allowed";
    case 408: return "Request Timeout";
    case 409: return "Conflict";
    case 411: return "Length Required";
    case 413: return "Content Too Large";
    case 414: return "URI Too Long";
    case 415: return "Unsupported Media Type";
    case 416: return "Range Not Satisfiable";
    case 422: return "Unprocessable Content";
    case 429: return "Too Many Requests";
    case 500: return "Internal Server Error";
    case 503: return "Service Unavailable";
    case 504: return "Gateway Timeout";
    default: return status >= 500 ? "Server Error" : "Client Error";
  }
}

nlohmann::json make_problem(int status, const std::string& slug, const std::string& title, const std::string& detail,
                            const nlohmann::json& errors) {
  // Titles and details may quote client input: bounded here whatever the caller built.
  nlohmann::json p = {{"type", "urn:loopid:problem:" + slug},
                      {"title", api::InputError::bounded(title, 256)},
                      {"status", status},
                      {"detail", api::InputError::bounded(detail, 2048)}};
  if (errors.is_array() && !errors.empty()) p["errors"] = errors;
  return p;
}

nlohmann::json problem_from_input_error(const api::InputError& error) {
  nlohmann::json errors = nlohmann::json::array();
  std::string detail;
  for (const auto& d : error.details()) {
    nlohmann::json e = nlohmann::json::object();
    if (!d.field.empty()) e["field"] = d.field;
    if (d.line >= 0) e["line"] = d.line;
    if (d.column >= 0) e["column"] = d.column;
    e["message"] = d.message;
    errors.push_back(e);
    if (!detail.empty()) detail += "; ";
    std::string where;
    if (!d.field.empty()) where = d.field;
    if (d.line >= 0) where += (where.empty() ? "" : " ") + std::string("line ") + std::to_string(d.line);
    if (d.column >= 0) where += (where.empty() ? "" : " ") + std::string("column ") + std::to_string(d.column);
    detail += where.empty() ? d.message : where + ": " + d.message;
  }
  const int status = error.http_status() >= 400 && error.http_status() < 500 ? error.http_status() : 400;
  const std::string title = error.what();
  if (detail.empty()) detail = title;
  return make_problem(status, status == 413 ? "too-large" : status == 422 ? "unprocessable" : "invalid-input", title,
                      detail, errors);
}

}  // namespace loopid::server
