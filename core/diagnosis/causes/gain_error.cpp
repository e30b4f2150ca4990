// Cause `gain_error`: each input acts with a gain other than the model's.

#include <sstream>

#include "core/diagnosis/causes.hpp"
#include "core/diagnosis/family.hpp"
#include "core/diagnosis/format.hpp"
#include "core/diagnosis/intervals.hpp"

namespace loopid::diagnosis {

std::vector<Candidate> fit_gain_error(const DiagnosisContext& c) {
  const Eigen::VectorXd ones = Eigen::VectorXd::Ones(c.m);
  const Family f = part_family(c, Cause::kGainError, &ExtendedModel::input_gain, ones, ones);
  const Fitted r = whitened_refit(f, c, fit_family(f, c, c.options.max_iterations, &c.base_basis), &c.base_basis);
  std::ostringstream ev;
  ev << "fitted gain ratio (measured/model) [" << vec_list(r.theta) << "] per input";
  if (c.residual.finite) {
    // A gain error leaves a residual proportional to the simulated output.
    const Eigen::MatrixXd& ys = c.before.fit.signals.y;
    for (int i = 0; i < c.q; ++i) {
      const Eigen::RowVectorXd s = ys.row(i).array() - ys.row(i).mean();
      const double den = s.squaredNorm();
      if (den > 0)
        ev << "; " << c.out_name(i) << " residual regressed on the simulated output: slope "
           << fmt(c.residual.ey.row(i).dot(s) / den);
    }
  }
  Candidate cand{Cause::kGainError, r.model, r.cost, {{"ratio", to_vec(r.theta)}}, "", ev.str()};
  cand.intervals = family_intervals(c, f, r, [](const Eigen::VectorXd& th) {
    return std::map<std::string, std::vector<double>>{{"ratio", to_vec(th)}};
  });
  return {cand};
}

std::vector<Probe> probe_gain_error(const DiagnosisContext& c) {
  // 5 % more gain on each input.
  return entry_probes(c.base, &ExtendedModel::input_gain, Eigen::VectorXd::Ones(c.m),
                      [](Eigen::Index) { return 1.05; });
}

}  // namespace loopid::diagnosis
