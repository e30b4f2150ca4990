#include "api/result_json.hpp"

#include <algorithm>
#include <cmath>

#include "api/model_json.hpp"
#include "api/series_json.hpp"
#include "api/uncertainty_json.hpp"

namespace loopid::api {

namespace {

using nlohmann::json;

std::vector<Eigen::Index> decimation(Eigen::Index n, int max_points) {
  std::vector<Eigen::Index> idx;
  if (n <= 0) return idx;
  const Eigen::Index stride = max_points > 0 ? std::max<Eigen::Index>(1, (n + max_points - 1) / max_points) : 1;
  for (Eigen::Index k = 0; k < n; k += stride) idx.push_back(k);
  return idx;
}

/// Rows of M at the given columns, with `offset(i)` added to row i (when sized).
json traces(const Eigen::MatrixXd& M, const std::vector<Eigen::Index>& idx, const Eigen::VectorXd& offset) {
  json rows = json::array();
  for (Eigen::Index i = 0; i < M.rows(); ++i) {
    const double add = i < offset.size() ? offset(i) : 0.0;
    json row = json::array();
    for (Eigen::Index k : idx) row.push_back(k < M.cols() ? number_json(M(i, k) + add) : json(nullptr));
    rows.push_back(std::move(row));
  }
  return rows;
}

json matrices_json(const std::vector<Eigen::MatrixXd>& seq, std::size_t first, int max_count) {
  json a = json::array();
  for (std::size_t k = first; k < seq.size() && a.size() < static_cast<std::size_t>(std::max(0, max_count)); ++k)
    a.push_back(matrix_json(seq[k]));
  return a;
}

}  // namespace

json residuals_json(const ResidualAnalysis& r) {
  json j;
  j["max_lag"] = r.max_lag;
  j["confidence_95"] = number_json(r.confidence_95);
  j["whiteness_p_value"] = vector_json(r.whiteness_p_value);
  j["independence_p_value"] = vector_json(r.independence_p_value);
  j["autocorrelation"] = matrix_json(r.autocorrelation);
  json cross = json::array();
  for (const auto& per_output : r.cross_correlation) {
    json row = json::array();
    for (const Eigen::VectorXd& c : per_output) row.push_back(vector_json(c));
    cross.push_back(std::move(row));
  }
  j["cross_correlation"] = std::move(cross);
  return j;
}

namespace {

json fits_json(const ValidationResult& v) {
  json j;
  j["simulation"] = to_string(v.simulation);
  j["simulation_reason"] = v.simulation_reason;
  j["controller"] = v.controller_origin.empty() ? json(nullptr) : json(v.controller_origin);
  j["fit_percent"] = vector_json(v.fit_percent);
  j["prediction_fit_percent"] = v.prediction_fit_percent.size() > 0 ? vector_json(v.prediction_fit_percent) : json(nullptr);
  j["input_fit_percent"] = v.simulation == SimulationMode::kClosedLoop ? vector_json(v.input_fit_percent) : json(nullptr);
  j["x0"] = vector_json(v.x0);
  if (!v.message.empty()) j["message"] = v.message;
  return j;
}

/// The point the models are linear about: the operating point when the core
/// reports one, else the removed means.
const DetrendInfo& reference_point(const IdentifyResult& res) {
  const int q = res.model.num_outputs();
  return res.operating_point.y_mean.size() == q && q > 0 ? res.operating_point : res.detrend;
}

json step_response_json(const IdentifyResult& res, const ResultJsonOptions& options) {
  json s;
  const Eigen::VectorXd& y_mean = reference_point(res).y_mean;
  const Eigen::VectorXd& u_mean = reference_point(res).u_mean;
  if (res.has_validation) {
    // Min/max envelopes (api/series_json.hpp), so a long record's peaks stay.
    const ValidationResult& v = res.validation;
    const Eigen::Index N = v.simulated_y.cols();
    const Decimation dec = decimate(N, options.max_points);
    const double dt = options.validation ? options.validation->dt : res.model.dt;
    const double t0 = options.validation ? options.validation->t0 : 0.0;
    s["kind"] = "validation";
    s["t"] = decimated_times(dec, t0, dt);
    describe_decimation(dec, &s);
    const Dataset* data = options.validation;
    const bool measured = data != nullptr && data->y.cols() >= N && data->y.rows() == v.simulated_y.rows();
    auto with_mean = [](const Eigen::MatrixXd& sim, const Eigen::VectorXd& mean) {
      Eigen::MatrixXd out = sim;
      if (mean.size() == out.rows()) out.colwise() += mean;
      return out;
    };
    const Eigen::MatrixXd identified = with_mean(v.simulated_y, y_mean);
    s["measured"] = measured ? decimated_traces(data->y.leftCols(N), dec) : json(nullptr);
    s["identified"] = decimated_traces(identified, dec);
    s["error_identified"] = measured ? decimated_traces(data->y.leftCols(N) - identified, dec) : json(nullptr);
    const bool prior = res.has_prior && res.prior_validation.simulated_y.rows() == identified.rows() &&
                       res.prior_validation.simulated_y.cols() == N;
    s["prior"] = res.has_prior ? decimated_traces(with_mean(res.prior_validation.simulated_y, y_mean), dec) : json(nullptr);
    s["error_prior"] = prior && measured
                           ? decimated_traces(data->y.leftCols(N) - with_mean(res.prior_validation.simulated_y, y_mean), dec)
                           : json(nullptr);
    if (v.simulation == SimulationMode::kClosedLoop) {
      s["input_measured"] = data ? decimated_traces(data->u.leftCols(std::min(N, data->u.cols())), dec) : json(nullptr);
      s["input_identified"] = decimated_traces(with_mean(v.simulated_u, u_mean), dec);
      if (res.has_prior && res.prior_validation.simulated_u.size() > 0)
        s["input_prior"] = decimated_traces(with_mean(res.prior_validation.simulated_u, u_mean), dec);
    }
    return s;
  }
  // No validation data: unit step responses (closed loop where a controller is known).
  s["kind"] = res.step_closed_loop ? "closed_loop_unit_step" : "unit_step";
  const Eigen::Index steps = res.step_identified.empty() ? 0 : res.step_identified.front().cols();
  const auto idx = decimation(steps, options.max_points);
  json t = json::array();
  for (Eigen::Index k : idx) t.push_back(number_json(static_cast<double>(k) * res.model.dt));
  s["t"] = std::move(t);
  s["measured"] = nullptr;
  auto per_input = [&](const std::vector<Eigen::MatrixXd>& steps_by_input) {
    json a = json::array();
    for (const auto& M : steps_by_input) a.push_back(traces(M, idx, Eigen::VectorXd()));
    return a;
  };
  s["identified"] = res.step_identified.empty() ? json(nullptr) : traces(res.step_identified.front(), idx, Eigen::VectorXd());
  s["prior"] = res.step_prior.empty() ? json(nullptr) : traces(res.step_prior.front(), idx, Eigen::VectorXd());
  s["identified_per_input"] = per_input(res.step_identified);
  s["prior_per_input"] = res.step_prior.empty() ? json(nullptr) : per_input(res.step_prior);
  return s;
}

/// The `arx` field of the OKID/OCID chain.
json arx_json(const ArxResult& a) {
  json arx;
  arx["solver"] = a.solver;
  arx["rank"] = a.rank;
  arx["regressors"] = a.regressors;
  arx["rows"] = a.rows;
  arx["rcond"] = number_json(a.rcond);
  arx["residual_covariance"] = matrix_json(a.residual_covariance);
  arx["feedback_regression"] = a.has_feedback;
  arx["rank_limited"] = a.rank_limited;
  arx["offset"] = vector_json(a.offset);
  if (!a.message.empty()) arx["message"] = a.message;
  if (a.has_feedback) arx["feedback_residual_covariance"] = matrix_json(a.feedback_residual_covariance);
  return arx;
}

}  // namespace

json modes_json(const std::vector<Mode>& modes) {
  json a = json::array();
  for (const Mode& m : modes) {
    json j;
    j["eigenvalue"] = json::array({number_json(m.eigenvalue.real()), number_json(m.eigenvalue.imag())});
    j["magnitude"] = number_json(std::abs(m.eigenvalue));
    j["frequency_hz"] = number_json(m.frequency_hz);
    j["damping_ratio"] = number_json(m.damping_ratio);
    j["stable"] = m.stable;
    a.push_back(std::move(j));
  }
  return a;
}

json result_json(const IdentifyResult& res, const ResultJsonOptions& options) {
  json j;
  j["status"] = to_string(res.status);
  if (!res.message.empty()) j["message"] = res.message;
  j["method"] = to_string(res.method);
  j["method_reason"] = res.method_reason;
  json warnings = json::array();
  for (const ResultWarning& w : res.warnings) warnings.push_back({{"code", w.code}, {"detail", w.detail}});
  j["warnings"] = std::move(warnings);
  j["model"] = model_json(res.model);

  // The order is chosen on the Hankel matrix of the system Markov parameters
  // when the core ran that ERA; the model is realised from the stacked [Y Z].
  const bool system_era = res.era_system.hankel_singular_values.size() > 0;
  const EraResult& chooser = system_era ? res.era_system : res.era;
  const Eigen::VectorXd& sv = chooser.hankel_singular_values;
  const Eigen::Index nsv = options.max_singular_values > 0
                               ? std::min<Eigen::Index>(sv.size(), options.max_singular_values)
                               : sv.size();
  j["hankel_singular_values"] = vector_json(sv.head(nsv));
  json hankel = {{"block_rows", chooser.block_rows},
                 {"block_columns", chooser.block_columns},
                 {"markov_sequence", system_era ? "system" : "system+kalman"},
                 {"discount", number_json(chooser.discount)},
                 {"singular_values_total", sv.size()}};
  if (system_era) {
    const Eigen::VectorXd& ssv = res.era.hankel_singular_values;
    hankel["stacked"] = {{"block_rows", res.era.block_rows},
                         {"block_columns", res.era.block_columns},
                         {"markov_sequence", "system+kalman"},
                         {"discount", number_json(res.era.discount)},
                         {"hankel_singular_values",
                          vector_json(ssv.head(std::min<Eigen::Index>(ssv.size(), nsv > 0 ? nsv : ssv.size())))}};
  }
  j["hankel"] = std::move(hankel);

  json candidates = json::array();
  for (const OrderCandidate& c : chooser.candidates)
    candidates.push_back({{"order", c.order}, {"score", number_json(c.score)}, {"hsv_gap", number_json(c.hsv_gap)}});
  j["order_selection"] = {
      {"order", res.model.order()}, {"rule", chooser.order_rule}, {"candidates", candidates}};

  // The methods recursive and frequency run no ARX: `markov_order` and `arx`
  // are null for them, their own facts are in `recursive` / `frequency`.
  const bool ran_arx = res.method != Method::kRecursive && res.method != Method::kFrequency;
  if (ran_arx) {
    json p_candidates = json::array();
    for (const auto& [p, crit] : res.arx.markov_order_candidates)
      p_candidates.push_back({{"p", p}, {"score", number_json(crit)}});
    j["markov_order"] = {{"p", res.arx.markov_order}, {"rule", res.arx.markov_order_rule}, {"candidates", p_candidates}};
  } else {
    j["markov_order"] = nullptr;
  }

  j["modes"] = modes_json(res.modes);

  const int cap = options.max_markov_parameters;
  json markov;
  markov["system"] = matrices_json(res.markov.system, 0, cap);
  markov["kalman"] = matrices_json(res.markov.kalman, 1, cap);
  markov["controller"] = matrices_json(res.markov.controller, 1, cap);
  markov["controller_kalman"] = matrices_json(res.markov.controller_kalman, 1, cap);
  markov["count"] = res.markov.count();
  j["markov_parameters"] = std::move(markov);

  if (res.has_validation) {
    json v = fits_json(res.validation);
    v["step_response"] = step_response_json(res, options);
    v["residuals"] = residuals_json(res.validation.residuals);
    v["residuals"]["of"] = res.model.has_kalman_gain() ? "one-step prediction errors" : "simulation errors";
    if (options.validation) v["samples"] = options.validation->samples();
    if (res.has_prior) {
      json p = fits_json(res.prior_validation);
      p["residuals"] = residuals_json(res.prior_validation.residuals);
      v["prior"] = std::move(p);
    } else {
      v["prior"] = nullptr;
    }
    j["validation"] = std::move(v);
  } else {
    json v;
    v["simulation"] = res.step_closed_loop ? "closed_loop" : "open_loop";
    v["fit_percent"] = nullptr;
    v["prediction_fit_percent"] = nullptr;
    v["input_fit_percent"] = nullptr;
    v["x0"] = nullptr;
    v["residuals"] = nullptr;
    v["step_response"] = step_response_json(res, options);
    j["validation"] = std::move(v);
  }

  json detrend;
  detrend["u_mean"] = vector_json(res.detrend.u_mean);
  detrend["y_mean"] = vector_json(res.detrend.y_mean);
  detrend["r_mean"] = vector_json(res.detrend.r_mean);
  detrend["uf_mean"] = vector_json(res.detrend.uf_mean);
  j["detrend"] = std::move(detrend);
  json op;
  op["u0"] = vector_json(res.operating_point.u_mean);
  op["y0"] = vector_json(res.operating_point.y_mean);
  op["r0"] = vector_json(res.operating_point.r_mean);
  op["uf0"] = vector_json(res.operating_point.uf_mean);
  j["operating_point"] = std::move(op);

  if (res.refinement.status == Status::kNotRun && res.refinement.message.empty()) {
    j["refinement"] = nullptr;
  } else {
    j["refinement"] = {{"status", to_string(res.refinement.status)},
                       {"applied", res.refinement.applied},
                       {"cost_before", number_json(res.refinement.cost_before)},
                       {"cost_after", number_json(res.refinement.cost_after)},
                       {"iterations", res.refinement.iterations},
                       {"samples", res.refinement.samples},
                       {"message", res.refinement.message}};
  }
  j["controller_route"] = res.controller_route.empty() ? json(nullptr) : json(res.controller_route);
  j["controller_fit_residual"] = res.controller_route.empty() ? json(nullptr) : number_json(res.controller_fit_residual);
  j["identified_controller"] =
      res.identified_controller.empty()
          ? json(nullptr)
          : json{{"origin", res.identified_controller.origin}, {"order", res.identified_controller.order()}};

  j["arx"] = ran_arx ? arx_json(res.arx) : json(nullptr);

  j["diagnosis"] = nullptr;
  j["uncertainty"] = uncertainty_json(res, options.validation, options.max_points);
  json timings = json::object();
  for (const auto& [name, ms] : res.timings_ms) timings[name] = number_json(ms);
  j["timings_ms"] = std::move(timings);
  if (!options.spec.is_null()) j["spec"] = options.spec;
  return j;
}


}  // namespace loopid::api

namespace loopid::api {

namespace {

json std_vector_json(const std::vector<double>& v) {
  json a = json::array();
  for (double x : v) a.push_back(number_json(x));
  return a;
}

json mfd_summary_json(const FrequencyFitSummary& s) {
  if (s.fit.degree == 0) return nullptr;
  json j;
  j["degree"] = s.fit.degree;
  j["degree_rule"] = s.degree_rule;
  json cand = json::array();
  for (const auto& [p, c] : s.degree_candidates) cand.push_back({{"p", p}, {"score", number_json(c)}});
  j["degree_candidates"] = std::move(cand);
  j["equation_residual"] = number_json(s.fit.weighted_residual);
  j["rank"] = s.fit.rank;
  j["unknowns"] = s.fit.unknowns;
  j["realized"] = s.ok;
  j["order"] = s.ok ? json(s.model.order()) : json(nullptr);
  j["model_relative_error"] = s.ok ? number_json(s.model_error) : json(nullptr);
  j["canonical_relative_error"] = number_json(s.canonical_error);
  if (!s.message.empty()) j["message"] = s.message;
  return j;
}

json complex_traces(const std::vector<Eigen::MatrixXcd>& G, const std::vector<Eigen::Index>& idx, bool imag) {
  json rows = json::array();
  if (G.empty()) return rows;
  for (Eigen::Index i = 0; i < G.front().rows(); ++i)
    for (Eigen::Index j = 0; j < G.front().cols(); ++j) {
      json row = json::array();
      for (Eigen::Index k : idx) {
        const std::complex<double> g = G[static_cast<std::size_t>(k)](i, j);
        row.push_back(number_json(imag ? g.imag() : g.real()));
      }
      rows.push_back(std::move(row));
    }
  return rows;
}

}  // namespace

json recursive_json(const RecursiveResult& r, double t0, double dt, int max_points) {
  json j;
  const Eigen::Index cols = r.theta_trajectory.cols();
  const auto idx = decimation(cols, max_points);
  json t = json::array();
  for (Eigen::Index k : idx) t.push_back(number_json(t0 + static_cast<double>(r.first_sample + k) * dt));
  j["t"] = std::move(t);
  j["decimation"] = idx.size() > 1 ? idx[1] - idx[0] : 1;
  j["theta"] = traces(r.theta_trajectory, idx, Eigen::VectorXd());
  json names = json::array();
  for (const auto& per_output : r.parameter_names)
    for (const auto& n : per_output) names.push_back(n);
  j["parameter_names"] = std::move(names);
  j["innovation_variance"] = vector_json(r.innovation_variance);
  j["predicted_innovation_variance"] = traces(r.innovation_variance_trajectory, idx, Eigen::VectorXd());
  j["observability_indices"] = r.observability_indices;
  j["observability_indices_rule"] = r.indices_rule;
  j["alpha"] = vector_json(r.alpha);
  j["alpha_poles"] = std_vector_json(r.alpha_poles);
  j["alpha_rule"] = r.alpha_rule;
  j["bandwidth_hz"] = r.bandwidth_hz > 0 ? number_json(r.bandwidth_hz) : json(nullptr);
  j["transient_samples"] = r.transient;
  json q = json::array();
  for (const auto& d : r.process_noise_diagonal) q.push_back(vector_json(d));
  j["Q_diagonal"] = std::move(q);
  j["Q_rule"] = r.q_rule;
  j["memory_samples"] = std::isinf(r.memory) ? json("inf") : (r.memory > 0 ? number_json(r.memory) : json(nullptr));
  j["R"] = vector_json(r.measurement_noise);
  j["R_rule"] = r.r_rule;
  json tb = json::array(), tf = json::array();
  for (const auto& v : r.theta_batch) tb.push_back(vector_json(v));
  for (const auto& v : r.theta_final) tf.push_back(vector_json(v));
  j["theta_batch"] = std::move(tb);
  j["theta_final"] = std::move(tf);
  j["batch_residual_variance"] = vector_json(r.batch_residual_variance);
  j["batch_rank"] = r.batch_rank;
  // The regression's facts (the ARX section's counterparts): per output the
  // free parameters (regressors) next to batch_rank and batch_residual_variance.
  j["solver"] = r.solver;
  json regressors = json::array();
  for (const auto& per_output : r.parameter_names) regressors.push_back(per_output.size());
  j["regressors"] = std::move(regressors);
  j["rows"] = r.rows;
  j["offset"] = vector_json(r.offset);
  j["model_from"] = r.model_from;
  j["instruments"] = to_string(r.instruments);
  j["instruments_rule"] = r.instruments_rule;
  j["instrument_lags"] = r.instrument_lags;
  j["instrument_count"] = r.instrument_count;
  json tr = json::array();
  for (const auto& v : r.theta_refined) tr.push_back(vector_json(v));
  j["theta_refined"] = std::move(tr);
  j["refinement_passes"] = r.refinement_passes;
  j["prefilter_order"] = r.prefilter_order;
  j["refinement_rule"] = r.refinement_rule;
  j["kalman_gain_rule"] = r.kalman_gain_rule;
  j["kalman_criterion_start"] = number_json(r.kalman_cost_start);
  j["kalman_criterion"] = number_json(r.kalman_cost);
  j["A_fixed"] = matrix_json(r.A_fixed);
  j["C_fixed"] = matrix_json(r.C_fixed);
  return j;
}

json parameter_change_json(const ParameterChange& c) {
  json j;
  j["detected"] = c.detected;
  j["change_sample"] = c.change_sample >= 0 ? json(c.change_sample) : json(nullptr);
  j["change_time_s"] = c.change_sample >= 0 ? number_json(c.change_time_s) : json(nullptr);
  j["statistic"] = number_json(c.statistic);
  j["dof"] = c.dof;
  j["p_value"] = number_json(c.p_value);
  j["candidates"] = c.candidates;
  j["residual_correlation_time"] = number_json(c.correlation_time);
  j["gain_ratio"] = c.gain_ratio.size() > 0 ? matrix_json(c.gain_ratio) : json(nullptr);
  j["rule"] = "least-squares change point on the same regressors: (N'/tau) log(RSS_1/RSS_2) ~ chi2(dof), tau the "
              "residual correlation time, Bonferroni over the candidates, detected when p < 1e-3";
  return j;
}

json frequency_json(const FrequencyIdentifyResult& r, int max_points) {
  json j;
  const FrequencyData& d = r.frf;
  const auto idx = decimation(d.f.size(), max_points);
  json f = json::array();
  for (Eigen::Index k : idx) f.push_back(number_json(d.f(k)));
  j["f"] = std::move(f);
  j["decimation"] = idx.size() > 1 ? idx[1] - idx[0] : 1;
  json channels = json::array();
  for (int i = 1; i <= d.num_outputs(); ++i)
    for (int k = 1; k <= d.num_inputs(); ++k) channels.push_back("G" + std::to_string(i) + std::to_string(k));
  j["channels"] = std::move(channels);
  j["measured"] = {{"re", complex_traces(d.G, idx, false)}, {"im", complex_traces(d.G, idx, true)}};
  j["fitted"] = {{"re", complex_traces(r.frequency.fitted, idx, false)},
                 {"im", complex_traces(r.frequency.fitted, idx, true)}};
  j["fit_percent"] = vector_json(r.frequency.fit_percent);
  j["fit_definition"] = "per channel: 100 (1 - ||w (G - G_model)|| / ||w G||) over the data frequencies";
  j["relative_error"] = number_json(r.frequency.relative_error);
  if (d.w.size() > 0) {
    json w = json::array();
    for (Eigen::Index k : idx) w.push_back(number_json(d.w(k)));
    j["weights"] = std::move(w);
  } else {
    j["weights"] = nullptr;
  }
  j["source"] = r.estimated ? "estimated from time data (Welch)" : "frequency-response data";
  if (r.estimated) {
    const WelchResult& w = r.welch;
    j["welch"] = {{"window", w.window},
                  {"segment_length", w.segment_length},
                  {"segments", w.segments},
                  {"overlap", number_json(w.overlap)},
                  {"resolution_hz", number_json(w.resolution_hz)},
                  {"estimator", w.estimator},
                  {"coherence", traces(w.coherence, idx, Eigen::VectorXd())}};
  } else {
    j["welch"] = nullptr;
  }
  j["form"] = to_string(r.frequency.chosen);
  j["form_rule"] = r.frequency.chosen_rule;
  // The chosen fit's facts (the ARX section's counterparts for this method).
  const FrequencyFitSummary& chosen = r.frequency.chosen == MatrixFraction::kLeft ? r.frequency.lmfd : r.frequency.rmfd;
  j["degree"] = chosen.fit.degree;
  j["degree_rule"] = std::string("matrix-fraction degree p of the ") + to_string(r.frequency.chosen) + ": " +
                     chosen.degree_rule;
  json cand = json::array();
  for (const auto& [p, c] : chosen.degree_candidates) cand.push_back({{"p", p}, {"score", number_json(c)}});
  j["degree_candidates"] = std::move(cand);
  j["solver"] = r.frequency.solver;
  j["rank"] = chosen.fit.rank;
  j["unknowns"] = chosen.fit.unknowns;
  j["rows"] = chosen.fit.rows;
  j["lmfd"] = mfd_summary_json(r.frequency.lmfd);
  j["rmfd"] = mfd_summary_json(r.frequency.rmfd);
  j["input_matrices_refit"] = r.frequency.input_matrices_refit;
  j["sk_iterations"] = chosen.sk_iterations;
  j["linear_output_error"] = number_json(chosen.linear_output_error);
  j["sk_output_error"] = number_json(chosen.sk_output_error);
  const FrfRefinement& rf = r.frequency.refinement;
  j["refinement"] = {{"status", to_string(rf.status)},
                     {"applied", rf.applied},
                     {"iterations", rf.iterations},
                     {"error_before", number_json(rf.error_before)},
                     {"error_after", number_json(rf.error_after)},
                     {"parameterization", rf.parameterization},
                     {"stability", rf.stability_rule},
                     {"message", rf.message}};
  return j;
}

}  // namespace loopid::api
