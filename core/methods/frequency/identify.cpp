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
  check.at_least("sk_iterations", sk_iterations, 0);
  std::string r;
  if (!refine.is_valid(&r)) check.that(false, "refine", r, "valid");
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

/// Output error ‖w (G − Ĝ_fit)‖ / ‖w G‖ of a matrix-fraction fit (+inf when
/// its denominator is singular at some frequency).
double fit_output_error(const FrequencyData& data, const MfdFit& fit) {
  double num = 0.0, den = 0.0;
  for (Eigen::Index k = 0; k < data.f.size(); ++k) {
    const Eigen::MatrixXcd Gh = mfd_response(fit, frequency_detail::unit_circle_point(data, k));
    if (!Gh.allFinite()) return std::numeric_limits<double>::infinity();
    const double w2 = std::pow(weight(data, k), 2);
    num += w2 * (data.G[static_cast<std::size_t>(k)] - Gh).squaredNorm();
    den += w2 * data.G[static_cast<std::size_t>(k)].squaredNorm();
  }
  return den > 0 ? std::sqrt(num / den) : std::sqrt(num);
}

/// Sanathanan–Koerner reweightings of s->fit at its degree (`fit_matrix_fraction`
/// with the previous fit): until the output error changes by less than 1e-4
/// (relative) or `options.sk_iterations`; the iterate with the smallest output
/// error is kept (the iteration is not monotone).
void reweight(const FrequencyData& data, const FrequencyOptions& options, const CancelToken* cancel,
              FrequencyFitSummary* s) {
  s->linear_output_error = fit_output_error(data, s->fit);
  double best = s->linear_output_error, previous = best;
  MfdFit current = s->fit, kept = s->fit;
  for (int it = 1; it <= options.sk_iterations && best > 1e-13; ++it) {
    check_cancel(cancel);
    MfdFit next = fit_matrix_fraction(data, s->fit.form, s->fit.degree, &current);
    const double e = fit_output_error(data, next);
    s->sk_iterations = it;
    if (!std::isfinite(e)) break;
    if (e < best) {
      best = e;
      kept = next;
    }
    if (std::abs(e - previous) <= 1e-4 * previous) break;
    previous = e;
    current = std::move(next);
  }
  s->fit = kept;
  s->sk_output_error = best;
}

/// Real residuals of the output error (2 · frequencies · q · m): the sample
/// size of the information criteria.
double residual_count(const FrequencyData& data) {
  return 2.0 * static_cast<double>(data.f.size()) * data.num_outputs() * data.num_inputs();
}

/// BIC of a relative output error e with `parameters` free parameters:
/// K' log e² + parameters · log K' (the constant ‖w G‖² drops out).
double bic(double e, double parameters, double Kp) {
  return Kp * std::log(std::max(e * e, 1e-300)) + parameters * std::log(Kp);
}

/// Free parameters of an order-n state-space model: n (m + q) + q m.
double system_parameters(int n, int q, int m) { return static_cast<double>(n) * (m + q) + static_cast<double>(q) * m; }

/// The refinement's weighted relative error of `fitted`:
/// √(Σ (w_k ω_k,ij |G − Ĝ|)² / Σ (w_k ω_k,ij |G|)²) (ω from `entry_weights`, ones when empty).
double estimation_error(const FrequencyData& data, const FrfRefineOptions& r, const std::vector<Eigen::MatrixXcd>& fitted) {
  if (r.entry_weights.empty()) return frf_relative_error(data, fitted);
  double num = 0.0, den = 0.0;
  for (std::size_t k = 0; k < data.G.size(); ++k) {
    const double w = weight(data, static_cast<Eigen::Index>(k));
    const Eigen::ArrayXXd om = w * r.entry_weights[k].array();
    num += (om * (data.G[k] - fitted[k]).array().abs()).square().sum();
    den += (om * data.G[k].array().abs()).square().sum();
  }
  return den > 0 ? std::sqrt(num / den) : std::sqrt(num);
}

/// The fit of one form at the given degree, or the degree chosen: for
/// p = p_min, p_min + 1, … the Sanathanan–Koerner fit (`reweight`) and its
/// BIC, K' log e_p² + (p r (m + q) + q m) log K' (e_p its relative output
/// error, r = q for the LMFD, m for the RMFD: p r bounds its McMillan degree);
/// the first exact fit (e_p < 1e-10) is taken at once, and the scan stops two
/// degrees after the best. Sets s->fit (reweighted), degree_candidates and
/// degree_rule; false (with s->message) when a given degree has more unknowns
/// than equations.
bool choose_degree(const FrequencyData& data, MatrixFraction form, const FrequencyOptions& options,
                   const CancelToken* cancel, FrequencyFitSummary* s) {
  const int q = data.num_outputs(), m = data.num_inputs();
  const Eigen::Index K = data.f.size();
  const bool left = form == MatrixFraction::kLeft;
  const int rows_dim = left ? q : m;  // the degree multiplies this dimension in the McMillan bound
  const int per = left ? m : q;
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
    reweight(data, options, cancel, s);
    s->degree_rule = "given";
    return true;
  }
  int p_max = (n_target + rows_dim - 1) / rows_dim;
  // At least twice as many real equations (per right-hand side) as unknowns.
  while (p_max > 1 && unknowns_per_column(form, p_max, q, m) * 2 > equations) --p_max;
  if (p_max < 1) p_max = 1;
  const int p_min = options.era.order > 0 ? std::min(p_max, (options.era.order + rows_dim - 1) / rows_dim) : 1;
  const double Kp = residual_count(data);
  double best = std::numeric_limits<double>::infinity();
  int best_p = 0;
  std::ostringstream why;
  for (int p = p_min; p <= p_max; ++p) {
    check_cancel(cancel);
    FrequencyFitSummary t;
    t.fit = fit_matrix_fraction(data, form, p);
    reweight(data, options, cancel, &t);
    const double e = t.sk_output_error;
    const double crit = bic(e, system_parameters(p * rows_dim, q, m), Kp);
    s->degree_candidates.emplace_back(p, crit);
    const bool exact = e < 1e-10;
    if (crit < best || exact) {
      best = crit;
      best_p = p;
      s->fit = t.fit;
      s->sk_iterations = t.sk_iterations;
      s->sk_output_error = t.sk_output_error;
      s->linear_output_error = t.linear_output_error;
    }
    if (exact) {
      why << "smallest p in " << p_min << ".." << p_max << " with an exact fit (relative output error " << e
          << " < 1e-10)";
      break;
    }
    if (p >= best_p + 2) break;
  }
  if (why.str().empty())
    why << "minimum over p = " << p_min << ".." << s->degree_candidates.back().first
        << " of the BIC K' log e^2 + (p r (m+q) + q m) log K' of the reweighted fit's output error e (K' = " << Kp
        << " real residuals, r = " << rows_dim << "; the scan stops two degrees after the best)";
  s->degree_rule = why.str();
  return true;
}

/// The ERA model of `markov` at era result `e` (D = Y_0 or 0) with the
/// optional refit of B and D (kept when it lowers the FRF error).
StateSpace era_model(const FrequencyData& data, const EraResult& e, const std::vector<Eigen::MatrixXd>& markov,
                     const FrequencyOptions& options, bool estimate_feedthrough, const CancelToken* cancel) {
  StateSpace model;
  model.dt = data.dt;
  model.A = e.A;
  model.B = e.Bw;
  model.C = e.C;
  model.D = estimate_feedthrough ? markov[0] : Eigen::MatrixXd::Zero(data.num_outputs(), data.num_inputs());
  if (options.refit_input_matrices) {
    const double before = frf_relative_error(data, frequency_response(model, data.f, cancel));
    StateSpace refit = model;
    if (refit_b_d(data, estimate_feedthrough, &refit, cancel) &&
        frf_relative_error(data, frequency_response(refit, data.f, cancel)) <= before)
      model = refit;
  }
  return model;
}

/// ERA on the Markov parameters of s->fit, D = Y_0 (or 0), the optional refit
/// of B and D, and the errors of the model and of the canonical realisation.
///
/// The order, when not given: on an exact fit (output error ≤ 1e-8) the
/// Hankel singular value rule of `era`. On noisy data the fit's spectrum has
/// no clean gap at the plant's order (the poles that fit the noise have
/// Hankel singular values of their own, and the last gap, after the fit's
/// McMillan degree, is structural), so the orders n in [(p − 1) r, p r]
/// (the degree-p fit's range; r = q or m) are each realised, refined on the
/// output error (at most 30 iterations) and scored by the BIC
/// K' log e_n² + (n (m + q) + q m) log K'; the smallest score is kept.
void realise(const FrequencyData& sk, const FrequencyData& data, const FrequencyOptions& options,
             bool estimate_feedthrough, const CancelToken* cancel, FrequencyFitSummary* s) {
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
  s->model = era_model(sk, s->era, markov, options, estimate_feedthrough, cancel);
  if (eo.order == 0 && s->sk_output_error > 1e-8) {
    const Eigen::VectorXd& sv = s->era.hankel_singular_values;
    int rank = 0;
    while (rank < sv.size() && sv(rank) > eo.rank_tolerance * sv(0)) ++rank;
    const int hi = std::min({p * rows_dim, eo.max_order, rank});
    const int lo = std::max(1, std::min(hi, (p - 1) * rows_dim));
    // Candidates: the degree's range and the three largest Hankel singular
    // value gaps below the fit's rank (its last gap is structural), each
    // with its neighbours: on noisy data a weak mode's drop can be smaller
    // than the drops of the noise floor, and the order sits one past a
    // large gap (seen: 3×2, n = 8, gaps at 6 and 7 the largest).
    std::vector<int> orders;
    for (int n = lo; n <= hi; ++n) orders.push_back(n);
    std::vector<std::pair<double, int>> gaps;
    const int gap_top = std::min(rank, eo.max_order + 1);
    for (int n = 1; n < gap_top && n < sv.size(); ++n)
      gaps.emplace_back(std::log(sv(n - 1) / std::max(sv(n), 1e-300)), n);
    std::sort(gaps.rbegin(), gaps.rend());
    for (std::size_t i = 0; i < gaps.size() && i < 3; ++i)
      for (int n = gaps[i].second - 1; n <= gaps[i].second + 1; ++n)
        if (n >= 1 && n < gap_top) orders.push_back(n);
    std::sort(orders.begin(), orders.end());
    orders.erase(std::unique(orders.begin(), orders.end()), orders.end());
    const double Kp = residual_count(data);
    FrfRefineOptions quick = options.refine;
    quick.max_iterations = std::min(quick.max_iterations, 30);
    std::ostringstream rule;
    rule << "BIC K' log e^2 + (n (m+q) + q m) log K' of the output-error-refined realisations (K' = " << Kp
         << " real residuals) of the orders " << lo << ".." << hi << " (the degree-" << p
         << " fit's range) and of the three largest Hankel singular value gaps below its rank " << rank
         << " with their neighbours:";
    // A candidate with a mode narrower than the grid (fewer than 2
    // frequencies in its half-power band) may be a spike that fits the noise
    // of one frequency: it is kept only when no candidate is free of one, or
    // when it at least halves the squared error of the best one that is (a
    // spike takes out one frequency's share of the noise, a mode the grid
    // merely undersamples much more). When a narrow candidate scores better
    // but is not kept, the result says the grid is too coarse there.
    double best_resolved = std::numeric_limits<double>::infinity(), best_any = best_resolved;
    double err_resolved = best_resolved, err_any = best_resolved;
    StateSpace any_model;
    EraResult any_era;
    std::vector<ResultWarning> any_warnings;
    for (int n : orders) {
      check_cancel(cancel);
      EraOptions fixed = eo;
      fixed.order = n;
      EraResult e = era(markov, fixed);
      if (e.status != Status::kSuccess) continue;
      StateSpace model = era_model(sk, e, markov, options, estimate_feedthrough, cancel);
      if (!model.A.allFinite() || !model.B.allFinite()) continue;
      refine_frf_model(data, estimate_feedthrough, quick, &model, cancel);
      const double err = estimation_error(data, quick, frequency_response(model, data.f, cancel));
      if (!std::isfinite(err)) continue;
      const double score = bic(err, system_parameters(n, q, m), Kp);
      std::vector<ResultWarning> w;
      if (frequency_detail::fewest_band_points(data, model) < 2)
        for (ResultWarning& x : frequency_grid_warnings(data, model))
          if (x.code == "frequency_grid_too_coarse") w.push_back(std::move(x));
      rule << " n = " << n << ": " << score << (w.empty() ? "" : " (a mode narrower than the grid)") << ";";
      if (w.empty() && score < best_resolved) {
        best_resolved = score;
        err_resolved = err;
        s->era = e;
        s->model = model;
      }
      if (score < best_any) {
        best_any = score;
        err_any = err;
        any_model = std::move(model);
        any_era = std::move(e);
        any_warnings = std::move(w);
      }
    }
    if (std::isfinite(best_any) && (!std::isfinite(best_resolved) || err_resolved * err_resolved >= 2.0 * err_any * err_any)) {
      s->era = std::move(any_era);
      s->model = std::move(any_model);
    } else if (best_any < best_resolved && !any_warnings.empty()) {
      for (ResultWarning& x : any_warnings) {
        x.detail = "a model with this mode fits better (BIC " + std::to_string(best_any) + " against " +
                   std::to_string(best_resolved) + ") but was not kept: " + x.detail;
        s->warnings.push_back(std::move(x));
      }
    }
    s->era.order_rule = "";
    rule << " (Hankel singular values of the fit's Markov parameters)";
    s->era.order_rule = rule.str();
  }
  s->model_error = estimation_error(data, options.refine, frequency_response(s->model, data.f, cancel));
  const StateSpace canon = canonical_realization(s->fit, data.dt);
  s->canonical_error = frf_relative_error(data, frequency_response(canon, data.f, cancel));
  s->ok = s->model.A.allFinite() && s->model.B.allFinite() && std::isfinite(s->model_error);
  if (!s->ok) s->message = "the realisation is not finite";
}

FrequencyFitSummary fit_form(const FrequencyData& sk, const FrequencyData& data, MatrixFraction form,
                             const FrequencyOptions& options,
                             bool estimate_feedthrough, const CancelToken* cancel) {
  FrequencyFitSummary s;
  if (!choose_degree(sk, form, options, cancel, &s)) return s;
  realise(sk, data, options, estimate_feedthrough, cancel, &s);
  return s;
}

/// The relative weights ω_k,ij = 1 / max(|G_k,ij|, 1e-3 max_k |G_k,ij|, 1e-12 max |G|)
/// of an FRF (FrequencyOptions::relative_weighting).
std::vector<Eigen::MatrixXd> relative_entry_weights(const std::vector<Eigen::MatrixXcd>& G) {
  if (G.empty()) return {};
  const Eigen::Index q = G.front().rows(), m = G.front().cols();
  Eigen::MatrixXd peak = Eigen::MatrixXd::Zero(q, m);
  for (const auto& Gk : G) peak = peak.cwiseMax(Gk.cwiseAbs());
  const double peak_all = peak.maxCoeff();
  std::vector<Eigen::MatrixXd> out(G.size(), Eigen::MatrixXd(q, m));
  for (std::size_t k = 0; k < G.size(); ++k)
    for (Eigen::Index i = 0; i < q; ++i)
      for (Eigen::Index j = 0; j < m; ++j)
        out[k](i, j) = 1.0 / std::max({std::abs(G[k](i, j)), 1e-3 * peak(i, j), 1e-300 + 1e-12 * peak_all});
  return out;
}

}  // namespace

FrequencyResult identify_frequency(const FrequencyData& data, const FrequencyOptions& options, bool estimate_feedthrough,
                                   const CancelToken* cancel) {
  FrequencyResult res;
  if (!check_options(options, &res)) return res;
  data.check_consistent();
  // The estimation's weights (FrequencyOptions::relative_weighting): per entry
  // for the refinement, the frequency's scalar share for the linear fits.
  FrequencyOptions eff = options;
  FrequencyData sk = data;
  if (options.relative_weighting) {
    const int q = data.num_outputs(), m = data.num_inputs();
    Eigen::MatrixXd peak = Eigen::MatrixXd::Zero(q, m);
    for (const auto& G : data.G) peak = peak.cwiseMax(G.cwiseAbs());
    eff.refine.entry_weights = relative_entry_weights(data.G);
    sk.w.resize(data.f.size());
    for (std::size_t k = 0; k < data.G.size(); ++k) {
      const double gn = data.G[k].norm();
      sk.w(static_cast<Eigen::Index>(k)) = weight(data, static_cast<Eigen::Index>(k)) * std::sqrt(static_cast<double>(q * m)) /
                                           std::max(gn, 1e-3 * peak.norm() + 1e-300);
    }
  }
  const std::vector<MatrixFraction> forms =
      options.both ? std::vector<MatrixFraction>{MatrixFraction::kLeft, MatrixFraction::kRight}
                   : std::vector<MatrixFraction>{options.form};
  const FrequencyFitSummary* best = nullptr;
  for (MatrixFraction form : forms) {
    FrequencyFitSummary& s = form == MatrixFraction::kLeft ? res.lmfd : res.rmfd;
    s = fit_form(sk, data, form, eff, estimate_feedthrough, cancel);
    if (s.ok && (best == nullptr || s.model_error < best->model_error)) best = &s;
  }
  if (best == nullptr) {
    res.status = Status::kRankDeficient;
    res.message = "no matrix-fraction fit could be realised: " + (options.both ? res.lmfd.message + "; " + res.rmfd.message
                                                                               : (options.form == MatrixFraction::kLeft ? res.lmfd.message : res.rmfd.message));
    return res;
  }
  res.chosen = best->fit.form;
  StateSpace chosen_model = best->model;
  res.refinement = refine_frf_model(data, estimate_feedthrough, eff.refine, &chosen_model, cancel);
  if (options.relative_weighting && options.model_weights && eff.refine.max_iterations > 0) {
    // Again, weighed by the refined model's own magnitude (model_weights).
    FrfRefineOptions again = eff.refine;
    again.entry_weights = relative_entry_weights(frequency_response(chosen_model, data.f, cancel));
    StateSpace refined = chosen_model;
    const FrfRefinement second = refine_frf_model(data, estimate_feedthrough, again, &refined, cancel);
    if (second.status == Status::kSuccess && refined.is_stable() == chosen_model.is_stable()) {
      chosen_model = refined;
      eff.refine.entry_weights = std::move(again.entry_weights);
      res.refinement.applied = res.refinement.applied || second.applied;
      res.refinement.iterations += second.iterations;
      res.refinement.error_after = second.error_after;
      res.refinement.message += "; refined again with the weights of its own FRF";
    }
  }
  res.chosen_rule = options.both ? std::string("both fitted; the one whose realisation has the smaller weighted FRF error")
                                 : std::string("given");
  res.model = chosen_model;
  res.entry_weights = eff.refine.entry_weights;
  res.era = best->era;
  res.markov = mfd_markov(best->fit, std::max(2 * best->fit.degree + 2, 40));
  res.input_matrices_refit = options.refit_input_matrices;
  res.fitted = frequency_response(res.model, data.f, cancel);
  res.fit_percent = frf_fit_percent(data, res.fitted);
  res.relative_error = frf_relative_error(data, res.fitted);
  res.solver = std::string("real-coefficient least squares of the stacked Re/Im ") + to_string(res.chosen) +
               " equations (complete orthogonal decomposition), " + std::to_string(best->sk_iterations) +
               " Sanathanan-Koerner reweightings, ERA" +
               (res.refinement.applied ? ", Levenberg-Marquardt on the FRF output error" : "");
  res.warnings = best->warnings;
  for (ResultWarning& w : frequency_grid_warnings(data, res.model)) res.warnings.push_back(std::move(w));
  res.status = Status::kSuccess;
  return res;
}

}  // namespace loopid
