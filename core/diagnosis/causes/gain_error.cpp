// Cause `gain_error`: each input acts with a gain other than the model's.

#include <sstream>

#include "core/diagnosis/causes.hpp"
#include "core/diagnosis/family.hpp"
#include "core/diagnosis/format.hpp"

namespace loopid::diagnosis {

std::vector<Candidate> fit_gain_error(const DiagnosisContext& c) {
  const Eigen::VectorXd ones = Eigen::VectorXd::Ones(c.m);
  const Fitted r = fit_part(c, Cause::kGainError, &ExtendedModel::input_gain, ones, ones);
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
  return {Candidate{Cause::kGainError, r.model, r.cost, {{"ratio", to_vec(r.theta)}}, "", ev.str()}};
}

}  // namespace loopid::diagnosis
