/// \file diagnosis_json.cpp
/// The `diagnosis` object of the result (docs/api.md "Diagnosis"): which baseline,
/// on which data, and the findings of core::diagnose as JSON.
///
/// Baseline and data: the prior model (when given) is an analytical model in
/// the data's own units, so it is simulated on the raw signals — an offset or
/// operating point it does not model is a finding. Without a prior the
/// identified model is the baseline; it is a deviation model about the
/// operating point of the identification data, which is removed from both
/// datasets first. The controller that closes the loop (closed-loop
/// simulation) is the given one, else the identified OCID controller.
/// A given validation file is taken as recorded after the identification data
/// (sample index continues), which matters for a plant change.

#include <algorithm>
#include <nlohmann/json.hpp>

#include "api/diagnosis_plots.hpp"
#include "api/job.hpp"
#include "api/model_json.hpp"
#include "core/diagnosis/diagnose.hpp"

namespace loopid::api {

using json = nlohmann::json;

namespace {

bool is_scalar_parameter(const std::string& key) {
  return key == "frequency_hz" || key == "damping_ratio" || key == "samples" || key == "seconds" ||
         key == "change_time_s" || key == "change_sample";
}

json parameters_json(const Finding& f) {
  json p = json::object();
  for (const auto& [key, values] : f.parameters) {
    if (is_scalar_parameter(key) && values.size() == 1) {
      p[key] = number_json(values[0]);
    } else {
      json a = json::array();
      for (double v : values) a.push_back(number_json(v));
      p[key] = a;
    }
  }
  if (!f.velocity_from.empty()) p["velocity_from"] = f.velocity_from;
  return p;
}

// 95 % intervals with the parameters' shapes: [low, high] for a scalar
// parameter, one [low, high] per entry otherwise; an integer parameter's set
// of values ([..] for a scalar, one set per entry otherwise).
json intervals_json(const Finding& f) {
  json p = json::object();
  for (const auto& entry : f.parameter_intervals) {
    const std::string& key = entry.first;
    const ParameterInterval& iv = entry.second;  // (a structured binding cannot be captured in C++17)
    const bool scalar = is_scalar_parameter(key) && iv.low.size() == 1;
    auto one = [&](size_t i) {
      if (i < iv.sets.size()) {
        json set = json::array();
        for (double v : iv.sets[i]) set.push_back(number_json(v));
        return set;
      }
      return json::array({number_json(iv.low[i]), number_json(iv.high[i])});
    };
    if (scalar) {
      p[key] = one(0);
    } else {
      json a = json::array();
      for (size_t i = 0; i < iv.low.size(); ++i) a.push_back(one(i));
      p[key] = a;
    }
  }
  return p;
}

json extended_model_json(const ExtendedModel& e, double dt) {
  StateSpace lin = e.linear_model();
  lin.dt = dt;
  json j = model_json(lin);
  j["order"] = lin.order();
  if (e.per_input_delay()) {
    json d = json::array();  // one per input
    for (Eigen::Index i = 0; i < e.input_delays.size(); ++i) d.push_back(e.input_delay(i));
    j["input_delay_samples"] = d;
  } else if (e.delay > 0) {
    j["input_delay_samples"] = e.delay;
  }
  if (e.input_offset.size()) j["input_offset"] = vector_json(e.input_offset);
  if (e.output_offset.size()) j["output_offset"] = vector_json(e.output_offset);
  if (e.saturation.size()) j["input_saturation"] = vector_json(e.saturation);
  if (e.dead_zone.size()) j["dead_zone"] = vector_json(e.dead_zone);
  if (e.output_low.size())
    j["output_saturation"] = {{"low", vector_json(e.output_low)}, {"high", vector_json(e.output_high)},
                              {"meaning", "each output clipped to [low, high]; null: that side does not clip"}};
  if (e.friction.size()) {
    j["friction"] = {{"level", vector_json(e.friction)},
                     {"velocity_output", e.velocity_output},
                     {"velocity", e.velocity_is_output ? "output"
                                  : !e.velocity_measured ? "simulated output difference"
                                  : e.velocity_span > 1  ? "measured output difference over " +
                                                              std::to_string(e.velocity_span) + " samples"
                                                         : "measured output difference"}};
  }
  const bool input_noise = e.input_noise.size() && e.input_noise.cwiseAbs().maxCoeff() > 0,
             output_noise = e.output_noise.size() && e.output_noise.cwiseAbs().maxCoeff() > 0;
  if (input_noise || output_noise || e.velocity_noise > 0) {
    json n = {{"meaning",
               "standard deviation of the noise before each nonlinearity, which the simulation does not carry: it "
               "applies the nonlinearity's expectation under Gaussian noise of that size (docs/diagnosis.md)"}};
    if (input_noise) n["input"] = vector_json(e.input_noise);
    if (e.velocity_noise > 0) n["velocity"] = number_json(e.velocity_noise);
    if (output_noise) n["output"] = vector_json(e.output_noise);
    j["noise_at_nonlinearity"] = n;
  }
  if (e.change_sample >= 0)
    j["change"] = {{"sample", e.change_sample}, {"ratio", vector_json(e.change_ratio)},
                   {"meaning", "from this sample on the input gain is multiplied by ratio"}};
  if (e.disturbance_omega > 0) {
    json amp = json::array();
    for (Eigen::Index i = 0; i < e.disturbance_amplitude.rows(); ++i)
      amp.push_back(number_json(e.disturbance_amplitude.row(i).norm()));
    j["output_disturbance"] = {{"frequency_hz", number_json(e.disturbance_omega / (2 * M_PI * dt))},
                               {"amplitude", amp}};
  }
  if (!e.is_linear() || e.input_offset.size() || e.output_offset.size() || e.change_sample >= 0 ||
      e.disturbance_omega > 0)
    j["note"] = "A, B, C, D are the linear part; the fields beside them complete the model (core/diagnosis/diagnose.hpp)";
  return j;
}

json diagnosis_json(const DiagnosisResult& d, double dt) {
  json j;
  j["baseline"] = d.baseline;
  j["simulation"] = to_string(d.simulation);
  j["simulation_reason"] = d.simulation_reason;
  j["fit_percent_before"] = vector_json(d.fit_percent_before);
  j["input_fit_percent_before"] = vector_json(d.input_fit_percent_before);
  json findings = json::array();
  for (const Finding& f : d.findings) {
    json fj;
    fj["cause"] = to_string(f.cause);
    fj["score"] = number_json(f.score);
    fj["evidence"] = f.evidence;
    fj["parameters"] = parameters_json(f);
    fj["parameter_intervals"] = intervals_json(f);
    fj["status"] = to_string(f.status);
    if (!f.status_reason.empty()) fj["status_reason"] = f.status_reason;
    fj["p_value"] = number_json(f.p_value);
    if (f.cause != Cause::kNone) fj["held_out_p_value"] = number_json(f.held_out_p_value);
    fj["fit_percent_after"] = vector_json(f.fit_percent_after);
    fj["gain_percent"] = vector_json(f.gain_percent);
    fj["input_fit_percent_after"] = vector_json(f.input_fit_percent_after);
    findings.push_back(fj);
  }
  j["findings"] = findings;
  j["extended_model"] = extended_model_json(d.extended_model, dt);
  j["fit_percent_after"] = vector_json(d.fit_percent_after);
  j["input_fit_percent_after"] = vector_json(d.input_fit_percent_after);
  j["residual"] = d.residual_summary;
  if (d.screening.empty()) {
    j["screening"] = nullptr;
  } else {
    json causes = json::array();
    for (const DiagnosisResult::Screened& x : d.screening)
      causes.push_back({{"cause", to_string(x.cause)},
                        {"test", x.test},
                        {"windows", x.last_window ? json::array({"first", "last"}) : json::array({"first"})},
                        {"p_value", number_json(x.p_value)},
                        {"passed", x.passed}});
    j["screening"] = {{"samples", d.screen_samples}, {"causes", causes}};
  }
  return j;
}

}  // namespace

json run_diagnosis(const JobSpec& spec, const Dataset& identification, const Dataset& validation,
                   const IdentifyResult& result, const CancelToken* cancel) {
  const bool prior = spec.prior.has_value();
  const StateSpace& baseline = prior ? *spec.prior : result.model;
  const Controller* controller = nullptr;
  if (spec.prior_controller) controller = &*spec.prior_controller;
  else if (!result.identified_controller.empty()) controller = &result.identified_controller;
  DiagnosisOptions options;
  options.simulation = spec.options.validation.simulation;
  options.validation_continues = !spec.validation.has_value();
  // Long records: every candidate is simulated dozens of times, so the fits
  // use the first kMaxSamples samples of each part (sample indices stay absolute).
  constexpr Eigen::Index kMaxSamples = 20000;
  const Eigen::Index n_id = std::min(identification.samples(), kMaxSamples);
  const Eigen::Index n_val = std::min(validation.samples(), kMaxSamples);
  const Dataset id_part = identification.segment(0, n_id), val_part = validation.segment(0, n_val);
  // The prior is simulated on the raw signals, the identified model on the
  // deviations from the operating point.
  const Dataset id = prior ? id_part : remove_means(id_part, result.operating_point);
  const Dataset val = prior ? val_part : remove_means(val_part, result.operating_point);
  const DiagnosisResult d = diagnose(baseline, prior ? "prior" : "identified", id, val, identification.samples(),
                                     controller, &result.model, options, cancel);
  if (d.status != Status::kSuccess) {
    ErrorDetail detail;
    detail.field = "simulation";
    detail.message = d.message;
    throw InputError("diagnosis not possible", {detail}, 422);
  }
  json j = diagnosis_json(d, identification.dt);
  j["plots"] = diagnosis_plots(d, baseline, val, controller, identification.samples(), 2000, cancel);
  j["samples"] = {{"identification", n_id}, {"validation", n_val},
                  {"note", n_id < identification.samples() || n_val < validation.samples()
                               ? "fitted and measured on the first " + std::to_string(kMaxSamples) +
                                     " samples of each part"
                               : "all samples"}};
  return j;
}

}  // namespace loopid::api
