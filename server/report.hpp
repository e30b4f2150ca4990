#pragma once
/// \file report.hpp
/// The human report page of a job (GET /v1/jobs/{id}/report). For now a
/// plain HTML summary: status, method, order, Hankel singular values and
/// fits. Every value taken from the job or result is HTML-escaped.

#include <nlohmann/json.hpp>
#include <optional>
#include <string>

namespace loopid::server {

std::string render_report(const std::string& job_id, const std::string& status, int attempt,
                          const std::string& created_at, const std::optional<nlohmann::json>& result,
                          const nlohmann::json& error);

}  // namespace loopid::server
