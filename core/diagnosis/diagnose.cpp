// diagnose() (core/diagnosis/diagnose.hpp): the baseline and its residual
// analysis, the fit of every cause of the table (core/diagnosis/causes.cpp),
// and the ranking of the candidates on the validation data.

#include "core/diagnosis/diagnose.hpp"

#include <algorithm>
#include <cmath>
#include <sstream>

#include "core/diagnosis/causes.hpp"
#include "core/diagnosis/format.hpp"
#include "core/model/checks.hpp"

namespace loopid {

const char* to_string(Cause cause) {
  const diagnosis::CauseEntry* entry = diagnosis::find_cause(cause);
  return entry != nullptr ? entry->name : "none";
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

// The parameters the extension of `cause` adds (0 for kNone).
int parameter_count(Cause cause, int m, int q) {
  const CauseEntry* entry = find_cause(cause);
  return entry != nullptr ? entry->parameters(m, q) : 0;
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

// The baseline plant, its fit on the identification data, the residual
// analysis and the signal scales, into `c`.
void analyse_baseline(DiagnosisContext* c) {
  c->base.plant = c->baseline;
  c->base.plant.K.resize(0, 0);
  c->base.plant.F.resize(0, 0);
  c->base_basis = state_basis(c->base, c->ident, c->controller, 0, c->cancel);
  c->before = evaluate(c->base, c->ident, c->controller, 0, false, &c->base_basis, c->cancel);
}

void analyse_residual(DiagnosisContext* c) {
  c->residual = analyze_baseline_residual(c->ident, c->before.fit.signals, c->closed, c->options.max_lag, c->cancel);
  c->ustd.resize(c->m);
  c->ystd.resize(c->q);
  c->umax.resize(c->m);
  for (int j = 0; j < c->m; ++j) {
    c->ustd(j) = std::max(channel_std(c->ident.u.row(j)), 1e-12);
    c->umax(j) = std::max(c->ident.u.row(j).cwiseAbs().maxCoeff(), 1e-12);
  }
  for (int i = 0; i < c->q; ++i) c->ystd(i) = std::max(channel_std(c->ident.y.row(i)), 1e-12);
}

// A candidate measured: its significance on the identification data, its
// fits on the validation data and their gains over the baseline's
// (`before`), the ranking key.
Finding assess(const DiagnosisContext& c, const Candidate& cand, const ExtendedFit& before) {
  const int m = c.m, q = c.q;
  Finding f;
  const Evaluation e_id = evaluate(cand.model, c.ident, c.controller, 0, false, nullptr, c.cancel);
  const Eigen::Index rows = q + (c.closed ? m : 0);
  const Significance sig = significance(e_id, c.before, rows, c.N, parameter_count(cand.cause, m, q), c.cancel);
  f.p_value = sig.p_value;
  f.significance = sig.text;
  f.cause = cand.cause;
  f.parameters = cand.parameters;
  f.velocity_from = cand.velocity_from;
  f.identification_cost = cand.ident_cost;
  ExtendedModel on_validation = cand.model;
  if (on_validation.disturbance_omega > 0 && c.options.validation_continues) on_validation.disturbance_known = true;
  f.model = on_validation;
  const ExtendedFit v = evaluate_extended(on_validation, c.valid, c.controller, c.valid_offset, false, c.cancel);
  f.fit_percent_after = v.fit_percent;
  f.input_fit_percent_after = v.input_fit_percent;
  f.gain_percent.resize(q);
  for (int i = 0; i < q; ++i) {
    double g = v.fit_percent(i) - before.fit_percent(i);
    if (c.closed && v.input_fit_percent.size() == m) {
      const double gu = (m == q) ? v.input_fit_percent(i) - before.input_fit_percent(i)
                                 : (v.input_fit_percent - before.input_fit_percent).maxCoeff();
      if (std::isfinite(gu)) g = std::isfinite(g) ? std::max(g, gu) : gu;
    }
    f.gain_percent(i) = g;
  }
  const double before_cost = before.cost;
  f.score = std::isfinite(before_cost) && before_cost > 0 ? std::clamp(1.0 - v.cost / before_cost, 0.0, 1.0)
                                                          : (std::isfinite(v.cost) ? 1.0 : 0.0);
  f.rank_gain = mean_or(f.gain_percent, 100.0 * f.score);
  if (!std::isfinite(f.rank_gain)) f.rank_gain = std::isfinite(v.cost) ? 100.0 * f.score : -kInf;
  f.evidence = cand.evidence;
  return f;
}

// Parsimony: among findings whose gains tie (within 0.5 point or 3 %), the
// one with fewer parameters comes first (a change at the first sample is a
// gain error, a mode that only rescales is a gain error, ...).
void prefer_simpler(const DiagnosisContext& c, std::vector<Finding>* findings) {
  std::vector<Finding>& fs = *findings;
  auto complexity = [&](const Finding& f) { return parameter_count(f.cause, c.m, c.q); };
  for (size_t i = 0; i + 1 < fs.size(); ++i) {
    // Within the tie band of finding i, move the simplest to position i.
    const double band = std::max(0.5, 0.03 * std::abs(fs[i].rank_gain));
    size_t pick = i;
    for (size_t k = i + 1; k < fs.size(); ++k)
      if (fs[k].rank_gain >= fs[i].rank_gain - band && complexity(fs[k]) < complexity(fs[pick])) pick = k;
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
  if (!best_name.empty()) {
    best_note = " (best: " + best_name + ", " + fmt(best, 2) + " points";
    // A gain above the threshold that is not significant: say so.
    if (best_f != nullptr && best >= options.min_gain_percent && !best_f->significance.empty())
      best_note += ", not significant on the identification data: " + best_f->significance;
    best_note += ")";
  }
  const BaselineResidual& r = c.residual;
  bool white = r.finite;
  for (Eigen::Index i = 0; r.finite && i < r.ra.whiteness_p_value.size(); ++i)
    white = white && r.ra.whiteness_p_value(i) >= 0.01 && r.ra.independence_p_value(i) >= 0.01;
  none.score = 1.0;
  none.evidence = (white ? std::string("residual white and independent of the input: ")
                         : std::string("no cause of the vocabulary explains the residual (coloured noise?): ")) +
                  res.residual_summary + "; no extension gains " + fmt(options.min_gain_percent) +
                  " fit-percent point on the validation data with p <= " + fmt(options.max_p_value, 2) +
                  " on the identification data" + best_note;
  return none;
}

// Ranks the findings of `res` and keeps those that gain at least
// min_gain_percent with p <= max_p_value (`none` when no finding does).
void rank(const DiagnosisContext& c, DiagnosisResult* res) {
  std::stable_sort(res->findings.begin(), res->findings.end(),
                   [](const Finding& a, const Finding& b) { return a.rank_gain > b.rank_gain; });
  prefer_simpler(c, &res->findings);
  order_offsets(c, &res->findings);
  std::vector<Finding> kept;
  for (Finding& f : res->findings)
    if (f.rank_gain >= c.options.min_gain_percent && f.p_value <= c.options.max_p_value) {
      if (!f.significance.empty()) f.evidence += "; significance on the identification data: " + f.significance;
      kept.push_back(std::move(f));
    }
  if (kept.empty()) kept.push_back(none_finding(c, *res));
  res->findings = std::move(kept);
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
  res.simulation = choice.mode;
  res.simulation_reason = choice.reason;
  const bool closed = choice.mode == SimulationMode::kClosedLoop;
  DiagnosisContext cx(identification, validation, validation_offset, closed ? controller : nullptr, baseline,
                      identified, options, cancel);

  analyse_baseline(&cx);
  const ExtendedFit before_val = evaluate_extended(cx.base, validation, cx.controller, validation_offset, false, cancel);
  res.fit_percent_before = before_val.fit_percent;
  res.input_fit_percent_before = before_val.input_fit_percent;
  cx.check();
  analyse_residual(&cx);
  res.residual_summary = cx.residual.summary;

  // Every cause, in table order.
  std::vector<Candidate> candidates;
  cx.found = &candidates;
  for (const CauseEntry& entry : cause_table()) {
    for (Candidate& cand : entry.fit(cx)) candidates.push_back(std::move(cand));
    cx.check();
  }

  // Every candidate measured on the validation data, then ranked.
  for (const Candidate& cand : candidates) {
    res.findings.push_back(assess(cx, cand, before_val));
    cx.check();
  }
  rank(cx, &res);
  res.extended_model = res.findings.front().model;
  res.fit_percent_after = res.findings.front().fit_percent_after;
  res.input_fit_percent_after = res.findings.front().input_fit_percent_after;
  res.status = Status::kSuccess;
  return res;
}

}  // namespace loopid
