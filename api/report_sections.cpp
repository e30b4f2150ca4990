// The plot sections of the report page (api/report.hpp, order of the page).

#include <cmath>
#include <complex>

#include "api/mode_summary.hpp"
#include "api/model_json.hpp"
#include "api/report_parts.hpp"
#include "core/model/state_space.hpp"
#include "core/okid/uncertainty.hpp"

namespace loopid::api::report {

using json = nlohmann::json;

namespace {

std::string idx(size_t i) { return std::to_string(i); }

// Phase in degrees made continuous along the frequency axis (each step
// within ±180°), the first point in (−180°, 180°].
void unwrap_degrees(std::vector<double>* phase) {
  double shift = 0;
  for (size_t k = 1; k < phase->size(); ++k) {
    const double step = (*phase)[k] + shift - (*phase)[k - 1];
    shift -= 360.0 * std::round(step / 360.0);
    (*phase)[k] += shift;
  }
}

// "name (fit 12.34 %)" for a legend, or the name alone.
std::string with_fit(const std::string& name, const json& fits, size_t i) {
  if (!fits.is_array() || i >= fits.size() || !fits[i].is_number()) return name;
  return name + " (fit " + fixed(fits[i].get<double>(), 2) + " %)";
}

const json& row(const json& rows, size_t i) {
  static const json null_value;
  return rows.is_array() && i < rows.size() ? rows[i] : null_value;
}

// The identified model's 95 % band, named as in the legends.
svg::Band band(const std::vector<double>& x, std::vector<double> low, std::vector<double> high) {
  svg::Band b;
  b.name = "identified 95 %";
  b.color = kIdentified;
  b.x = x;
  b.low = std::move(low);
  b.high = std::move(high);
  return b;
}

// A model of the result (`model`, `prior_model`), if it parses.
std::optional<StateSpace> model_at(const json& r, const char* key) {
  if (!at(r, {key}).is_object()) return std::nullopt;
  try {
    return parse_model(r[key], key);
  } catch (const std::exception&) {
    return std::nullopt;
  }
}

std::optional<StateSpace> prior_model(const json& r) { return model_at(r, "prior_model"); }

std::optional<StateSpace> identified_model(const json& r) { return model_at(r, "model"); }

// The diagnosis's traces in the data's units: a diagnosis of the identified
// model ran on deviations from the operating point.
std::vector<double> shifted(const json& values, const json& r, size_t i, const char* key) {
  std::vector<double> v = numbers(values);
  if (at(r, {"diagnosis", "baseline"}) == "identified") {
    const json& y0 = at(r, {"operating_point", key});
    if (y0.is_array() && i < y0.size() && y0[i].is_number())
      for (double& x : v) x += y0[i].get<double>();
  }
  return v;
}

// One channel of the validation data: measured, prior (dashed, when the
// result has it), identified, and the diagnosis's extended model (when it
// found something), each named with its fit where the result gives one.
// `key` is the step_response trace ("" for outputs, "input_" for inputs),
// `fits` the identified model's, `point` the operating-point key the
// diagnosis's traces are shifted by.
svg::Chart channel_chart(const json& r, const json& dx, const std::string& key, size_t i, const std::string& title,
                         const std::string& y_label, int height, const json& fits, const json& prior_fits,
                         const json& extended_fits, const char* point) {
  const json& sr = at(r, {"validation", "step_response"});
  const json& t = at(sr, {"t"});
  svg::Chart c;
  c.title = title;
  c.x_label = "t [s]";
  c.y_label = y_label;
  c.height = height;
  c.series.push_back(series("measured", t, row(at(sr, {(key + "measured").c_str()}), i), kMeasured));
  if (at(sr, {(key + "prior").c_str()}).is_array())
    c.series.push_back(series(with_fit("prior", prior_fits, i), t, row(sr[key + "prior"], i), kPrior, true));
  c.series.push_back(series(with_fit("identified", fits, i), t, row(at(sr, {(key + "identified").c_str()}), i), kIdentified));
  const json& vb = at(r, {"uncertainty", "validation_band"});
  if (key.empty() && vb.is_object())
    c.bands.push_back(band(numbers(at(vb, {"t"})), numbers(row(at(vb, {"low"}), i)), numbers(row(at(vb, {"high"}), i))));
  if (dx.is_object() && at(dx, {(key + "extended").c_str()}).is_array()) {
    svg::Series e = series(with_fit("extended", extended_fits, i), at(dx, {"t"}), json::array(), kExtended);
    e.y = shifted(row(dx[key + "extended"], i), r, i, point);
    c.series.push_back(std::move(e));
  }
  return c;
}

void correlation_charts(std::string& o, const json& res, const std::string& what, const std::vector<std::string>& ys,
                        const std::vector<std::string>& us) {
  if (!res.is_object()) return;
  const double band = at(res, {"confidence_95"}).is_number() ? at(res, {"confidence_95"}).get<double>() : NAN;
  const json& auto_c = at(res, {"autocorrelation"});
  const json& cross = at(res, {"cross_correlation"});
  const int L = at(res, {"max_lag"}).is_number_integer() ? at(res, {"max_lag"}).get<int>() : 0;
  for (size_t i = 0; i < ys.size(); ++i) {
    svg::Chart c;
    c.title = "Auto-correlation of the " + what + " of " + ys[i];
    c.x_label = "lag [samples]";
    c.y_label = "correlation";
    c.height = 200;
    json lags = json::array();
    for (int k = 0; k <= L; ++k) lags.push_back(k);
    svg::Series s = series(ys[i], lags, row(auto_c, i), kIdentified);
    s.marker = svg::Marker::kDot;
    c.series.push_back(s);
    c.y_rules = {{band, "95 %", "#b42318"}, {-band, "", "#b42318"}};
    o += svg::render(c);
    const json& per_input = row(cross, i);
    if (!per_input.is_array() || per_input.empty()) continue;
    svg::Chart x;
    x.title = "Cross-correlation of the " + what + " of " + ys[i] + " with the inputs";
    x.x_label = "lag [samples] (positive: the input leads)";
    x.y_label = "correlation";
    x.height = 200;
    json xl = json::array();
    for (int k = -L; k <= L; ++k) xl.push_back(k);
    const char* colours[] = {kIdentified, kPrior, kExtended, "#7570b3", "#e7298a"};
    for (size_t j = 0; j < per_input.size(); ++j)
      x.series.push_back(series(j < us.size() ? us[j] : "u" + idx(j + 1), xl, per_input[j], colours[j % 5]));
    x.y_rules = {{band, "95 %", "#b42318"}, {-band, "", "#b42318"}};
    o += svg::render(x);
  }
}

std::string p_values(const json& res, const char* key, const std::string& path) {
  const json& v = at(res, {key});
  if (!v.is_array()) return "n/a";
  std::string s;
  for (size_t i = 0; i < v.size(); ++i) s += (i ? ", " : "") + num(v[i], path + "/" + key + "/" + idx(i), 3, false);
  return s;
}

svg::Chart generic_plot(const json& p) {
  svg::Chart c;
  c.title = at(p, {"title"}).is_string() ? p["title"].get<std::string>() : "";
  c.x_label = at(p, {"x_label"}).is_string() ? p["x_label"].get<std::string>() : "";
  c.y_label = at(p, {"y_label"}).is_string() ? p["y_label"].get<std::string>() : "";
  c.log_y = at(p, {"log_y"}).is_boolean() && p["log_y"].get<bool>();
  c.height = 220;
  const char* colours[] = {kIdentified, kPrior, kExtended, "#7570b3", "#e7298a", "#66a61e"};
  const json& ss = at(p, {"series"});
  for (size_t k = 0; ss.is_array() && k < ss.size(); ++k) {
    svg::Series s = series(at(ss[k], {"name"}).is_string() ? ss[k]["name"].get<std::string>() : "", at(p, {"x"}),
                           at(ss[k], {"y"}), colours[k % 6]);
    if (at(p, {"x"}).size() <= 60) s.marker = svg::Marker::kDot;
    c.series.push_back(std::move(s));
  }
  for (const char* key : {"x_rules", "y_rules"}) {
    const json& rules = at(p, {key});
    for (size_t k = 0; rules.is_array() && k < rules.size(); ++k) {
      if (!at(rules[k], {"at"}).is_number()) continue;
      svg::Rule rule{rules[k]["at"].get<double>(),
                     at(rules[k], {"label"}).is_string() ? rules[k]["label"].get<std::string>() : "", "#b42318"};
      (key[0] == 'x' ? c.x_rules : c.y_rules).push_back(rule);
    }
  }
  return c;
}

// An interval [lo, hi], a set {a, b, ...} of integers, or a list of them.
std::string interval_text(const json& iv) {
  if (!iv.is_array()) return "n/a";
  if (!iv.empty() && iv[0].is_array()) {
    std::string s;
    for (size_t k = 0; k < iv.size(); ++k) s += (k ? ", " : "") + interval_text(iv[k]);
    return s;
  }
  std::string s;
  for (size_t k = 0; k < iv.size(); ++k) s += (k ? ", " : "") + (iv[k].is_number() ? general(iv[k].get<double>(), 4) : "n/a");
  return "[" + s + "]";
}

std::string parameters_text(const json& f, size_t index) {
  std::string s;
  const json& p = at(f, {"parameters"});
  const json& iv = at(f, {"parameter_intervals"});
  const std::string base = "/diagnosis/findings/" + idx(index);
  for (auto it = p.begin(); p.is_object() && it != p.end(); ++it) {
    s += (s.empty() ? "" : "<br>") + esc(it.key()) + " = ";
    const json& v = it.value();
    if (v.is_array()) {
      for (size_t k = 0; k < v.size(); ++k)
        s += (k ? ", " : "") + num(v[k], base + "/parameters/" + it.key() + "/" + idx(k), 4, false);
    } else {
      s += num(v, base + "/parameters/" + it.key(), 4, false);
    }
    if (iv.is_object() && iv.contains(it.key())) s += " <span class=\"note\">95 %: " + interval_text(iv[it.key()]) + "</span>";
  }
  return s.empty() ? "n/a" : s;
}

}  // namespace

void compare_section(std::string& o, const json& r) {
  o += "<section id=\"compare\"><h2>What the simulation gets wrong</h2>\n";
  const json& sr = at(r, {"validation", "step_response"});
  const std::string kind = at(sr, {"kind"}).is_string() ? sr["kind"].get<std::string>() : "";
  const json& t = at(sr, {"t"});
  const size_t q = at(sr, {"identified"}).is_array() ? sr["identified"].size() : 0;
  const std::vector<std::string> ys = names(at(r, {"data", "validation", "outputs"}), q, "y");
  if (kind != "validation") {
    o += "<p class=\"note\">No validation data: " +
         std::string(kind == "closed_loop_unit_step" ? "closed-loop" : "open-loop") +
         " unit-step responses of the identified and prior models (first input).</p>\n";
    for (size_t i = 0; i < q; ++i) {
      svg::Chart c;
      c.title = "Unit step response, " + ys[i];
      c.x_label = "t [s]";
      c.y_label = ys[i];
      c.series.push_back(series("identified", t, row(at(sr, {"identified"}), i), kIdentified));
      if (at(sr, {"prior"}).is_array()) c.series.push_back(series("prior", t, row(sr["prior"], i), kPrior, true));
      // The band of the same step (first input) when the uncertainty has it.
      const json& us = at(r, {"uncertainty", "step_response"});
      const std::vector<double> sd = at(us, {"std"}).is_array() && !us["std"].empty() ? numbers(row(us["std"][0], i))
                                                                                      : std::vector<double>();
      // Sample for sample: only when the step is not decimated.
      if (at(us, {"kind"}) == kind && !sd.empty() && sd.size() == c.series.front().y.size()) {
        const std::vector<double>& y = c.series.front().y;
        std::vector<double> lo, hi;
        for (size_t k = 0; k < y.size() && k < sd.size(); ++k) {
          lo.push_back(y[k] - 1.959963984540054 * sd[k]);
          hi.push_back(y[k] + 1.959963984540054 * sd[k]);
        }
        c.bands.push_back(band(c.series.front().x, lo, hi));
      }
      o += svg::render(c);
    }
    o += "</section>\n";
    return;
  }
  // The extended model only when the diagnosis found something.
  const bool found = at(r, {"diagnosis", "findings"}).is_array() && !r["diagnosis"]["findings"].empty() &&
                     r["diagnosis"]["findings"][0].value("cause", "none") != "none";
  const json& dx = found ? at(r, {"diagnosis", "plots"}) : at(r, {"no such field"});
  const json& prior_fit = at(r, {"validation", "prior", "fit_percent"});
  o += "<p class=\"note\">Validation data (" + text(at(r, {"data", "validation_source"})) + ", " +
       text(at(r, {"validation", "simulation"})) + " simulation: " + text(at(r, {"validation", "simulation_reason"})) +
       ")" + (at(sr, {"envelope"}) == "min_max" ? "; long records drawn as the minimum and maximum of each bucket of " +
                                                     text(at(sr, {"decimation"})) + " samples"
                                               : std::string()) +
       ".</p>\n";
  for (size_t i = 0; i < q; ++i) {
    const svg::Chart c = channel_chart(r, dx, "", i, "Output " + ys[i] + ": measured and simulated", ys[i], 280,
                                       at(r, {"validation", "fit_percent"}), prior_fit,
                                       at(r, {"diagnosis", "fit_percent_after"}), "y0");
    o += svg::render(c);
    // A detail of the first tenth of the record (at least 100 samples), where
    // the eye can follow each curve (not for envelopes: their points are
    // placed at their bucket's times, which a detail would show).
    const size_t n = t.is_array() ? t.size() : 0;
    if (n > 400 && at(sr, {"envelope"}) != "min_max" && (!dx.is_object() || at(dx, {"envelope"}) != "min_max")) {
      svg::Chart detail = c;
      detail.title = "Output " + ys[i] + ": the first tenth of the validation data";
      detail.height = 220;
      const double t_end = numbers(t)[std::max<size_t>(100, n / 10)];
      for (svg::Series& s : detail.series) {
        size_t keep = 0;
        while (keep < s.x.size() && !(s.x[keep] > t_end)) ++keep;
        s.x.resize(keep);
        s.y.resize(std::min(keep, s.y.size()));
      }
      for (svg::Band& b : detail.bands) {
        size_t keep = 0;
        while (keep < b.x.size() && !(b.x[keep] > t_end)) ++keep;
        b.x.resize(keep);
        b.low.resize(std::min(keep, b.low.size()));
        b.high.resize(std::min(keep, b.high.size()));
      }
      o += svg::render(detail);
    }
    const bool prior = at(sr, {"error_prior"}).is_array();
    svg::Chart err;
    err.title = std::string("Error of the ") + (prior ? "prior" : "identified model") + " (measured − simulated), " + ys[i];
    err.x_label = "t [s]";
    err.y_label = "error";
    err.height = 180;
    err.series.push_back(series(prior ? "prior" : "identified", t, row(at(sr, {prior ? "error_prior" : "error_identified"}), i),
                                prior ? kPrior : kIdentified));
    err.y_rules = {{0.0, "", "#888888"}};
    o += svg::render(err);
  }
  if (at(sr, {"input_measured"}).is_array()) {
    const size_t m = sr["input_measured"].size();
    const std::vector<std::string> us = names(at(r, {"data", "validation", "inputs"}), m, "u");
    for (size_t j = 0; j < m; ++j) {
      const svg::Chart c = channel_chart(r, dx, "input_", j,
                                         "Control signal " + us[j] + ": measured and simulated in closed loop", us[j],
                                         220, at(r, {"validation", "input_fit_percent"}), json(), json(), "u0");
      o += svg::render(c);
    }
  }
  o += "</section>\n";
}

void diagnosis_section(std::string& o, const json& r) {
  o += "<section id=\"diagnosis\"><h2>Diagnosis</h2>\n";
  const json& d = at(r, {"diagnosis"});
  if (!d.is_object()) {
    o += "<p class=\"na\">The diagnosis did not run (it runs when a prior is given, when the identified model fails "
         "its residual tests, or on request).</p></section>\n";
    return;
  }
  o += "<p class=\"note\">Baseline: " + text(at(d, {"baseline"})) + "; " + text(at(d, {"simulation"})) +
       " simulation (" + text(at(d, {"simulation_reason"})) + "). Residual: " + text(at(d, {"residual"})) + "</p>\n";
  const json& findings = at(d, {"findings"});
  o += "<table class=\"findings\"><tr><th>#</th><th>cause</th><th>parameters</th><th>status</th><th>gain [points]"
       "</th><th>p (identification)</th><th>p (held out)</th></tr>\n";
  for (size_t k = 0; findings.is_array() && k < findings.size(); ++k) {
    const json& f = findings[k];
    const std::string base = "/diagnosis/findings/" + idx(k);
    std::string gain;
    const json& g = at(f, {"gain_percent"});
    for (size_t i = 0; g.is_array() && i < g.size(); ++i)
      gain += (i ? ", " : "") + num(g[i], base + "/gain_percent/" + idx(i), 2, true);
    o += "<tr><td>" + idx(k + 1) + "</td><td class=\"cause\">" + text(at(f, {"cause"})) + "</td><td>" +
         parameters_text(f, k) + "</td><td>" + text(at(f, {"status"})) + "</td><td>" + (gain.empty() ? "n/a" : gain) +
         "</td><td>" + num(at(f, {"p_value"}), base + "/p_value", 3, false) + "</td><td>" +
         num(at(f, {"held_out_p_value"}), base + "/held_out_p_value", 3, false) + "</td></tr>\n";
  }
  o += "</table>\n";
  const json& plots = at(d, {"plots"});
  const json& pf = at(plots, {"findings"});
  const size_t q = at(plots, {"residual_before"}).is_array() ? plots["residual_before"].size() : 0;
  const std::vector<std::string> ys = names(at(r, {"data", "validation", "outputs"}), q, "y");
  for (size_t k = 0; findings.is_array() && k < findings.size(); ++k) {
    const json& f = findings[k];
    o += "<h3>" + idx(k + 1) + ". " + text(at(f, {"cause"})) + "</h3>\n<p class=\"note\">" + text(at(f, {"evidence"})) +
         (at(f, {"status_reason"}).is_string() ? "<br>" + text(f["status_reason"]) : std::string()) + "</p>\n";
    const json& fp = row(pf, k);
    if (!fp.is_object() || !at(fp, {"residual_after"}).is_array()) continue;
    for (size_t i = 0; i < q; ++i) {
      svg::Chart c;
      c.title = "Residual of " + ys[i] + " before and after the " + text(at(f, {"cause"})) + " extension";
      c.x_label = "t [s]";
      c.y_label = "measured − simulated";
      c.height = 200;
      c.series.push_back(series("before", at(plots, {"t"}), row(plots["residual_before"], i), kPrior));
      c.series.push_back(series("after", at(plots, {"t"}), row(fp["residual_after"], i), kExtended));
      c.y_rules = {{0.0, "", "#888888"}};
      o += svg::render(c);
    }
    if (at(fp, {"signature"}).is_object()) o += svg::render(generic_plot(fp["signature"]));
  }
  const json& screening = at(d, {"screening"});
  if (screening.is_object())
    o += "<p class=\"note\">Long record: every cause was first screened on the first " +
         text(at(screening, {"samples"})) + " samples; " + text(at(d, {"samples", "note"})) + ".</p>\n";
  o += "</section>\n";
}

void order_section(std::string& o, const json& r) {
  o += "<section id=\"order\"><h2>Order</h2>\n";
  const json& hsv = at(r, {"hankel_singular_values"});
  const json& order = at(r, {"model", "order"});
  if (hsv.is_array() && !hsv.empty()) {
    svg::Chart c;
    c.title = "Hankel singular values";
    c.x_label = "index";
    c.y_label = "singular value";
    c.log_y = true;
    json x = json::array();
    for (size_t k = 0; k < hsv.size(); ++k) x.push_back(k + 1);
    svg::Series s = series("σ", x, hsv, kIdentified);
    s.marker = svg::Marker::kDot;
    c.series.push_back(s);
    if (order.is_number()) c.x_rules = {{order.get<double>() + 0.5, "order " + text(order), "#b42318"}};
    o += svg::render(c);
  } else {
    o += "<p class=\"na\">This method has no Hankel matrix.</p>\n";
  }
  o += "<p>Chosen order " + num(order, "/model/order", 10, false) + ": " +
       text(at(r, {"order_selection", "rule"})) + "</p>\n</section>\n";
}

void residuals_section(std::string& o, const json& r) {
  o += "<section id=\"residuals\"><h2>Residual tests</h2>\n";
  const json& res = at(r, {"validation", "residuals"});
  const size_t q = at(res, {"autocorrelation"}).is_array() ? res["autocorrelation"].size() : 0;
  const std::vector<std::string> ys = names(at(r, {"data", "validation", "outputs"}), q, "y");
  const size_t m = at(r, {"data", "validation", "inputs"}).is_array() ? r["data"]["validation"]["inputs"].size() : 0;
  const std::vector<std::string> us = names(at(r, {"data", "validation", "inputs"}), m, "u");
  if (res.is_object()) {
    o += "<p>Identified model, " + text(at(res, {"of"})) + ": whiteness p-value " +
         p_values(res, "whiteness_p_value", "/validation/residuals") + "; independence from the input p-value " +
         p_values(res, "independence_p_value", "/validation/residuals") + " (95 % band ±" +
         num(at(res, {"confidence_95"}), "/validation/residuals/confidence_95", 3, false) + ").</p>\n";
    correlation_charts(o, res, text(at(res, {"of"})), ys, us);
  } else {
    o += "<p class=\"na\">No validation residuals (frequency-response data without validation data).</p>\n";
  }
  const json& tests = at(r, {"diagnosis", "plots", "residual_tests"});
  if (tests.is_object() && at(tests, {"before"}).is_object() && at(tests, {"after"}).is_object()) {
    o += "<h3>Before and after the best extension (simulation errors of the diagnosis)</h3>\n<p>Whiteness p-value "
         "before " + p_values(tests["before"], "whiteness_p_value", "/diagnosis/plots/residual_tests/before") +
         ", after " + p_values(tests["after"], "whiteness_p_value", "/diagnosis/plots/residual_tests/after") +
         "; independence p-value before " +
         p_values(tests["before"], "independence_p_value", "/diagnosis/plots/residual_tests/before") + ", after " +
         p_values(tests["after"], "independence_p_value", "/diagnosis/plots/residual_tests/after") + ".</p>\n";
    correlation_charts(o, tests["before"], "baseline's simulation error", ys, us);
    correlation_charts(o, tests["after"], "extended model's simulation error", ys, us);
  }
  o += "</section>\n";
}

void poles_section(std::string& o, const json& r) {
  o += "<section id=\"poles\"><h2>Poles and modes</h2>\n";
  svg::Chart c;
  c.title = "Poles (×) and zeros (○), z-plane";
  c.x_label = "Re z";
  c.y_label = "Im z";
  c.unit_circle = true;
  c.height = 380;
  // Points beyond |z| = 3 (zeros far outside, fast unstable poles) are
  // listed instead of squeezing the unit circle to a dot.
  std::string outside;
  auto add = [&](const std::string& name, const std::vector<std::complex<double>>& z, svg::Marker mk,
                 const char* colour) {
    svg::Series s;
    s.name = name;
    s.line = false;
    s.marker = mk;
    s.color = colour;
    for (const auto& v : z) {
      if (std::abs(v) > 3.0) {
        outside += (outside.empty() ? "" : "; ") + name + " " + general(v.real(), 4) +
                   (v.imag() != 0.0 ? (v.imag() > 0 ? " + " : " − ") + general(std::abs(v.imag()), 4) + "i" : "");
        continue;
      }
      s.x.push_back(v.real());
      s.y.push_back(v.imag());
    }
    if (!s.x.empty()) c.series.push_back(std::move(s));
  };
  const std::optional<StateSpace> id = identified_model(r);
  const std::optional<StateSpace> prior = prior_model(r);
  auto poles = [](const StateSpace& m) {
    std::vector<std::complex<double>> z;
    for (const Mode& md : modes(m)) z.push_back(md.eigenvalue);
    return z;
  };
  if (id) {
    add("identified poles", poles(*id), svg::Marker::kCross, kIdentified);
    add("identified zeros", invariant_zeros(*id), svg::Marker::kCircle, kIdentified);
  }
  if (prior) {
    add("prior poles", poles(*prior), svg::Marker::kCross, kPrior);
    add("prior zeros", invariant_zeros(*prior), svg::Marker::kCircle, kPrior);
  }
  o += svg::render(c);
  if (!outside.empty()) o += "<p class=\"note\">Outside |z| = 3, not drawn: " + esc(outside) + ".</p>\n";
  o += "<table class=\"modes\"><tr><th>mode</th><th>eigenvalue</th><th>frequency [Hz]</th><th>damping ratio</th>"
       "<th></th></tr>\n";
  size_t k = 0;
  for (const SummaryMode& m : summary_modes(at(r, {"modes"}))) {
    ++k;
    o += "<tr><td>" + idx(k) + "</td><td>" + general(m.real, 5) + (m.pair ? " ± " + general(m.imag, 5) + "i" : "") +
         "</td><td>" + general(m.frequency_hz, 5) + "</td><td>" + general(m.damping_ratio, 4) + "</td><td>" +
         (m.pair ? "complex pair" : "real") + (m.stable ? "" : ", unstable") + "</td></tr>\n";
  }
  o += "</table>\n</section>\n";
}

void frequency_section(std::string& o, const json& r) {
  o += "<section id=\"frequency\"><h2>Frequency response</h2>\n";
  const std::optional<StateSpace> id = identified_model(r);
  const std::optional<StateSpace> prior = prior_model(r);
  const json& fr = at(r, {"frequency"});
  if (id && id->dt > 0) {
    const int m = id->num_inputs(), q = id->num_outputs();
    // The uncertainty's grid when it has one (its bands are drawn on it), else the same default grid.
    const json& ub = at(r, {"uncertainty", "frequency_response"});
    std::vector<double> f = numbers(at(ub, {"f"}));
    if (f.empty()) {
      const Eigen::VectorXd g = bode_grid(id->dt, UncertaintyOptions().frequency_points);
      f.assign(g.data(), g.data() + g.size());
    }
    const std::vector<std::string> ys = names(at(r, {"data", "identification", "outputs"}), q, "y");
    const std::vector<std::string> us = names(at(r, {"data", "identification", "inputs"}), m, "u");
    int shown = 0;
    for (int i = 0; i < q; ++i)
      for (int j = 0; j < m && shown < 9; ++j, ++shown) {
        svg::Chart mag, ph;
        mag.title = "Magnitude, " + us[j] + " → " + ys[i];
        ph.title = "Phase, " + us[j] + " → " + ys[i];
        mag.x_label = ph.x_label = "frequency [Hz]";
        mag.y_label = "|G| [dB]";
        ph.y_label = "phase [deg]";
        mag.log_x = ph.log_x = true;
        mag.height = ph.height = 200;
        auto curves = [&](const StateSpace& model, const std::string& name, const char* colour, bool dashed) {
          svg::Series a, p;
          a.name = p.name = name;
          a.color = p.color = colour;
          a.dashed = p.dashed = dashed;
          for (size_t k = 0; k < f.size(); ++k) {
            const std::complex<double> g = model.frequency_response(f[k])(i, j);
            a.x.push_back(f[k]);
            p.x.push_back(f[k]);
            a.y.push_back(20.0 * std::log10(std::max(std::abs(g), 1e-300)));
            p.y.push_back(std::arg(g) * 180.0 / M_PI);
          }
          unwrap_degrees(&p.y);
          mag.series.push_back(a);
          ph.series.push_back(p);
        };
        if (prior && prior->num_inputs() == m && prior->num_outputs() == q) curves(*prior, "prior", kPrior, true);
        curves(*id, "identified", kIdentified, false);
        const size_t ch = static_cast<size_t>(i * m + j);
        // The band on the curve's branch: a whole number of turns added so
        // that its first centre is nearest the curve's first point (the
        // phase is unwrapped from there on both).
        auto add_band = [&](svg::Chart& chart, const json& intervals, double turn) {
          const json& per = row(intervals, ch);
          if (!per.is_array() || per.size() != f.size()) return;
          std::vector<double> lo, hi;
          for (const json& lh : per) {
            const std::vector<double> v = numbers(lh);
            lo.push_back(v.size() == 2 ? v[0] : NAN);
            hi.push_back(v.size() == 2 ? v[1] : NAN);
          }
          const std::vector<double>& curve = chart.series.back().y;
          if (turn > 0 && !curve.empty() && std::isfinite(lo[0] + hi[0] + curve[0])) {
            const double shift = turn * std::round((curve[0] - 0.5 * (lo[0] + hi[0])) / turn);
            for (size_t k = 0; k < lo.size(); ++k) {
              lo[k] += shift;
              hi[k] += shift;
            }
          }
          chart.bands.push_back(band(f, lo, hi));
        };
        add_band(mag, at(ub, {"magnitude_db_interval"}), 0.0);
        add_band(ph, at(ub, {"phase_deg_interval"}), 360.0);
        if (fr.is_object() && at(fr, {"f"}).is_array()) {
          const std::vector<double> ff = numbers(fr["f"]);
          const std::vector<double> re = numbers(row(at(fr, {"measured", "re"}), ch)), im = numbers(row(at(fr, {"measured", "im"}), ch));
          svg::Series a, p;
          a.name = p.name = with_fit("FRF data", at(fr, {"fit_percent"}), ch);
          a.color = p.color = kMeasured;
          a.line = p.line = false;
          a.marker = p.marker = svg::Marker::kDot;
          for (size_t k = 0; k < ff.size() && k < re.size() && k < im.size(); ++k) {
            const std::complex<double> g(re[k], im[k]);
            a.x.push_back(ff[k]);
            p.x.push_back(ff[k]);
            a.y.push_back(20.0 * std::log10(std::max(std::abs(g), 1e-300)));
            p.y.push_back(std::arg(g) * 180.0 / M_PI);
          }
          unwrap_degrees(&p.y);
          mag.series.insert(mag.series.begin(), a);
          ph.series.insert(ph.series.begin(), p);
        }
        o += svg::render(mag) + svg::render(ph);
      }
  } else {
    o += "<p class=\"na\">No discrete model to evaluate.</p>\n";
  }
  if (fr.is_object()) {
    o += "<p>Frequency method: " + text(at(fr, {"source"})) + "; fit per channel ";
    const json& fits = at(fr, {"fit_percent"});
    for (size_t k = 0; fits.is_array() && k < fits.size(); ++k)
      o += (k ? ", " : "") + num(fits[k], "/frequency/fit_percent/" + idx(k), 2, true) + " %";
    o += " (" + text(at(fr, {"fit_definition"})) + ").</p>\n";
  }
  const json& rec = at(r, {"recursive"});
  if (rec.is_object() && at(rec, {"theta"}).is_array()) {
    svg::Chart c;
    c.title = "Recursive estimate of the parameters";
    c.x_label = "t [s]";
    c.y_label = "θ";
    c.height = 280;
    const json& theta = rec["theta"];
    const std::vector<std::string> pn = names(at(rec, {"parameter_names"}), theta.size(), "θ");
    const char* colours[] = {kIdentified, kPrior, kExtended, "#7570b3", "#e7298a", "#66a61e", "#e6ab02", "#a6761d"};
    for (size_t k = 0; k < theta.size() && k < 16; ++k)
      c.series.push_back(series(k < 8 ? pn[k] : "", at(rec, {"t"}), theta[k], colours[k % 8]));
    const json& change = at(rec, {"parameter_change"});
    if (at(change, {"detected"}) == true && at(change, {"change_time_s"}).is_number())
      c.x_rules = {{change["change_time_s"].get<double>(), "detected change", "#b42318"}};
    o += svg::render(c);
    o += "<p>Parameter change: " +
         std::string(at(change, {"detected"}) == true ? "detected at t = " +
                                                            num(at(change, {"change_time_s"}),
                                                                "/recursive/parameter_change/change_time_s", 5, false) +
                                                            " s"
                                                      : "none detected") +
         " (p = " + num(at(change, {"p_value"}), "/recursive/parameter_change/p_value", 3, false) + ").</p>\n";
  }
  o += "</section>\n";
}

}  // namespace loopid::api::report
