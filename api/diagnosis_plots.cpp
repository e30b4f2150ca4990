#include "api/diagnosis_plots.hpp"

#include <algorithm>
#include <cmath>
#include <complex>
#include <cstdio>

#include "api/model_json.hpp"
#include "api/result_json.hpp"
#include "api/series_json.hpp"
#include "core/okid/validate.hpp"

namespace loopid::api {

using json = nlohmann::json;

namespace {

struct Frame {
  const Dataset& valid;
  Eigen::Index N;
  double t0, dt;
  Decimation dec;
  json t;
};

std::string short_number(double v) {
  char b[32];
  std::snprintf(b, sizeof b, "%.4g", v);
  return b;
}

std::vector<double> param(const Finding& f, const char* key) {
  const auto it = f.parameters.find(key);
  return it == f.parameters.end() ? std::vector<double>{} : it->second;
}

json plot(const std::string& title, const std::string& x_label, const std::string& y_label) {
  return {{"title", title}, {"x_label", x_label}, {"y_label", y_label}, {"series", json::array()},
          {"x_rules", json::array()}, {"y_rules", json::array()}, {"log_y", false}};
}

json numbers(const Eigen::VectorXd& v) {
  json a = json::array();
  for (Eigen::Index k = 0; k < v.size(); ++k) a.push_back(number_json(v(k)));
  return a;
}

// Averaged periodogram (Bartlett, segments of up to 1024 samples) of each
// row of e in dB, at the segment's DFT frequencies [Hz].
json periodogram(const Eigen::MatrixXd& e, double dt, double mark_hz, const std::string& label) {
  const Eigen::Index N = e.cols();
  const Eigen::Index L = std::min<Eigen::Index>(N, 1024);
  json p = plot("Periodogram of the baseline's residual", "frequency [Hz]", "power [dB]");
  if (L < 8) return p;
  // Bins 1..L/2 (the mean is removed, so bin 0 holds nothing).
  const Eigen::Index bins = L / 2, segments = N / L;
  Eigen::VectorXd f(bins);
  for (Eigen::Index b = 0; b < bins; ++b) f(b) = static_cast<double>(b + 1) / (static_cast<double>(L) * dt);
  p["x"] = numbers(f);
  for (Eigen::Index i = 0; i < e.rows(); ++i) {
    Eigen::VectorXd power = Eigen::VectorXd::Zero(bins);
    for (Eigen::Index s = 0; s < segments; ++s) {
      const Eigen::VectorXd seg = e.row(i).segment(s * L, L).transpose();
      const double mean = seg.mean();
      for (Eigen::Index b = 0; b < bins; ++b) {
        const std::complex<double> w =
            std::polar(1.0, -2.0 * M_PI * static_cast<double>(b + 1) / static_cast<double>(L));
        std::complex<double> z = 1.0, acc = 0.0;
        for (Eigen::Index k = 0; k < L; ++k) {
          acc += (seg(k) - mean) * z;
          z *= w;
        }
        power(b) += std::norm(acc) / static_cast<double>(L * std::max<Eigen::Index>(1, segments));
      }
    }
    for (Eigen::Index b = 0; b < bins; ++b) power(b) = 10.0 * std::log10(std::max(power(b), 1e-300));
    p["series"].push_back({{"name", "output " + std::to_string(i + 1)}, {"y", numbers(power)}});
  }
  if (std::isfinite(mark_hz)) p["x_rules"].push_back({{"at", number_json(mark_hz)}, {"label", label}});
  return p;
}

// The mean of each row of `values` in equal-width bins of `x` between its
// 1st and 99th percentiles (bins with fewer than 5 samples are null).
json binned(const Eigen::VectorXd& x, const Eigen::MatrixXd& values, int bins, json p,
            const std::vector<std::string>& names) {
  std::vector<double> sorted;
  for (Eigen::Index k = 0; k < x.size(); ++k)
    if (std::isfinite(x(k))) sorted.push_back(x(k));
  if (sorted.size() < 20) return p;
  std::sort(sorted.begin(), sorted.end());
  const double lo = sorted[sorted.size() / 100], hi = sorted[sorted.size() - 1 - sorted.size() / 100];
  if (!(hi > lo)) return p;
  Eigen::VectorXd centre(bins);
  for (int b = 0; b < bins; ++b) centre(b) = lo + (b + 0.5) * (hi - lo) / bins;
  p["x"] = numbers(centre);
  for (Eigen::Index i = 0; i < values.rows(); ++i) {
    Eigen::VectorXd sum = Eigen::VectorXd::Zero(bins), count = Eigen::VectorXd::Zero(bins);
    for (Eigen::Index k = 0; k < x.size(); ++k) {
      if (!std::isfinite(x(k)) || !std::isfinite(values(i, k)) || x(k) < lo || x(k) > hi) continue;
      const int b = std::clamp(static_cast<int>((x(k) - lo) / (hi - lo) * bins), 0, bins - 1);
      sum(b) += values(i, k);
      count(b) += 1;
    }
    json y = json::array();
    for (int b = 0; b < bins; ++b) y.push_back(count(b) >= 5 ? number_json(sum(b) / count(b)) : json(nullptr));
    p["series"].push_back({{"name", names.at(static_cast<size_t>(i))}, {"y", y}});
  }
  return p;
}

// A time plot of the rows of M (decimated) named by `names`.
json time_plot(const Frame& fr, const Eigen::MatrixXd& M, const std::vector<std::string>& names, json p) {
  p["x"] = fr.t;
  const json rows = decimated_traces(M, fr.dec);
  for (size_t i = 0; i < rows.size(); ++i) p["series"].push_back({{"name", names.at(i)}, {"y", rows[i]}});
  return p;
}

std::vector<std::string> row_names(const std::vector<std::string>& names, Eigen::Index n, const char* prefix) {
  std::vector<std::string> out;
  for (Eigen::Index i = 0; i < n; ++i)
    out.push_back(static_cast<size_t>(i) < names.size() ? names[static_cast<size_t>(i)]
                                                        : prefix + std::to_string(i + 1));
  return out;
}

json signature(const Finding& f, const Frame& fr, const Eigen::MatrixXd& before, const ExtendedFit& base) {
  const Dataset& v = fr.valid;
  const std::vector<std::string> ys = row_names(v.output_names, before.rows(), "y");
  const std::vector<std::string> us = row_names(v.input_names, v.u.rows(), "u");
  switch (f.cause) {
    case Cause::kMissingMode:
    case Cause::kPeriodicDisturbance: {
      const std::vector<double> hz = param(f, "frequency_hz");
      return periodogram(before, fr.dt, hz.empty() ? NAN : hz[0],
                         (f.cause == Cause::kMissingMode ? "fitted mode " : "fitted line ") +
                             (hz.empty() ? std::string() : short_number(hz[0]) + " Hz"));
    }
    case Cause::kInputDelay: {
      const std::vector<double> samples = param(f, "samples");
      double most = 0;
      for (double s : samples) most = std::max(most, s);
      const int L = std::clamp(static_cast<int>(2 * most + 10), 10, static_cast<int>(fr.N / 4));
      const ResidualAnalysis ra = analyze_residuals(before, v.u.leftCols(fr.N), L);
      json p = plot("Cross-correlation of the baseline's residual with the input", "lag [samples]",
                    "normalised correlation");
      Eigen::VectorXd lags(2 * L + 1);
      for (int k = -L; k <= L; ++k) lags(k + L) = k;
      p["x"] = numbers(lags);
      for (size_t i = 0; i < ra.cross_correlation.size(); ++i)
        for (size_t j = 0; j < ra.cross_correlation[i].size(); ++j)
          p["series"].push_back({{"name", ys[i] + " vs " + us[j]}, {"y", numbers(ra.cross_correlation[i][j])}});
      for (size_t j = 0; j < samples.size(); ++j)
        p["x_rules"].push_back({{"at", samples[j]},
                                {"label", (samples.size() > 1 ? us[j] + ": " : std::string()) + "delay " +
                                              std::to_string(static_cast<int>(samples[j]))}});
      p["y_rules"].push_back({{"at", number_json(ra.confidence_95)}, {"label", "95 %"}});
      p["y_rules"].push_back({{"at", number_json(-ra.confidence_95)}, {"label", ""}});
      return p;
    }
    case Cause::kFriction: {
      const int j = std::clamp(f.model.velocity_output, 0, static_cast<int>(v.y.rows()) - 1);
      Eigen::VectorXd motion = Eigen::VectorXd::Constant(fr.N, NAN);
      for (Eigen::Index k = 1; k < fr.N; ++k) motion(k) = v.y(j, k) - v.y(j, k - 1);
      json p = plot("Mean residual of the baseline against the motion of " + ys[static_cast<size_t>(j)],
                    "measured sample difference of " + ys[static_cast<size_t>(j)], "mean residual");
      p = binned(motion, before, 40, p, ys);
      p["x_rules"].push_back({{"at", 0.0}, {"label", "no motion"}});
      return p;
    }
    case Cause::kGainError: {
      json p = plot("Mean residual of the baseline against its simulated output", "simulated output",
                    "mean residual");
      if (base.signals.y.rows() == before.rows() && before.rows() > 0) {
        // One series per output: its residual against its own simulation.
        for (Eigen::Index i = 0; i < before.rows(); ++i) {
          json pi = binned(base.signals.y.row(i).transpose(), before.row(i), 30, plot("", "", ""),
                           {ys[static_cast<size_t>(i)]});
          if (i == 0) p["x"] = pi["x"];
          if (!pi["series"].empty()) p["series"].push_back(pi["series"][0]);
        }
      }
      return p;
    }
    case Cause::kInputSaturation:
    case Cause::kDeadZone: {
      const bool sat = f.cause == Cause::kInputSaturation;
      const std::vector<double> lim = param(f, sat ? "limit" : "width");
      json p = time_plot(fr, v.u.leftCols(fr.N), us,
                         plot(sat ? "Measured command and the fitted limit" : "Measured command and the fitted dead zone",
                              "t [s]", "command"));
      for (size_t j = 0; j < lim.size(); ++j) {
        const std::string who = lim.size() > 1 ? us[j] + ": " : std::string();
        p["y_rules"].push_back({{"at", number_json(lim[j])}, {"label", who + (sat ? "+limit" : "+width")}});
        p["y_rules"].push_back({{"at", number_json(-lim[j])}, {"label", who + (sat ? "-limit" : "-width")}});
      }
      return p;
    }
    case Cause::kOutputSaturation: {
      json p = time_plot(fr, v.y.leftCols(fr.N), ys, plot("Measured output and the fitted clipping range", "t [s]", "output"));
      for (Eigen::Index i = 0; i < f.model.output_high.size(); ++i) {
        if (std::isfinite(f.model.output_high(i)))
          p["y_rules"].push_back({{"at", number_json(f.model.output_high(i))}, {"label", ys[static_cast<size_t>(i)] + " high"}});
        if (i < f.model.output_low.size() && std::isfinite(f.model.output_low(i)))
          p["y_rules"].push_back({{"at", number_json(f.model.output_low(i))}, {"label", ys[static_cast<size_t>(i)] + " low"}});
      }
      return p;
    }
    case Cause::kTimeVariation: {
      const std::vector<double> at = param(f, "change_time_s");
      json p = time_plot(fr, before, ys, plot("Residual of the baseline and the fitted change time", "t [s]", "residual"));
      if (!at.empty()) {
        const bool inside = at[0] >= fr.t0 && at[0] <= fr.t0 + static_cast<double>(fr.N) * fr.dt;
        if (inside) p["x_rules"].push_back({{"at", at[0]}, {"label", "change"}});
        else p["title"] = "Residual of the baseline (the fitted change, at t = " + short_number(at[0]) +
                          " s, is outside the validation data)";
      }
      return p;
    }
    case Cause::kInputOffset:
    case Cause::kOutputOffset: {
      json p = time_plot(fr, before, ys, plot("Residual of the baseline and its mean", "t [s]", "residual"));
      for (Eigen::Index i = 0; i < before.rows(); ++i)
        p["y_rules"].push_back({{"at", number_json(before.row(i).mean())}, {"label", ys[static_cast<size_t>(i)] + " mean"}});
      return p;
    }
    case Cause::kNone: break;
  }
  return nullptr;
}

}  // namespace

json diagnosis_plots(const DiagnosisResult& d, const StateSpace& baseline, const Dataset& valid,
                     const Controller* controller, Eigen::Index offset, int max_points, const CancelToken* cancel) {
  const Controller* loop = d.simulation == SimulationMode::kClosedLoop ? controller : nullptr;
  const Eigen::Index N = valid.samples();
  Frame fr{valid, N, valid.t0, valid.dt, decimate(N, max_points), json()};
  fr.t = decimated_times(fr.dec, fr.t0, fr.dt);
  json j;
  j["t"] = fr.t;
  describe_decimation(fr.dec, &j);
  const ExtendedFit base = evaluate_extended(baseline_extension(baseline), valid, loop, offset, false, cancel);
  const ExtendedFit ext = evaluate_extended(d.extended_model, valid, loop, offset, false, cancel);
  const Eigen::MatrixXd y = valid.y.leftCols(N);
  auto sized = [&](const Eigen::MatrixXd& M, Eigen::Index rows) { return M.rows() == rows && M.cols() == N; };
  const bool have_base = sized(base.signals.y, y.rows()), have_ext = sized(ext.signals.y, y.rows());
  j["measured"] = decimated_traces(y, fr.dec);
  j["baseline"] = have_base ? decimated_traces(base.signals.y, fr.dec) : json(nullptr);
  j["extended"] = have_ext ? decimated_traces(ext.signals.y, fr.dec) : json(nullptr);
  if (loop != nullptr) {
    const Eigen::MatrixXd u = valid.u.leftCols(N);
    j["input_measured"] = decimated_traces(u, fr.dec);
    j["input_baseline"] = sized(base.signals.u, u.rows()) ? decimated_traces(base.signals.u, fr.dec) : json(nullptr);
    j["input_extended"] = sized(ext.signals.u, u.rows()) ? decimated_traces(ext.signals.u, fr.dec) : json(nullptr);
  }
  const Eigen::MatrixXd before = have_base ? Eigen::MatrixXd(y - base.signals.y) : Eigen::MatrixXd();
  j["residual_before"] = have_base ? decimated_traces(before, fr.dec) : json(nullptr);
  const int max_lag = static_cast<int>(std::clamp<Eigen::Index>(N / 50, 1, 25));
  json tests;
  tests["before"] = have_base ? residuals_json(analyze_residuals(before, valid.u.leftCols(N), max_lag, cancel)) : json(nullptr);
  tests["after"] = have_ext ? residuals_json(analyze_residuals(y - ext.signals.y, valid.u.leftCols(N), max_lag, cancel))
                            : json(nullptr);
  j["residual_tests"] = tests;
  json findings = json::array();
  for (const Finding& f : d.findings) {
    json fj;
    fj["cause"] = to_string(f.cause);
    if (f.cause == Cause::kNone || !have_base) {
      fj["residual_after"] = nullptr;
      fj["signature"] = nullptr;
    } else {
      const ExtendedFit after = evaluate_extended(f.model, valid, loop, offset, false, cancel);
      fj["residual_after"] = sized(after.signals.y, y.rows()) ? decimated_traces(y - after.signals.y, fr.dec) : json(nullptr);
      fj["signature"] = signature(f, fr, before, base);
    }
    findings.push_back(std::move(fj));
  }
  j["findings"] = std::move(findings);
  return j;
}

}  // namespace loopid::api
