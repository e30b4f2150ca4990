// Cause `time_variation`: the plant's input gains change by a ratio per
// input at one sample of the record.

#include <algorithm>
#include <cmath>
#include <sstream>
#include <utility>

#include "core/diagnosis/causes.hpp"
#include "core/diagnosis/family.hpp"
#include "core/diagnosis/format.hpp"
#include "core/diagnosis/intervals.hpp"

namespace loopid::diagnosis {

namespace {

// Rounds of the change sample's refinement at most (time_variation below).
constexpr int kChangeRounds = 4;

// The ratios θ of a change at sample `at`, from θ0.
Family change_at(const DiagnosisContext& c, Eigen::Index at, const Eigen::VectorXd& theta0) {
  Family f;
  f.cause = Cause::kTimeVariation;
  f.theta0 = theta0;
  f.typical = Eigen::VectorXd::Ones(c.m);
  f.make = [&base = c.base, at](const Eigen::VectorXd& th) {
    ExtendedModel e = base;
    e.change_sample = at;
    e.change_ratio = th;
    return e;
  };
  return f;
}

struct Change {
  Fitted fit;
  Eigen::Index at = -1;
};

// Coarse grid of options.change_grid change times on 5..95 % of the record,
// three Levenberg–Marquardt steps from ratio 1 at each point (in closed loop
// the cost is not quadratic in the ratio, so one step can misjudge a point);
// the three best points are fitted to convergence. `spacing`: of the grid.
Change coarse_change(const DiagnosisContext& c, double* spacing) {
  const Eigen::VectorXd ones = Eigen::VectorXd::Ones(c.m);
  const int G = std::max(4, c.options.change_grid);
  const double lo = 0.05 * static_cast<double>(c.N), hi = 0.95 * static_cast<double>(c.N);
  *spacing = (hi - lo) / (G - 1);
  std::vector<std::pair<double, Eigen::Index>> coarse;
  for (int g = 0; g < G; ++g) {
    const Eigen::Index at = static_cast<Eigen::Index>(std::lround(lo + g * *spacing));
    coarse.push_back({fit_family(change_at(c, at, ones), c, 3, &c.base_basis).cost, at});
    c.check();
  }
  std::sort(coarse.begin(), coarse.end());
  Change best;
  for (size_t i = 0; i < coarse.size() && i < 3; ++i) {
    Fitted r = fit_family(change_at(c, coarse[i].second, ones), c, c.options.max_iterations, &c.base_basis);
    if (r.cost < best.fit.cost) {
      best.fit = std::move(r);
      best.at = coarse[i].second;
    }
    c.check();
  }
  return best;
}

}  // namespace

std::vector<Candidate> fit_time_variation(const DiagnosisContext& c) {
  if (c.N < 40) return {};
  double spacing = 0.0;
  Change best = coarse_change(c, &spacing);
  // Refine the change time on a finer grid around the best coarse one,
  // starting each point from the best ratio.
  const Eigen::Index c0 = best.at;
  const Eigen::VectorXd theta_c0 = best.fit.theta;
  for (int g = -4; g <= 4; ++g) {
    if (g == 0) continue;
    const Eigen::Index at = c0 + static_cast<Eigen::Index>(std::lround(g * spacing / 4.0));
    if (at <= 1 || at >= c.N - 1) continue;
    Fitted r = fit_family(change_at(c, at, theta_c0), c, 2, &c.base_basis);
    if (r.cost < best.fit.cost) {
      best.fit = std::move(r);
      best.at = at;
    }
  }
  // To one sample, on the criterion of the change sample's profile set
  // (below): the whitened simulation-error cost, the filter from the
  // residual at the current best. The plain cost's minimum in the change
  // sample can lie far from the whitened one's when the residual is
  // strongly coloured (an unstable plant in closed loop: 93 samples, the
  // truth's whitened cost 6000 noise variances below the plain optimum's),
  // and a set measured in one criterion about the other's optimum misses
  // the truth. Within a quarter spacing of the best, every eighth of that,
  // then every sample within one such step of the best, the ratio held (one
  // simulation each); the ratio is then refitted there (the grids alone
  // leave the change up to an eighth of the spacing from the optimum).
  const Eigen::Index rows = c.q + (c.closed ? c.m : 0);
  const auto model_at = [&](Eigen::Index s, const Eigen::VectorXd& th) { return change_at(c, s, th).make(th); };
  const auto scan = [&](Eigen::Index reach, Eigen::Index stride) {
    const Eigen::Index centre = best.at;
    const CostExcess excess(evaluate(model_at(centre, best.fit.theta), c.ident, c.controller, 0, false,
                                     &c.base_basis, c.cancel),
                            rows, c.N);
    double lowest = 0.0;
    for (Eigen::Index s = centre - reach; s <= centre + reach; s += stride) {
      if (s <= 1 || s >= c.N - 1 || s == centre) continue;
      const double e =
          excess(evaluate(model_at(s, best.fit.theta), c.ident, c.controller, 0, false, &c.base_basis, c.cancel));
      if (e < lowest) {
        lowest = e;
        best.at = s;
      }
      c.check();
    }
  };
  const auto refit_at_best = [&]() {
    Fitted f = fit_family(change_at(c, best.at, best.fit.theta), c, c.options.max_iterations, &c.base_basis);
    const Family at_fit = change_at(c, best.at, f.theta);  // before f is moved from
    best.fit = whitened_refit(at_fit, c, std::move(f), &c.base_basis);
  };
  const Eigen::Index quarter = std::max<Eigen::Index>(1, std::lround(spacing / 4.0));
  const Eigen::Index step = std::max<Eigen::Index>(1, quarter / 8);
  if (best.at != c0)  // the finer grid's fits ran two iterations
    refit_at_best();
  else {
    const Family at_fit = change_at(c, best.at, best.fit.theta);  // before best.fit is moved from
    best.fit = whitened_refit(at_fit, c, std::move(best.fit), &c.base_basis);
  }
  // First over the whole record every quarter spacing: the plain grids
  // can also pick another basin (a weak change on a 2×2 record with a
  // rank-1 B: the plain optimum at 1696, the whitened one's at 1875, 38
  // noise variances lower, the truth 1887).
  {
    const Eigen::Index start = best.at;
    scan(c.N, quarter);
    if (best.at != start) refit_at_best();
  }
  // Rounds follow the descent: while a round moves the change, the ratio is
  // refitted there and the next round's window centred on it (the plain
  // grids can leave the whitened optimum more than a quarter spacing away:
  // 104 samples with a quarter of 78 on a 2×2 record simulated on u).
  for (int round = 0; round < kChangeRounds; ++round) {
    const Eigen::Index start = best.at;
    if (step > 1) scan(quarter, step);
    scan(step, 1);
    if (best.at == start) break;
    refit_at_best();
  }
  const double t = c.ident.t0 + best.at * c.dt;
  std::ostringstream ev;
  ev << "plant gain after t = " << fmt(t, 5) << " s (sample " << best.at << ") is [" << vec_list(best.fit.theta)
     << "]x the gain before";
  Candidate cand{Cause::kTimeVariation, best.fit.model, best.fit.cost,
                 {{"change_time_s", {t}},
                  {"change_sample", {static_cast<double>(best.at)}},
                  {"ratio", to_vec(best.fit.theta)}},
                 "", ev.str()};
  // The change time is one of the grid's (refined four times finer).
  cand.search_multiplicity = 4.0 * std::max(4, c.options.change_grid);
  const Eigen::Index at = best.at;
  const Eigen::VectorXd ratio = best.fit.theta;
  const bool whitened = best.fit.whitened;
  cand.intervals = [&c, at, ratio, whitened, rows]() {
    auto out = fisher_intervals(
        c, change_at(c, at, ratio).make, ratio, Eigen::VectorXd::Ones(c.m),
        [](const Eigen::VectorXd& th) { return std::map<std::string, std::vector<double>>{{"ratio", to_vec(th)}}; },
        whitened);
    // The change time: the profile set, every sample whose cost, with the
    // ratio refitted there (two iterations of each criterion from the optimum),
    // exceeds the best one's by at most the threshold. Each side's edge by a
    // doubling search from the best sample and a bisection (the excess grows
    // away from the optimum), so that the set is resolved to one sample.
    const Evaluation best_ev = evaluate(change_at(c, at, ratio).make(ratio), c.ident, c.controller, 0, false,
                                        &c.base_basis, c.cancel);
    const CostExcess excess(best_ev, rows, c.N);
    auto inside = [&](Eigen::Index s) {
      const Family fam = change_at(c, s, ratio);
      const Fitted f = whitened_refit(fam, c, fit_family(fam, c, 2, &c.base_basis), &c.base_basis, 2);
      const Evaluation e = evaluate(f.model, c.ident, c.controller, 0, false, &c.base_basis, c.cancel);
      return excess(e) <= kChangePointThreshold;
    };
    Eigen::Index lo = at, hi = at;
    for (int dir : {-1, 1}) {
      const Eigen::Index room = dir < 0 ? at - 1 : c.N - 1 - at;  // samples 1 … N-1 are change times
      Eigen::Index good = 0, bad = -1;
      for (Eigen::Index d = 1; good < room; d = std::min(2 * d, room)) {
        if (!inside(at + dir * d)) {
          bad = d;
          break;
        }
        good = d;
      }
      while (bad > good + 1) {
        const Eigen::Index mid = (good + bad) / 2;
        (inside(at + dir * mid) ? good : bad) = mid;
      }
      (dir < 0 ? lo : hi) = at + dir * good;
    }
    ParameterInterval& ps = out["change_sample"];
    ps.method = "profile of the whitened simulation-error cost (ratio refitted)";
    ps.low = {static_cast<double>(lo)};
    ps.high = {static_cast<double>(hi)};
    ParameterInterval& pt = out["change_time_s"];
    pt.method = ps.method;
    pt.low = {c.ident.t0 + static_cast<double>(lo) * c.dt};
    pt.high = {c.ident.t0 + static_cast<double>(hi) * c.dt};
    return out;
  };
  return {cand};
}

std::vector<Probe> probe_time_variation(const DiagnosisContext& c) {
  // A 5 % change of each input gain at a quarter, half and three quarters
  // of the window.
  std::vector<Probe> out;
  for (double at : {0.25, 0.5, 0.75}) {
    ExtendedModel start = c.base;
    start.change_sample = static_cast<Eigen::Index>(at * static_cast<double>(c.N));
    for (Probe& p : entry_probes(start, &ExtendedModel::change_ratio, Eigen::VectorXd::Ones(c.m),
                                 [](Eigen::Index) { return 1.05; }))
      out.push_back(std::move(p));
  }
  return out;
}

}  // namespace loopid::diagnosis
