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
  Family f;
  const Fitted r = fit_magnitude_part(c, Cause::kDeadZone, &ExtendedModel::dead_zone, {c.ustd},
                                      {0.03, 0.08, 0.15, 0.25, 0.4, 0.6, 0.8}, c.ustd, &f, true);
  const Eigen::VectorXd width = r.theta.cwiseAbs();
  std::ostringstream ev;
  ev << "fitted dead-zone half-width [" << vec_list(width) << "]";
  for (int j = 0; j < c.m; ++j) {
    const double inside = (c.ident.u.row(j).array().abs() < width(j)).cast<double>().mean() * 100.0;
    ev << "; the commanded " << c.in_name(j) << " is inside it on " << fmt(inside, 3) << " % of the samples";
  }
  Candidate cand{Cause::kDeadZone, r.model, r.cost, {{"width", to_vec(width)}}, "", ev.str()};
  cand.intervals = family_intervals(c, f, r, [](const Eigen::VectorXd& th) {
    return std::map<std::string, std::vector<double>>{{"width", to_vec(th.cwiseAbs())}};
  });
  return {cand};
}

std::vector<Probe> probe_dead_zone(const DiagnosisContext& c) {
  // A dead zone over the smallest 5 % and 30 % of each command the
  // simulation applies.
  std::vector<Probe> out;
  for (double share : {0.05, 0.3})
    for (Probe& p : entry_probes(c.base, &ExtendedModel::dead_zone, Eigen::VectorXd::Zero(c.m),
                                 [&c, share](Eigen::Index j) { return magnitude_quantile(c.command().row(j), share); },
                                 true))
      out.push_back(std::move(p));
  return out;
}

}  // namespace loopid::diagnosis
