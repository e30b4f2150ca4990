// identify_frequency_frf and identify_frequency_data of
// core/methods/frequency.hpp: the job-level pipelines of `method: frequency`
// on the skeleton of core/okid/pipeline.hpp.
#include <algorithm>
#include <cmath>
#include <sstream>
#include <string>
#include <vector>

#include "core/methods/frequency.hpp"
#include "core/model/checks.hpp"
#include "core/okid/pipeline.hpp"

namespace loopid {

namespace {

/// Fills the IdentifyResult part from a successful SSFD fit: model, ERA (the
/// Hankel singular values of the chosen fit's Markov parameters), system
/// Markov parameters, modes. The fit's own facts stay in FrequencyResult.
void fill_result(const FrequencyResult& fr, IdentifyResult* res) {
  res->model = fr.model;
  res->era_system = fr.era;
  res->era = fr.era;
  res->era_system.order_rule = (fr.era.order_rule.empty() ? std::string("given") : fr.era.order_rule) +
                               " (Hankel singular values of the " + to_string(fr.chosen) + " Markov parameters)";
  res->era.order_rule = res->era_system.order_rule;
  res->markov.system = fr.markov;
  res->modes = modes(res->model);
}

/// Weights of a Welch FRF from its coherence: the variance of the estimate
/// at bin k is (1 − γ_k²) / (2 n_seg γ_k²) |G_k|² (Bendat & Piersol), so with
/// the relative weighting (1/|G|) the maximum-likelihood weight is
/// w_k = √(γ_k² / (1 − γ_k²)); over several outputs the mean of γ²/(1 − γ²).
/// γ² is clamped to [1e-6, 1 − 1e-6]. Bins where the output barely follows
/// the excitation (noise, nonlinearity, leakage) then count little.
void coherence_weights(const WelchResult& welch, FrequencyData* frf) {
  const Eigen::Index K = frf->f.size();
  if (welch.coherence.cols() != K) return;
  frf->w.resize(K);
  for (Eigen::Index k = 0; k < K; ++k) {
    double s = 0.0;
    for (Eigen::Index i = 0; i < welch.coherence.rows(); ++i) {
      const double g = std::clamp(welch.coherence(i, k), 1e-6, 1.0 - 1e-6);
      s += g / (1.0 - g);
    }
    frf->w(k) = std::sqrt(s / static_cast<double>(std::max<Eigen::Index>(1, welch.coherence.rows())));
  }
}

/// After the time-domain refinement the modes are the refined model's, not
/// the FRF fit's: the grid warnings are those of the final model on the
/// Welch grid (the other warnings stay).
void regrid_warnings(const FrequencyData& frf, int segment_length, IdentifyResult* res) {
  std::vector<ResultWarning> kept;
  for (ResultWarning& w : res->warnings)
    if (w.code != "frequency_grid_too_coarse" && w.code != "mode_outside_band") kept.push_back(std::move(w));
  const std::string remedy = "the Welch segments (" + std::to_string(segment_length) +
                             " samples) smear it, longer ones (welch.segment_length) resolve it; the model was "
                             "refined on the time data, so this concerns the FRF and its fit";
  for (ResultWarning& w : frequency_grid_warnings(frf, res->model, remedy)) kept.push_back(std::move(w));
  res->warnings = std::move(kept);
}

/// The "ssfd" stage of both pipelines: `identify_frequency` on `out->frf`
/// (the job's order when the frequency options leave it open; D as
/// `options.estimate_feedthrough` says), then the IdentifyResult part.
Status fit_frf(const IdentifyOptions& options, const FrequencyOptions& frequency, const CancelToken* cancel,
               PipelineClock& clock, FrequencyIdentifyResult* out) {
  FrequencyOptions fo = frequency;
  if (fo.era.order == 0) fo.era.order = options.era.order;
  clock.start("ssfd");
  out->frequency = identify_frequency(out->frf, fo, options.estimate_feedthrough, cancel);
  clock.stop();
  if (out->frequency.status != Status::kSuccess) return fail(&out->result, out->frequency.status, out->frequency.message);
  fill_result(out->frequency, &out->result);
  out->result.warnings = out->frequency.warnings;
  return Status::kSuccess;
}

/// The uncertainty of a model fitted to FRF data alone: the covariance of
/// the fit's own weighted least squares (frequency_fit_covariance),
/// propagated as the time-domain methods' is.
void fit_uncertainty(const IdentifyOptions& options, const Controller* prior_controller, const Dataset* validation,
                     const CancelToken* cancel, PipelineClock& clock, FrequencyIdentifyResult* out) {
  ModelUncertainty& u = out->result.uncertainty;
  if (!options.uncertainty.enabled) {
    u.reason = "not requested (uncertainty off)";
    return;
  }
  const auto t0 = PipelineClock::Clock::now();
  clock.start("uncertainty");
  u.order.chosen = out->result.model.order();
  u.order.reason = "the order was not chosen from the Hankel singular values of an ARX model's Markov parameters "
                   "(frequency)";
  u.covariance_of = "A, B, C, D of the FRF fit";
  u.covariance = frequency_fit_covariance(out->frf, out->frequency.entry_weights, out->result.model,
                                          options.estimate_feedthrough);
  if (u.covariance.status == Status::kSuccess) {
    u.covariance.model.F = out->result.model.F;
    propagate_uncertainty(&out->result, validation, options, prior_controller, cancel);
    u.status = Status::kSuccess;
    u.method = to_string(CovarianceForm::kSandwich);
    u.reason = u.covariance.message;
    if (!out->frequency.refinement.applied)
      u.reason += "; the output-error refinement did not improve the fit, so this is the covariance of that "
                  "criterion's estimate at the model";
  } else {
    u.status = u.covariance.status;
    u.reason = u.covariance.message;
  }
  clock.stop();
  u.ms = PipelineClock::ms_since(t0);
}

}  // namespace

FrequencyIdentifyResult identify_frequency_frf(const FrequencyData& frf, const Dataset* validation,
                                               const IdentifyOptions& options, const FrequencyOptions& frequency,
                                               const StateSpace* prior, const Controller* prior_controller,
                                               const CancelToken* cancel) {
  FrequencyIdentifyResult out;
  IdentifyResult& res = out.result;
  res.method = Method::kFrequency;
  res.method_reason = "given (frequency-response data)";
  out.frf = frf;
  run_pipeline(&res, options_view(options, frequency), [&](PipelineClock& clock) {
    frf.check_consistent();
    const int q = frf.num_outputs(), m = frf.num_inputs();
    check_prior(prior, m, q, frf.dt, "the FRF");
    res.detrend.u_mean = Eigen::VectorXd::Zero(m);
    res.detrend.y_mean = Eigen::VectorXd::Zero(q);
    res.operating_point = res.detrend;
    FrequencyOptions fo = frequency;
    fo.model_weights = true;  // FRF data: the fit's weights from its own FRF
    if (fit_frf(options, fo, cancel, clock, &out) != Status::kSuccess) return res.status;
    if (validation != nullptr) {
      // A model fitted to an FRF is linear about the validation data's means.
      DetrendInfo means;
      detrend(*validation, &means);
      res.operating_point = means;
      res.detrend = means;
    }
    validate_identified(&res, validation, options.validation, prior, prior_controller, cancel, &clock);
    fit_uncertainty(options, prior_controller, validation, cancel, clock, &out);
    return Status::kSuccess;
  }, options.on_stage);
  return out;
}

FrequencyIdentifyResult identify_frequency_data(const Dataset& identification, const Dataset* validation,
                                                const IdentifyOptions& options, const FrequencyOptions& frequency,
                                                const WelchOptions& welch, const StateSpace* prior,
                                                const Controller* prior_controller, const CancelToken* cancel) {
  FrequencyIdentifyResult out;
  IdentifyResult& res = out.result;
  res.method = Method::kFrequency;
  run_pipeline(&res, options_view(options, frequency, welch), [&](PipelineClock& clock) {
    identification.check_consistent();
    check_prior(prior, identification.num_inputs(), identification.num_outputs(), identification.dt, "the data");
    const Dataset id = detrend(identification, &res.detrend);
    res.operating_point = res.detrend;
    clock.start("welch");
    out.welch = estimate_frf(id, welch, cancel);
    clock.stop();
    if (out.welch.status != Status::kSuccess) return fail(&res, out.welch.status, out.welch.message);
    out.estimated = true;
    out.frf = out.welch.frf;
    coherence_weights(out.welch, &out.frf);
    res.method_reason = "given (FRF estimated from the time data: " + out.welch.estimator + ")";
    FrequencyOptions fo = frequency;
    fo.model_weights = true;  // FRF data: the fit's weights from its own FRF
    if (fit_frf(options, fo, cancel, clock, &out) != Status::kSuccess) return res.status;
    // The Welch estimate is biased by leakage wherever a mode is narrower
    // than the segments resolve (on the robot arm's 128-sample segments the
    // fitted modes come out over-damped and the model simulates the second
    // half to 25 %); the time data hold what the windows smeared, so the
    // model continues in the time domain from the FRF fit, as OKID's does
    // from ERA (refine off: A and C of the FRF fit kept).
    const bool closed_loop = identification.has_reference() || identification.has_feedback();
    refine_in_time_domain(identification, options, !closed_loop, cancel, &clock, &res);
    if (closed_loop) {
      // OCID on the same data: the controller that closes the loop in
      // validation (its feedback regression) when none is given, and a
      // second start of the refinement at the same order. From the FRF fit
      // the prediction-error refinement can end in a local minimum (on
      // open-loop unstable plants a lightly damped pair rendered as two real
      // poles, intervals that miss) or not move at all (the FRF fit keeps
      // its poles inside the unit circle, so an unstable plant's real pole
      // sits at 1, and from K = 0 its predictor is the simulation, at the
      // edge of stability); the model whose one-step error is lower is kept,
      // refined or not (the same criterion, so the same estimator).
      const bool want_controller = prior_controller == nullptr || prior_controller->empty();
      IdentifyOptions pre = options;
      pre.method = Method::kOcid;
      pre.era.order = static_cast<int>(res.model.order());
      pre.uncertainty.enabled = false;  // the kept model's covariance comes below
      pre.pem.keep_linearisation = pre.pem.keep_linearisation || options.uncertainty.enabled;
      clock.start("controller_run");
      IdentifyResult p = identify(identification, nullptr, pre, nullptr, nullptr, cancel);
      if (p.status != Status::kSuccess && p.status != Status::kCancelled && pre.era.order > 0 && want_controller) {
        pre.era.order = 0;
        p = identify(identification, nullptr, pre, nullptr, nullptr, cancel);
      }
      clock.stop();
      if (p.status == Status::kCancelled) throw Cancelled();
      if (p.status == Status::kSuccess) {
        if (want_controller) res.identified_controller = p.identified_controller;
        if (options.refine != Refinement::kOff && p.model.order() == res.model.order()) {
          // Each refinement's cost is relative to its own start's error: the
          // two models are compared on one criterion, the one-step error
          // from x̂(0) = 0 weighted by each output's inverse spread (+inf for
          // an unstable predictor).
          const Eigen::Index q = identification.num_outputs();
          Eigen::VectorXd w(q);
          for (Eigen::Index i = 0; i < q; ++i) {
            const Eigen::RowVectorXd yi = id.y.row(i).array() - id.y.row(i).mean();
            const double sd = std::sqrt(yi.squaredNorm() / static_cast<double>(std::max<Eigen::Index>(1, yi.size())));
            w(i) = sd > 0 ? 1.0 / sd : 1.0;
          }
          const Eigen::VectorXd x0 = Eigen::VectorXd::Zero(res.model.order());
          const double from_frf = prediction_cost(res.model, x0, id, w, nullptr, cancel);
          const double from_ocid = prediction_cost(p.model, x0, id, w, nullptr, cancel);
          if (from_ocid < from_frf) {
            std::ostringstream why;
            why << "; OCID's " << (p.refinement.applied ? "refined " : "") << "model at the same order has a lower "
                << "one-step error (" << from_ocid << " against " << from_frf << " for the "
                << (res.refinement.applied ? "refinement from the FRF fit" : "FRF fit")
                << ", each output weighted by 1/std), and it is kept";
            const std::string message = res.refinement.message;
            res.model = p.model;
            res.refinement = p.refinement;
            res.refinement.message = message + why.str();
          }
        }
      }
    }
    res.modes = modes(res.model);
    if (res.refinement.applied) regrid_warnings(out.frf, out.welch.segment_length, &res);
    check_assumptions(&res, identification, cancel);
    validate_identified(&res, validation, options.validation, prior, prior_controller, cancel, &clock);
    estimate_uncertainty(&res, identification, validation, options, prior_controller, 0, cancel, &clock);
    return Status::kSuccess;
  }, options.on_stage);
  return out;
}

}  // namespace loopid
