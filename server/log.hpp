#pragma once
/// \file log.hpp
/// Structured logging: one JSON object per line on stderr
/// ({"time", "level", "msg", plus request_id, job_id, route, status,
/// duration_ms, ... where they apply}), through spdlog.

#include <nlohmann/json.hpp>
#include <string>

namespace loopid::server::log {

enum class Level { kDebug, kInfo, kWarn, kError };

/// Sets up the stderr logger; `level` is debug, info, warn or error.
void init(const std::string& level);
void write(Level level, const std::string& message, const nlohmann::json& fields = nlohmann::json::object());
inline void debug(const std::string& m, const nlohmann::json& f = nlohmann::json::object()) { write(Level::kDebug, m, f); }
inline void info(const std::string& m, const nlohmann::json& f = nlohmann::json::object()) { write(Level::kInfo, m, f); }
inline void warn(const std::string& m, const nlohmann::json& f = nlohmann::json::object()) { write(Level::kWarn, m, f); }
inline void error(const std::string& m, const nlohmann::json& f = nlohmann::json::object()) { write(Level::kError, m, f); }
void flush();

}  // namespace loopid::server::log
