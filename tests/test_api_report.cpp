// The report page (api/report.hpp) from real jobs: every section, plots that
// hold data, the printed numbers equal to the result JSON's at the printed
// precision, escaping of user strings, and the size of a long record's page.

#include <catch2/catch.hpp>
#include <cmath>
#include <complex>
#include <string>

#include "api/job.hpp"
#include "api/model_json.hpp"
#include "api/report.hpp"
#include "api/svg_chart.hpp"
#include "core/okid/uncertainty.hpp"
#include "support/closed_loop.hpp"
#include "support/signals_json.hpp"

using nlohmann::json;
using loopid::testing::signals_json;

namespace {

size_t count(const std::string& s, const std::string& what) {
  size_t n = 0;
  for (size_t at = s.find(what); at != std::string::npos; at = s.find(what, at + 1)) ++n;
  return n;
}

// The value of attribute `name` in the tag that starts at `tag` (empty when absent).
std::string attribute(const std::string& html, size_t tag, const std::string& name) {
  const size_t end = html.find('>', tag);
  const size_t at = html.find(" " + name + "=\"", tag);
  if (at == std::string::npos || at > end) return "";
  const size_t from = at + name.size() + 3;
  return html.substr(from, html.find('"', from) - from);
}

// Every number the page prints from the result (class="num") against the
// JSON value at its data-path: within half a unit of the last printed digit.
// Returns the count checked; a mismatch fails a CHECK naming the path.
// (Plain string search: std::regex trips GCC 12's maybe-uninitialized
// warning in the sanitizer build.)
int check_numbers(const std::string& html, const json& result) {
  int checked = 0;
  const std::string open = "<span class=\"num\"";
  for (size_t at = html.find(open); at != std::string::npos; at = html.find(open, at + 1)) {
    const std::string path = attribute(html, at, "data-path"), format = attribute(html, at, "data-format");
    const int digits = std::stoi(attribute(html, at, "data-digits"));
    const size_t text = html.find('>', at) + 1;
    const std::string printed = html.substr(text, html.find('<', text) - text);
    INFO("data-path " << path << " printed '" << printed << "'");
    const json& value = result.at(json::json_pointer(path));
    REQUIRE(value.is_number());
    const double v = value.get<double>(), p = std::stod(printed);
    // %.{d}f rounds to 10^-d; %.{d}g to d significant digits.
    const double tol = format == "fixed" ? 0.5 * std::pow(10.0, -digits) * (1 + 1e-9)
                                         : 0.5 * std::pow(10.0, 1 - digits) * std::abs(v) * (1 + 1e-9) + 1e-300;
    CHECK(std::abs(p - v) <= tol);
    ++checked;
  }
  return checked;
}

// Every series drawn holds points; returns the number of series.
int check_series(const std::string& html) {
  int n = 0;
  const std::string open = "<g class=\"series\"";
  for (size_t at = html.find(open); at != std::string::npos; at = html.find(open, at + 1)) {
    CHECK(std::stoi(attribute(html, at, "data-points")) > 0);
    ++n;
  }
  CHECK(count(html, "no finite data") == 0);
  return n;
}

// Every band drawn holds points; returns the number of bands.
int check_bands(const std::string& html) {
  int n = 0;
  const std::string open = "<g class=\"band\"";
  for (size_t at = html.find(open); at != std::string::npos; at = html.find(open, at + 1)) {
    CHECK(std::stoi(attribute(html, at, "data-points")) > 0);
    ++n;
  }
  return n;
}

// The uncertainty's FRF band is on the grid the page draws, and holds the
// identified model's magnitude and phase (unwrapped from the grid's first
// point, as the page draws it) at every point.
void check_frequency_band(const json& r) {
  const json& band = r["uncertainty"]["frequency_response"];
  const loopid::StateSpace model = loopid::api::parse_model(r["model"], "model");
  const Eigen::VectorXd grid = loopid::bode_grid(model.dt, loopid::UncertaintyOptions().frequency_points);
  REQUIRE(band["f"].size() == static_cast<size_t>(grid.size()));
  const int m = model.num_inputs();
  for (size_t c = 0; c < band["magnitude_db_interval"].size(); ++c) {
    double last = 0.0, shift = 0.0;
    for (size_t k = 0; k < band["f"].size(); ++k) {
      const double f = band["f"][k].get<double>();
      CHECK(f == Approx(grid(static_cast<Eigen::Index>(k))).epsilon(1e-12));
      const std::complex<double> g = model.frequency_response(f)(static_cast<Eigen::Index>(c) / m, static_cast<Eigen::Index>(c) % m);
      const double db = 20.0 * std::log10(std::abs(g));
      double ph = std::arg(g) * 180.0 / M_PI;
      if (k > 0) shift -= 360.0 * std::round((ph + shift - last) / 360.0);
      ph += shift;
      last = ph;
      const json& mi = band["magnitude_db_interval"][c][k];
      const json& pi = band["phase_deg_interval"][c][k];
      // The interval is value ± 1.96 std around the same model's value: 1e-9 dB/deg of rounding.
      CHECK(mi[0].get<double>() <= db + 1e-9);
      CHECK(db <= mi[1].get<double>() + 1e-9);
      CHECK(pi[0].get<double>() <= ph + 1e-9);
      CHECK(ph <= pi[1].get<double>() + 1e-9);
    }
  }
}

json job_result(const json& spec) { return loopid::api::run_job(loopid::api::parse_job_spec(spec)); }

std::string page(const json& result) {
  loopid::api::ReportJob job;
  job.title = "test";
  job.status = "succeeded";
  return loopid::api::render_report(job, result, nullptr);
}

void check_page(const std::string& html, const json& r, int min_series) {
  for (const char* id : {"compare", "diagnosis", "order", "residuals", "poles", "frequency", "model"})
    CHECK(html.find(std::string("<section id=\"") + id + "\"") != std::string::npos);
  CHECK(html.find("<script") == std::string::npos);
  CHECK(html.find("http://") == html.find("http://www.w3.org/2000/svg"));  // no remote reference but the SVG namespace
  CHECK(html.find("https://") == std::string::npos);
  CHECK(check_series(html) >= min_series);
  CHECK(check_numbers(html, r) >= 3);
}

}  // namespace

TEST_CASE("report page: SISO closed loop with a prior and its diagnosis", "[api][report]") {
  // A prior whose input gain is 20 % low: the diagnosis names gain_error and
  // the page draws its evidence (residual before/after, the signature).
  loopid::testing::ExperimentOptions eo;
  eo.samples = 4000;
  eo.process_noise = 0.02;
  eo.measurement_noise = 0.02;
  const auto ex = loopid::testing::make_experiment(loopid::testing::siso_stable(4), eo, 21);
  loopid::StateSpace prior = ex.truth.plant;
  prior.B *= 0.8;
  const json r = job_result({{"dataset", signals_json(ex.data)}, {"prior_model", {{"model", loopid::api::model_json(prior)}}}});
  REQUIRE(r["diagnosis"].is_object());
  const std::string html = page(r);
  check_page(html, r, 12);
  // Shaded 95 % bands: the validation simulation's (and its first tenth's
  // detail), the magnitude's and the phase's.
  CHECK(check_bands(html) == 4);
  CHECK(html.find(">identified 95 %</text>") != std::string::npos);
  check_frequency_band(r);
  CHECK(html.find(">prior (fit ") != std::string::npos);
  CHECK(html.find(">extended (fit ") != std::string::npos);
  CHECK(html.find("before and after the ") != std::string::npos);
  // The findings table lists every finding of the JSON, in order.
  size_t at = html.find("<table class=\"findings\">");
  for (const json& f : r["diagnosis"]["findings"]) {
    at = html.find("<td class=\"cause\">" + f["cause"].get<std::string>() + "</td>", at);
    CHECK(at != std::string::npos);
  }
  // The plots of the diagnosis are min/max envelopes of at most 2000 points.
  CHECK(r["diagnosis"]["plots"]["t"].size() <= 2000);
}

TEST_CASE("report page: 2x2, unstable, recursive and frequency jobs", "[api][report]") {
  loopid::testing::ExperimentOptions eo;
  eo.samples = 3000;
  const auto mimo = loopid::testing::make_experiment(loopid::testing::mimo_2x2(4), eo, 5);
  const auto unstable = loopid::testing::make_experiment(loopid::testing::siso_unstable(4), eo, 6);
  struct Case {
    const char* name;
    json spec;
    int min_series;
  };
  const Case cases[] = {
      {"2x2", {{"dataset", signals_json(mimo.data)}}, 20},
      {"unstable", {{"dataset", signals_json(unstable.data)}}, 8},
      {"recursive", {{"dataset", signals_json(unstable.data)}, {"method", "recursive"}}, 8},
      {"frequency", {{"dataset", signals_json(mimo.data)}, {"method", "frequency"}}, 20},
  };
  for (const Case& c : cases) {
    INFO(c.name);
    const json r = job_result(c.spec);
    const std::string html = page(r);
    check_page(html, r, c.min_series);
    if (std::string(c.name) == "recursive") CHECK(html.find("Recursive estimate of the parameters") != std::string::npos);
    if (std::string(c.name) == "frequency") CHECK(html.find("FRF data (fit ") != std::string::npos);
    if (std::string(c.name) == "2x2" || std::string(c.name) == "frequency") {
      CHECK(count(html, "aria-label=\"Magnitude, ") == 4);
      // Magnitude and phase of 4 channels, the validation band of 2 outputs and their details.
      CHECK(check_bands(html) == 12);
      check_frequency_band(r);
    }
    // SISO: magnitude, phase, the validation band and its detail (the
    // recursive method's refined model carries the same covariance).
    if (std::string(c.name) == "unstable" || std::string(c.name) == "recursive") CHECK(check_bands(html) == 4);
  }
}

TEST_CASE("report page: the step response without validation data carries its band", "[api][report]") {
  // A hand-made result: a first-order step and its std; the band is
  // identified ± 1.96 std at each step.
  json t = json::array(), y = json::array(), sd = json::array();
  for (int k = 0; k < 50; ++k) {
    t.push_back(0.1 * k);
    y.push_back(1.0 - std::pow(0.9, k + 1));
    sd.push_back(0.01 * k);
  }
  const json r = {{"model", {{"order", 1}, {"dt", 0.1}, {"A", {{0.9}}}, {"B", {{0.1}}}, {"C", {{1.0}}}, {"D", {{0.0}}}}},
                  {"validation", {{"step_response", {{"kind", "unit_step"}, {"t", t}, {"identified", {y}}}}}},
                  {"uncertainty", {{"step_response", {{"kind", "unit_step"}, {"std", {{sd}}}}}}}};
  loopid::api::ReportJob job;
  job.status = "succeeded";
  const std::string html = loopid::api::render_report(job, r, nullptr);
  const size_t compare = html.find("<section id=\"compare\"");
  const size_t at = html.find("<g class=\"band\"", compare);
  REQUIRE(at != std::string::npos);
  CHECK(at < html.find("</section>", compare));
  CHECK(attribute(html, at, "data-points") == "50");
  // A band of another kind (the closed loop's) is not drawn on the open-loop step.
  json other = r;
  other["uncertainty"]["step_response"]["kind"] = "closed_loop_unit_step";
  const std::string html2 = loopid::api::render_report(job, other, nullptr);
  CHECK(html2.find("<g class=\"band\"", html2.find("<section id=\"compare\"")) > html2.find("</section>", html2.find("<section id=\"compare\"")));
}

TEST_CASE("report page escapes every string from the user", "[api][report]") {
  const std::string evil = "<script>alert(1)</script>";
  json r = {{"method", evil},
            {"method_reason", "\" onload=\"x"},
            {"model", {{"order", 1}, {"dt", 0.1}, {"A", {{0.5}}}, {"B", {{1.0}}}, {"C", {{1.0}}}, {"D", {{0.0}}}}},
            {"hankel_singular_values", {1.5, 0.25}},
            {"data", {{"validation", {{"outputs", {evil}}, {"inputs", {"<img src=x>"}}}}}},
            {"validation",
             {{"fit_percent", {93.5}},
              {"simulation", "open_loop"},
              {"step_response", {{"kind", "validation"}, {"t", {0, 0.1, 0.2}}, {"measured", {{1, 2, 3}}},
                                 {"identified", {{1, 2, 2.5}}}, {"error_identified", {{0, 0, 0.5}}}}}}}};
  loopid::api::ReportJob job;
  job.id = "job_<b>";
  job.title = evil;
  job.status = "succeeded";
  const std::string html = loopid::api::render_report(job, r, {{"title", "x\" onload=\"y"}, {"detail", "<img src=x>"}});
  CHECK(html.find("<script") == std::string::npos);
  CHECK(html.find("&lt;script&gt;alert(1)&lt;/script&gt;") != std::string::npos);
  CHECK(html.find("\" onload=") == std::string::npos);
  CHECK(html.find("<img") == std::string::npos);
  CHECK(html.find("<b>") == std::string::npos);
  // A failed job says why it stopped.
  job.status = "failed";
  const std::string failed = loopid::api::render_report(
      job, nullptr, {{"title", "Bad input"}, {"detail", "no excitation"}, {"errors", {{{"field", "u1"}, {"line", 3}, {"message", "constant"}}}}});
  CHECK(failed.find("Why the job stopped") != std::string::npos);
  CHECK(failed.find("no excitation") != std::string::npos);
  CHECK(failed.find("line 3") != std::string::npos);
}

TEST_CASE("report page of a 1e6-sample job stays under 2 MB and keeps the peaks", "[api][report][long]") {
  // 1e6 samples of a 2-state SISO loop; one sample of the output is raised by
  // 50 standard deviations: the min/max envelope must keep it in the trace.
  loopid::testing::ExperimentOptions eo;
  eo.samples = 1000000;
  auto ex = loopid::testing::make_experiment(loopid::testing::siso_stable(2), eo, 3);
  const Eigen::Index spike = 987654;  // in the held-out 30 %
  const double sd = std::sqrt((ex.data.y.array() - ex.data.y.mean()).square().mean());
  ex.data.y(0, spike) += 50 * sd;
  const json r = job_result({{"dataset", signals_json(ex.data)}, {"diagnose", false}});
  const json& sr = r["validation"]["step_response"];
  CHECK(sr["envelope"] == "min_max");
  double peak = -1e300;
  for (const json& v : sr["measured"][0])
    if (v.is_number()) peak = std::max(peak, v.get<double>());
  CHECK(peak == Approx(ex.data.y(0, spike)).epsilon(1e-12));
  // The validation band of a long record is an envelope of the band: each
  // bucket's two points carry its lowest low and highest high.
  const json& vb = r["uncertainty"]["validation_band"];
  REQUIRE(vb["envelope"] == "min_max");
  REQUIRE(vb["low"][0].size() == vb["high"][0].size());
  for (size_t k = 0; k + 1 < vb["low"][0].size(); k += 2) {
    CHECK(vb["low"][0][k] == vb["low"][0][k + 1]);
    CHECK(vb["high"][0][k] == vb["high"][0][k + 1]);
    CHECK(vb["low"][0][k].get<double>() < vb["high"][0][k].get<double>());
  }
  const std::string html = page(r);
  INFO("page bytes " << html.size());
  CHECK(html.size() < 2u * 1024u * 1024u);
  check_page(html, r, 6);
}

TEST_CASE("svg chart: a band is reduced per pixel column and broken at non-finite values", "[api][report]") {
  loopid::api::svg::Chart c;
  loopid::api::svg::Band b;
  for (int k = 0; k < 50000; ++k) {
    b.x.push_back(k);
    b.low.push_back(-1.0 - 0.5 * std::sin(0.001 * k));
    b.high.push_back(1.0 + 0.5 * std::sin(0.001 * k));
  }
  b.high[20000] = 5.0;  // a one-sample peak of the upper edge fixes the y axis's top
  b.low[30000] = NAN;   // breaks the band in two
  c.bands.push_back(b);
  const std::string svg = loopid::api::svg::render(c);
  const size_t at = svg.find("<g class=\"band\"");
  REQUIRE(at != std::string::npos);
  const int points = std::stoi(attribute(svg, at, "data-points"));
  CHECK(points > 600);  // about one per pixel column of the 682-pixel plot
  CHECK(points <= 700);
  const size_t path = svg.find("<path d=\"", at) + 9;
  const std::string d = svg.substr(path, svg.find('"', path) - path);
  CHECK(count(d, "M") == 2);
  CHECK(count(d, "Z") == 2);
  // The peak is drawn: some vertex sits at the plot's top (y = 26 px, the axis padded above 5).
  double top = 1e9;
  for (size_t k = d.find(' '); k != std::string::npos; k = d.find(' ', k + 1)) top = std::min(top, std::stod(d.substr(k + 1)));
  const double y5 = top;
  CHECK(y5 < 40.0);
}

TEST_CASE("svg chart: escaping of text and attribute values", "[api][report]") {
  CHECK(loopid::api::svg::escape("<a href=\"x\">&'</a>") == "&lt;a href=&quot;x&quot;&gt;&amp;&#39;&lt;/a&gt;");
}

TEST_CASE("svg chart: a long series is drawn from its per-column extremes", "[api][report]") {
  std::vector<double> x(100000), y(100000);
  for (size_t k = 0; k < x.size(); ++k) {
    x[k] = static_cast<double>(k);
    y[k] = std::sin(0.001 * static_cast<double>(k));
  }
  y[54321] = 9.0;
  const std::vector<size_t> keep = loopid::api::svg::column_envelope(x, y, 700, false);
  CHECK(keep.size() <= 4 * 701);
  CHECK(std::find(keep.begin(), keep.end(), size_t{54321}) != keep.end());
  CHECK(std::is_sorted(keep.begin(), keep.end()));
}
