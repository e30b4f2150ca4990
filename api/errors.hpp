#pragma once
/// \file errors.hpp
/// Input errors of the wire layer. Each detail names where the problem is
/// (a JSON field path, or a file line/column) so the CLI can print it (exit 2)
/// and the service can return it in an RFC 9457 problem document (`errors`).

#include <stdexcept>
#include <string>
#include <vector>

namespace loopid::api {

struct ErrorDetail {
  std::string field;    ///< JSON path or column name ("" when not applicable)
  long line = -1;       ///< 1-based line in the source text (-1 when not applicable)
  long column = -1;     ///< 1-based column (CSV field index) (-1 when not applicable)
  std::string message;
  /// Which text the line/column refer to (a dataset id, "dataset.csv", a file
  /// name); "" = the source given to `describe`.
  std::string source = "";
};

/// Bad input: a malformed dataset, spec, model or controller. HTTP 400 unless
/// `http_status` says otherwise (e.g. 413 for a size limit, 422 for semantics).
class InputError : public std::runtime_error {
 public:
  /// The title and each detail's field are cut to 256 bytes, a message to 1024 (with
  /// the full length noted), so no input can make an error reply large.
  InputError(std::string title, std::vector<ErrorDetail> details, int http_status = 400)
      : std::runtime_error(bounded(std::move(title), 256)),
        details_(bounded(std::move(details))),
        http_status_(http_status) {}
  const std::vector<ErrorDetail>& details() const { return details_; }
  int http_status() const { return http_status_; }
  /// "title: source:line:column: message; ..." for the CLI.
  std::string describe(const std::string& source = "") const;
  /// One "source:line:column: message" (or "source: field: message") per detail.
  std::vector<std::string> describe_lines(const std::string& source = "") const;

  /// `text` cut to `max_bytes` (at a UTF-8 boundary) with "... (N bytes)".
  static std::string bounded(std::string text, std::size_t max_bytes);

 private:
  static std::vector<ErrorDetail> bounded(std::vector<ErrorDetail> details);

  std::vector<ErrorDetail> details_;
  int http_status_;
};

/// Identification ran but could not produce a model (not enough excitation,
/// rank loss, ...): CLI exit 3, job status `failed`.
class IdentificationFailed : public std::runtime_error {
 public:
  IdentificationFailed(std::string status, std::string message)
      : std::runtime_error(message), status_(std::move(status)) {}
  const std::string& status() const { return status_; }

 private:
  std::string status_;
};

}  // namespace loopid::api
