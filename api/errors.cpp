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

void cut(std::string* text, std::size_t max_bytes) {
  if (text->size() <= max_bytes) return;
  const std::size_t full = text->size();
  std::size_t end = max_bytes;
  while (end > 0 && (static_cast<unsigned char>((*text)[end]) & 0xC0) == 0x80) --end;  // UTF-8 boundary
  text->resize(end);
  *text += "... (" + std::to_string(full) + " bytes)";
}

}  // namespace

std::string InputError::bounded(std::string text, std::size_t max_bytes) {
  cut(&text, max_bytes);
  return text;
}

std::vector<ErrorDetail> InputError::bounded(std::vector<ErrorDetail> details) {
  constexpr std::size_t kMaxDetails = 32;
  if (details.size() > kMaxDetails) {
    const std::size_t more = details.size() - kMaxDetails;
    details.resize(kMaxDetails);
    details.back().message += " (and " + std::to_string(more + 1) + " more problems)";
  }
  for (ErrorDetail& d : details) {
    cut(&d.field, 256);
    cut(&d.message, 1024);
    cut(&d.source, 256);
  }
  return details;
}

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
