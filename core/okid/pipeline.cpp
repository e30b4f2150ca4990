#include "core/okid/pipeline.hpp"

#include <cmath>

#include "core/model/simulate.hpp"

namespace loopid {

DetrendInfo identification_means(const Dataset& data, bool detrend) {
  if (detrend) return channel_means(data);
  DetrendInfo means;
  means.u_mean = Eigen::VectorXd::Zero(data.num_inputs());
  means.y_mean = Eigen::VectorXd::Zero(data.num_outputs());
  means.r_mean = Eigen::VectorXd::Zero(data.r.rows());
  means.uf_mean = Eigen::VectorXd::Zero(data.uf.rows());
  return means;
}

void check_prior(const StateSpace* prior, int inputs, int outputs, double dt, const std::string& data_name) {
  if (prior == nullptr) return;
  prior->check_consistent();
  LOOPID_THROW_UNLESS(prior->num_inputs() == inputs && prior->num_outputs() == outputs,
                      "prior model has " + std::to_string(prior->num_inputs()) + " inputs and " +
                          std::to_string(prior->num_outputs()) + " outputs, " + data_name + " " +
                          std::to_string(inputs) + " and " + std::to_string(outputs));
  if (dt > 0)
    LOOPID_THROW_UNLESS(std::abs(prior->dt - dt) <= 1e-6 * dt, "prior model dt = " + std::to_string(prior->dt) +
                                                                    " differs from the dt of " + data_name + " = " +
                                                                    std::to_string(dt));
}

const Controller* validation_controller(const IdentifyResult& res, const Controller* prior_controller) {
  if (prior_controller != nullptr && !prior_controller->empty()) return prior_controller;
  if (!res.identified_controller.empty()) return &res.identified_controller;
  return nullptr;
}

void validate_identified(IdentifyResult* res, const Dataset* validation, const ValidationOptions& options,
                         const StateSpace* prior, const Controller* prior_controller, const CancelToken* cancel,
                         PipelineClock* clock) {
  if (clock != nullptr) clock->start("validation");
  const StateSpace& model = res->model;
  const int m = model.num_inputs(), q = model.num_outputs();
  const Controller* loop_controller = validation_controller(*res, prior_controller);
  res->has_prior = prior != nullptr;
  if (validation != nullptr) {
    validation->check_consistent();
    LOOPID_THROW_UNLESS(validation->num_inputs() == m && validation->num_outputs() == q,
                        "validation data has " + std::to_string(validation->num_inputs()) + " inputs and " +
                            std::to_string(validation->num_outputs()) + " outputs, the identification data " +
                            std::to_string(m) + " and " + std::to_string(q));
    const Dataset val = remove_means(*validation, res->operating_point);
    res->has_validation = true;
    res->validation = validate(model, val, loop_controller, options, cancel);
    check_cancel(cancel, "validation of the model");
    if (prior) {
      ValidationOptions vo = options;
      // The prior is simulated the same way as the identified model.
      if (vo.simulation == SimulationMode::kAuto) vo.simulation = res->validation.simulation;
      if (vo.simulation == SimulationMode::kClosedLoop && loop_controller == nullptr) vo.simulation = SimulationMode::kOpenLoop;
      res->prior_validation = validate(*prior, val, loop_controller, vo, cancel);
    }
  } else {
    const int steps = 200;
    const bool closed = !model.is_stable(1e-6) && loop_controller != nullptr;
    res->step_closed_loop = closed;
    res->step_identified = closed ? closed_loop_step_response(model, *loop_controller, steps, cancel)
                                  : step_response(model, steps, cancel);
    if (prior)
      res->step_prior = closed ? closed_loop_step_response(*prior, *loop_controller, steps, cancel)
                               : step_response(*prior, steps, cancel);
  }
  if (clock != nullptr) clock->stop();
}

}  // namespace loopid
