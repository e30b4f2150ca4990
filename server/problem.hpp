#pragma once
/// \file problem.hpp
/// RFC 9457 problem documents (application/problem+json).

#include <nlohmann/json.hpp>
#include <string>

#include "api/errors.hpp"

namespace loopid::server {

/// {"type": "urn:loopid:problem:<slug>", "title", "status", "detail"}, with
/// `errors` when given non-empty.
nlohmann::json make_problem(int status, const std::string& slug, const std::string& title, const std::string& detail,
                            const nlohmann::json& errors = nlohmann::json::array());

/// The problem for a rejected input: title from the error, one `errors`
/// entry per detail (field / line / column / message), status from it.
nlohmann::json problem_from_input_error(const api::InputError& error);

/// "Reason phrase" titles for status codes used here.
const char* status_title(int status);

}  // namespace loopid::server
