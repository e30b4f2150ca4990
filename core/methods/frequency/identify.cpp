// identify_frequency of core/methods/frequency.hpp: per form the degree, the
// fit, ERA on its Markov parameters and the refit of B, D; the better form kept.
#include <algorithm>
#include <cmath>
#include <limits>
#include <sstream>

#include "core/methods/frequency.hpp"
#include "core/methods/frequency/detail.hpp"
#include "core/model/checks.hpp"

namespace loopid {

using frequency_detail::cd;
using frequency_detail::weight;

// ---- SSFD pipeline ------------------------------------------------------------

bool FrequencyOptions::is_valid(std::string* why) const {
  OptionCheck check;
  check.nested("era", era);
  check.that(degree >= 0, "degree", degree, ">= 0 (0 = auto)");
  return check.result(why);
}

namespace {

/// Weighted LS refit of B, D with A, C fixed: G(z_k) = C (z_k I − A)⁻¹ B + D.
bool refit_b_d(const FrequencyData& data, bool feedthrough, StateSpace* model, const CancelToken* cancel) {
  const Eigen::Index K = data.f.size();
  const int q = data.num_outputs(), m = data.num_inputs();
  const Eigen::Index n = model->order();
  const Eigen::Index d = n + (feedthrough ? q : 0);
  Eigen::MatrixXd X(2 * K * q, d), Y(2 * K * q, m);
  const Eigen::MatrixXcd I = Eigen::MatrixXcd::Identity(n, n);
  const Eigen::MatrixXcd Ac = model->A.cast<cd>();
  CancelPoller poller(cancel, "B, D refit to the FRF");
  for (Eigen::Index k = 0; k < K; ++k) {
    poller.work(8.0 / 3.0 * static_cast<double>(n * n * n) + 4.0 * static_cast<double>(n * n * q));
    const double wk = weight(data, k);
    const cd z = frequency_detail::unit_circle_point(data, k);
    // F = C (zI − A)⁻¹: solve (zI − A)ᵀ Fᵀ = Cᵀ.
    const Eigen::MatrixXcd F =
        Eigen::PartialPivLU<Eigen::MatrixXcd>((z * I - Ac).transpose()).solve(model->C.cast<cd>().transpose()).transpose();
    const Eigen::MatrixXcd& G = data.G[static_cast<std::size_t>(k)];
    const Eigen::Index r = 2 * k * q;
    X.block(r, 0, q, n) = wk * F.real();
    X.block(r + q, 0, q, n) = wk * F.imag();
    if (feedthrough) {
      X.block(r, n, q, q) = wk * Eigen::MatrixXd::Identity(q, q);
      X.block(r + q, n, q, q).setZero();
    }
    Y.middleRows(r, q) = wk * G.real();
    Y.middleRows(r + q, q) = wk * G.imag();
  }
  if (!X.allFinite()) return false;
  Eigen::VectorXd sc = X.colwise().norm().transpose();
  for (Eigen::Index i = 0; i < sc.size(); ++i)
    if (!(sc(i) > 0)) sc(i) = 1.0;
  Eigen::ColPivHouseholderQR<Eigen::MatrixXd> qr(X * sc.cwiseInverse().asDiagonal());
  const Eigen::MatrixXd T = sc.cwiseInverse().asDiagonal() * qr.solve(Y);
  if (!T.allFinite()) return false;
  model->B = T.topRows(n);
  model->D = feedthrough ? Eigen::MatrixXd(T.bottomRows(q)) : Eigen::MatrixXd::Zero(q, m);
  return true;
}

/// Unknowns per right-hand side of a degree-p fit (rows of Θ̄ᵀ or Θ).
int unknowns_per_column(MatrixFraction form, int p, int q, int m) {
  return form == MatrixFraction::kLeft ? p * q + (p + 1) * m : p * m + (p + 1) * q;
}

/// The fit of one form at the given degree, or the degree in p_min … p_max
/// minimising K' log(RSS_p / K') + 2 · unknowns (the smallest with an exact
/// fit, when one is). Sets s->fit, degree_candidates and degree_rule; false
/// (with s->message) when a given degree has more unknowns than equations.
bool choose_degree(const FrequencyData& data, MatrixFraction form, const FrequencyOptions& options,
                   const CancelToken* cancel, FrequencyFitSummary* s) {
  const int q = data.num_outputs(), m = data.num_inputs();
  const Eigen::Index K = data.f.size();
  const bool left = form == MatrixFraction::kLeft;
  const int rows_dim = left ? q : m;  // the degree multiplies this dimension in the McMillan bound
  const int per = left ? m : q, rhs = left ? q : m;
  const double equations = 2.0 * static_cast<double>(K) * per;
  const int n_target = options.era.order > 0 ? options.era.order : options.era.max_order;
  if (options.degree > 0) {
    const int d = unknowns_per_column(form, options.degree, q, m);
    if (d > equations) {
      std::ostringstream why;
      why << to_string(form) << " degree p = " << options.degree << " has " << d
          << " unknowns per column, more than the " << equations << " real equations of " << K << " frequencies";
      s->message = why.str();
      return false;
    }
    s->fit = fit_matrix_fraction(data, form, options.degree);
    s->degree_rule = "given";
    return true;
  }
  const int p_max_order = (n_target + rows_dim - 1) / rows_dim;
  int p_max = p_max_order;
  // At least twice as many real equations (per right-hand side) as unknowns.
  while (p_max > 1 && unknowns_per_column(form, p_max, q, m) * 2 > equations) --p_max;
  if (p_max < 1) p_max = 1;
  const int p_min = options.era.order > 0 ? std::min(p_max, (options.era.order + rows_dim - 1) / rows_dim) : 1;
  double best = std::numeric_limits<double>::infinity();
  std::ostringstream why;
  const double Kp = equations * rhs;
  for (int p = p_min; p <= p_max; ++p) {
    check_cancel(cancel);
    MfdFit f = fit_matrix_fraction(data, form, p);
    const double rss = std::max(f.weighted_residual * f.weighted_residual, 1e-300);
    const double crit = Kp * std::log(rss / Kp) + 2.0 * f.unknowns;
    s->degree_candidates.emplace_back(p, crit);
    const bool exact = f.weighted_residual < 1e-10;
    if (crit < best || exact) {
      best = crit;
      s->fit = f;
    }
    if (exact) {
      why << "smallest p in " << p_min << ".." << p_max << " with an exact fit (relative residual "
          << f.weighted_residual << " < 1e-10)";
      break;
    }
  }
  if (why.str().empty())
    why << "minimum of K' log(RSS/K') + 2 x unknowns over p = " << p_min << ".." << p_max << " (K' = " << Kp
        << " real equations)";
  s->degree_rule = why.str();
  return true;
}

/// ERA on the Markov parameters of s->fit, D = Y_0 (or 0), the optional refit
/// of B and D, and the errors of the model and of the canonical realisation.
void realise(const FrequencyData& data, const FrequencyOptions& options, bool estimate_feedthrough,
             const CancelToken* cancel, FrequencyFitSummary* s) {
  const int q = data.num_outputs(), m = data.num_inputs();
  const int rows_dim = s->fit.form == MatrixFraction::kLeft ? q : m;
  const int p = s->fit.degree;
  // ERA on the system Markov parameters Y_1 …; the McMillan degree of the fit is ≤ p·rows_dim.
  EraOptions eo = options.era;
  eo.max_order = std::max(1, std::min(eo.max_order, p * rows_dim));
  const int n_cap = eo.order > 0 ? eo.order : eo.max_order;
  const int blocks = std::max((n_cap + q) / q + 1, (n_cap + m) / m + 1);
  const int count = std::max({2 * p + 2, 2 * blocks + 2, 40});
  const std::vector<Eigen::MatrixXd> markov = mfd_markov(s->fit, count);
  s->era = era(markov, eo);
  if (s->era.status != Status::kSuccess) {
    s->message = s->era.message;
    return;
  }
  s->model.dt = data.dt;
  s->model.A = s->era.A;
  s->model.B = s->era.Bw;
  s->model.C = s->era.C;
  s->model.D = estimate_feedthrough ? markov[0] : Eigen::MatrixXd::Zero(q, m);
  const double before = frf_relative_error(data, frequency_response(s->model, data.f, cancel));
  if (options.refit_input_matrices) {
    StateSpace refit = s->model;
    if (refit_b_d(data, estimate_feedthrough, &refit, cancel)) {
      const double after = frf_relative_error(data, frequency_response(refit, data.f, cancel));
      if (after <= before) s->model = refit;
    }
  }
  s->model_error = frf_relative_error(data, frequency_response(s->model, data.f, cancel));
  const StateSpace canon = canonical_realization(s->fit, data.dt);
  s->canonical_error = frf_relative_error(data, frequency_response(canon, data.f, cancel));
  s->ok = s->model.A.allFinite() && s->model.B.allFinite() && std::isfinite(s->model_error);
  if (!s->ok) s->message = "the realisation is not finite";
}

FrequencyFitSummary fit_form(const FrequencyData& data, MatrixFraction form, const FrequencyOptions& options,
                             bool estimate_feedthrough, const CancelToken* cancel) {
  FrequencyFitSummary s;
  if (choose_degree(data, form, options, cancel, &s)) realise(data, options, estimate_feedthrough, cancel, &s);
  return s;
}

}  // namespace

FrequencyResult identify_frequency(const FrequencyData& data, const FrequencyOptions& options, bool estimate_feedthrough,
                                   const CancelToken* cancel) {
  FrequencyResult res;
  if (!check_options(options, &res)) return res;
  data.check_consistent();
  const std::vector<MatrixFraction> forms =
      options.both ? std::vector<MatrixFraction>{MatrixFraction::kLeft, MatrixFraction::kRight}
                   : std::vector<MatrixFraction>{options.form};
  const FrequencyFitSummary* best = nullptr;
  for (MatrixFraction form : forms) {
    FrequencyFitSummary& s = form == MatrixFraction::kLeft ? res.lmfd : res.rmfd;
    s = fit_form(data, form, options, estimate_feedthrough, cancel);
    if (s.ok && (best == nullptr || s.model_error < best->model_error)) best = &s;
  }
  if (best == nullptr) {
    res.status = Status::kRankDeficient;
    res.message = "no matrix-fraction fit could be realised: " + (options.both ? res.lmfd.message + "; " + res.rmfd.message
                                                                               : (options.form == MatrixFraction::kLeft ? res.lmfd.message : res.rmfd.message));
    return res;
  }
  res.chosen = best->fit.form;
  res.chosen_rule = options.both ? std::string("both fitted; the one whose realisation has the smaller weighted FRF error")
                                 : std::string("given");
  res.model = best->model;
  res.era = best->era;
  res.markov = mfd_markov(best->fit, std::max(2 * best->fit.degree + 2, 40));
  res.input_matrices_refit = options.refit_input_matrices;
  res.fitted = frequency_response(res.model, data.f, cancel);
  res.fit_percent = frf_fit_percent(data, res.fitted);
  res.relative_error = frf_relative_error(data, res.fitted);
  res.solver = std::string("real-coefficient least squares of the stacked Re/Im ") + to_string(res.chosen) +
               " equations (complete orthogonal decomposition)";
  res.status = Status::kSuccess;
  return res;
}

}  // namespace loopid
