#include "api/uncertainty_json.hpp"

#include "api/model_json.hpp"
#include "api/series_json.hpp"

#include <algorithm>
#include <cmath>

namespace loopid::api {

namespace {

using nlohmann::json;

json interval_json(const Interval& i) {
  return {{"value", number_json(i.value)},
          {"std", number_json(i.std)},
          {"interval", json::array({number_json(i.low), number_json(i.high)})}};
}

// Per channel (row), per frequency (column): [low, high].
json band_json(const Eigen::MatrixXd& low, const Eigen::MatrixXd& high) {
  json out = json::array();
  for (Eigen::Index c = 0; c < low.rows(); ++c) {
    json row = json::array();
    for (Eigen::Index k = 0; k < low.cols(); ++k) row.push_back({number_json(low(c, k)), number_json(high(c, k))});
    out.push_back(std::move(row));
  }
  return out;
}

// The band's edges decimated as the traces are, but as an envelope of the
// band itself: each bucket's two points both carry the bucket's lowest
// `low` and highest `high` (deciminating each edge alone would pair values
// of different samples and could narrow the band below the trace).
void band_traces(const Eigen::MatrixXd& low, const Eigen::MatrixXd& high, const Decimation& d,
                 const Eigen::VectorXd& offset, json* lo_out, json* hi_out) {
  if (!d.envelope()) {
    *lo_out = decimated_traces(low, d, offset);
    *hi_out = decimated_traces(high, d, offset);
    return;
  }
  *lo_out = json::array();
  *hi_out = json::array();
  const Eigen::Index n = std::min({d.samples, low.cols(), high.cols()});
  for (Eigen::Index i = 0; i < low.rows(); ++i) {
    const double add = i < offset.size() ? offset(i) : 0.0;
    json lo_row = json::array(), hi_row = json::array();
    for (Eigen::Index b = 0; b < d.samples; b += d.bucket) {
      const Eigen::Index e = std::min(n, b + d.bucket);
      double lo = HUGE_VAL, hi = -HUGE_VAL;
      for (Eigen::Index k = b; k < e; ++k) {
        if (std::isfinite(low(i, k))) lo = std::min(lo, low(i, k));
        if (std::isfinite(high(i, k))) hi = std::max(hi, high(i, k));
      }
      for (int twice = 0; twice < 2; ++twice) {
        lo_row.push_back(std::isfinite(lo) ? number_json(lo + add) : json(nullptr));
        hi_row.push_back(std::isfinite(hi) ? number_json(hi + add) : json(nullptr));
      }
    }
    lo_out->push_back(std::move(lo_row));
    hi_out->push_back(std::move(hi_row));
  }
}

json order_json(const OrderUncertainty& o) {
  json j;
  j["method"] = o.status == Status::kSuccess ? json(o.method) : json(nullptr);
  j["reason"] = o.reason;
  j["chosen"] = o.chosen;
  j["draws"] = o.draws;
  j["frequency"] = o.status == Status::kSuccess ? number_json(o.frequency) : json(nullptr);
  json counts = json::object();
  for (const auto& [order, count] : o.counts) counts[std::to_string(order)] = count;
  j["counts"] = std::move(counts);
  j["hankel_singular_value_std"] = o.status == Status::kSuccess ? vector_json(o.hsv_std) : json(nullptr);
  return j;
}

}  // namespace

json uncertainty_json(const IdentifyResult& res, const Dataset* validation, int max_points) {
  const ModelUncertainty& u = res.uncertainty;
  json j;
  const bool ok = u.status == Status::kSuccess;
  j["method"] = ok ? json(u.method) : json(nullptr);
  const std::string& reason = u.reason;
  j["reason"] = reason;
  j["covariance_of"] = u.covariance_of;
  j["order"] = order_json(u.order);
  j["ms"] = number_json(u.ms);
  if (!ok) return j;
  const ParameterCovariance& c = u.covariance;
  j["parameters"] = c.parameters;
  j["free_parameters"] = c.free_parameters;
  j["samples"] = c.samples;
  j["window"] = c.window;
  j["lags"] = c.form == CovarianceForm::kSandwich ? json(c.lags) : json(nullptr);
  json modes = json::array();
  for (const ModeUncertainty& m : u.modes)
    modes.push_back({{"frequency_hz", interval_json(m.frequency_hz)}, {"damping_ratio", interval_json(m.damping_ratio)}});
  j["modes"] = std::move(modes);
  if (u.has_dc_gain) {
    const Eigen::MatrixXd half = 1.959963984540054 * u.dc_gain_std;
    j["dc_gain"] = {{"value", matrix_json(u.dc_gain)},
                    {"std", matrix_json(u.dc_gain_std)},
                    {"low", matrix_json(u.dc_gain - half)},
                    {"high", matrix_json(u.dc_gain + half)}};
  } else {
    j["dc_gain"] = nullptr;
  }
  json markov = json::array();
  for (const Eigen::MatrixXd& s : u.markov_std) markov.push_back(matrix_json(s));
  j["markov_parameters"] = {{"system_std", std::move(markov)}};
  const ResponseBand& b = u.frequency_response;
  j["frequency_response"] = {{"f", vector_json(b.f)},
                             {"channels", "output i, input j at index i * inputs + j"},
                             {"magnitude_db_interval", band_json(b.magnitude_db_low, b.magnitude_db_high)},
                             {"phase_deg_interval", band_json(b.phase_deg_low, b.phase_deg_high)}};
  if (!u.step_std.empty()) {
    json steps = json::array();
    for (const Eigen::MatrixXd& s : u.step_std) steps.push_back(matrix_json(s));
    j["step_response"] = {{"kind", u.step_closed_loop ? "closed_loop_unit_step" : "unit_step"}, {"std", std::move(steps)}};
  } else {
    j["step_response"] = nullptr;
  }
  if (u.band_low.cols() > 0) {
    const Decimation dec = decimate(u.band_low.cols(), max_points);
    const double dt = validation != nullptr ? validation->dt : res.model.dt;
    const double t0 = validation != nullptr ? validation->t0 : 0.0;
    const Eigen::VectorXd& y0 = res.operating_point.y_mean.size() == u.band_low.rows() ? res.operating_point.y_mean
                                                                                         : res.detrend.y_mean;
    json band;
    band["samples"] = u.band_low.cols();
    band["t"] = decimated_times(dec, t0, dt);
    describe_decimation(dec, &band);
    band_traces(u.band_low, u.band_high, dec, y0, &band["low"], &band["high"]);
    j["validation_band"] = std::move(band);
  } else {
    j["validation_band"] = nullptr;
  }
  return j;
}

}  // namespace loopid::api
