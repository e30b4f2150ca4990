#pragma once
/// \file option_checks.hpp
/// The option checks of the methods' entry points: several options objects
/// checked as one (the options argument of `run_pipeline`,
/// core/okid/pipeline.hpp, for the pipelines that take more than one:
/// `identify_recursive`, `identify_frequency_frf`, `identify_frequency_data`),
/// and the check that opens a stage's entry point (`recursive_estimate`,
/// `estimate_frf`, `identify_frequency`).

#include <string>
#include <tuple>

#include "core/model/status.hpp"

namespace loopid {

/// References to options objects with `bool is_valid(std::string*) const`;
/// valid when every one is, `why` = their messages joined in order. The
/// objects must outlive the view.
template <class... Options>
class OptionsView {
 public:
  explicit OptionsView(const Options&... options) : options_(options...) {}
  bool is_valid(std::string* why) const {
    std::string all;
    bool ok = true;
    std::apply([&](const auto&... o) { (append(o, &all, &ok), ...); }, options_);
    if (why) *why = all;
    return ok;
  }

 private:
  template <class O>
  static void append(const O& o, std::string* all, bool* ok) {
    std::string why;
    if (o.is_valid(&why)) return;
    *ok = false;
    *all += why;
  }
  std::tuple<const Options&...> options_;
};

template <class... Options>
OptionsView<Options...> options_view(const Options&... options) {
  return OptionsView<Options...>(options...);
}

/// When `options.is_valid` fails: `res->status` = kInvalidInput, `res->message`
/// its message, and false (for `if (!options_checked(options, &res)) return res;`).
template <class Options, class Result>
bool options_checked(const Options& options, Result* res) {
  std::string why;
  if (options.is_valid(&why)) return true;
  res->status = Status::kInvalidInput;
  res->message = why;
  return false;
}

}  // namespace loopid
