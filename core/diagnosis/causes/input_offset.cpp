// Cause `input_offset`: a constant added to each actuator input (an actuator
// bias, a load the controller compensates).

#include "core/diagnosis/causes.hpp"
#include "core/diagnosis/family.hpp"
#include "core/diagnosis/format.hpp"
#include "core/diagnosis/intervals.hpp"

namespace loopid::diagnosis {

std::vector<Candidate> fit_input_offset(const DiagnosisContext& c) {
  const Family f = part_family(c, Cause::kInputOffset, &ExtendedModel::input_offset, Eigen::VectorXd::Zero(c.m), c.ustd);
  const Fitted r = whitened_refit(f, c, fit_family(f, c, c.options.max_iterations, &c.base_basis), &c.base_basis);
  Candidate cand{Cause::kInputOffset, r.model, r.cost, {{"offset", to_vec(r.theta)}}, "",
                 "fitted input offset [" + vec_list(r.theta) + "]"};
  cand.intervals = family_intervals(c, f, r, [](const Eigen::VectorXd& th) {
    return std::map<std::string, std::vector<double>>{{"offset", to_vec(th)}};
  });
  return {cand};
}

std::vector<Probe> probe_input_offset(const DiagnosisContext& c) {
  // A tenth of each input's spread on that input.
  return entry_probes(c.base, &ExtendedModel::input_offset, Eigen::VectorXd::Zero(c.m),
                      [&c](Eigen::Index j) { return 0.1 * c.ustd(j); });
}

}  // namespace loopid::diagnosis
