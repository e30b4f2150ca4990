#pragma once
/// \file json_text.hpp
/// Reading JSON that comes from outside (request bodies, multipart parts,
/// model and prior files) with hard limits, so that no input can exhaust the
/// stack or the memory of the process, or smuggle a number that is not one.
///
/// The parser is nlohmann's SAX parser (iterative: its own depth is a bit
/// stack) feeding a DOM builder of our own that enforces, while it reads:
///  - a nesting depth of at most `JsonLimits::max_depth` (64) objects/arrays;
///    every later walk of the tree (payload extraction, spec parsing, dump)
///    is then bounded too;
///  - finite numbers only: a literal that overflows a double (1e309, a
///    400-digit integer) is rejected, where nlohmann would store ±inf;
///  - no repeated key in an object (the last would silently win).
/// Errors are api::InputError (HTTP 400) naming the JSON path of the value
/// ("prior_model.A[3][2]") or, for syntax errors, the line and column.

#include <cstddef>
#include <string>
#include <string_view>

#include <nlohmann/json.hpp>

namespace loopid::api {

struct JsonLimits {
  /// Deepest nesting of objects and arrays; the job spec needs 5 levels,
  /// a model matrix 3.
  int max_depth = 64;
};

/// Parses JSON text from outside. `source` names the text in errors
/// ("request body", "prior part", a file name). Throws InputError.
nlohmann::json parse_json_text(std::string_view text, const std::string& source = "", const JsonLimits& limits = {});

/// At most `max_bytes` of `text` for quoting in an error message: control
/// and non-ASCII bytes escaped as \xHH, and a note of the full length when
/// cut ("…" + " (1048576 bytes)"). Error messages never echo more.
std::string excerpt(std::string_view text, std::size_t max_bytes = 64);

}  // namespace loopid::api
