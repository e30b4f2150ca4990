// The report page (api/report.hpp): the page frame, the header, the model
// and the error sections; the plot sections are in report_sections.cpp.

#include "api/report.hpp"

#include <cmath>
#include <cstdio>

#include "api/report_parts.hpp"

namespace loopid::api {

namespace {
// The page's own policy (a <meta> element cannot carry frame-ancestors).
#define LOOPID_REPORT_CSP "default-src 'none'; style-src 'unsafe-inline'; base-uri 'none'; form-action 'none'"
const char* const kMetaPolicy = LOOPID_REPORT_CSP;
}  // namespace

const char* const kReportContentSecurityPolicy = LOOPID_REPORT_CSP "; frame-ancestors 'none'";
#undef LOOPID_REPORT_CSP

namespace report {

using json = nlohmann::json;

const json& at(const json& root, std::initializer_list<const char*> path) {
  static const json null_value;
  const json* node = &root;
  for (const char* key : path) {
    if (!node->is_object() || !node->contains(key)) return null_value;
    node = &(*node)[key];
  }
  return *node;
}

std::string esc(const std::string& s) { return svg::escape(s); }

std::string fixed(double v, int digits) {
  if (!std::isfinite(v)) return "n/a";
  char b[64];
  std::snprintf(b, sizeof b, "%.*f", digits, v);
  return b;
}

std::string general(double v, int digits) {
  if (!std::isfinite(v)) return "n/a";
  char b[64];
  std::snprintf(b, sizeof b, "%.*g", digits, v);
  return b;
}

std::string num(const json& value, const std::string& path, int digits, bool fixed_point) {
  if (!value.is_number()) return "<span class=\"na\">n/a</span>";
  const double v = value.get<double>();
  return "<span class=\"num\" data-path=\"" + esc(path) + "\" data-digits=\"" + std::to_string(digits) +
         "\" data-format=\"" + (fixed_point ? "fixed" : "general") + "\">" +
         (fixed_point ? fixed(v, digits) : general(v, digits)) + "</span>";
}

std::string text(const json& value) {
  if (value.is_string()) return esc(value.get<std::string>());
  if (value.is_null()) return "n/a";
  return esc(value.dump(-1, ' ', false, json::error_handler_t::replace));
}

std::vector<std::string> names(const json& list, size_t n, const char* prefix) {
  std::vector<std::string> out;
  for (size_t i = 0; i < n; ++i)
    out.push_back(list.is_array() && i < list.size() && list[i].is_string() ? list[i].get<std::string>()
                                                                            : prefix + std::to_string(i + 1));
  return out;
}

std::vector<double> numbers(const json& a) {
  std::vector<double> v;
  if (!a.is_array()) return v;
  v.reserve(a.size());
  for (const json& x : a) v.push_back(x.is_number() ? x.get<double>() : NAN);
  return v;
}

svg::Series series(const std::string& name, const json& x, const json& y, const std::string& color, bool dashed) {
  svg::Series s;
  s.name = name;
  s.x = numbers(x);
  s.y = numbers(y);
  s.color = color;
  s.dashed = dashed;
  return s;
}

std::string matrix_table(const json& M) {
  if (!M.is_array() || M.empty()) return "<p class=\"na\">none</p>";
  std::string o = "<table class=\"matrix\">";
  for (const json& row : M) {
    o += "<tr>";
    if (row.is_array()) {
      for (const json& v : row) o += "<td>" + (v.is_number() ? general(v.get<double>(), 6) : std::string("n/a")) + "</td>";
    } else {
      o += "<td>" + (row.is_number() ? general(row.get<double>(), 6) : std::string("n/a")) + "</td>";
    }
    o += "</tr>";
  }
  return o + "</table>";
}

namespace {

const char* kStyle =
    "body{font-family:sans-serif;margin:1.5em auto;max-width:64em;color:#222;padding:0 1em}"
    "h1{font-size:1.5em}h2{border-bottom:2px solid #ccc;padding-bottom:.2em;margin-top:2em}"
    "h3{font-size:1.05em;margin-bottom:.3em}table{border-collapse:collapse;margin:.5em 0}"
    "th,td{padding:.2em .6em;border-bottom:1px solid #ddd;text-align:left;vertical-align:top}"
    "td.n,td .num{font-variant-numeric:tabular-nums}table.matrix td{font-family:monospace;text-align:right}"
    ".na{color:#888}.note{color:#555;font-size:.92em}nav a{margin-right:1em}svg.chart{display:block;margin:.4em 0;"
    "max-width:100%;height:auto}pre{background:#f6f6f6;padding:.6em;overflow-x:auto;font-size:.85em}"
    ".status-succeeded{color:#1a7f37}.status-failed{color:#b42318}.bar{background:#eee;width:20em;height:.8em}"
    ".bar div{background:#1f77b4;height:100%}@media print{nav{display:none}section{break-inside:avoid-page}}";

void header(std::string& o, const ReportJob& job, const json& r, const json& error, double progress,
            const std::string& stage) {
  o += "<h1>loopid report: " + esc(job.title) + "</h1>\n<table class=\"summary\">\n";
  if (!job.id.empty()) o += "<tr><th>job</th><td>" + esc(job.id) + "</td></tr>\n";
  o += "<tr><th>status</th><td class=\"status-" + esc(job.status) + "\" id=\"status\">" + esc(job.status) +
       "</td></tr>\n";
  if (job.attempt > 1) o += "<tr><th>attempt</th><td>" + std::to_string(job.attempt) + "</td></tr>\n";
  if (!job.created_at.empty()) o += "<tr><th>created</th><td>" + esc(job.created_at) + "</td></tr>\n";
  if (job.status == "queued" || job.status == "running") {
    o += "<tr><th>progress</th><td><div class=\"bar\"><div style=\"width:" + fixed(100 * progress, 0) +
         "%\"></div></div>" + fixed(100 * progress, 0) + " %" + (stage.empty() ? "" : " (" + esc(stage) + ")") +
         "; reload to update</td></tr>\n";
  }
  if (r.is_object()) {
    o += "<tr><th>method</th><td>" + text(at(r, {"method"})) + " <span class=\"note\">" +
         text(at(r, {"method_reason"})) + "</span></td></tr>\n";
    const json& id = at(r, {"data", "identification"});
    if (id.is_object())
      o += "<tr><th>data</th><td>" + num(at(id, {"samples"}), "/data/identification/samples", 10, false) +
           " identification samples, " +
           num(at(r, {"data", "validation", "samples"}), "/data/validation/samples", 10, false) +
           " validation samples (" + text(at(r, {"data", "validation_source"})) + "), dt " +
           num(at(r, {"model", "dt"}), "/model/dt", 6, false) + " s</td></tr>\n";
    o += "<tr><th>order</th><td>" + num(at(r, {"model", "order"}), "/model/order", 10, false) + "</td></tr>\n";
    const json& fit = at(r, {"validation", "fit_percent"});
    if (fit.is_array()) {
      o += "<tr><th>fit</th><td>";
      for (size_t i = 0; i < fit.size(); ++i)
        o += (i ? ", " : "") + num(fit[i], "/validation/fit_percent/" + std::to_string(i), 2, true) + " %";
      o += " <span class=\"note\">(" + text(at(r, {"validation", "simulation"})) + " simulation)</span></td></tr>\n";
    }
    const json& warnings = at(r, {"warnings"});
    if (warnings.is_array())
      for (const json& w : warnings)
        o += "<tr><th>warning</th><td>" + text(at(w, {"code"})) + ": " + text(at(w, {"detail"})) + "</td></tr>\n";
  }
  if (error.is_object())
    o += "<tr><th>error</th><td>" + text(at(error, {"title"})) + ": " + text(at(error, {"detail"})) + "</td></tr>\n";
  o += "</table>\n";
  o += "<nav>";
  if (r.is_object())
    for (const char* s : {"compare", "diagnosis", "order", "residuals", "poles", "frequency", "model"})
      o += std::string("<a href=\"#") + s + "\">" + s + "</a>";
  if (!job.status_href.empty()) o += "<a href=\"" + esc(job.status_href) + "\">status JSON</a>";
  if (!job.result_href.empty()) o += "<a href=\"" + esc(job.result_href) + "\">result JSON</a>";
  o += "</nav>\n";
}

// What was checked and why the job stopped (failed or cancelled jobs).
void error_section(std::string& o, const json& error) {
  o += "<section id=\"error\"><h2>Why the job stopped</h2>\n";
  o += "<p>" + text(at(error, {"title"})) + ": " + text(at(error, {"detail"})) + "</p>\n";
  const json& errors = at(error, {"errors"});
  if (errors.is_array() && !errors.empty()) {
    o += "<table><tr><th>field</th><th>where</th><th>message</th></tr>\n";
    for (const json& e : errors) {
      std::string where;
      for (const char* k : {"file", "line", "column"})
        if (e.contains(k)) where += (where.empty() ? "" : ", ") + std::string(k) + " " + text(e[k]);
      o += "<tr><td>" + text(at(e, {"field"})) + "</td><td>" + esc(where) + "</td><td>" + text(at(e, {"message"})) +
           "</td></tr>\n";
    }
    o += "</table>\n";
  }
  const json& checks = at(error, {"checks"});
  if (checks.is_array() && !checks.empty()) {
    o += "<h3>Checked</h3><ul>";
    for (const json& c : checks) o += "<li>" + text(c) + "</li>";
    o += "</ul>\n";
  }
  o += "<p class=\"note\">Problem type: " + text(at(error, {"type"})) + "</p></section>\n";
}

void model_section(std::string& o, const ReportJob& job, const json& r) {
  o += "<section id=\"model\"><h2>Model</h2>\n";
  o += "<p class=\"note\">x(k+1) = A x(k) + B u(k) + K e(k), y(k) = C x(k) + D u(k) + e(k); the controller gain F "
       "(u = r − F x̂) where the loop was identified. Deviations from the operating point below.</p>\n";
  for (const char* m : {"A", "B", "C", "D", "K", "F"}) {
    o += std::string("<h3>") + m + "</h3>" + matrix_table(at(r, {"model", m})) + "\n";
  }
  const json& op = at(r, {"operating_point"});
  if (op.is_object()) {
    o += "<h3>Operating point</h3><table>";
    for (const char* k : {"u0", "y0", "r0"}) {
      const json& v = at(op, {k});
      if (!v.is_array() || v.empty()) continue;
      o += std::string("<tr><th>") + k + "</th><td>";
      for (size_t i = 0; i < v.size(); ++i)
        o += (i ? ", " : "") + num(v[i], std::string("/operating_point/") + k + "/" + std::to_string(i), 6, false);
      o += "</td></tr>";
    }
    o += "</table>\n";
  }
  if (!job.model_href.empty()) o += "<p><a href=\"" + esc(job.model_href) + "\">model JSON</a></p>\n";
  o += "<h3 id=\"model-json\">Model JSON</h3><pre>" + esc(at(r, {"model"}).dump(1, ' ', false, json::error_handler_t::replace)) +
       "</pre>\n</section>\n";
}

}  // namespace
}  // namespace report

std::string render_report(const ReportJob& job, const nlohmann::json& result, const nlohmann::json& error,
                          double progress, const std::string& stage) {
  using namespace report;
  std::string o;
  o.reserve(1 << 18);
  o += "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\n";
  o += std::string("<meta http-equiv=\"Content-Security-Policy\" content=\"") + kMetaPolicy +
       "\">\n<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n";
  o += "<title>loopid report: " + esc(job.title) + "</title>\n<style>" + kStyle + "</style>\n</head><body>\n";
  header(o, job, result, error, progress, stage);
  if (result.is_object()) {
    compare_section(o, result);
    diagnosis_section(o, result);
    order_section(o, result);
    residuals_section(o, result);
    poles_section(o, result);
    frequency_section(o, result);
    model_section(o, job, result);
  } else if (error.is_object()) {
    error_section(o, error);
  } else {
    o += "<p>No result yet: the job is " + esc(job.status) + ".</p>\n";
  }
  o += "</body></html>\n";
  return o;
}

}  // namespace loopid::api
