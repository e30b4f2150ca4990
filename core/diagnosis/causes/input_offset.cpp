// Cause `input_offset`: a constant added to each actuator input (an actuator
// bias, a load the controller compensates).

#include "core/diagnosis/causes.hpp"
#include "core/diagnosis/family.hpp"
#include "core/diagnosis/format.hpp"

namespace loopid::diagnosis {

std::vector<Candidate> fit_input_offset(const DiagnosisContext& c) {
  const Fitted r =
      fit_part(c, Cause::kInputOffset, &ExtendedModel::input_offset, Eigen::VectorXd::Zero(c.m), c.ustd);
  return {Candidate{Cause::kInputOffset, r.model, r.cost, {{"offset", to_vec(r.theta)}}, "",
                    "fitted input offset [" + vec_list(r.theta) + "]"}};
}

}  // namespace loopid::diagnosis
