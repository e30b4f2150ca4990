// Cause `output_saturation`: the sensor (or the process: a tank that
// overflows) clips each output to a range [low_i, high_i]; a side that does
// not clip is ±inf. A side is tried only where the measurement shows a
// plateau at its extreme.

#include <algorithm>
#include <array>
#include <cmath>
#include <sstream>
#include <vector>

#include "core/diagnosis/causes.hpp"
#include "core/diagnosis/family.hpp"
#include "core/diagnosis/format.hpp"
#include "core/diagnosis/intervals.hpp"

namespace loopid::diagnosis {

namespace {

struct Range {
  Eigen::VectorXd low, high;
};

ExtendedModel clipped(const ExtendedModel& base, const Range& r) {
  ExtendedModel e = base;
  e.output_low = r.low;
  e.output_high = r.high;
  return e;
}

// The noise before the clip of each output at an evaluation of `model`:
// where neither the measurement nor the simulation is within `band` of a
// limit the residual carries all the noise; on the plateau the measurement
// carries only what is added after the clip (nothing when the plateau is
// flat). The noise before the clip is the difference of the variances.
NoiseSetter noise_before_clip(const DiagnosisContext& c, const ExtendedModel& model, const Evaluation& ev,
                              const Eigen::VectorXd& band) {
  const Eigen::MatrixXd& ys = ev.fit.signals.y;
  if (ys.rows() != c.q || ys.cols() != c.N || model.output_low.size() != c.q || model.output_high.size() != c.q)
    return {};
  Eigen::VectorXd s = Eigen::VectorXd::Zero(c.q);
  for (int i = 0; i < c.q; ++i) {
    const double lo = model.output_low(i), hi = model.output_high(i), b = band(i);
    double inner = 0, plateau = 0, plateau_mean = 0;
    int n_inner = 0;
    std::vector<double> on;  // the plateau's deviations from its limit
    for (Eigen::Index k = 0; k < c.N; ++k) {
      const double y = c.ident.y(i, k), yh = ys(i, k);
      const bool at_limit = y >= hi - b || y <= lo + b;
      if (at_limit) {
        on.push_back(y - (y >= hi - b ? hi : lo));
      } else if (yh < hi - b && yh > lo + b) {
        inner += (y - yh) * (y - yh);
        ++n_inner;
      }
    }
    for (double d : on) plateau_mean += d / static_cast<double>(on.size());
    for (double d : on) plateau += (d - plateau_mean) * (d - plateau_mean);
    if (n_inner < 10) continue;
    const double total = inner / n_inner;
    const double after = on.size() > 1 ? plateau / static_cast<double>(on.size() - 1) : 0.0;
    s(i) = std::sqrt(std::max(0.0, total - after));
  }
  if (!s.allFinite()) return {};
  return [s](ExtendedModel& e) { e.output_noise = s; };
}

}  // namespace

// The measurement noise of a row, from its second differences (median
// absolute value / (0.6745 √6): a smooth signal's own changes mostly cancel).
double noise_level(const Eigen::RowVectorXd& y) {
  std::vector<double> d;
  for (Eigen::Index k = 2; k < y.size(); ++k) d.push_back(std::abs(y(k) - 2 * y(k - 1) + y(k - 2)));
  if (d.empty()) return 0.0;
  std::nth_element(d.begin(), d.begin() + static_cast<std::ptrdiff_t>(d.size() / 2), d.end());
  return d[d.size() / 2] / (0.6745 * std::sqrt(6.0));
}

std::vector<Candidate> fit_output_saturation(const DiagnosisContext& c) {
  const double inf = kInf;
  Range best{Eigen::VectorXd::Constant(c.q, -inf), Eigen::VectorXd::Constant(c.q, inf)};
  double best_cost = c.before.fit.cost;
  // A sensor that clips reports its limit: the measured output sits at its
  // extreme (within the measurement noise) on a share of the samples, a
  // plateau. A side counts only with a plateau of at least 0.5 % of the
  // samples (10 at least) within 4 noise levels (at most 2 % of the range) of the extreme; its limit
  // is that extreme, refined within the band. Without this an output clip
  // would shrink any simulated excursion larger than the data's and
  // "explain" noise.
  Eigen::VectorXd band(c.q), y_max(c.q), y_min(c.q);
  std::vector<std::array<bool, 2>> plateau(static_cast<size_t>(c.q));  // {high, low}
  const double min_count = std::max(10.0, 0.005 * static_cast<double>(c.N));
  for (int i = 0; i < c.q; ++i) {
    const Eigen::RowVectorXd y = c.ident.y.row(i);
    y_max(i) = y.maxCoeff();
    y_min(i) = y.minCoeff();
    // At most 2 % of the range: where the signal itself varies from sample
    // to sample like noise, the noise level says nothing about a plateau.
    band(i) = std::min(4.0 * noise_level(y), 0.02 * (y_max(i) - y_min(i))) + 1e-12 * (1 + y.cwiseAbs().maxCoeff());
    plateau[static_cast<size_t>(i)] = {(y.array() >= y_max(i) - band(i)).cast<double>().sum() >= min_count,
                                       (y.array() <= y_min(i) + band(i)).cast<double>().sum() >= min_count};
  }
  // Per output, each side with a plateau (high, low, both), the others as
  // found so far.
  for (int i = 0; i < c.q; ++i) {
    const auto& has = plateau[static_cast<size_t>(i)];
    for (int side = 0; side < 3; ++side) {
      if ((side != 1 && !has[0]) || (side != 0 && !has[1])) continue;
      Range r = best;
      if (side != 1) r.high(i) = y_max(i);
      if (side != 0) r.low(i) = y_min(i);
      const double cost = evaluate(clipped(c.base, r), c.ident, c.controller, 0, false, &c.base_basis, c.cancel).fit.cost;
      if (cost < best_cost) {
        best_cost = cost;
        best = r;
      }
      c.check();
    }
  }
  // Levenberg–Marquardt over the finite limits.
  std::vector<std::pair<int, bool>> active;  // (output, is_high)
  for (int i = 0; i < c.q; ++i) {
    if (std::isfinite(best.high(i))) active.push_back({i, true});
    if (std::isfinite(best.low(i))) active.push_back({i, false});
  }
  if (active.empty()) return {};
  Family f;
  f.cause = Cause::kOutputSaturation;
  f.theta0.resize(static_cast<Eigen::Index>(active.size()));
  f.typical.resize(f.theta0.size());
  for (size_t a = 0; a < active.size(); ++a) {
    const auto [i, high] = active[a];
    f.theta0(static_cast<Eigen::Index>(a)) = high ? best.high(i) : best.low(i);
    f.typical(static_cast<Eigen::Index>(a)) = c.ystd(i);
  }
  // Each limit within its band around the measured extreme.
  f.make = [&base = c.base, best, active, band](const Eigen::VectorXd& th) {
    Range r = best;
    for (size_t a = 0; a < active.size(); ++a) {
      const int i = active[a].first;
      double& lim = (active[a].second ? r.high : r.low)(i);
      lim = std::clamp(th(static_cast<Eigen::Index>(a)), lim - band(i), lim + band(i));
    }
    return clipped(base, r);
  };
  // The plain simulation-error estimate, not the whitened refit: the AR
  // noise model takes the noise as added after the clip, but on a plateau
  // the data carry none of it (the clip censors it). Its predictor then
  // follows the slow noise into each clip, and the limit with it (open-loop
  // simulation, limits 0.3-7 % high or low, many standard errors).
  Fitted fit = fit_family(f, c, c.options.max_iterations, &c.base_basis);
  // With the noise before the clip: the residual's where the measurement is
  // off the limits.
  fit = noise_refit(&f, c, std::move(fit), [&c, band](const Fitted& at, const Evaluation& ev) {
    return noise_before_clip(c, at.model, ev, band);
  });
  const Range r{fit.model.output_low, fit.model.output_high};
  std::vector<double> limit(static_cast<size_t>(c.q)), low, high;
  std::ostringstream ev, untested;
  bool asymmetric = false;
  for (int i = 0; i < c.q; ++i) {
    const Eigen::RowVectorXd y = c.ident.y.row(i);
    const double above = std::isfinite(r.high(i)) ? (y.array() >= r.high(i) - 1e-9 * (1 + std::abs(r.high(i)))).cast<double>().mean() : 0.0;
    const double below = std::isfinite(r.low(i)) ? (y.array() <= r.low(i) + 1e-9 * (1 + std::abs(r.low(i)))).cast<double>().mean() : 0.0;
    // The reported limit: the upper one, or the lower one when only it clips.
    const bool use_high = std::isfinite(r.high(i));
    limit[static_cast<size_t>(i)] = use_high ? r.high(i) : (std::isfinite(r.low(i)) ? r.low(i) : std::nan(""));
    if (std::isfinite(r.high(i)) && std::isfinite(r.low(i))) asymmetric = true;
    ev << (i ? "; " : "") << c.out_name(i) << " clipped to [" << fmt(r.low(i)) << ", " << fmt(r.high(i))
       << "] (measured at the limit on " << fmt(100 * (above + below), 3) << " % of the samples)";
    const Eigen::RowVectorXd yv = c.valid.y.row(i);
    if (std::isfinite(r.high(i)) && yv.maxCoeff() < r.high(i) - 0.05 * c.ystd(i))
      untested << (untested.tellp() ? "; " : "") << "the validation " << c.out_name(i) << " stays below the upper limit "
               << fmt(r.high(i)) << " (max " << fmt(yv.maxCoeff()) << ")";
    if (std::isfinite(r.low(i)) && yv.minCoeff() > r.low(i) + 0.05 * c.ystd(i))
      untested << (untested.tellp() ? "; " : "") << "the validation " << c.out_name(i) << " stays above the lower limit "
               << fmt(r.low(i)) << " (min " << fmt(yv.minCoeff()) << ")";
  }
  // The reported limit of each output as an index into θ (the side chosen above).
  std::vector<int> limit_at(static_cast<size_t>(c.q), -1), low_at(static_cast<size_t>(c.q), -1),
      high_at(static_cast<size_t>(c.q), -1);
  for (size_t a = 0; a < active.size(); ++a) (active[a].second ? high_at : low_at)[static_cast<size_t>(active[a].first)] = static_cast<int>(a);
  for (int i = 0; i < c.q; ++i) {
    const size_t ii = static_cast<size_t>(i);
    limit_at[ii] = (high_at[ii] >= 0 && limit[ii] == r.high(i)) ? high_at[ii] : low_at[ii];
  }
  std::map<std::string, std::vector<double>> params{{"limit", limit}};
  if (asymmetric) {
    params["low"] = to_vec(r.low);
    params["high"] = to_vec(r.high);
  }
  Candidate cand{Cause::kOutputSaturation, fit.model, fit.cost, params, "", ev.str()};
  cand.untestable_detail = untested.str();
  cand.search_multiplicity = 3.0 * c.q;  // which side clips, per output
  cand.intervals = family_intervals(c, f, fit, [limit_at, low_at, high_at, asymmetric](const Eigen::VectorXd& th) {
    auto pick = [&th](const std::vector<int>& at, double none) {
      std::vector<double> v;
      for (int k : at) v.push_back(k >= 0 ? th(k) : none);
      return v;
    };
    std::map<std::string, std::vector<double>> p{{"limit", pick(limit_at, std::nan(""))}};
    if (asymmetric) {
      p["low"] = pick(low_at, -HUGE_VAL);
      p["high"] = pick(high_at, HUGE_VAL);
    }
    return p;
  });
  return {cand};
}

}  // namespace loopid::diagnosis
