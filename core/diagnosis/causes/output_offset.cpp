// Cause `output_offset`: a constant added to each output (a sensor bias, an
// operating point the model does not carry).

#include "core/diagnosis/causes.hpp"
#include "core/diagnosis/family.hpp"
#include "core/diagnosis/format.hpp"

namespace loopid::diagnosis {

std::vector<Candidate> fit_output_offset(const DiagnosisContext& c) {
  // From the residual's mean (linear in θ in open loop: LM converges in a step).
  const Eigen::VectorXd start =
      c.residual.finite ? Eigen::VectorXd(c.residual.ey.rowwise().mean()) : Eigen::VectorXd::Zero(c.q);
  const Fitted r = fit_part(c, Cause::kOutputOffset, &ExtendedModel::output_offset, start, c.ystd);
  return {Candidate{Cause::kOutputOffset, r.model, r.cost, {{"offset", to_vec(r.theta)}}, "",
                    "fitted output offset [" + vec_list(r.theta) + "]"}};
}

}  // namespace loopid::diagnosis
