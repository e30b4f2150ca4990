// Levenberg–Marquardt fit of a candidate family (core/diagnosis/family.hpp).

#include "core/diagnosis/family.hpp"

#include <algorithm>
#include <cmath>
#include <vector>

#include "core/diagnosis/causes.hpp"
#include "core/diagnosis/intervals.hpp"
#include "core/diagnosis/residuals.hpp"

namespace loopid::diagnosis {

namespace {

// The damped Gauss–Newton step Aug·s = g of a family, with the entries of a
// non-negative family that sit on their bound 0 and would step below it held
// there (removed from the system, which is solved again for the others): a
// projected step. Without it, a step that asks one entry to go negative (two
// inputs through one direction of a rank-deficient B, with opposite signs)
// is folded by |θ| into a change the linearisation did not predict, every try
// is rejected, and the fit stays at θ0.
Eigen::VectorXd bounded_step(const Eigen::MatrixXd& Aug, const Eigen::VectorXd& g, const Eigen::VectorXd& theta,
                             bool nonnegative) {
  const Eigen::Index P = g.size();
  std::vector<Eigen::Index> free(static_cast<size_t>(P));
  for (Eigen::Index i = 0; i < P; ++i) free[static_cast<size_t>(i)] = i;
  Eigen::VectorXd step = Eigen::VectorXd::Zero(P);
  while (!free.empty()) {
    const Eigen::Index F = static_cast<Eigen::Index>(free.size());
    Eigen::MatrixXd A(F, F);
    Eigen::VectorXd b(F);
    for (Eigen::Index a = 0; a < F; ++a) {
      b(a) = g(free[static_cast<size_t>(a)]);
      for (Eigen::Index c = 0; c < F; ++c) A(a, c) = Aug(free[static_cast<size_t>(a)], free[static_cast<size_t>(c)]);
    }
    const Eigen::VectorXd s = A.ldlt().solve(b);
    step.setZero();
    std::vector<Eigen::Index> keep;
    for (Eigen::Index a = 0; a < F; ++a) {
      const Eigen::Index i = free[static_cast<size_t>(a)];
      step(i) = s(a);
      if (!(nonnegative && theta(i) <= 0.0 && s(a) < 0.0)) keep.push_back(i);
    }
    if (keep.size() == free.size() || !step.allFinite()) break;
    free = std::move(keep);
    if (free.empty()) step.setZero();
  }
  return step;
}

}  // namespace

namespace {

// Levenberg–Marquardt on ‖T r(θ)‖² from `best` (T the identity or a
// whitening filter of the residual), best.cost kept as the plain ‖r‖².
void levenberg_marquardt(const Family& f, const DiagnosisContext& cx, int max_iterations, const StateBasis* basis,
                         const std::function<Eigen::VectorXd(const Eigen::VectorXd&)>& T, Fitted* best,
                         Eigen::VectorXd* residual) {
  const Eigen::Index P = f.theta0.size();
  double lambda = 1e-3;
  Eigen::VectorXd r = T(*residual);
  double cost = r.squaredNorm();
  for (int it = 0; it < max_iterations; ++it) {
    cx.check();
    Eigen::MatrixXd J(r.size(), P);
    for (Eigen::Index i = 0; i < P; ++i) {
      cx.check();
      Eigen::VectorXd th = best->theta;
      const double h = 1e-5 * std::max(std::abs(th(i)), f.typical(i));
      th(i) += h;
      const Evaluation e = evaluate(f.make(th), cx.ident, cx.controller, 0, false, basis, cx.cancel);
      J.col(i) = (r - T(e.residual)) / h;  // d(simulation)/dθ
    }
    const Eigen::MatrixXd JtJ = J.transpose() * J;
    const Eigen::VectorXd g = J.transpose() * r;
    bool improved = false;
    for (int tries = 0; tries < 8 && !improved; ++tries) {
      Eigen::MatrixXd Aug = JtJ;
      for (Eigen::Index i = 0; i < P; ++i) Aug(i, i) += lambda * std::max(JtJ(i, i), 1e-12);
      const Eigen::VectorXd step = bounded_step(Aug, g, best->theta, f.nonnegative);
      if (!step.allFinite()) break;
      Eigen::VectorXd th = best->theta + step;
      if (f.nonnegative) th = th.cwiseMax(0.0);
      ExtendedModel mdl = f.make(th);
      Evaluation e = evaluate(mdl, cx.ident, cx.controller, 0, false, basis, cx.cancel);
      const Eigen::VectorXd rt = T(e.residual);
      const double c = std::isfinite(e.fit.cost) ? rt.squaredNorm() : kInf;
      if (c < cost) {
        const double rel = (cost - c) / cost;
        best->theta = th;
        best->model = std::move(mdl);
        best->cost = e.fit.cost;
        cost = c;
        r = rt;
        *residual = e.residual;
        lambda = std::max(lambda / 4, 1e-9);
        improved = true;
        if (rel < 1e-7) return;
      } else {
        lambda *= 8;
      }
    }
    if (!improved) break;
  }
}

}  // namespace

Fitted fit_family(const Family& f, const DiagnosisContext& cx, int max_iterations, const StateBasis* shared) {
  Fitted best;
  best.theta = f.theta0;
  best.model = f.make(best.theta);
  StateBasis own;
  if (shared == nullptr) own = state_basis(best.model, cx.ident, cx.controller, 0, cx.cancel);
  const StateBasis* basis = shared != nullptr ? shared : &own;
  Evaluation ev = evaluate(best.model, cx.ident, cx.controller, 0, false, basis, cx.cancel);
  best.cost = ev.fit.cost;
  const Eigen::Index P = f.theta0.size();
  if (P == 0 || !std::isfinite(best.cost)) return best;
  Eigen::VectorXd r = ev.residual;
  const auto identity = [](const Eigen::VectorXd& x) { return x; };
  levenberg_marquardt(f, cx, max_iterations, basis, identity, &best, &r);
  return best;
}

double innovation_log_det(const ExtendedModel& model, const DiagnosisContext& cx, const StateBasis* basis) {
  const Eigen::Index rows = cx.q + (cx.closed ? cx.m : 0);
  const Eigen::VectorXd r = evaluate(model, cx.ident, cx.controller, 0, false, basis, cx.cancel).residual;
  if (r.size() != rows * cx.N || !r.allFinite()) return kInf;
  const Whitening w = joint_whitening(r.reshaped(rows, cx.N), kWhiteningOrder);
  const Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> es(w.colouring * w.colouring.transpose(),
                                                          Eigen::EigenvaluesOnly);
  const Eigen::VectorXd lambda = es.eigenvalues();
  double ld = 0.0;
  for (Eigen::Index i = 0; i < lambda.size(); ++i)
    if (lambda(i) > kJointRankTolerance * lambda.maxCoeff()) ld += std::log(lambda(i));
  return static_cast<double>(cx.N) * ld;
}

Fitted whitened_refit(const Family& f, const DiagnosisContext& cx, Fitted fit, const StateBasis* shared,
                      int max_iterations, WhitenedChoice choice) {
  // In closed-loop simulation from r the plain estimate is already
  // consistent (r does not see the noise: the indirect method), unless the
  // extension's input is built from the measured outputs.
  if ((cx.closed && !f.endogenous) || f.theta0.size() == 0 || !std::isfinite(fit.cost)) return fit;
  StateBasis own;
  if (shared == nullptr) own = state_basis(fit.model, cx.ident, cx.controller, 0, cx.cancel);
  const StateBasis* basis = shared != nullptr ? shared : &own;
  const Eigen::Index rows = cx.q + (cx.closed ? cx.m : 0);
  const int iterations = max_iterations >= 0 ? max_iterations : cx.options.max_iterations;
  Fitted refit = fit;
  // The filter comes from the residual at the current estimate, which still
  // holds that estimate's error; so the filter is refitted at the new
  // estimate and the fit repeated (iterated: the prediction-error estimate
  // with the AR noise model is its fixed point), until θ moves by less than
  // 1e-4 of its scale.
  for (int round = 0; round < kWhitenedRounds; ++round) {
    Eigen::VectorXd r = evaluate(refit.model, cx.ident, cx.controller, 0, false, basis, cx.cancel).residual;
    const Whitening wf = joint_whitening(r.reshaped(rows, cx.N), kWhiteningOrder);
    const auto whiten = [&](const Eigen::VectorXd& x) -> Eigen::VectorXd {
      return wf.apply(x.reshaped(rows, cx.N)).reshaped();
    };
    // kLikelihood: each residual through its own AR model (the noise model
    // concentrated out), its prediction errors weighted by this round's
    // normaliser: the prediction-error criterion itself. The fixed
    // filter's rounds creep to its optimum when the noise shares the
    // effect's pole (a tenth to a fifth of the remaining way per round on a
    // lightly damped mode the process noise excites).
    const Eigen::MatrixXd W0 = wf.colouring.completeOrthogonalDecomposition().pseudoInverse();
    const auto own_model = [&](const Eigen::VectorXd& x) -> Eigen::VectorXd {
      const Eigen::MatrixXd X = x.reshaped(rows, cx.N);
      const Whitening w = joint_whitening(X, kWhiteningOrder);
      return (W0 * (w.colouring * w.apply(X))).reshaped();
    };
    const Eigen::VectorXd before = refit.theta;
    if (choice == WhitenedChoice::kLikelihood)
      levenberg_marquardt(f, cx, iterations, basis, own_model, &refit, &r);
    else
      levenberg_marquardt(f, cx, iterations, basis, whiten, &refit, &r);
    const Eigen::VectorXd scale = before.cwiseAbs().cwiseMax(f.typical);
    if (!((refit.theta - before).cwiseQuotient(scale).cwiseAbs().maxCoeff() >= 1e-4)) break;
    cx.check();
  }
  // Kept when it keeps 90 % of the plain fit's reduction of the baseline's
  // cost: a filter that whitened part of the effect itself (a resonance
  // left in the residual) would let the refit drop what it explains. Such a
  // refit moves the simulation back toward the baseline's; one that moves
  // it further than the plain fit did is kept while it still lowers the
  // baseline's cost (on closed-loop data simulated on the measured u the
  // plain estimate is biased toward the baseline: a strong gain change's
  // ratio 1.30 for 1.42, the refit's 1.425, at 85 % of the plain reduction).
  if (choice == WhitenedChoice::kLikelihood) {
    if (!(innovation_log_det(refit.model, cx, basis) <= innovation_log_det(fit.model, cx, basis))) return fit;
    refit.whitened = true;
    return refit;
  }
  const double gained = cx.before.fit.cost - fit.cost;
  if (std::isfinite(gained) && gained > 0 && !(refit.cost <= fit.cost + 0.1 * gained)) {
    if (!(refit.cost < cx.before.fit.cost)) return fit;
    const Eigen::VectorXd& rb = cx.before.residual;
    const Eigen::VectorXd rw = evaluate(refit.model, cx.ident, cx.controller, 0, false, basis, cx.cancel).residual;
    const Eigen::VectorXd rp = evaluate(fit.model, cx.ident, cx.controller, 0, false, basis, cx.cancel).residual;
    if (rb.size() != rw.size() || rb.size() != rp.size() || !((rb - rw).norm() > (rb - rp).norm())) return fit;
  }
  refit.whitened = true;
  return refit;
}

Fitted noise_refit(Family* f, const DiagnosisContext& cx, Fitted fit,
                   const std::function<NoiseSetter(const Fitted&, const Evaluation&)>& levels, int rounds) {
  if (f->theta0.size() == 0 || !std::isfinite(fit.cost)) return fit;
  const std::function<ExtendedModel(const Eigen::VectorXd&)> original = f->make;
  for (int round = 0; round < rounds; ++round) {
    const NoiseSetter set =
        levels(fit, evaluate(fit.model, cx.ident, cx.controller, 0, false, &cx.base_basis, cx.cancel));
    if (!set) break;
    f->make = [original, set](const Eigen::VectorXd& th) {
      ExtendedModel e = original(th);
      set(e);
      return e;
    };
    Family g = *f;
    g.theta0 = fit.theta;
    Fitted next = fit_family(g, cx, cx.options.max_iterations, &cx.base_basis);
    if (fit.whitened) next = whitened_refit(g, cx, std::move(next), &cx.base_basis);
    if (!std::isfinite(next.cost)) break;
    fit = std::move(next);
    cx.check();
  }
  return fit;
}

NoiseSetter command_noise(const DiagnosisContext& cx, const Evaluation& at) {
  const Eigen::MatrixXd& us = at.fit.signals.u;
  if (!cx.closed || us.rows() != cx.m || us.cols() != cx.N) return {};
  Eigen::VectorXd s(cx.m);
  for (int j = 0; j < cx.m; ++j) s(j) = channel_std(cx.ident.u.row(j) - us.row(j));
  if (!s.allFinite()) return {};
  return [s](ExtendedModel& e) { e.input_noise = s; };
}

Family part_family(const DiagnosisContext& cx, Cause cause, Eigen::VectorXd ExtendedModel::*field,
                   const Eigen::VectorXd& theta0, const Eigen::VectorXd& typical) {
  Family f;
  f.cause = cause;
  f.theta0 = theta0;
  f.typical = typical;
  const ExtendedModel& base = cx.base;
  f.make = [&base, field](const Eigen::VectorXd& th) {
    ExtendedModel e = base;
    e.*field = th;
    return e;
  };
  return f;
}

Fitted fit_part(const DiagnosisContext& cx, Cause cause, Eigen::VectorXd ExtendedModel::*field,
                const Eigen::VectorXd& theta0, const Eigen::VectorXd& typical) {
  const Family f = part_family(cx, cause, field, theta0, typical);
  return whitened_refit(f, cx, fit_family(f, cx, cx.options.max_iterations, &cx.base_basis), &cx.base_basis);
}

Fitted fit_magnitude_part(const DiagnosisContext& cx, Cause cause, Eigen::VectorXd ExtendedModel::*field,
                          const std::vector<Eigen::VectorXd>& scales, const std::vector<double>& fractions,
                          const Eigen::VectorXd& typical, Family* family, bool input_stage) {
  const ExtendedModel& base = cx.base;
  double best = kInf;
  Eigen::VectorXd start = scales.front() * (fractions.empty() ? 1.0 : fractions.front());
  for (const Eigen::VectorXd& scale : scales)
    for (double frac : fractions) {
      ExtendedModel e = base;
      e.*field = scale * frac;
      const double cost = evaluate(e, cx.ident, cx.controller, 0, false, &cx.base_basis, cx.cancel).fit.cost;
      if (cost < best) {
        best = cost;
        start = scale * frac;
      }
      cx.check();
    }
  Family f;
  f.cause = cause;
  f.theta0 = start;
  f.typical = typical;
  f.nonnegative = true;
  f.make = [&base, field](const Eigen::VectorXd& th) {
    ExtendedModel e = base;
    e.*field = th.cwiseAbs();
    return e;
  };
  Fitted r = whitened_refit(f, cx, fit_family(f, cx, cx.options.max_iterations, &cx.base_basis), &cx.base_basis);
  if (input_stage && cx.closed)
    r = noise_refit(&f, cx, std::move(r), [&cx](const Fitted&, const Evaluation& at) { return command_noise(cx, at); });
  if (family != nullptr) *family = std::move(f);
  return r;
}

std::function<std::map<std::string, ParameterInterval>()> family_intervals(
    const DiagnosisContext& cx, const Family& f, const Eigen::VectorXd& theta,
    std::function<std::map<std::string, std::vector<double>>(const Eigen::VectorXd&)> report) {
  return [&cx, f, theta, report]() { return fisher_intervals(cx, f.make, theta, f.typical, report); };
}

std::function<std::map<std::string, ParameterInterval>()> family_intervals(
    const DiagnosisContext& cx, const Family& f, const Fitted& fit,
    std::function<std::map<std::string, std::vector<double>>(const Eigen::VectorXd&)> report) {
  const Eigen::VectorXd theta = fit.theta;
  const bool whitened = fit.whitened;
  return [&cx, f, theta, report, whitened]() {
    return fisher_intervals(cx, f.make, theta, f.typical, report, whitened);
  };
}

double golden(const std::function<double(double)>& f, double a, double b, int iterations) {
  const double g = (std::sqrt(5.0) - 1) / 2;
  double c = b - g * (b - a), d = a + g * (b - a);
  double fc = f(c), fd = f(d);
  for (int i = 0; i < iterations; ++i) {
    if (fc < fd) {
      b = d;
      d = c;
      fd = fc;
      c = b - g * (b - a);
      fc = f(c);
    } else {
      a = c;
      c = d;
      fc = fd;
      d = a + g * (b - a);
      fd = f(d);
    }
  }
  return fc < fd ? c : d;
}

}  // namespace loopid::diagnosis
