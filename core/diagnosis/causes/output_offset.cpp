// Cause `output_offset`: a constant added to each output (a sensor bias, an
// operating point the model does not carry).

#include "core/diagnosis/causes.hpp"
#include "core/diagnosis/family.hpp"
#include "core/diagnosis/format.hpp"
#include "core/diagnosis/intervals.hpp"

namespace loopid::diagnosis {

std::vector<Candidate> fit_output_offset(const DiagnosisContext& c) {
  // From the residual's mean (linear in θ in open loop: LM converges in a step).
  const Eigen::VectorXd start =
      c.residual.finite ? Eigen::VectorXd(c.residual.ey.rowwise().mean()) : Eigen::VectorXd::Zero(c.q);
  const Family f = part_family(c, Cause::kOutputOffset, &ExtendedModel::output_offset, start, c.ystd);
  const Fitted r = whitened_refit(f, c, fit_family(f, c, c.options.max_iterations, &c.base_basis), &c.base_basis);
  Candidate cand{Cause::kOutputOffset, r.model, r.cost, {{"offset", to_vec(r.theta)}}, "",
                 "fitted output offset [" + vec_list(r.theta) + "]"};
  cand.intervals = family_intervals(c, f, r, [](const Eigen::VectorXd& th) {
    return std::map<std::string, std::vector<double>>{{"offset", to_vec(th)}};
  });
  return {cand};
}

std::vector<Probe> probe_output_offset(const DiagnosisContext& c) {
  // A tenth of each output's spread on that output.
  return entry_probes(c.base, &ExtendedModel::output_offset, Eigen::VectorXd::Zero(c.q),
                      [&c](Eigen::Index i) { return 0.1 * c.ystd(i); });
}

}  // namespace loopid::diagnosis
