#include "api/json_text.hpp"

#include <cmath>
#include <cstdio>
#include <type_traits>
#include <vector>

#include "api/errors.hpp"

namespace loopid::api {

namespace {

using nlohmann::json;

/// Thrown by the SAX builder; carries the path of the offending value.
struct LimitHit {
  std::string field;
  std::string message;
};

/// Builds the DOM from SAX events, enforcing JsonLimits as it goes.
class LimitedBuilder {
 public:
  explicit LimitedBuilder(const JsonLimits& limits) : limits_(limits) {}

  json& result() { return root_; }

  bool null() { return add(json(nullptr)); }
  bool boolean(bool v) { return add(json(v)); }
  bool number_integer(json::number_integer_t v) { return add(json(v)); }
  bool number_unsigned(json::number_unsigned_t v) { return add(json(v)); }
  bool number_float(json::number_float_t v, const json::string_t& text) {
    if (!std::isfinite(v)) hit("the number " + excerpt(text, 40) + " does not fit in a double");
    return add(json(v));
  }
  bool string(json::string_t& v) { return add(json(std::move(v))); }
  bool binary(json::binary_t& v) { return add(json(std::move(v))); }

  bool start_object(std::size_t) { return open(json::object()); }
  bool start_array(std::size_t) { return open(json::array()); }
  bool end_object() { return close(); }
  bool end_array() { return close(); }

  bool key(json::string_t& k) {
    Level& level = levels_.back();
    if (level.node->contains(k)) {
      std::string field = path();
      hit_at(field + (field.empty() ? "" : ".") + excerpt(k, 64), "repeated key '" + excerpt(k, 64) + "'");
    }
    level.key = std::move(k);
    return true;
  }

  /// A syntax error: the parser's own exception (a json::parse_error with
  /// its byte offset) is thrown on, to be located below.
  /// nlohmann reports a number that overflows a double (1e309, a
  /// 400-digit integer) here too, as out_of_range 406.
  template <class Exception>
  bool parse_error(std::size_t, const std::string& last_token, const Exception& e) {
    if constexpr (std::is_same_v<Exception, json::out_of_range>) {
      hit("the number " + excerpt(last_token, 40) + " does not fit in a double");
    } else {
      throw e;
    }
  }

 private:
  struct Level {
    json* node;
    std::string key;     ///< pending key (objects)
    std::size_t index;   ///< next index (arrays)
  };

  [[noreturn]] void hit(const std::string& message) { hit_at(path_of_next(), message); }
  [[noreturn]] void hit_at(std::string field, const std::string& message) {
    throw LimitHit{std::move(field), message};
  }

  /// Path of the containers open now: a.b[3].
  std::string path() const {
    std::string p;
    for (std::size_t i = 1; i < levels_.size(); ++i) {  // the root has no name
      const Level& parent = levels_[i - 1];
      if (parent.node->is_array()) {
        p += "[" + std::to_string(parent.index - 1) + "]";
      } else {
        p += (p.empty() ? "" : ".") + excerpt(parent.key, 64);
      }
    }
    return p;
  }

  /// Path of the value about to be added.
  std::string path_of_next() const {
    std::string p = path();
    if (levels_.empty()) return p;
    const Level& top = levels_.back();
    if (top.node->is_array()) return p + "[" + std::to_string(top.index) + "]";
    return p + (p.empty() ? "" : ".") + excerpt(top.key, 64);
  }

  json* place(json&& v) {
    if (levels_.empty()) {
      root_ = std::move(v);
      return &root_;
    }
    Level& top = levels_.back();
    if (top.node->is_array()) {
      ++top.index;
      top.node->push_back(std::move(v));
      return &top.node->back();
    }
    json& slot = (*top.node)[top.key];
    slot = std::move(v);
    return &slot;
  }

  bool add(json&& v) {
    place(std::move(v));
    return true;
  }

  bool open(json&& container) {
    if (static_cast<int>(levels_.size()) >= limits_.max_depth) {
      hit("nested deeper than " + std::to_string(limits_.max_depth) + " levels of objects and arrays");
    }
    json* node = place(std::move(container));
    levels_.push_back({node, std::string(), 0});
    return true;
  }

  bool close() {
    levels_.pop_back();
    return true;
  }

  JsonLimits limits_;
  json root_;
  std::vector<Level> levels_;
};

/// Line and column (1-based) of a byte offset.
void locate(std::string_view text, std::size_t byte, long* line, long* column) {
  *line = 1;
  *column = 1;
  byte = std::min(byte, text.size());
  for (std::size_t i = 0; i < byte; ++i) {
    if (text[i] == '\n') {
      ++*line;
      *column = 1;
    } else {
      ++*column;
    }
  }
}

}  // namespace

std::string excerpt(std::string_view text, std::size_t max_bytes) {
  std::string out;
  const std::size_t n = std::min(text.size(), max_bytes);
  for (std::size_t i = 0; i < n; ++i) {
    const auto c = static_cast<unsigned char>(text[i]);
    if (c < 0x20 || c >= 0x7f || c == '\\') {
      char buf[8];
      std::snprintf(buf, sizeof buf, "\\x%02x", c);
      out += buf;
    } else {
      out += static_cast<char>(c);
    }
  }
  if (text.size() > max_bytes) out += "... (" + std::to_string(text.size()) + " bytes)";
  return out;
}

nlohmann::json parse_json_text(std::string_view text, const std::string& source, const JsonLimits& limits) {
  LimitedBuilder builder(limits);
  try {
    json::sax_parse(text.begin(), text.end(), &builder);
  } catch (const LimitHit& h) {
    ErrorDetail d;
    d.field = h.field;
    d.message = h.message;
    d.source = source;
    throw InputError("invalid JSON", {d});
  } catch (const json::parse_error& e) {
    // nlohmann reports the byte after the offending one (1-based).
    std::string message = e.what();
    const auto close = message.find("] ");
    if (close != std::string::npos) message = message.substr(close + 2);
    ErrorDetail d;
    d.message = "invalid JSON: " + excerpt(message, 240);
    d.source = source;
    locate(text, e.byte == 0 ? 0 : e.byte - 1, &d.line, &d.column);
    throw InputError("invalid JSON", {d});
  }
  return std::move(builder.result());
}

}  // namespace loopid::api
