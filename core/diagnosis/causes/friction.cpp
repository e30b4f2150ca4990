// Cause `friction`: a Coulomb level per input opposing the motion, the motion
// being one output's sample difference (measured or simulated).

#include <algorithm>
#include <cmath>
#include <optional>
#include <sstream>

#include "core/diagnosis/causes.hpp"
#include "core/diagnosis/family.hpp"
#include "core/diagnosis/format.hpp"
#include "core/diagnosis/intervals.hpp"
#include "core/diagnosis/residuals.hpp"

namespace loopid::diagnosis {

namespace {

// The correlation of the baseline's output residual j with the sign of the
// simulated motion of output j (for the evidence); none when either is zero.
std::optional<double> sign_correlation(const DiagnosisContext& c, int j) {
  const Eigen::RowVectorXd& ys = c.before.fit.signals.y.row(j);
  Eigen::RowVectorXd sg(c.N);
  sg(0) = 0;
  for (Eigen::Index k = 1; k < c.N; ++k) sg(k) = sign(ys(k) - ys(k - 1));
  const Eigen::RowVectorXd e0 = c.residual.ey.row(j).array() - c.residual.ey.row(j).mean();
  const double den = std::sqrt(e0.squaredNorm() * sg.squaredNorm());
  if (!(den > 0)) return std::nullopt;
  return e0.dot(sg) / den;
}

}  // namespace

std::vector<Candidate> fit_friction(const DiagnosisContext& c) {
  // The motion: each output's sample difference, simulated (lags when the
  // model is wrong), measured (noisy: its sign flips at low speed, which
  // biases the level down), or the measured difference over 3 samples
  // (averages the noise, lags by one sample). Causal only: a later sample
  // would let the extension predict the noise. The one whose fit costs
  // least is kept.
  const ExtendedModel& base = c.base;
  struct Motion {
    bool measured;
    int span;
  };
  const Motion motions[] = {{false, 0}, {true, 0}, {true, 3}};
  Fitted best;
  Family best_family;
  int best_j = -1;
  Motion best_motion{false, 0};
  for (int j = 0; j < c.q; ++j)
    for (const Motion& mo : motions) {
      Family f;
      f.cause = Cause::kFriction;
      f.theta0 = Eigen::VectorXd::Zero(c.m);
      f.typical = c.ustd;
      f.nonnegative = true;
      f.endogenous = mo.measured;
      f.make = [&base, j, mo](const Eigen::VectorXd& th) {
        ExtendedModel e = base;
        e.friction = th.cwiseAbs();
        e.velocity_output = j;
        e.velocity_measured = mo.measured;
        e.velocity_span = mo.span;
        return e;
      };
      Fitted r = fit_family(f, c, c.options.max_iterations, &c.base_basis);
      if (r.cost < best.cost) {
        best = std::move(r);
        best_family = f;
        best_j = j;
        best_motion = mo;
      }
      c.check();
    }
  if (best_j < 0) return {};
  // The sign the data's friction took is of the rig's motion, which either
  // motion misses by noise: the simulated one by the process noise, the
  // measured one by the sensor's. The fit goes on with the expected sign
  // under that noise (ExtendedModel::velocity_noise), its standard deviation
  // a parameter θ_m of the fit, bounded by what the residual allows: the
  // simulated motion's noise by the spread of the residual's own motion,
  // which holds all of it (a larger size would turn the friction into a
  // linear velocity feedback f √(2/π) v / σ, a term that explains any linear
  // mismatch); the sensor's noise on the measured difference by √2 times
  // the residual's innovation (the standard deviation of the residual's
  // error of prediction from its own past, at least the sensor's, which
  // that past does not predict).
  const Eigen::Index m = c.m;
  const Evaluation at = evaluate(best.model, c.ident, c.controller, 0, false, &c.base_basis, c.cancel);
  const Eigen::RowVectorXd e = c.ident.y.row(best_j) - at.fit.signals.y.row(best_j);
  const Eigen::RowVectorXd y = c.ident.y.row(best_j);
  const double motion_std = c.N > 2 ? channel_std(y.tail(c.N - 1) - y.head(c.N - 1)) : 0.0;
  double spread = c.N > 2 ? channel_std(e.tail(c.N - 1) - e.head(c.N - 1)) : 0.0;
  if (best_motion.measured) {
    const Whitening wf = whitening(e, kWhiteningOrder);
    const double a0 = wf.a.empty() || wf.a.front().size() == 0 ? 0.0 : wf.a.front()(0);
    spread = a0 > 0 ? std::min(spread, std::sqrt(2.0) / a0) : 0.0;
  }
  const bool noisy = std::isfinite(spread) && spread > 0 && motion_std > 0;
  Family g = best_family;
  g.theta0.resize(m + 1);
  g.typical.resize(m + 1);
  g.typical << c.ustd, motion_std;
  const auto level_make = best_family.make;
  g.make = [level_make, m, spread](const Eigen::VectorXd& th) {
    ExtendedModel ex = level_make(th.head(m));
    ex.velocity_noise = std::min(std::abs(th(m)), spread);
    return ex;
  };
  const auto with_noise = [&](const Eigen::VectorXd& level, double share) {
    Eigen::VectorXd th(m + 1);
    th << level.cwiseAbs(), share * spread;
    return th;
  };
  if (!best_motion.measured) {
    // The simulated motion does not see the noise: in closed-loop simulation
    // from r the plain fit is consistent. From the best of a grid of noise
    // levels: a level near the motion's own size flattens the sign, and the
    // fit would not find back.
    if (noisy) {
      double start_cost = kInf;
      for (double share : {0.0, 0.03, 0.1, 0.3, 1.0}) {
        const Eigen::VectorXd th = with_noise(best.theta, share);
        const double cost = evaluate(g.make(th), c.ident, c.controller, 0, false, &c.base_basis, c.cancel).fit.cost;
        if (cost < start_cost) {
          start_cost = cost;
          g.theta0 = th;
        }
      }
      Fitted r = fit_family(g, c, c.options.max_iterations, &c.base_basis);
      if (r.cost <= best.cost) {
        best = std::move(r);
        best_family = g;
      }
    }
    best = whitened_refit(best_family, c, std::move(best), &c.base_basis);
  } else {
    // The measured motion carries the noise the residual carries: the
    // plain fit would use its expected sign (nearly linear in the measured
    // output near rest) as a predictor of coloured noise, which any record
    // confirms. So the level is refitted on the whitened criterion
    // (Family::endogenous), whose errors are nearly the innovations, which
    // the past motion does not predict, and θ_m is fitted only on it, from
    // the best of a grid by the whitened cost. Without θ_m the sensor's
    // sign flips near rest bias the level low (by twice their share).
    // Only on the one-sample difference: the 3-sample one averages the
    // sensor's noise already, and its expected sign, a smooth function of
    // four measured samples, predicted more than the whitening takes out (a
    // saturation record got a confirmed friction so).
    best = whitened_refit(best_family, c, std::move(best), &c.base_basis);
    if (noisy && best.whitened && best_motion.span == 0) {
      const Eigen::Index rows = c.q + (c.closed ? m : 0);
      const CostExcess excess(evaluate(best.model, c.ident, c.controller, 0, false, &c.base_basis, c.cancel), rows,
                              c.N);
      double start_excess = kInf;
      for (double share : {0.03, 0.1, 0.3}) {
        const Eigen::VectorXd th = with_noise(best.theta, share);
        const double ex = excess(evaluate(g.make(th), c.ident, c.controller, 0, false, &c.base_basis, c.cancel));
        if (ex < start_excess) {
          start_excess = ex;
          g.theta0 = th;
        }
      }
      Fitted start;
      start.theta = g.theta0;
      start.model = g.make(start.theta);
      start.cost = evaluate(start.model, c.ident, c.controller, 0, false, &c.base_basis, c.cancel).fit.cost;
      Fitted r = whitened_refit(g, c, std::move(start), &c.base_basis);
      // Kept when it lowers the whitened cost of the hard sign's refit.
      if (r.whitened && excess(evaluate(r.model, c.ident, c.controller, 0, false, &c.base_basis, c.cancel)) < 0) {
        best = std::move(r);
        best_family = g;
      }
    }
  }
  const Eigen::VectorXd level = best.theta.head(c.m).cwiseAbs();
  const std::string motion =
      !best_motion.measured ? "simulated sample difference"
      : best_motion.span == 0 ? "measured sample difference"
                              : "measured difference over " + std::to_string(best_motion.span) + " samples";
  std::ostringstream ev;
  ev << "fitted Coulomb level [" << vec_list(level) << "] opposing the motion of " << c.out_name(best_j) << " (its "
     << motion << ")";
  if (c.residual.finite) {
    if (const std::optional<double> rho = sign_correlation(c, best_j))
      ev << "; residual correlation with the sign of the motion " << fmt(*rho, 2);
  }
  Candidate cand{Cause::kFriction, best.model, best.cost, {{"level", to_vec(level)}},
                 c.out_name(best_j) + (!best_motion.measured ? " difference (simulated)"
                                       : best_motion.span == 0 ? " difference (measured)"
                                                               : " difference over " +
                                                                     std::to_string(best_motion.span) +
                                                                     " samples (measured)"),
                 ev.str()};
  cand.search_multiplicity = 3.0 * c.q;  // the motion: each output, three ways
  cand.intervals = family_intervals(c, best_family, best, [m = c.m](const Eigen::VectorXd& th) {
    return std::map<std::string, std::vector<double>>{{"level", to_vec(th.head(m).cwiseAbs())}};
  });
  return {cand};
}

std::vector<Probe> probe_friction(const DiagnosisContext& c) {
  // A level of 5 % of each command's spread against the simulated motion of
  // each output (the measured motion carries the noise the residual carries,
  // so a probe along it would correlate with any residual).
  std::vector<Probe> out;
  for (int o = 0; o < c.q; ++o) {
    ExtendedModel start = c.base;
    start.velocity_output = o;
    for (Probe& p : entry_probes(start, &ExtendedModel::friction, Eigen::VectorXd::Zero(c.m),
                                 [&c](Eigen::Index j) { return 0.05 * c.ustd(j); }, true))
      out.push_back(std::move(p));
  }
  return out;
}

}  // namespace loopid::diagnosis
