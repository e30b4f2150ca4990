#pragma once
/// \file pipeline.hpp
/// The skeleton every identification method runs in (`identify` of
/// core/okid/identify.hpp, `identify_recursive` and the frequency entry
/// points of core/methods/): the option check, the checks of the data and of
/// the prior against each other, the stage timers, cancellation, and the
/// common tail — the identified and the prior model validated the same way
/// (or their step responses when there is no validation data).
///
/// A method writes its stages as the body of `run_pipeline`:
///
///     IdentifyResult res;
///     run_pipeline(&res, options, [&](PipelineClock& clock) {
///       check_prior(prior, data.num_inputs(), data.num_outputs(), data.dt, "the data");
///       res.detrend = identification_means(data, options.detrend);
///       clock.start("arx"); ...; clock.stop();
///       if (failed) return fail(&res, status, message);
///       ...
///       validate_identified(&res, validation, options.validation, prior, prior_controller, cancel, &clock);
///       return Status::kSuccess;
///     });

#include <chrono>
#include <functional>
#include <map>
#include <string>
#include <utility>

#include "core/model/checks.hpp"
#include "core/model/controller.hpp"
#include "core/model/dataset.hpp"
#include "core/model/state_space.hpp"
#include "core/model/status.hpp"
#include "core/okid/identify.hpp"
#include "core/okid/validate.hpp"

namespace loopid {

/// Wall-clock stage timer writing milliseconds into a result's `timings_ms`.
class PipelineClock {
 public:
  using Clock = std::chrono::steady_clock;
  /// `on_stage` (may be null or empty) is told the name of each stage as it starts.
  explicit PipelineClock(std::map<std::string, double>* timings,
                         const std::function<void(const std::string&)>* on_stage = nullptr)
      : timings_(timings), on_stage_(on_stage), stage_start_(Clock::now()) {}
  /// Starts timing `stage` (one stage at a time; a new start ends nothing).
  void start(std::string stage) {
    stage_ = std::move(stage);
    if (on_stage_ != nullptr && *on_stage_) (*on_stage_)(stage_);
    stage_start_ = Clock::now();
  }
  /// Records the stage started last as timings_ms[stage] (overwriting an
  /// earlier entry of the same name, as a repeated pass does).
  void stop() { (*timings_)[stage_] = ms_since(stage_start_); }
  /// Milliseconds since `t0`.
  static double ms_since(Clock::time_point t0) {
    return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
  }

 private:
  std::map<std::string, double>* timings_;
  const std::function<void(const std::string&)>* on_stage_;
  std::string stage_;
  Clock::time_point stage_start_;
};

// `fail(&res, status, message)` (set a failure, return its status) and
// `check_options` come from core/model/checks.hpp.

/// The channel means of the identification data (`IdentifyResult::detrend`):
/// `channel_means(data)` when `detrend`, else zero vectors of the channels'
/// sizes (u, y, r, u_f).
DetrendInfo identification_means(const Dataset& data, bool detrend);

/// Contract checks of a prior model against the data it is compared with:
/// consistent matrices, `inputs` × `outputs` channels, and (when dt > 0) the
/// same sample time within 1e-6 relative. `data_name` names the other side in
/// the message ("the data", "the FRF"). Throws std::invalid_argument.
void check_prior(const StateSpace* prior, int inputs, int outputs, double dt, const std::string& data_name);

/// Adds to `res->warnings` what the residuals of `res->model` on the
/// identification data (about `res->operating_point`, the first tenth and at
/// most 500 samples left out) say against the method's assumptions:
///  - `residuals_not_white`: a model with K whose one-step prediction errors
///    fail the Ljung–Box test over lags 1–20 (p < 1e-4) with a largest
///    |autocorrelation| above max(0.05, 4/√N');
///  - `residuals_not_independent`: prediction errors (simulation errors of a
///    model without K) correlated with the reference r (closed loop) or u
///    (open loop) over lags 0–20, by the same two bars.
/// Nothing is added for a model whose predictor (or, without K, whose A) is
/// unstable, or for fewer than 200 samples. `cancel` may be null.
void check_assumptions(IdentifyResult* res, const Dataset& identification, const CancelToken* cancel);

/// The time-domain refinement a method on time data ends with
/// (core/okid/time_refinement.cpp), on `res->model` about
/// `res->operating_point` (a model without K starts from K = 0):
///  - `open_loop` (OKID; the frequency method on data without r or u_f): B
///    and D refitted to the simulation error with A, C fixed (when
///    `options.refit_input_matrices`; `res->input_matrices_refit`), the
///    prediction-error refinement, B and D refitted again, and under refine
///    auto the refined model kept only when it also simulates the
///    identification data better (x0 estimated);
///  - closed loop: the prediction-error refinement alone (consistent under
///    feedback, where the simulation-error refit is biased).
/// Nothing more when `options.refine` is off. Sets `res->refinement`; times
/// itself as the "refine" stage when `clock` is given.
void refine_in_time_domain(const Dataset& identification, const IdentifyOptions& options, bool open_loop,
                           const CancelToken* cancel, PipelineClock* clock, IdentifyResult* res);

/// The common tail. With `validation`: checks it against the model's
/// channels, removes the identification operating point from it, validates
/// the identified model (closing the loop with the given controller, else the
/// identified one, when the simulation is closed loop) and the prior the same
/// way. Without: the unit step responses of both (in closed loop when the
/// identified model is unstable and a controller is known). Times itself as
/// the "validation" stage when `clock` is given.
void validate_identified(IdentifyResult* res, const Dataset* validation, const ValidationOptions& options,
                         const StateSpace* prior, const Controller* prior_controller, const CancelToken* cancel,
                         PipelineClock* clock = nullptr);

/// The controller that closes the loop in validation: the given one when
/// non-empty, else the identified one (OCID), else null.
const Controller* validation_controller(const IdentifyResult& res, const Controller* prior_controller);

/// ERA on the system and Kalman Markov parameters `res->markov` (count + 1
/// blocks) at the order chosen from the system ones alone (or the given
/// `options.era.order`), and the model: A, B, K, C from ERA, D from
/// `res->arx`. Sets res->era_system, res->era and res->model.
Status realize(const IdentifyOptions& options, double dt, int count, IdentifyResult* res);

/// The candidate orders of the automatic choice for the ARX fit `arx`: the
/// given options with max_order at most p·q/2 unless p was rank-limited.
EraOptions candidate_era_options(const EraOptions& given, const ArxResult& arx);

/// The uncertainty of the identified model (core/okid/uncertainty.hpp) into
/// `res->uncertainty`, when `options.uncertainty.enabled`: the parameter
/// covariance where the prediction-error refinement ran (else the bootstrap
/// of the ARX coefficients through the ERA, UncertaintyOptions::model_draws), propagated to the
/// modes, DC gain, Markov parameters, frequency and step responses and the
/// validation band; the order bootstrap from `res->arx` with `markov_count`
/// Markov parameters (0: not run). Otherwise the section's reason says why.
/// Times itself as the "uncertainty" stage when `clock` is given.
void estimate_uncertainty(IdentifyResult* res, const Dataset& identification, const Dataset* validation,
                          const IdentifyOptions& options, const Controller* prior_controller, int markov_count,
                          const CancelToken* cancel, PipelineClock* clock = nullptr);

/// Propagates `res->uncertainty.covariance` (status kSuccess) to the modes,
/// DC gain, Markov parameters, frequency and step responses and the
/// validation band of `res->uncertainty` (what `estimate_uncertainty` does
/// with the covariance it computes), for a covariance computed elsewhere.
void propagate_uncertainty(IdentifyResult* res, const Dataset* validation, const IdentifyOptions& options,
                           const Controller* prior_controller, const CancelToken* cancel);

/// Runs one identification: checks `options.is_valid` (kInvalidInput with its
/// message), calls `body(clock)` (which returns the final status: kSuccess, or
/// the status it set with `fail`), turns a cancellation into kCancelled, and
/// records timings_ms["total"]. `on_stage` (IdentifyOptions::on_stage) is
/// told each stage the body starts. Contract errors (std::invalid_argument) pass
/// through to the caller.
template <class Options, class Body>
void run_pipeline(IdentifyResult* res, const Options& options, Body&& body,
                  const std::function<void(const std::string&)>& on_stage = {}) {
  const auto t0 = PipelineClock::Clock::now();
  PipelineClock clock(&res->timings_ms, &on_stage);
  if (check_options(options, res)) {
    try {
      res->status = body(clock);
    } catch (const Cancelled&) {
      fail(res, Status::kCancelled, "cancelled");
    }
  }
  res->timings_ms["total"] = PipelineClock::ms_since(t0);
}

}  // namespace loopid
