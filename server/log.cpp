#include "server/log.hpp"

#include <spdlog/sinks/stdout_sinks.h>
#include <spdlog/spdlog.h>

#include "server/util.hpp"

namespace loopid::server::log {
namespace {

std::shared_ptr<spdlog::logger>& logger() {
  static std::shared_ptr<spdlog::logger> instance;
  return instance;
}

spdlog::level::level_enum to_spdlog(Level level) {
  switch (level) {
    case Level::kDebug: return spdlog::level::debug;
    case Level::kInfo: return spdlog::level::info;
    case Level::kWarn: return spdlog::level::warn;
    case Level::kError: return spdlog::level::err;
  }
  return spdlog::level::info;
}

const char* name(Level level) {
  switch (level) {
    case Level::kDebug: return "debug";
    case Level::kInfo: return "info";
    case Level::kWarn: return "warn";
    case Level::kError: return "error";
  }
  return "info";
}

}  // namespace

void init(const std::string& level) {
  auto sink = std::make_shared<spdlog::sinks::stderr_sink_mt>();
  auto instance = std::make_shared<spdlog::logger>("loopid", sink);
  instance->set_pattern("%v");
  spdlog::level::level_enum lvl = spdlog::level::info;
  if (level == "debug") lvl = spdlog::level::debug;
  else if (level == "warn") lvl = spdlog::level::warn;
  else if (level == "error") lvl = spdlog::level::err;
  instance->set_level(lvl);
  instance->flush_on(spdlog::level::debug);
  logger() = instance;
}

void write(Level level, const std::string& message, const nlohmann::json& fields) {
  auto& instance = logger();
  if (!instance) init("info");
  if (!instance->should_log(to_spdlog(level))) return;
  nlohmann::json line = nlohmann::json::object();
  line["time"] = rfc3339(now_ms());
  line["level"] = name(level);
  line["msg"] = message;
  if (fields.is_object()) {
    for (auto it = fields.begin(); it != fields.end(); ++it) {
      if (!it.value().is_null() && !(it.value().is_string() && it.value().get_ref<const std::string&>().empty())) {
        line[it.key()] = it.value();
      }
    }
  }
  instance->log(to_spdlog(level), "{}", line.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace));
}

void flush() {
  if (logger()) logger()->flush();
}

}  // namespace loopid::server::log
