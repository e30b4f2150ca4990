#include "server/report.hpp"

#include <cmath>
#include <cstdio>

#include "api/mode_summary.hpp"
#include "server/util.hpp"

namespace loopid::server {
namespace {

using json = nlohmann::json;
using api::SummaryMode;
using api::summary_modes;

std::string show(const json& value) {
  if (value.is_null()) return "n/a";
  if (value.is_string()) return html_escape(value.get<std::string>());
  if (value.is_number_float()) {
    char buffer[64];
    std::snprintf(buffer, sizeof buffer, "%.6g", value.get<double>());
    return buffer;
  }
  if (value.is_array()) {
    std::string out;
    for (const auto& v : value) out += (out.empty() ? "" : ", ") + show(v);
    return out.empty() ? "n/a" : out;
  }
  return html_escape(value.dump(-1, ' ', false, json::error_handler_t::replace));
}

const json& at_path(const json& root, std::initializer_list<const char*> path) {
  static const json null_value;
  const json* node = &root;
  for (const char* key : path) {
    if (!node->is_object() || !node->contains(key)) return null_value;
    node = &(*node)[key];
  }
  return *node;
}

void row(std::string& out, const std::string& name, const std::string& html_value) {
  out += "<tr><th>" + html_escape(name) + "</th><td>" + html_value + "</td></tr>\n";
}

}  // namespace

std::string render_report(const std::string& job_id, const std::string& status, int attempt,
                          const std::string& created_at, const std::optional<json>& result, const json& error) {
  std::string out;
  out += "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\n";
  out += "<title>loopid job " + html_escape(job_id) + "</title>\n";
  out += "<style>body{font-family:sans-serif;margin:2em;max-width:60em}th{text-align:left;padding-right:1em;"
         "vertical-align:top}td{font-family:monospace}table{border-collapse:collapse}tr{border-bottom:1px solid #ddd}"
         "</style>\n</head><body>\n";
  out += "<h1>Job " + html_escape(job_id) + "</h1>\n<table>\n";
  row(out, "status", html_escape(status));
  row(out, "attempt", std::to_string(attempt));
  row(out, "created", html_escape(created_at));
  if (result && result->is_object()) {
    const json& r = *result;
    row(out, "method", show(at_path(r, {"method"})));
    const json& warnings = at_path(r, {"warnings"});
    if (warnings.is_array())
      for (const auto& w : warnings) row(out, "warning", show(at_path(w, {"code"})) + ": " + show(at_path(w, {"detail"})));
    json order = at_path(r, {"model", "order"});
    if (order.is_null()) order = at_path(r, {"order_selection", "order"});
    row(out, "order", show(order));
    row(out, "order rule", show(at_path(r, {"order_selection", "rule"})));
    row(out, "sample time dt [s]", show(at_path(r, {"model", "dt"})));
    row(out, "Hankel singular values", show(at_path(r, {"hankel_singular_values"})));
    row(out, "simulation", show(at_path(r, {"validation", "simulation"})));
    row(out, "fit [%]", show(at_path(r, {"validation", "fit_percent"})));
    row(out, "prediction fit [%]", show(at_path(r, {"validation", "prediction_fit_percent"})));
    row(out, "input fit [%]", show(at_path(r, {"validation", "input_fit_percent"})));
    row(out, "whiteness p-value", show(at_path(r, {"validation", "residuals", "whiteness_p_value"})));
    const json& findings = at_path(r, {"diagnosis", "findings"});
    if (findings.is_array()) {
      std::string causes;
      for (const auto& f : findings) {
        causes += (causes.empty() ? "" : "; ") + show(at_path(f, {"cause"})) + " (gain " +
                  show(at_path(f, {"gain_percent"})) + " %)";
      }
      row(out, "diagnosis", causes.empty() ? "n/a" : causes);
    }
    const json& modes = at_path(r, {"modes"});
    if (modes.is_array()) {
      std::string list;
      for (const SummaryMode& m : summary_modes(modes)) {
        const auto num = [](double x) { return std::isnan(x) ? json() : json(x); };
        list += (list.empty() ? "" : "<br>") + show(num(m.frequency_hz)) + " Hz, damping " + show(num(m.damping_ratio)) +
                (m.pair ? " (complex pair)" : m.imag == 0.0 ? " (real)" : "") + (m.stable ? "" : ", unstable");
      }
      row(out, "modes", list.empty() ? "n/a" : list);
    }
  }
  if (error.is_object()) {
    row(out, "error", show(at_path(error, {"title"})) + ": " + show(at_path(error, {"detail"})));
  }
  out += "</table>\n";
  out += "<p><a href=\"/v1/jobs/" + html_escape(job_id) + "\">status JSON</a> &middot; <a href=\"/v1/jobs/" +
         html_escape(job_id) + "/result\">result JSON</a></p>\n";
  out += "</body></html>\n";
  return out;
}

}  // namespace loopid::server
