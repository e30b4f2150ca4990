// The stages of recursive_estimate (core/methods/recursive.hpp) around the
// instrumental variables: the choice of the instruments and their noise-free
// source, stage 2, and the model from θ with its offsets and fitted K.
#include <algorithm>
#include <cmath>
#include <numeric>
#include <sstream>

#include "core/methods/recursive/stages.hpp"

namespace loopid::recursive_detail {

namespace {

/// Where the stage-2 instruments come from: the noise-free simulation of the
/// current θ driven by `s` (with the fitted feedback law in closed loop).
struct InstrumentSource {
  Eigen::MatrixXd s;
  FeedbackLaw law;
  bool closed_loop = false;
  bool simulate = false;
  std::string rule;
};

/// The noise-free source of the refined instruments (recursive.hpp): in
/// closed loop the feedback law fitted with p = n, else 2n, lags (used only
/// when exact: the controller is LTI), in open loop u itself.
InstrumentSource instrument_source(const Dataset& d, RecursiveInstruments kind, int n, Eigen::Index start,
                                   const CancelToken* cancel) {
  InstrumentSource src;
  src.closed_loop = kind == RecursiveInstruments::kReference;
  src.s = src.closed_loop ? d.reference() : d.u;
  if (!src.closed_loop) {
    src.simulate = true;
    src.rule = "stage-2 instruments: the regressors of the noise-free response of the current model to u";
    return src;
  }
  for (int lags : {n, 2 * n}) {
    src.law = fit_feedback_law(d.u, src.s, d.y, lags, start, cancel);
    if (src.law.exact) break;
  }
  std::ostringstream r;
  if (src.law.exact) {
    src.simulate = true;
    r << "stage-2 instruments: the regressors of the noise-free closed loop of the current model driven by r, the "
         "loop closed by the feedback law u - r fitted on (u, y) with "
      << src.law.lags << " lags (relative residual " << src.law.relative_residual << ")";
  } else {
    r << "stage-2 instruments: the stage-1 projection zeta (the feedback law u - r is not an LTI law of order <= 2n: "
         "relative residual "
      << src.law.relative_residual << ")";
  }
  src.rule = r.str();
  return src;
}

}  // namespace

bool choose_instruments(const RecursiveOptions& options, const Dataset& d, const FreeRegressors& reg, Eigen::Index start,
                        const CancelToken* cancel, RecursiveResult* res, std::vector<Eigen::MatrixXd>* zeta, Eigen::MatrixXd* basis) {
  const bool have_reference = d.has_reference() || d.has_feedback();
  RecursiveInstruments kind = options.instruments;
  std::string why = "given";
  if (kind == RecursiveInstruments::kAuto) {
    kind = have_reference ? RecursiveInstruments::kReference : RecursiveInstruments::kNone;
    why = have_reference ? "auto: the data have a reference (r, or u - u_f), independent of the noise under feedback"
                         : "auto: no reference in the data, plain least squares";
  }
  if (kind == RecursiveInstruments::kReference && !have_reference)
  {
    res->status = Status::kInvalidInput;
    res->message = "instruments = reference needs r or u_f in the data";
    return false;
  }
  res->instruments = kind;
  if (kind == RecursiveInstruments::kNone) {
    res->instruments_rule = why + (why == "given" ? ": plain least squares" : "");
    return true;
  }
  const Eigen::MatrixXd s = kind == RecursiveInstruments::kReference ? d.reference() : d.u;
  Eigen::Index dmax = 0;
  for (const Eigen::MatrixXd& p : reg.phi) dmax = std::max(dmax, p.rows());
  const int ms = static_cast<int>(s.rows());
  const int lags = options.instrument_lags > 0
                       ? options.instrument_lags
                       : std::max<int>(30, static_cast<int>((2 * dmax + ms - 1) / ms));
  *basis = instrument_basis(s, res->alpha_poles, lags, options.detrend, cancel);
  const Eigen::MatrixXd& z = *basis;
  *zeta = projected_instruments(reg, z, start, cancel);
  res->instrument_lags = lags;
  res->instrument_count = static_cast<int>(z.rows());
  std::ostringstream r;
  r << why << "; z(k) = " << lags << " lags of q^nbar/alpha(q) " << (kind == RecursiveInstruments::kReference ? "r" : "u")
    << " per channel" << (options.detrend ? " and 1" : "") << " (" << z.rows() << " instruments"
    << (options.instrument_lags > 0 ? "" : "; lags auto: max(30, ceil(2 d / m))") << "), zeta_i = Gamma_i z the "
    << "projection of phi_i on z (two-stage least squares)";
  res->instruments_rule = r.str();
  return true;
}

void refine_stage(const RecursiveOptions& options, const Dataset& d, const FreeRegressors& reg,
                  const std::vector<Eigen::MatrixXd>& zeta, const std::vector<Eigen::MatrixXd>& phi_full, Eigen::Index start,
                  std::vector<Eigen::VectorXd>* reduced_theta, RecursiveResult* res_ptr, const CancelToken* cancel) {
  RecursiveResult& res = *res_ptr;
  std::vector<Eigen::VectorXd>& reduced = *reduced_theta;
  const int q = d.num_outputs(), m = d.num_inputs();
  if (!zeta.empty() && options.refinement_passes > 0) {
    res.prefilter_order = options.prefilter_order > 0 ? options.prefilter_order : 10;
    const int n = std::accumulate(res.observability_indices.begin(), res.observability_indices.end(), 0);
    const InstrumentSource src = instrument_source(d, res.instruments, n, start, cancel);
    const double y_rms = std::sqrt(d.y.squaredNorm() / static_cast<double>(d.y.size()));
    int simulated = 0;
    auto noise_free = [&](const std::vector<Eigen::VectorXd>& th, std::vector<Eigen::MatrixXd>* z) {
      if (!src.simulate) return false;
      std::vector<Eigen::VectorXd> full;
      for (int i = 0; i < q; ++i)
        full.push_back(reg.scatter(i, phi_full[static_cast<std::size_t>(i)].rows(), th[static_cast<std::size_t>(i)]));
      const StateSpace model = matchable_observable_model(res.observability_indices, res.alpha_poles, m, full, d.dt);
      Eigen::MatrixXd u0, y0;
      if (!simulate_noise_free(model, src.closed_loop ? &src.law : nullptr, src.s, y_rms, &u0, &y0, cancel))
        return false;
      *z = free_regressors(
               matchable_observable_regressors(u0, y0, res.observability_indices, res.alpha_poles, options.detrend, cancel),
               res.observability_indices, m)
               .phi;
      ++simulated;
      return true;
    };
    res.refinement_passes = refine_instruments(reg, zeta, d.y, start, res.prefilter_order, options.refinement_passes,
                                               noise_free, &reduced, &res.refinement_rule, cancel);
    res.refinement_rule += "; " + src.rule + " (" + std::to_string(simulated) + " of the passes simulated)";
    if (res.refinement_passes > 0)
      for (int i = 0; i < q; ++i)
        res.theta_refined.push_back(reg.scatter(i, phi_full[static_cast<std::size_t>(i)].rows(),
                                                reduced[static_cast<std::size_t>(i)]));
  } else {
    res.refinement_rule = zeta.empty() ? "no instruments: no stage 2" : "refinement_passes = 0: stage 1 only";
  }
}

namespace {

/// The constant innovation e0 = (I − G)⁻¹ c of the offsets c_i (G from θ).
Eigen::VectorXd offset_innovation(const std::vector<int>& indices, int m, const std::vector<Eigen::VectorXd>& theta,
                                  const Eigen::VectorXd& c) {
  const int q = static_cast<int>(indices.size());
  Eigen::MatrixXd G = Eigen::MatrixXd::Zero(q, q);
  for (int i = 0; i < q; ++i) {
    const int ni = indices[static_cast<std::size_t>(i)];
    for (int j = 0; j < i; ++j) G(i, j) = theta[static_cast<std::size_t>(i)](static_cast<Eigen::Index>(ni) * (q + m) + j);
  }
  const Eigen::MatrixXd IG = Eigen::MatrixXd::Identity(q, q) - G;
  return IG.triangularView<Eigen::UnitLower>().solve(c);
}

/// K of the model: D(θ), or fitted by Gauss–Newton with the plant fixed. The
/// offsets enter as x+ = Ā x + B u + D(θ) e0 + K ε, y = C̄ x + e0 + ε.
void fit_gain(const RecursiveOptions& options, const Dataset& d, Eigen::Index start, const Eigen::VectorXd& e0,
              const CancelToken* cancel, RecursiveResult* res) {
  constexpr Eigen::Index kWindow = 20000;
  constexpr int kIterations = 20;
  if (!options.estimate_kalman_gain) {
    res->kalman_gain_rule = "K = D(theta), the structure's own predictor (estimate_kalman_gain false)";
    return;
  }
  const GainFit f = fit_kalman_gain(
      d.u, d.y, res->output_injection * e0, e0, start, kWindow, kIterations, &res->model, cancel);
  res->kalman_cost_start = f.cost_start;
  res->kalman_cost = f.cost;
  std::ostringstream s;
  s << "K by Gauss-Newton on log det of the one-step prediction-error covariance with the plant (A, B, C) and the "
       "offsets fixed, from K = D(theta) (predictor A_fixed, stable), over at most "
    << kWindow << " samples: ";
  if (f.improved) s << f.iterations << " step(s), criterion " << f.cost_start << " -> " << f.cost;
  else s << "no step lowered the criterion (noise-free data, or D(theta) already optimal): K = D(theta)";
  res->kalman_gain_rule = s.str();
}

}  // namespace

void model_from_theta(const RecursiveOptions& options, const Dataset& d, Eigen::Index start, const CancelToken* cancel,
                      RecursiveResult* res) {
  const int m = d.num_inputs();
  const int q = static_cast<int>(res->observability_indices.size());
  const int n = std::accumulate(res->observability_indices.begin(), res->observability_indices.end(), 0);
  const bool refined = !res->theta_refined.empty();
  const std::vector<Eigen::VectorXd>& chosen =
      options.model_from_batch ? (refined ? res->theta_refined : res->theta_batch) : res->theta_final;
  if (!options.model_from_batch) res->model_from = "final Kalman-filter estimate theta(N-1)";
  else if (refined) res->model_from = "batch: stage-2 refined instrumental variables (theta_refined)";
  else if (res->instruments != RecursiveInstruments::kNone) res->model_from = "batch: stage-1 instrumental variables (theta_batch)";
  else res->model_from = "batch least squares on the regressors";
  res->model = matchable_observable_model(res->observability_indices, res->alpha_poles, m, chosen, d.dt);
  res->output_injection = res->model.K;
  matchable_observable_pair(res->observability_indices, res->alpha_poles, &res->A_fixed, &res->C_fixed);
  res->offset = Eigen::VectorXd::Zero(q);
  if (options.detrend)
    for (int i = 0; i < q; ++i) res->offset(i) = chosen[static_cast<std::size_t>(i)](chosen[static_cast<std::size_t>(i)].size() - 1);
  // Equilibrium: the offsets c enter like a constant innovation e0 = (I − G)⁻¹ c,
  // so y0 − ȳ = (I + C̄ (I − Ā)⁻¹ D(θ)) e0 (D(θ), not the fitted K).
  res->y_equilibrium = Eigen::VectorXd::Zero(q);
  Eigen::VectorXd e0 = Eigen::VectorXd::Zero(q);
  if (options.detrend) {
    e0 = offset_innovation(res->observability_indices, m, chosen, res->offset);
    Eigen::FullPivLU<Eigen::MatrixXd> lu(Eigen::MatrixXd::Identity(n, n) - res->model.A);
    if (lu.isInvertible()) {
      const Eigen::VectorXd y0 = e0 + res->model.C * lu.solve(res->output_injection * e0);
      if (y0.allFinite()) res->y_equilibrium = y0;
    }
  }
  fit_gain(options, d, start, e0, cancel, res);
}

}  // namespace loopid::recursive_detail
