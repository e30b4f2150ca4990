// Cause `input_delay`: one dead time per input on the integer grid
// 0..max_delay.
//
// The simulation error is multimodal in the delays (a lightly damped plant
// fits nearly as well one period of its mode further on). The delay common
// to every input is searched exhaustively; with several inputs, each delay is
// then refined by coordinate descent (each input's delay on the whole grid
// with the others fixed, until none changes) from each of the three best
// local minima of the common-delay cost, so that every basin the common line
// sees is explored, not three neighbours of one. A point of the grid is
// costed once however many descents pass through it.

#include <algorithm>
#include <cmath>
#include <map>
#include <sstream>
#include <utility>

#include "core/diagnosis/causes.hpp"
#include "core/diagnosis/format.hpp"
#include "core/diagnosis/intervals.hpp"

namespace loopid::diagnosis {

namespace {

ExtendedModel delayed(const ExtendedModel& base, const Eigen::VectorXi& d) {
  ExtendedModel e = base;
  e.delay = d.minCoeff();
  if (d.size() > 1) e.input_delays = d;
  return e;
}

// The cost of the delays d on the identification data, each point once.
class DelayCost {
 public:
  explicit DelayCost(const DiagnosisContext& c) : c_(c) {}
  double operator()(const Eigen::VectorXi& d) {
    const std::vector<int> key(d.data(), d.data() + d.size());
    const auto it = costed_.find(key);
    if (it != costed_.end()) return it->second;
    const double cost = evaluate(delayed(c_.base, d), c_.ident, c_.controller, 0, false, &c_.base_basis, c_.cancel).fit.cost;
    costed_.emplace(key, cost);
    return cost;
  }

 private:
  const DiagnosisContext& c_;
  std::map<std::vector<int>, double> costed_;
};

struct DelayPoint {
  Eigen::VectorXi d;
  double cost;
};

// Coordinate descent from `at`: each input's delay over the whole grid
// 0..max_d with the others fixed, until a sweep changes none (4 sweeps at most).
DelayPoint descend_on_grid(const DiagnosisContext& c, DelayCost& cost, DelayPoint at, int max_d) {
  for (int sweep = 0; sweep < 4; ++sweep) {
    bool changed = false;
    for (int j = 0; j < c.m; ++j)
      for (int d = 0; d <= max_d; ++d) {
        Eigen::VectorXi trial = at.d;
        trial(j) = d;
        if (d == at.d(j) || trial.maxCoeff() == 0) continue;
        const double cj = cost(trial);
        c.check();
        if (cj < at.cost) {
          at = {trial, cj};
          changed = true;
        }
      }
    if (!changed) break;
  }
  return at;
}

// Steepest descent from `at` within its basin: one sample of one input or of
// every input at a time, which finds per-input delays close to a common one.
DelayPoint descend_in_basin(const DiagnosisContext& c, DelayCost& cost, DelayPoint at, int max_d) {
  for (bool moved = true; moved;) {
    moved = false;
    DelayPoint next = at;
    for (int j = -1; j < c.m; ++j)
      for (int step = -1; step <= 1; step += 2) {
        Eigen::VectorXi trial = at.d;
        if (j < 0)
          trial.array() += step;
        else
          trial(j) += step;
        if (trial.minCoeff() < 0 || trial.maxCoeff() > max_d || trial.maxCoeff() == 0) continue;
        const double cj = cost(trial);
        c.check();
        if (cj < next.cost) next = {trial, cj};
      }
    if (next.cost < at.cost) {
      at = next;
      moved = true;
    }
  }
  return at;
}

// Per-input delays from the common-delay cost `line` (index d = 1..max_d):
// descents from its local minima (then from the best remaining delays), best
// first. Improves `best` in place.
void search_per_input(const DiagnosisContext& c, DelayCost& cost, const std::vector<double>& line, int max_d,
                      DelayPoint* best) {
  std::vector<std::pair<double, int>> minima, rest;
  for (int d = 1; d <= max_d; ++d) {
    const double cd = line[static_cast<size_t>(d)];
    const bool left = d == 1 || cd <= line[static_cast<size_t>(d - 1)];
    const bool right = d == max_d || cd <= line[static_cast<size_t>(d + 1)];
    (left && right ? minima : rest).push_back({cd, d});
  }
  std::sort(minima.begin(), minima.end());
  std::sort(rest.begin(), rest.end());
  const size_t local_minima = minima.size();
  minima.insert(minima.end(), rest.begin(), rest.end());
  auto start = [&](size_t s) { return DelayPoint{Eigen::VectorXi::Constant(c.m, minima[s].second), minima[s].first}; };
  for (size_t s = 0; s < minima.size() && s < 3; ++s) {
    const DelayPoint at = descend_on_grid(c, cost, start(s), max_d);
    if (at.cost < best->cost) *best = at;
  }
  // The descents above move a delay anywhere on its grid, so they can jump
  // to another basin; each local minimum of the common line is also descended
  // within its own basin.
  for (size_t s = 0; s < local_minima; ++s) {
    const DelayPoint at = descend_in_basin(c, cost, start(s), max_d);
    if (at.cost < best->cost) *best = at;
  }
}

// The evidence: per input the lag of the largest residual cross-correlation,
// and the delays found against the common one and the baseline.
std::string delay_evidence(const DiagnosisContext& c, const DelayPoint& best, double common_cost, bool per_input) {
  std::ostringstream ev;
  if (c.residual.finite) {
    const ResidualAnalysis& ra = c.residual.ra;
    for (int j = 0; j < c.m; ++j) {
      double peak = 0;
      int lag = 0;
      Eigen::Index pi = 0;
      for (int i = 0; i < c.q; ++i)
        for (int L = 0; L <= ra.max_lag; ++L) {
          const double cc =
              std::abs(ra.cross_correlation[static_cast<size_t>(i)][static_cast<size_t>(j)](L + ra.max_lag));
          if (cc > peak) {
            peak = cc;
            lag = L;
            pi = i;
          }
        }
      ev << "residual of " << c.out_name(pi) << " cross-correlated with " << c.in_name(j) << ": peak at lag " << lag
         << " (" << fmt(peak, 2) << ", band " << fmt(ra.confidence_95, 2) << "); ";
    }
  }
  if (c.m == 1 || !per_input) {
    ev << "simulation error smallest with a delay of " << best.d(0) << " samples";
  } else {
    ev << "simulation error smallest with one delay per input [";
    for (int j = 0; j < c.m; ++j) ev << (j ? ", " : "") << c.in_name(j) << ": " << best.d(j);
    ev << "] samples (" << fmt(100 * (1 - best.cost / common_cost), 3)
       << " % below the best delay common to every input)";
  }
  ev << " (" << fmt(100 * (1 - best.cost / c.before.fit.cost), 3) << " % below the baseline's)";
  return ev.str();
}

}  // namespace

std::vector<Candidate> fit_input_delay(const DiagnosisContext& c) {
  DelayCost cost(c);
  const int m = c.m;
  const int max_d = static_cast<int>(std::min<Eigen::Index>(c.options.max_delay, c.N / 4 - 1));
  DelayPoint best{Eigen::VectorXi::Zero(m), kInf};
  // The best delay common to every input (for the evidence, and the starts).
  std::vector<double> line(static_cast<size_t>(std::max(max_d + 1, 1)), kInf);
  for (int d = 1; d <= max_d; ++d) {
    line[static_cast<size_t>(d)] = cost(Eigen::VectorXi::Constant(m, d));
    c.check();
  }
  for (int d = 1; d <= max_d; ++d)
    if (line[static_cast<size_t>(d)] < best.cost) best = {Eigen::VectorXi::Constant(m, d), line[static_cast<size_t>(d)]};
  const double common_cost = best.cost;
  if (m > 1 && max_d >= 1) search_per_input(c, cost, line, max_d, &best);
  if (!(best.d.maxCoeff() > 0)) return {};
  const ExtendedModel e = delayed(c.base, best.d);
  std::vector<double> samples(static_cast<size_t>(m)), seconds(static_cast<size_t>(m));
  for (int j = 0; j < m; ++j) {
    samples[static_cast<size_t>(j)] = best.d(j);
    seconds[static_cast<size_t>(j)] = best.d(j) * c.dt;
  }
  Candidate cand{Cause::kInputDelay, e, best.cost, {{"samples", samples}, {"seconds", seconds}}, "",
                 delay_evidence(c, best, common_cost, e.per_input_delay())};
  // The delays are one point of the grid (max_d per input).
  cand.search_multiplicity = std::pow(static_cast<double>(std::max(1, max_d)), m);
  const Eigen::VectorXi d_best = best.d;
  cand.intervals = [&c, d_best, max_d]() {
    // Per input, the delays whose profile cost excess stays within the
    // threshold, stepping out from the best one: the excess minimised over
    // the other inputs' delays (a descent by single samples from where the
    // previous step left them). The others held at their best would cut the
    // set short where two inputs' delays trade against each other: on a
    // 3×2 plant the truth (8, 2) lay outside the sets {9} × {1} so.
    const Eigen::Index rows = c.q + (c.closed ? c.m : 0);
    const Evaluation best_ev = evaluate(delayed(c.base, d_best), c.ident, c.controller, 0, false, &c.base_basis, c.cancel);
    const CostExcess excess(best_ev, rows, c.N);
    const auto excess_at = [&](const Eigen::VectorXi& d) {
      return excess(evaluate(delayed(c.base, d), c.ident, c.controller, 0, false, &c.base_basis, c.cancel));
    };
    // min over the delays other than input j's, from d (updated in place).
    const auto profile = [&](Eigen::VectorXi* d, Eigen::Index j) {
      double at = excess_at(*d);
      for (bool moved = true; moved;) {
        moved = false;
        for (Eigen::Index i = 0; i < d->size(); ++i)
          for (int s : {-1, 1}) {
            if (i == j || (*d)(i) + s < 0 || (*d)(i) + s > max_d) continue;
            Eigen::VectorXi t = *d;
            t(i) += s;
            const double e = excess_at(t);
            if (e < at) {
              at = e;
              *d = t;
              moved = true;
            }
          }
        c.check();
      }
      return at;
    };
    std::map<std::string, ParameterInterval> out;
    ParameterInterval& ps = out["samples"];
    ps.method = "profile of the whitened simulation-error cost (minimised over the other inputs' delays)";
    for (Eigen::Index j = 0; j < d_best.size(); ++j) {
      std::vector<double> set{static_cast<double>(d_best(j))};
      for (int dir : {-1, 1}) {
        Eigen::VectorXi d = d_best;
        for (int k = 1; k <= 5; ++k) {
          d(j) = d_best(j) + dir * k;
          if (d(j) < 0 || d(j) > max_d) break;
          if (profile(&d, j) > kProfileThreshold) break;
          set.push_back(d(j));
        }
      }
      std::sort(set.begin(), set.end());
      ps.sets.push_back(set);
      ps.low.push_back(set.front());
      ps.high.push_back(set.back());
    }
    ParameterInterval& pt = out["seconds"];
    pt.method = ps.method;
    for (size_t j = 0; j < ps.sets.size(); ++j) {
      pt.low.push_back(ps.low[j] * c.dt);
      pt.high.push_back(ps.high[j] * c.dt);
    }
    return out;
  };
  return {cand};
}

std::vector<Probe> probe_input_delay(const DiagnosisContext& c) {
  // One sample (the direction of any small delay: the command's difference)
  // and a quarter of the grid (a long dead time), per input.
  std::vector<Probe> out;
  const int max_d = static_cast<int>(std::min<Eigen::Index>(c.options.max_delay, c.N / 4 - 1));
  if (max_d < 1) return out;
  for (int j = 0; j < c.m; ++j)
    for (int d : {1, std::max(2, max_d / 4)}) {
      if (d > max_d) continue;
      Eigen::VectorXi dj = Eigen::VectorXi::Zero(c.m);
      dj(j) = d;
      out.push_back(Probe{delayed(c.base, dj), 1.0, true});
    }
  return out;
}

}  // namespace loopid::diagnosis
