// Cause `input_saturation`: a static limit ±L_j on each actuator input.

#include <sstream>

#include "core/diagnosis/causes.hpp"
#include "core/diagnosis/family.hpp"
#include "core/diagnosis/format.hpp"
#include "core/diagnosis/intervals.hpp"

namespace loopid::diagnosis {

std::vector<Candidate> fit_input_saturation(const DiagnosisContext& c) {
  // A grid on fractions of max|u|, the measured command's and the one the
  // simulation applies (c.command_max), then LM from the best point.
  Family f;
  const Fitted r = fit_magnitude_part(c, Cause::kInputSaturation, &ExtendedModel::saturation, {c.umax, c.command_max},
                                      {0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.85, 0.9, 0.95}, c.ustd, &f, true);
  const Eigen::VectorXd lim = r.theta.cwiseAbs();
  std::ostringstream ev;
  ev << "fitted limit [" << vec_list(lim) << "]";
  for (int j = 0; j < c.m; ++j) {
    const double clipped = (c.ident.u.row(j).array().abs() > lim(j)).cast<double>().mean() * 100.0;
    ev << "; commanded |" << c.in_name(j) << "| exceeds it on " << fmt(clipped, 3) << " % of the samples (max "
       << fmt(c.umax(j)) << ")";
  }
  Candidate cand{Cause::kInputSaturation, r.model, r.cost, {{"limit", to_vec(lim)}}, "", ev.str()};
  // The validation record tests a limit only as far as its command goes
  // beyond it: below it on every sample, or beyond it on too few samples or
  // by too little for the held-out test to see (the detail serves only when
  // that test finds the finding untestable).
  std::ostringstream untested;
  for (int j = 0; j < c.m; ++j) {
    const Eigen::ArrayXd a = c.valid.u.row(j).cwiseAbs().transpose().array();
    const double vmax = a.size() ? a.maxCoeff() : 0.0;
    untested << (j ? "; " : "") << "the commanded |" << c.in_name(j) << "| of the validation data ";
    if (vmax < lim(j))
      untested << "stays below the limit " << fmt(lim(j)) << " (max " << fmt(vmax) << ")";
    else
      untested << "exceeds the limit " << fmt(lim(j)) << " on " << fmt(100.0 * (a > lim(j)).cast<double>().mean(), 3)
               << " % of the samples only (max " << fmt(vmax) << ")";
  }
  cand.untestable_detail = untested.str();
  cand.intervals = family_intervals(c, f, r, [](const Eigen::VectorXd& th) {
    return std::map<std::string, std::vector<double>>{{"limit", to_vec(th.cwiseAbs())}};
  });
  return {cand};
}

std::vector<Probe> probe_input_saturation(const DiagnosisContext& c) {
  // A limit that clips the largest 2 % and 20 % of each command the
  // simulation applies.
  std::vector<Probe> out;
  for (double share : {0.02, 0.2})
    for (Probe& p : entry_probes(c.base, &ExtendedModel::saturation, Eigen::VectorXd::Constant(c.m, 1e300),
                                 [&c, share](Eigen::Index j) {
                                   return magnitude_quantile(c.command().row(j), 1.0 - share);
                                 },
                                 true))
      out.push_back(std::move(p));
  return out;
}

}  // namespace loopid::diagnosis
