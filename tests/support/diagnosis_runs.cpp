#include "support/diagnosis_runs.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdlib>
#include <sstream>

#include "core/diagnosis/residuals.hpp"
#include "core/okid/identify.hpp"

namespace loopid {
namespace testing {

namespace {

double param(const Finding& f, const std::string& key, size_t i = 0) {
  const auto it = f.parameters.find(key);
  if (it == f.parameters.end() || it->second.size() <= i) return std::nan("");
  return it->second[i];
}

// Relative error of every entry of `key` against the truth (inf when missing).
double worst_relative(const Finding& f, const HiddenCase& hc, const std::string& key) {
  const std::vector<double>& truth = hc.parameters.at(key);
  double worst = 0;
  for (size_t i = 0; i < truth.size(); ++i) {
    const double e = std::abs(param(f, key, i) - truth[i]) / std::abs(truth[i]);
    worst = std::max(worst, std::isfinite(e) ? e : HUGE_VAL);
  }
  return worst;
}

const Finding* finding_of(const DiagnosisResult& dx, Cause cause) {
  for (const Finding& f : dx.findings)
    if (f.cause == cause) return &f;
  return nullptr;
}

// A parameter added at the plant input (an offset, a friction level) within
// `tol` per input; for a plant whose B is rank-deficient, through B times it
// (the direction the data can see).
bool input_additive_right(const DiagnosisRun& r, const Finding& f, const std::string& key, double tol) {
  const HiddenCase& hc = r.hc;
  if (hc.kind != HiddenPlant::kMimoDeficient) return worst_relative(f, hc, key) <= tol;
  const std::vector<double>& t = hc.parameters.at(key);
  const Eigen::Index m = static_cast<Eigen::Index>(t.size());
  Eigen::VectorXd found(m);
  for (Eigen::Index j = 0; j < m; ++j) found(j) = param(f, key, static_cast<size_t>(j));
  const Eigen::VectorXd truth = Eigen::Map<const Eigen::VectorXd>(t.data(), m);
  const Eigen::VectorXd seen = hc.nominal.B * truth;
  return (hc.nominal.B * found - seen).norm() <= tol * seen.norm();
}

// The parameters of `f` within the tolerance of `cause` (docs/diagnosis.md).
bool parameters_right(const DiagnosisRun& r, const Finding& f, Cause cause) {
  const HiddenCase& hc = r.hc;
  switch (cause) {
    case Cause::kNone: return true;
    case Cause::kMissingMode: return worst_relative(f, hc, "frequency_hz") <= 0.05;  // ±5 %
    case Cause::kInputDelay: {  // ±1 sample, every input
      const std::vector<double>& truth = hc.parameters.at("samples");
      for (size_t j = 0; j < truth.size(); ++j)
        if (!(std::abs(param(f, "samples", j) - truth[j]) <= 1.0)) return false;
      return true;
    }
    case Cause::kOutputOffset: return worst_relative(f, hc, "offset") <= 0.20;  // ±20 %
    case Cause::kInputOffset: return input_additive_right(r, f, "offset", 0.20);  // ±20 %
    case Cause::kGainError: return worst_relative(f, hc, "ratio") <= 0.10;          // ±10 %
    case Cause::kInputSaturation: return worst_relative(f, hc, "limit") <= 0.15;    // ±15 %
    case Cause::kFriction: return input_additive_right(r, f, "level", 0.25);       // ±25 %
    case Cause::kTimeVariation:  // ±5 % of the record, ratio ±10 %
      return std::abs(param(f, "change_sample") - hc.parameters.at("change_sample")[0]) <=
                 0.05 * static_cast<double>(hc.experiment.data.samples()) &&
             worst_relative(f, hc, "ratio") <= 0.10;
    case Cause::kPeriodicDisturbance: return worst_relative(f, hc, "frequency_hz") <= 0.02;  // ±2 %
    case Cause::kOutputSaturation:  // ±15 %, each side that clips
      if (hc.truth.output_low.size() && std::isfinite(hc.truth.output_low(0)) && std::isfinite(hc.truth.output_high(0))) {
        const Eigen::Index q = hc.truth.output_low.size();
        for (Eigen::Index i = 0; i < q; ++i) {
          const double lo = param(f, "low", static_cast<size_t>(i)), hi = param(f, "high", static_cast<size_t>(i));
          if (!(std::abs(lo - hc.truth.output_low(i)) <= 0.15 * std::abs(hc.truth.output_low(i)) &&
                std::abs(hi - hc.truth.output_high(i)) <= 0.15 * std::abs(hc.truth.output_high(i))))
            return false;
        }
        return true;
      }
      return worst_relative(f, hc, "limit") <= 0.15;
    case Cause::kDeadZone: return worst_relative(f, hc, "width") <= 0.20;                   // ±20 %
  }
  return false;
}

}  // namespace

const std::vector<Cause>& all_causes() {
  static const std::vector<Cause> causes = {
      Cause::kNone,           Cause::kMissingMode,      Cause::kInputDelay,   Cause::kOutputOffset,
      Cause::kInputOffset,    Cause::kGainError,        Cause::kInputSaturation, Cause::kFriction,
      Cause::kTimeVariation,  Cause::kPeriodicDisturbance, Cause::kOutputSaturation, Cause::kDeadZone};
  return causes;
}

DiagnosisRun run_diagnosis_case(HiddenCase hc, Eigen::Index screen_samples) {
  DiagnosisRun r;
  r.hc = std::move(hc);
  const Dataset& ident = r.hc.ident;
  const Dataset& valid = r.hc.valid;
  IdentifyOptions io;
  const auto t0 = std::chrono::steady_clock::now();
  const IdentifyResult id = identify(ident, nullptr, io);
  const StateSpace* identified = id.status == Status::kSuccess ? &id.model : nullptr;
  DiagnosisOptions dopt;
  dopt.validation_continues = r.hc.validation_continues;
  if (screen_samples >= 0) dopt.screen_samples = screen_samples;
  r.dx = diagnose(r.hc.nominal, "prior", ident, valid, ident.samples(), &r.hc.controller, identified, dopt);
  r.ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  const Controller* ctrl = r.dx.simulation == SimulationMode::kClosedLoop ? &r.hc.controller : nullptr;
  ExtendedModel truth_v = r.hc.truth;
  truth_v.disturbance_known = false;  // its coefficients estimated like x0, as for a finding
  r.truth_fit = evaluate_extended(truth_v, valid, ctrl, ident.samples());
  const Eigen::Index q = r.truth_fit.fit_percent.size(), m = r.truth_fit.input_fit_percent.size();
  for (Eigen::Index i = 0; i < q; ++i) {
    double g = r.truth_fit.fit_percent(i) - r.dx.fit_percent_before(i);
    if (m > 0 && r.dx.input_fit_percent_before.size() == m) {
      const double gu = m == q ? r.truth_fit.input_fit_percent(i) - r.dx.input_fit_percent_before(i)
                               : (r.truth_fit.input_fit_percent - r.dx.input_fit_percent_before).maxCoeff();
      g = std::max(g, gu);
    }
    r.truth_gain += g / static_cast<double>(q);
  }
  if (!r.hc.causes.empty()) {
    using namespace diagnosis;
    ExtendedModel base;
    base.plant = r.hc.nominal;
    const Eigen::Index rows = r.hc.nominal.num_outputs() + (ctrl ? r.hc.nominal.num_inputs() : 0);
    const Evaluation tv = evaluate(truth_v, valid, ctrl, ident.samples(), false);
    const Evaluation bv = evaluate(base, valid, ctrl, ident.samples(), false);
    r.truth_held_out_p = held_out_test(tv, bv, rows, valid.samples(), 0.01, has_disturbance(truth_v) ? 2 * static_cast<int>(r.hc.nominal.num_outputs()) : 0).p_value;
    const Evaluation ti = evaluate(r.hc.truth, ident, ctrl, 0, false);
    const Evaluation bi = evaluate(base, ident, ctrl, 0, false);
    r.truth_ident_p = significance(ti, bi, rows, ident.samples(), 2).p_value;
    r.findable = r.truth_held_out_p <= 0.01 || r.truth_ident_p <= 1e-4;
  }
  return r;
}

DiagnosisVerdict judge(const DiagnosisRun& r) {
  DiagnosisVerdict v;
  if (r.dx.status != Status::kSuccess || r.dx.findings.empty()) return v;
  const Finding& top = r.dx.findings.front();
  v.top = to_string(top.cause);
  v.cause = top.cause == r.hc.cause;
  if (r.hc.causes.size() > 1) {
    v.both = true;
    for (Cause c : r.hc.causes) v.both = v.both && finding_of(r.dx, c) != nullptr;
    v.cause = std::find(r.hc.causes.begin(), r.hc.causes.end(), top.cause) != r.hc.causes.end();
  }
  if (!v.cause) return v;
  if (r.hc.cause == Cause::kNone) {
    v.parameter = v.gain = v.fit = true;
    return v;
  }
  v.parameter = parameters_right(r, top, top.cause);
  const bool confirmed = top.status == FindingStatus::kConfirmed;
  v.gain = !confirmed || top.rank_gain > 0.0;
  // The extended model fits the validation data about as well as a model of
  // the truth simulated the same way (3 points: noise and the fitted
  // parameters); with two effects the single-effect model is not the truth.
  v.fit = top.fit_percent_after.size() == r.truth_fit.fit_percent.size();
  if (confirmed && r.hc.causes.size() == 1)
    for (Eigen::Index i = 0; v.fit && i < top.fit_percent_after.size(); ++i)
      v.fit = top.fit_percent_after(i) >= r.truth_fit.fit_percent(i) - 3.0;
  return v;
}

std::string flags(const DiagnosisVerdict& v) {
  std::string s;
  s += v.cause ? 'C' : '-';
  s += v.parameter ? 'P' : '-';
  s += v.gain ? 'G' : '-';
  s += v.fit ? 'F' : '-';
  return s;
}

std::string summary(const DiagnosisRun& r) {
  std::ostringstream o;
  o << r.hc.description << "\n  simulation " << to_string(r.dx.simulation) << ", fit before "
    << r.dx.fit_percent_before.transpose() << ", truth fit " << r.truth_fit.fit_percent.transpose() << " (gain "
    << r.truth_gain << ", held-out p " << r.truth_held_out_p << ", identification p " << r.truth_ident_p
    << (r.findable ? "" : ", not findable") << "), " << r.ms << " ms\n";
  for (const Finding& f : r.dx.findings) {
    o << "  " << to_string(f.cause) << " [" << to_string(f.status) << "] gain " << f.rank_gain << " after "
      << f.fit_percent_after.transpose() << " |" << parameter_text(f.parameters) << "| true"
      << parameter_text(r.hc.parameters) << "| " << f.evidence << (f.status_reason.empty() ? "" : " | " + f.status_reason) << "\n";
  }
  return o.str();
}

bool cause_selected(Cause cause) {
  const char* env = std::getenv("LOOPID_EXPLORE_CAUSE");
  if (env == nullptr) return true;
  std::istringstream in(env);
  std::string item;
  while (std::getline(in, item, ','))
    if (item == to_string(cause)) return true;
  return false;
}

std::string parameter_text(const std::map<std::string, std::vector<double>>& parameters) {
  std::ostringstream o;
  for (const auto& [k, v] : parameters) {
    o << " " << k << "=";
    for (double x : v) o << x << " ";
  }
  return o.str();
}

std::vector<std::uint64_t> parse_seeds(const std::string& text) {
  std::vector<std::uint64_t> seeds;
  std::istringstream in(text);
  std::string item;
  while (std::getline(in, item, ',')) {
    if (item.empty()) continue;
    const size_t dash = item.find('-');
    if (dash == std::string::npos) {
      seeds.push_back(std::stoull(item));
    } else {
      for (std::uint64_t s = std::stoull(item.substr(0, dash)); s <= std::stoull(item.substr(dash + 1)); ++s)
        seeds.push_back(s);
    }
  }
  return seeds;
}

}  // namespace testing
}  // namespace loopid
