// Cause `dead_zone`: the actuator does nothing while the command is within
// ±w_j, u_z = sign(u) max(|u| − w_j, 0) (backlash in a gear train looks
// alike at the input).

#include <cmath>
#include <sstream>

#include "core/diagnosis/causes.hpp"
#include "core/diagnosis/family.hpp"
#include "core/diagnosis/format.hpp"
#include "core/diagnosis/intervals.hpp"

namespace loopid::diagnosis {

std::vector<Candidate> fit_dead_zone(const DiagnosisContext& c) {
  // A grid on the half-width common to every input (in input standard
  // deviations), then Levenberg–Marquardt per input from the best point.
  const ExtendedModel& base = c.base;
  double best = kInf, best_frac = 0.1;
  for (double frac : {0.03, 0.08, 0.15, 0.25, 0.4, 0.6, 0.8}) {
    ExtendedModel e = base;
    e.dead_zone = c.ustd * frac;
    const double cost = evaluate(e, c.ident, c.controller, 0, false, &c.base_basis, c.cancel).fit.cost;
    if (cost < best) {
      best = cost;
      best_frac = frac;
    }
    c.check();
  }
  Family f;
  f.cause = Cause::kDeadZone;
  f.theta0 = c.ustd * best_frac;
  f.typical = c.ustd;
  f.make = [&base](const Eigen::VectorXd& th) {
    ExtendedModel e = base;
    e.dead_zone = th.cwiseAbs();
    return e;
  };
  const Fitted r = fit_family(f, c, c.options.max_iterations, &c.base_basis);
  const Eigen::VectorXd width = r.theta.cwiseAbs();
  std::ostringstream ev;
  ev << "fitted dead-zone half-width [" << vec_list(width) << "]";
  for (int j = 0; j < c.m; ++j) {
    const double inside = (c.ident.u.row(j).array().abs() < width(j)).cast<double>().mean() * 100.0;
    ev << "; the commanded " << c.in_name(j) << " is inside it on " << fmt(inside, 3) << " % of the samples";
  }
  Candidate cand{Cause::kDeadZone, r.model, r.cost, {{"width", to_vec(width)}}, "", ev.str()};
  cand.intervals = family_intervals(c, f, r.theta, [](const Eigen::VectorXd& th) {
    return std::map<std::string, std::vector<double>>{{"width", to_vec(th.cwiseAbs())}};
  });
  return {cand};
}

}  // namespace loopid::diagnosis
