// identify_recursive of core/methods/recursive.hpp: the job-level pipeline of
// `method: recursive` on the skeleton of core/okid/pipeline.hpp.
#include <algorithm>
#include <complex>
#include <sstream>

#include "core/model/checks.hpp"
#include "core/methods/recursive.hpp"
#include "core/okid/pem.hpp"
#include "core/okid/pipeline.hpp"

namespace loopid {

namespace {

/// What the OKID/OCID run on the same data contributes: the order (when not
/// given), α from its Kalman predictor (when not given), its Hankel singular
/// values and identified controller.
struct OrderRun {
  bool ran = false;           ///< the run succeeded
  std::string order_rule;     ///< how the order or indices were chosen
  std::string alpha_rule;     ///< non-empty when α came from the run
  int markov_count = 0;       ///< Markov parameters of the run (its ARX fit is in the result; 0: no run)
};

/// α ≈ the characteristic polynomial of the identified Kalman predictor
/// A − K C: then the structure's own predictor (dynamics A) is close to the
/// optimal one and the least squares is nearly unbiased. Real roots are needed
/// for the factors λ_i, so the real parts of its slowest n̄ eigenvalues are used.
std::string alpha_from_predictor(const IdentifyResult& p, int outputs, RecursiveOptions* ro) {
  const std::vector<int> idx =
      ro->observability_indices.empty() ? generic_observability_indices(ro->order, outputs) : ro->observability_indices;
  const int nbar = *std::max_element(idx.begin(), idx.end());
  Eigen::VectorXcd ev = (p.model.A - p.model.K * p.model.C).eigenvalues();
  std::vector<std::complex<double>> e(ev.data(), ev.data() + ev.size());
  std::sort(e.begin(), e.end(), [](auto a, auto b) { return std::abs(a) > std::abs(b); });
  for (int i = 0; i < nbar; ++i) {
    const double re = e.empty() ? 0.0 : e[static_cast<std::size_t>(std::min<int>(i, static_cast<int>(e.size()) - 1))].real();
    ro->alpha_poles.push_back(std::clamp(re, -0.95, 0.95));
  }
  std::ostringstream s;
  s << "real parts of the " << nbar << " slowest eigenvalues of the Kalman predictor A - K C identified by "
    << to_string(p.method) << " on the same data (clamped to [-0.95, 0.95])";
  return s.str();
}

/// Runs OKID/OCID on the data when the order, α or (closed loop) the
/// controller are wanted from it; fills `ro` and the ERA fields and identified
/// controller of `res`. Fails `res` when the order was needed and the run failed.
Status order_run(const Dataset& identification, const IdentifyOptions& options, const CancelToken* cancel,
                 PipelineClock& clock, RecursiveOptions* ro, IdentifyResult* res, OrderRun* out) {
  const bool closed_loop_signals = identification.has_reference() || identification.has_feedback();
  const bool need_order = ro->observability_indices.empty() && ro->order <= 0 && options.era.order <= 0;
  if (ro->observability_indices.empty() && ro->order <= 0) ro->order = options.era.order;
  out->order_rule = ro->observability_indices.empty() ? "given order" : "given observability indices";
  if (!(need_order || closed_loop_signals || ro->alpha_poles.empty())) return Status::kSuccess;
  clock.start("order_run");
  IdentifyOptions pre = options;
  pre.method = Method::kAuto;
  const IdentifyResult p = identify(identification, nullptr, pre, nullptr, nullptr, cancel);
  clock.stop();
  if (p.status == Status::kCancelled) throw Cancelled();
  if (p.status != Status::kSuccess && need_order)
    return fail(res, p.status, "the order for the recursive model comes from an OKID/OCID run, which failed: " + p.message);
  if (p.status != Status::kSuccess) return Status::kSuccess;
  out->ran = true;
  res->era_system = p.era_system;
  res->era = p.era;
  res->identified_controller = p.identified_controller;
  if (need_order) {
    // The order bootstrap of the uncertainty (core/okid/uncertainty.hpp) from the run's ARX fit.
    res->arx = p.arx;
    out->markov_count = static_cast<int>(p.markov.system.size()) - 1;
    ro->order = p.model.order();
    out->order_rule = std::string("order n = ") + std::to_string(ro->order) + " from the Hankel singular values of " +
                      to_string(p.method) + " on the same data (" + p.era_system.order_rule + ")";
  }
  if (ro->alpha_poles.empty() && p.model.has_kalman_gain() && ro->order >= 1)
    out->alpha_rule = alpha_from_predictor(p, identification.num_outputs(), ro);
  return Status::kSuccess;
}

/// The IdentifyResult part from a successful recursive fit: model (refined by
/// prediction error when `options.refine` asks for it), operating point,
/// Markov parameters (system and Kalman), Hankel singular values (of the
/// model itself when no OKID/OCID run gave them), modes.
void fill_result(const Dataset& identification, const RecursiveResult& rr, const IdentifyOptions& options,
                 const OrderRun& run, const CancelToken* cancel, PipelineClock& clock, IdentifyResult* res) {
  res->model = rr.model;
  res->detrend = rr.detrend;
  res->operating_point = rr.detrend;
  if (res->operating_point.y_mean.size() == rr.y_equilibrium.size())
    res->operating_point.y_mean = rr.detrend.y_mean + rr.y_equilibrium;
  // The prediction-error refinement (core/okid/pem.hpp) from the IV model:
  // IV is consistent, but where the instruments explain little of the
  // regressors its variance is well above the prediction-error bound; the
  // refinement keeps the model only when the one-step cost falls. auto: on
  // closed-loop data (the instruments came from the reference), as OCID's.
  const bool refine = options.refine == Refinement::kOn ||
                      (options.refine == Refinement::kAuto && rr.instruments == RecursiveInstruments::kReference);
  if (refine) {
    clock.start("refine");
    PemOptions po = options.pem;
    po.keep_linearisation = po.keep_linearisation || options.uncertainty.enabled;
    res->refinement = refine_prediction_error(identification, &res->model, po, cancel, &res->operating_point, false);
    clock.stop();
    res->refinement.message += std::string(res->refinement.message.empty() ? "" : "; ") +
                               "prediction-error refinement of the recursive model (refine " + to_string(options.refine) +
                               (res->refinement.applied ? "): applied" : "): not applied, the IV model kept");
  }
  const int count = 50;
  res->markov.system = res->model.markov_parameters(count + 1);
  res->markov.kalman.assign(1, Eigen::MatrixXd::Zero(res->model.num_outputs(), res->model.num_outputs()));
  for (auto& Z : res->model.kalman_markov_parameters(count)) res->markov.kalman.push_back(Z);
  if (!run.ran) {
    // Hankel singular values of the recursive model itself (order given).
    EraOptions eo = options.era;
    eo.order = res->model.order();
    res->era_system = era(res->markov.system, eo);
    res->era = res->era_system;
  }
  res->era_system.order_rule = run.order_rule + "; observability indices " + rr.indices_rule;
  res->era.order_rule = res->era_system.order_rule;
  res->modes = modes(res->model);
}

}  // namespace

RecursiveIdentifyResult identify_recursive(const Dataset& identification, const Dataset* validation,
                                           const IdentifyOptions& options, const RecursiveOptions& recursive,
                                           const StateSpace* prior, const Controller* prior_controller,
                                           const CancelToken* cancel) {
  RecursiveIdentifyResult out;
  IdentifyResult& res = out.result;
  res.method = Method::kRecursive;
  res.method_reason = "given";
  run_pipeline(&res, options_view(options, recursive), [&](PipelineClock& clock) {
    identification.check_consistent();
    check_prior(prior, identification.num_inputs(), identification.num_outputs(), identification.dt, "the data");
    RecursiveOptions ro = recursive;
    OrderRun run;
    if (order_run(identification, options, cancel, clock, &ro, &res, &run) != Status::kSuccess) return res.status;
    clock.start("recursive");
    out.recursive = recursive_estimate(identification, ro, cancel);
    clock.stop();
    if (!run.alpha_rule.empty()) out.recursive.alpha_rule = run.alpha_rule;
    const RecursiveResult& rr = out.recursive;
    if (rr.status != Status::kSuccess) return fail(&res, rr.status, rr.message);
    clock.start("change_point");
    out.change = detect_parameter_change(identification, ro, rr, 200, 0, 1e-3, cancel);
    clock.stop();
    fill_result(identification, rr, options, run, cancel, clock, &res);
    check_assumptions(&res, identification, cancel);
    validate_identified(&res, validation, options.validation, prior, prior_controller, cancel, &clock);
    // The structure has no feedthrough (D = 0), nor has its refinement.
    IdentifyOptions uo = options;
    uo.estimate_feedthrough = false;
    estimate_uncertainty(&res, identification, validation, uo, prior_controller, run.markov_count, cancel, &clock);
    return Status::kSuccess;
  }, options.on_stage);
  return out;
}

}  // namespace loopid
