// diagnose() (core/diagnosis/diagnose.hpp): the baseline and its residual
// analysis, the fit of every cause of the table (core/diagnosis/causes.cpp),
// and the ranking of the candidates on the validation data.

#include "core/diagnosis/diagnose.hpp"

#include <algorithm>
#include <cmath>
#include <memory>
#include <sstream>

#include "core/diagnosis/causes.hpp"
#include "core/diagnosis/format.hpp"
#include "core/diagnosis/screen.hpp"
#include "core/model/checks.hpp"

namespace loopid {

ExtendedModel baseline_extension(const StateSpace& baseline) {
  ExtendedModel base;
  base.plant = baseline;
  base.plant.K.resize(0, 0);
  base.plant.F.resize(0, 0);
  return base;
}

const char* to_string(Cause cause) {
  const diagnosis::CauseEntry* entry = diagnosis::find_cause(cause);
  return entry != nullptr ? entry->name : "none";
}

const char* to_string(FindingStatus status) {
  return status == FindingStatus::kConfirmed ? "confirmed" : "unconfirmed";
}

bool DiagnosisOptions::is_valid(std::string* why) const {
  OptionCheck check;
  check.that(simulation == SimulationMode::kAuto || simulation == SimulationMode::kOpenLoop ||
                 simulation == SimulationMode::kClosedLoop,
             "simulation", static_cast<int>(simulation), "auto, open_loop or closed_loop");
  check.at_least("max_delay", max_delay, 0);
  check.at_least("change_grid", change_grid, 1);
  check.that(std::isfinite(min_gain_percent) && min_gain_percent >= 0, "min_gain_percent", min_gain_percent,
             "finite and >= 0");
  check.that(max_p_value > 0 && max_p_value <= 1, "max_p_value", max_p_value, "in (0, 1]");
  check.that(held_out_level > 0 && held_out_level <= 0.5, "held_out_level", held_out_level, "in (0, 0.5]");
  check.that(min_unconfirmed_reduction >= 0 && min_unconfirmed_reduction < 1, "min_unconfirmed_reduction",
             min_unconfirmed_reduction, "in [0, 1)");
  check.that(screen_samples == 0 || screen_samples >= 500, "screen_samples", static_cast<double>(screen_samples),
             "0 or >= 500");
  check.that(screen_level > 0 && screen_level <= 1, "screen_level", screen_level, "in (0, 1]");
  check.at_least("max_lag", max_lag, 1);
  check.at_least("max_iterations", max_iterations, 1);
  return check.result(why);
}

namespace diagnosis {
namespace {

// The simulation reasons of the diagnosis (choose_simulation).
SimulationWording diagnosis_wording() {
  SimulationWording w;
  w.noun = "baseline";
  w.closing = " in open loop: loop closed with the ";
  w.no_loop = " in open loop and no controller/reference is known: free run";
  w.missing = "closed-loop diagnosis needs a controller and the reference r";
  return w;
}

double mean_or(const Eigen::VectorXd& v, double fallback) {
  double s = 0;
  int n = 0;
  for (Eigen::Index i = 0; i < v.size(); ++i)
    if (std::isfinite(v(i))) {
      s += v(i);
      ++n;
    }
  return n ? s / n : fallback;
}

// Under `simulation: auto`, a stable baseline on closed-loop data: the
// measured u carries the controller's response to the disturbances, and a
// free run on it reproduces the disturbances' open-loop effect, which the
// loop removed from y. When that dominates (the baseline's open-loop
// simulation fits the identification outputs worse than its closed-loop
// simulation from r by more than 10 points), the diagnosis simulates in
// closed loop, where the residual is the disturbance as the loop shaped it.
SimulationChoice prefer_closed_loop(const StateSpace& baseline, const Dataset& ident, const Controller& controller,
                                    const SimulationChoice& open, const CancelToken* cancel) {
  const ExtendedModel base = baseline_extension(baseline);
  const Evaluation eo = evaluate(base, ident, nullptr, 0, false, nullptr, cancel);
  const Evaluation ec = evaluate(base, ident, &controller, 0, false, nullptr, cancel);
  const double fo = mean_or(eo.fit.fit_percent, -kInf), fc = mean_or(ec.fit.fit_percent, -kInf);
  if (!(std::isfinite(fc) && fc > (std::isfinite(fo) ? fo : -kInf) + 10.0)) return open;
  SimulationChoice c = open;
  c.mode = SimulationMode::kClosedLoop;
  c.reason = "baseline stable, but its open-loop simulation on the measured u fits the identification outputs " +
             fmt(fo, 3) + " %, its closed-loop simulation from r " + fmt(fc, 3) +
             " %: the measured u carries the controller's response to the disturbances, so the loop is closed "
             "with the controller";
  return c;
}

// The parameters the extension of `cause` adds (0 for kNone).
int parameter_count(Cause cause, int m, int q) {
  const CauseEntry* entry = find_cause(cause);
  return entry != nullptr ? entry->parameters(m, q) : 0;
}


// The state basis of c->base (the baseline plant, or an extension of it for
// a second effect) and its fit on the identification data, into `c`.
void analyse_baseline(DiagnosisContext* c) {
  c->base_basis = state_basis(c->base, c->ident, c->controller, 0, c->cancel);
  c->before = evaluate(c->base, c->ident, c->controller, 0, false, &c->base_basis, c->cancel);
}

// The residual analysis of c->before and the signal scales, into `c`.
void analyse_residual(DiagnosisContext* c) {
  c->residual = analyze_baseline_residual(c->ident, c->before.fit.signals, c->closed, c->options.max_lag, c->cancel);
  c->ustd.resize(c->m);
  c->ystd.resize(c->q);
  c->umax.resize(c->m);
  c->command_max.resize(c->m);
  for (int j = 0; j < c->m; ++j) {
    c->ustd(j) = std::max(channel_std(c->ident.u.row(j)), 1e-12);
    c->umax(j) = std::max(c->ident.u.row(j).cwiseAbs().maxCoeff(), 1e-12);
    const double cmax = c->command().row(j).cwiseAbs().maxCoeff();
    c->command_max(j) = std::isfinite(cmax) ? std::max(cmax, 1e-12) : c->umax(j);
  }
  for (int i = 0; i < c->q; ++i) c->ystd(i) = std::max(channel_std(c->ident.y.row(i)), 1e-12);
}

// The estimate `e` reported in `f`: its model, parameters, evidence and
// identification cost, its fits on the validation data and their gains over
// the baseline's (`before`). Returns its evaluation on the validation data.
Evaluation report_estimate(const DiagnosisContext& c, const Estimate& e, const Evaluation& before, Finding* f) {
  const int m = c.m, q = c.q;
  f->parameters = e.parameters;
  f->evidence = e.evidence;
  f->identification_cost = e.ident_cost;
  f->identification_reduction = std::isfinite(c.before.fit.cost) && c.before.fit.cost > 0
                                    ? 1.0 - e.ident_cost / c.before.fit.cost
                                    : (std::isfinite(e.ident_cost) ? 1.0 : 0.0);
  ExtendedModel on_validation = e.model;
  if (on_validation.disturbance_omega > 0 && c.options.validation_continues) on_validation.disturbance_known = true;
  f->model = on_validation;
  Evaluation e_val = evaluate(on_validation, c.valid, c.controller, c.valid_offset, false, nullptr, c.cancel);
  const ExtendedFit& v = e_val.fit;
  f->fit_percent_after = v.fit_percent;
  f->input_fit_percent_after = v.input_fit_percent;
  const ExtendedFit& b = before.fit;
  f->gain_percent.resize(q);
  for (int i = 0; i < q; ++i) {
    double g = v.fit_percent(i) - b.fit_percent(i);
    if (c.closed && v.input_fit_percent.size() == m) {
      const double gu = (m == q) ? v.input_fit_percent(i) - b.input_fit_percent(i)
                                 : (v.input_fit_percent - b.input_fit_percent).maxCoeff();
      if (std::isfinite(gu)) g = std::isfinite(g) ? std::max(g, gu) : gu;
    }
    f->gain_percent(i) = g;
  }
  const double before_cost = b.cost;
  f->score = std::isfinite(before_cost) && before_cost > 0 ? std::clamp(1.0 - v.cost / before_cost, 0.0, 1.0)
                                                           : (std::isfinite(v.cost) ? 1.0 : 0.0);
  return e_val;
}

// A candidate measured: its significance on the identification data, its
// fits on the validation data and their gains over the baseline's
// (`before`), the held-out test, the ranking key.
Finding assess(const DiagnosisContext& c, const Candidate& cand, const Evaluation& before) {
  const int m = c.m, q = c.q;
  Finding f;
  const Evaluation e_id = evaluate(cand.model, c.ident, c.controller, 0, false, nullptr, c.cancel);
  const Eigen::Index rows = q + (c.closed ? m : 0);
  const Significance sig = significance(e_id, c.before, rows, c.N, parameter_count(cand.cause, m, q), c.cancel);
  // The best of `search_multiplicity` looks was tested (Bonferroni).
  const double looks = std::max(1.0, cand.search_multiplicity);
  f.p_value = std::min(1.0, sig.p_value * looks);
  f.significance = sig.text;
  if (looks > 1 && !f.significance.empty())
    f.significance += ", x " + fmt(looks, 3) + " alternatives searched: p = " + fmt(f.p_value, 2);
  f.cause = cand.cause;
  f.search_multiplicity = looks;
  f.velocity_from = cand.velocity_from;
  f.untestable_detail = cand.untestable_detail;
  const Evaluation e_val =
      report_estimate(c, Estimate{cand.model, cand.ident_cost, cand.parameters, cand.evidence}, before, &f);
  const int fitted_here = has_disturbance(f.model) ? 2 * q : 0;
  const HeldOut ho =
      held_out_test(e_val, before, rows, c.valid.samples(), c.options.held_out_level, fitted_here, c.cancel);
  f.held_out_p_value = ho.p_value;
  f.held_out = ho.text;
  f.held_out_testable = ho.testable;
  f.rank_gain = mean_or(f.gain_percent, 100.0 * f.score);
  if (!std::isfinite(f.rank_gain)) f.rank_gain = std::isfinite(e_val.fit.cost) ? 100.0 * f.score : -kInf;
  // Intervals only for a finding that may be kept (significant here), and
  // for one with a final estimate only once it is kept (final_estimate).
  if (f.p_value <= c.options.max_p_value && cand.intervals && !cand.refine)
    f.parameter_intervals = cand.intervals();
  return f;
}

// The final estimate of finding `f`, which the ranking kept, when its
// candidate (the one of `candidates` with its cause and parameters) has one
// (Candidate::refine): its model, parameters, evidence, intervals and fits
// on the validation data (against `before`) replace the finding's; the
// significance, the held-out verdict and the ranking key stay.
void final_estimate(const DiagnosisContext& c, const std::vector<Candidate>& candidates, const Evaluation& before,
                    Finding* f) {
  for (const Candidate& cand : candidates) {
    if (!(cand.refine && cand.cause == f->cause && cand.parameters == f->parameters)) continue;
    const Estimate e = cand.refine();
    report_estimate(c, e, before, f);
    const double gain = mean_or(f->gain_percent, 100.0 * f->score);
    if (gain < f->rank_gain - 1.0)
      f->evidence += "; the final estimate gains " + fmt(gain, 3) + " points on the validation data, the ranking's fit " +
                     fmt(f->rank_gain, 3) +
                     " (the plain simulation-error fit, which the noise running through the effect biases toward what "
                     "a noise-free simulation can follow)";
    f->parameter_intervals = e.intervals ? e.intervals() : std::map<std::string, ParameterInterval>{};
    return;
  }
}

// Whether finding `a` explains significantly more of the identification
// data than finding `b`: the matched-filter statistic of b's residual along
// the change from b's simulation to a's, S² as χ² with a's extra parameters
// (at least one), times the alternatives a's fit searched, at max_p_value.
// (A change late in the record predicts the validation data as a gain error
// fitted over the whole record does; the identification data, which hold
// both sides of the change, tell them apart.)
bool significantly_better(const DiagnosisContext& c, const Finding& a, const Finding& b) {
  const Evaluation ea = evaluate(a.model, c.ident, c.controller, 0, false, nullptr, c.cancel);
  const Evaluation eb = evaluate(b.model, c.ident, c.controller, 0, false, nullptr, c.cancel);
  const Eigen::Index rows = c.q + (c.closed ? c.m : 0);
  const int extra = std::max(1, parameter_count(a.cause, c.m, c.q) - parameter_count(b.cause, c.m, c.q));
  const Significance s = significance(ea, eb, rows, c.N, extra, c.cancel);
  return s.p_value * std::max(1.0, a.search_multiplicity) <= c.options.max_p_value;
}

// Parsimony: among findings whose gains tie (within 0.5 point or 3 %), the
// one with fewer parameters comes first (a change at the first sample is a
// gain error, a mode that only rescales is a gain error, ...), unless the
// first one, both significant on the identification data, explains them
// significantly better (significantly_better).
void prefer_simpler(const DiagnosisContext& c, std::vector<Finding>* findings) {
  std::vector<Finding>& fs = *findings;
  auto complexity = [&](const Finding& f) { return parameter_count(f.cause, c.m, c.q); };
  auto significant = [&](const Finding& f) { return f.p_value <= c.options.max_p_value; };
  for (size_t i = 0; i + 1 < fs.size(); ++i) {
    // Within the tie band of finding i, move the simplest to position i.
    const double band = std::max(0.5, 0.03 * std::abs(fs[i].rank_gain));
    size_t pick = i;
    for (size_t k = i + 1; k < fs.size(); ++k)
      if (fs[k].rank_gain >= fs[i].rank_gain - band && complexity(fs[k]) < complexity(fs[pick]) &&
          !(significant(fs[i]) && significant(fs[k]) && significantly_better(c, fs[i], fs[k])))
        pick = k;
    if (pick != i)
      std::rotate(fs.begin() + static_cast<std::ptrdiff_t>(i), fs.begin() + static_cast<std::ptrdiff_t>(pick),
                  fs.begin() + static_cast<std::ptrdiff_t>(pick) + 1);
  }
}

// Input vs output offset, equivalent in steady state: when their gains are
// close, the start transient tells them apart if the rig started at rest.
// Compares the fits over the start transient (five time constants of the
// slowest baseline mode) with the state at rest, and requires the winner's
// at-rest fit to be nearly as good as with its state free (its excess a
// quarter of the other's at most: the rig did start at rest). Puts the
// winner first among the two and explains the choice in both evidences.
void order_offsets(const DiagnosisContext& c, std::vector<Finding>* findings) {
  auto find = [&](Cause cause) -> Finding* {
    for (Finding& f : *findings)
      if (f.cause == cause) return &f;
    return nullptr;
  };
  Finding* fo = find(Cause::kOutputOffset);
  Finding* fi = find(Cause::kInputOffset);
  if (fo == nullptr || fi == nullptr) return;
  const double top = std::max(fo->rank_gain, fi->rank_gain);
  if (!(top >= c.options.min_gain_percent && std::abs(fo->rank_gain - fi->rank_gain) <= 0.15 * top + 0.2)) return;
  double slowest = 0.0;
  for (const Mode& md : modes(c.baseline)) slowest = std::max(slowest, std::abs(md.eigenvalue));
  const Eigen::Index T = std::clamp<Eigen::Index>(
      static_cast<Eigen::Index>(5.0 / std::max(1e-3, 1.0 - std::min(slowest, 0.999))), 20, c.N / 4);
  const Scaling sc(c.ident, c.closed);
  auto window_cost = [&](const ExtendedFit& fit) {
    if (!std::isfinite(fit.cost)) return kInf;
    const Dataset w = c.ident.segment(0, T);
    const Eigen::VectorXd e = sc.stack(w.y, w.u) - sc.stack(fit.signals.y.leftCols(T), fit.signals.u.leftCols(T));
    return e.squaredNorm();
  };
  const double co = window_cost(evaluate_extended(fo->model, c.ident, c.controller, 0, true, c.cancel));
  const double ci = window_cost(evaluate_extended(fi->model, c.ident, c.controller, 0, true, c.cancel));
  const double lo = std::min(co, ci), hi = std::max(co, ci);
  const ExtendedModel& lo_model = co < ci ? fo->model : fi->model;
  const double lo_free = window_cost(evaluate_extended(lo_model, c.ident, c.controller, 0, false, c.cancel));
  std::string note;
  Cause winner = fo->rank_gain >= fi->rank_gain ? Cause::kOutputOffset : Cause::kInputOffset;
  const char* at_rest_winner = co < ci ? "output" : "input";
  // Decisive when the at-rest error difference is well above what the noise
  // of the window explains (per-sample variance lo/T).
  const double noise = lo / static_cast<double>(T);
  if (std::isfinite(lo) && hi - lo > 6.0 * noise * std::sqrt(static_cast<double>(T)) &&
      lo - lo_free < 0.25 * (hi - lo_free)) {
    winner = co < ci ? Cause::kOutputOffset : Cause::kInputOffset;
    note = std::string("input and output offsets fit equally with the initial state free; started at rest, the ") +
           at_rest_winner + " offset explains the start transient (first " + std::to_string(T) + " samples, error " +
           fmt(hi / lo, 3) + "x smaller than the other)";
  } else if (std::isfinite(lo) && hi > lo && lo - lo_free < 0.25 * (hi - lo_free)) {
    // Consistent with a start at rest but not decisive: the start transient
    // is the only part of the record that tells them apart (their gains agree
    // by the equivalence), so it orders them.
    winner = co < ci ? Cause::kOutputOffset : Cause::kInputOffset;
    note = std::string("input and output offsets are nearly equivalent on these data: started at rest, the ") +
           at_rest_winner + " offset fits the start transient better (first " + std::to_string(T) +
           " samples, error " + fmt(hi / lo, 3) +
           "x smaller, but within what the noise of that window explains): both are listed";
  } else {
    note = "input and output offsets are equivalent on these data (steady state; the start transient does not "
           "tell them apart: at-rest errors over the first " + std::to_string(T) + " samples " + fmt(co, 3) +
           " (output offset) and " + fmt(ci, 3) + " (input offset), " + fmt(lo_free, 3) +
           " with the state free): both are listed";
  }
  fo->evidence += "; " + note;
  fi->evidence += "; " + note;
  auto is = [](Cause cause) { return [cause](const Finding& f) { return f.cause == cause; }; };
  auto io = std::find_if(findings->begin(), findings->end(), is(Cause::kOutputOffset));
  auto ii = std::find_if(findings->begin(), findings->end(), is(Cause::kInputOffset));
  auto first = std::min(io, ii), second = std::max(io, ii);
  if (first->cause != winner) std::iter_swap(first, second);
}

// The `none` finding: the baseline, and why nothing counts (the best
// candidate's gain, and its significance when that is what failed).
Finding none_finding(const DiagnosisContext& c, const DiagnosisResult& res) {
  const DiagnosisOptions& options = c.options;
  Finding none;
  none.cause = Cause::kNone;
  none.model = c.base;
  none.fit_percent_after = res.fit_percent_before;
  none.input_fit_percent_after = res.input_fit_percent_before;
  none.gain_percent = Eigen::VectorXd::Zero(c.q);
  double best = 0;
  std::string best_name;
  const Finding* best_f = nullptr;
  for (const Finding& f : res.findings)
    if (f.rank_gain > best || best_name.empty()) {
      best = f.rank_gain;
      best_name = to_string(f.cause);
      best_f = &f;
    }
  std::string best_note;
  if (best_f != nullptr) {
    best_note = " (best: " + best_name + ", " + fmt(best, 2) + " points on the validation data";
    if (!(best_f->p_value <= options.max_p_value)) {
      if (!best_f->significance.empty())
        best_note += ", not significant on the identification data: " + best_f->significance;
    } else if (!best_f->held_out.empty()) {
      best_note += ", significant on the identification data but not confirmed by the validation data: " +
                   best_f->held_out;
    }
    best_note += ")";
  }
  const BaselineResidual& r = c.residual;
  bool white = r.finite;
  for (Eigen::Index i = 0; r.finite && i < r.ra.whiteness_p_value.size(); ++i)
    white = white && r.ra.whiteness_p_value(i) >= 0.01 && r.ra.independence_p_value(i) >= 0.01;
  none.score = 1.0;
  none.evidence = (white ? std::string("residual white and independent of the input: ")
                         : std::string("no cause of the vocabulary explains the residual (coloured noise?): ")) +
                  res.residual_summary + "; no extension is significant on the identification data (p <= " +
                  fmt(options.max_p_value, 2) + ") and confirmed on the validation data (held-out test, p <= " +
                  fmt(options.held_out_level, 2) + ") or untestable there" + best_note;
  none.status_reason = "";
  return none;
}

// What becomes of a finding: confirmed, unconfirmed, or dropped (an empty
// reason) — see DiagnosisOptions::held_out_level.
enum class Verdict { kDropped, kConfirmed, kUnconfirmed };

Verdict verdict(const DiagnosisOptions& o, const Finding& f) {
  if (!(f.p_value <= o.max_p_value)) return Verdict::kDropped;
  if (f.held_out_testable && f.held_out_p_value <= o.held_out_level && f.rank_gain > o.min_gain_percent)
    return Verdict::kConfirmed;
  // Unconfirmed only where the cause itself says what the validation record
  // lacks (a limit it never reaches): an offset, a gain, a delay, a mode
  // show in any record, so a test that cannot see them refutes them.
  if (!f.held_out_testable && !f.untestable_detail.empty() &&
      f.identification_reduction >= o.min_unconfirmed_reduction)
    return Verdict::kUnconfirmed;
  return Verdict::kDropped;  // the validation data could show it and do not
}

// Ranks the findings of `res`: the confirmed ones by gain (best first), then
// the unconfirmed ones by their significance on the identification data
// (`none` when there is neither). A kept finding gets its final estimate
// (final_estimate, from `candidates`; `before`: the baseline on the
// validation data).
void rank(const DiagnosisContext& c, const std::vector<Candidate>& candidates, const Evaluation& before,
          DiagnosisResult* res) {
  std::stable_sort(res->findings.begin(), res->findings.end(),
                   [](const Finding& a, const Finding& b) { return a.rank_gain > b.rank_gain; });
  prefer_simpler(c, &res->findings);
  order_offsets(c, &res->findings);
  std::vector<Finding> confirmed, unconfirmed;
  for (Finding& f : res->findings) {
    const Verdict v = verdict(c.options, f);
    if (v == Verdict::kDropped) continue;
    final_estimate(c, candidates, before, &f);
    if (!f.significance.empty()) f.evidence += "; significance on the identification data: " + f.significance;
    if (!f.held_out.empty()) f.evidence += "; " + f.held_out;
    if (v == Verdict::kConfirmed) {
      f.status = FindingStatus::kConfirmed;
      confirmed.push_back(std::move(f));
    } else {
      f.status = FindingStatus::kUnconfirmed;
      f.status_reason = "significant on the identification data (p = " + fmt(f.p_value, 2) + ", " +
                        fmt(100 * f.identification_reduction, 3) +
                        " % of the baseline's identification cost removed), but the validation data cannot test it: the change of the simulation it predicts there "
                        "is below what their noise lets a test see (" + f.held_out + ")";
      if (!f.untestable_detail.empty()) f.status_reason += "; " + f.untestable_detail;
      unconfirmed.push_back(std::move(f));
    }
  }
  std::stable_sort(unconfirmed.begin(), unconfirmed.end(),
                   [](const Finding& a, const Finding& b) { return a.p_value < b.p_value; });
  std::vector<Finding> kept = std::move(confirmed);
  for (Finding& f : unconfirmed) kept.push_back(std::move(f));
  if (kept.empty()) kept.push_back(none_finding(c, *res));
  res->findings = std::move(kept);
}

// The candidates of every cause of the table but those in `skip`, fitted on
// cx's identification data (into `candidates`) and measured against
// `before_val`.
std::vector<Finding> fit_and_assess(const DiagnosisContext& cx, const Evaluation& before_val,
                                    const std::vector<Cause>& skip, std::vector<Candidate>* out) {
  std::vector<Candidate>& candidates = *out;
  for (const CauseEntry& entry : cause_table()) {
    if (std::find(skip.begin(), skip.end(), entry.cause) != skip.end()) continue;
    for (Candidate& cand : entry.fit(cx)) candidates.push_back(std::move(cand));
    cx.check();
  }
  std::vector<Finding> findings;
  for (const Candidate& cand : candidates) {
    findings.push_back(assess(cx, cand, before_val));
    cx.check();
  }
  return findings;
}

// Two effects at once: with the top finding confirmed, the causes are fitted
// again with its extended model as the baseline. The best one confirmed on
// top of it (significant on the identification data, confirmed on the
// validation data against the first extension) becomes the second finding;
// its model carries both, and the result's extended model and fits after
// are that combined model's. Its gain is measured over the first extension.
void add_second_effect(const DiagnosisContext& first, const std::vector<Cause>& screened_out, DiagnosisResult* res) {
  const Finding top = res->findings.front();
  DiagnosisContext cx(first.ident, first.valid, first.valid_offset, first.controller, first.baseline, first.identified,
                      first.options, first.cancel);
  cx.base = top.model;
  cx.base.disturbance_known = false;  // its coefficients are re-estimated with x0 on each record
  analyse_baseline(&cx);
  analyse_residual(&cx);
  ExtendedModel on_validation = cx.base;
  if (on_validation.disturbance_omega > 0 && cx.options.validation_continues) on_validation.disturbance_known = true;
  const Evaluation before_val = evaluate(on_validation, cx.valid, cx.controller, cx.valid_offset, false, nullptr, cx.cancel);
  std::vector<Cause> skip = screened_out;
  skip.push_back(top.cause);
  std::vector<Candidate> candidates;
  std::vector<Finding> second = fit_and_assess(cx, before_val, skip, &candidates);
  const Finding* best = nullptr;
  for (const Finding& f : second)
    if (verdict(cx.options, f) == Verdict::kConfirmed && (best == nullptr || f.rank_gain > best->rank_gain)) best = &f;
  if (best == nullptr) return;
  Finding f = *best;
  final_estimate(cx, candidates, before_val, &f);
  f.status = FindingStatus::kConfirmed;
  f.evidence = std::string("on top of ") + to_string(top.cause) + " (a second effect; gain over that extension): " +
               f.evidence + "; significance on the identification data: " + f.significance + "; " + f.held_out;
  res->findings.insert(res->findings.begin() + 1, f);
  res->extended_model = f.model;
  res->fit_percent_after = f.fit_percent_after;
  res->input_fit_percent_after = f.input_fit_percent_after;
}

// The screen of a long record (core/diagnosis/screen.hpp): the baseline
// analysed on `window` (the first samples of `ident`), every cause screened
// there, and those of CauseEntry::screen_last_window on the last as many
// samples of `ident` too. Into res->screening; returns the causes it screens
// out. When none passes, res gets the `none` finding of the window.
std::vector<Cause> screen_window(const Dataset& ident, const Dataset& window, const Dataset& valid_window,
                                 Eigen::Index valid_offset, const Controller* controller,
                                 const StateSpace& baseline, const StateSpace* identified,
                                 const DiagnosisOptions& options, const CancelToken* cancel, DiagnosisResult* res) {
  DiagnosisContext sc(window, valid_window, valid_offset, controller, baseline, identified, options, cancel);
  sc.base = baseline_extension(baseline);
  analyse_baseline(&sc);
  analyse_residual(&sc);
  std::vector<Cause> out;
  res->screen_samples = window.samples();
  const Dataset last = ident.segment(ident.samples() - window.samples(), window.samples());
  std::unique_ptr<DiagnosisContext> lc;  // the last window's, when a cause needs it
  for (const CauseEntry& entry : cause_table()) {
    DiagnosisResult::Screened s = screen_cause(sc, entry);
    if (entry.screen_last_window) {
      if (!lc) {
        lc = std::make_unique<DiagnosisContext>(last, valid_window, valid_offset, controller, baseline, identified,
                                                options, cancel);
        lc->base = baseline_extension(baseline);
        analyse_baseline(lc.get());
        analyse_residual(lc.get());
      }
      const DiagnosisResult::Screened s2 = screen_cause(*lc, entry);
      s.p_value = std::min(1.0, 2.0 * std::min(s.p_value, s2.p_value));
      s.passed = s.p_value <= options.screen_level;
      s.last_window = true;
    }
    res->screening.push_back(s);
    if (!s.passed) out.push_back(entry.cause);
  }
  if (out.size() == cause_table().size()) {
    // Nothing to fit: the result is the window's.
    const Evaluation before_val = evaluate(sc.base, valid_window, controller, valid_offset, false, nullptr, cancel);
    res->fit_percent_before = res->fit_percent_after = before_val.fit.fit_percent;
    res->input_fit_percent_before = res->input_fit_percent_after = before_val.fit.input_fit_percent;
    res->residual_summary = sc.residual.summary;
    Finding none = none_finding(sc, *res);
    double best_p = 1.0;
    for (const DiagnosisResult::Screened& x : res->screening) best_p = std::min(best_p, x.p_value);
    none.evidence += "; no cause passed the screen of the first " + std::to_string(window.samples()) +
                     " samples (smallest p = " + fmt(best_p, 2) + ", level " + fmt(options.screen_level, 2) + ")";
    res->findings = {none};
    res->extended_model = none.model;
  }
  return out;
}

}  // namespace
}  // namespace diagnosis

DiagnosisResult diagnose(const StateSpace& baseline, const std::string& baseline_name, const Dataset& identification,
                         const Dataset& validation, Eigen::Index validation_offset, const Controller* controller,
                         const StateSpace* identified, const DiagnosisOptions& options, const CancelToken* cancel) {
  using namespace diagnosis;
  DiagnosisResult res;
  res.baseline = baseline_name;
  baseline.check_consistent();
  identification.check_consistent();
  validation.check_consistent();
  const int m = baseline.num_inputs(), q = baseline.num_outputs();
  LOOPID_THROW_UNLESS(identification.num_inputs() == m && identification.num_outputs() == q &&
                          validation.num_inputs() == m && validation.num_outputs() == q,
                      "data have " + std::to_string(identification.num_inputs()) + "/" +
                          std::to_string(validation.num_inputs()) + " inputs and " +
                          std::to_string(identification.num_outputs()) + "/" +
                          std::to_string(validation.num_outputs()) +
                          " outputs (identification/validation), the baseline model " + std::to_string(m) +
                          " and " + std::to_string(q));
  std::string why;
  if (!options.is_valid(&why)) {
    res.status = Status::kInvalidInput;
    res.message = why;
    return res;
  }

  // Simulation mode, as validation decides it.
  const bool have_r = identification.reference().rows() == m && validation.reference().rows() == m;
  const SimulationChoice choice =
      choose_simulation(options.simulation, baseline.is_stable(1e-6), controller, have_r, diagnosis_wording());
  if (choice.status != Status::kSuccess) {
    res.status = choice.status;
    res.message = choice.message;
    return res;
  }
  // A long record is screened on its first screen_samples samples (and the
  // simulation chosen there).
  const bool screen = options.screen_samples > 0 && identification.samples() > options.screen_samples;
  const Dataset id_window = screen ? identification.segment(0, options.screen_samples) : Dataset();
  SimulationChoice chosen = choice;
  if (options.simulation == SimulationMode::kAuto && choice.mode == SimulationMode::kOpenLoop && have_r &&
      controller != nullptr && !controller->empty())
    chosen = prefer_closed_loop(baseline, screen ? id_window : identification, *controller, choice, cancel);
  res.simulation = chosen.mode;
  res.simulation_reason = chosen.reason;
  const bool closed = chosen.mode == SimulationMode::kClosedLoop;
  std::vector<Cause> screened_out;
  if (screen) {
    const Dataset valid_window = validation.segment(0, std::min(validation.samples(), options.screen_samples));
    screened_out = screen_window(identification, id_window, valid_window, validation_offset, closed ? controller : nullptr, baseline,
                                 identified, options, cancel, &res);
    if (screened_out.size() == cause_table().size()) {
      res.status = Status::kSuccess;
      return res;
    }
  }
  DiagnosisContext cx(identification, validation, validation_offset, closed ? controller : nullptr, baseline,
                      identified, options, cancel);
  cx.base = baseline_extension(baseline);
  analyse_baseline(&cx);
  const Evaluation before_val = evaluate(cx.base, validation, cx.controller, validation_offset, false, nullptr, cancel);
  res.fit_percent_before = before_val.fit.fit_percent;
  res.input_fit_percent_before = before_val.fit.input_fit_percent;
  cx.check();
  analyse_residual(&cx);
  res.residual_summary = cx.residual.summary;

  // Every cause, in table order, measured on the validation data; ranked.
  std::vector<Candidate> candidates;
  res.findings = fit_and_assess(cx, before_val, screened_out, &candidates);
  rank(cx, candidates, before_val, &res);
  res.extended_model = res.findings.front().model;
  res.fit_percent_after = res.findings.front().fit_percent_after;
  res.input_fit_percent_after = res.findings.front().input_fit_percent_after;
  if (res.findings.front().cause != Cause::kNone && res.findings.front().status == FindingStatus::kConfirmed)
    add_second_effect(cx, screened_out, &res);
  res.status = Status::kSuccess;
  return res;
}

}  // namespace loopid
