#include "api/errors.hpp"

namespace loopid::api {

namespace {

std::string locate(const ErrorDetail& d, const std::string& default_source) {
  const std::string& source = d.source.empty() ? default_source : d.source;
  std::string where = source;
  if (d.line >= 0) {
    where += (where.empty() ? "" : ":") + std::to_string(d.line);
    if (d.column >= 0) where += ":" + std::to_string(d.column);
  } else if (!d.field.empty()) {
    where += (where.empty() ? "" : ": ") + d.field;
  }
  return where;
}

}  // namespace

std::vector<std::string> InputError::describe_lines(const std::string& source) const {
  std::vector<std::string> lines;
  for (const ErrorDetail& d : details_) {
    const std::string where = locate(d, source);
    lines.push_back(where.empty() ? d.message : where + ": " + d.message);
  }
  if (lines.empty()) lines.push_back(source.empty() ? std::string(what()) : source + ": " + what());
  return lines;
}

std::string InputError::describe(const std::string& source) const {
  std::string text = what();
  const std::vector<std::string> lines = describe_lines(source);
  if (details_.empty()) return lines.front();
  text += ": ";
  for (std::size_t i = 0; i < lines.size(); ++i) {
    if (i > 0) text += "; ";
    text += lines[i];
  }
  return text;
}

}  // namespace loopid::api
