#pragma once
/// \file checks.hpp
/// The checks behind the `bool is_valid(std::string* why) const` of every
/// options struct, in the style of Ceres' Solver::Options::IsValid: each
/// violated range gives one message that prints the field and its value,
/// "markov_order = -3, must be >= 0"; the messages are joined by "; ". A
/// struct that holds other options composes their checks under a prefix
/// ("arx.markov_order = -3, must be >= 0").
///
///     bool ArxOptions::is_valid(std::string* why) const {
///       OptionCheck check;
///       check.at_least("markov_order", markov_order, 0);
///       check.that(ridge >= 0.0, "ridge", ridge, ">= 0");
///       return check.result(why);
///     }
///
/// And the two lines every algorithm's result begins and ends with:
/// `check_options` (kInvalidInput with the messages) and `fail`.

#include <sstream>
#include <string>
#include <tuple>
#include <utility>

#include "core/model/status.hpp"

namespace loopid {

class OptionCheck {
 public:
  /// Records "field = value, must be <rule>" when `ok` is false.
  template <class T>
  void that(bool ok, const std::string& field, const T& value, const std::string& rule) {
    if (ok) return;
    std::ostringstream s;
    s << field << " = " << value << ", must be " << rule;
    add(s.str());
  }
  /// value >= bound (false for NaN).
  template <class T>
  void at_least(const std::string& field, const T& value, const T& bound) {
    that(value >= bound, field, value, ">= " + str(bound));
  }
  /// value > bound (false for NaN).
  template <class T>
  void greater(const std::string& field, const T& value, const T& bound) {
    that(value > bound, field, value, "> " + str(bound));
  }
  /// The checks of a nested options struct, each message prefixed by
  /// "prefix." ("arx" + "markov_order = -3, ..." → "arx.markov_order = -3, ...").
  template <class Options>
  void nested(const char* prefix, const Options& options) {
    std::string why;
    if (options.is_valid(&why)) return;
    std::string::size_type at = 0;
    while (at < why.size()) {
      std::string::size_type end = why.find("; ", at);
      if (end == std::string::npos) end = why.size();
      add(std::string(prefix) + "." + why.substr(at, end - at));
      at = end + 2;
    }
  }
  /// True when nothing was recorded; `why` (may be null) gets the messages
  /// ("" when valid).
  bool result(std::string* why) const {
    if (why != nullptr) *why = messages_;
    return messages_.empty();
  }

 private:
  template <class T>
  static std::string str(const T& v) {
    std::ostringstream s;
    s << v;
    return s.str();
  }
  void add(const std::string& message) {
    if (!messages_.empty()) messages_ += "; ";
    messages_ += message;
  }
  std::string messages_;
};

/// Sets `result` (any result with `status` and `message`) to a failure and
/// returns the status, for `return fail(&res, status, message)`.
template <class Result>
Status fail(Result* result, Status status, std::string message) {
  result->status = status;
  result->message = std::move(message);
  return status;
}

/// Several options objects checked as one: the options argument of
/// `run_pipeline` (core/okid/pipeline.hpp) for a pipeline that takes more
/// than one (`identify_recursive`, the frequency pipelines). Valid when every
/// one is; the messages are joined by "; ". The objects must outlive the view.
template <class... Options>
class OptionsView {
 public:
  explicit OptionsView(const Options&... options) : options_(options...) {}
  bool is_valid(std::string* why) const {
    std::string all;
    std::apply([&all](const auto&... o) { (append(o, &all), ...); }, options_);
    if (why != nullptr) *why = all;
    return all.empty();
  }

 private:
  template <class O>
  static void append(const O& o, std::string* all) {
    std::string why;
    if (o.is_valid(&why)) return;
    *all += (all->empty() ? "" : "; ") + why;
  }
  std::tuple<const Options&...> options_;
};

template <class... Options>
OptionsView<Options...> options_view(const Options&... options) {
  return OptionsView<Options...>(options...);
}

/// False, with result->status = kInvalidInput and the messages of
/// `options.is_valid` in result->message, when the options are invalid.
template <class Options, class Result>
bool check_options(const Options& options, Result* result) {
  std::string why;
  if (options.is_valid(&why)) return true;
  fail(result, Status::kInvalidInput, std::move(why));
  return false;
}

}  // namespace loopid
