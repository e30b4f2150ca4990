#include "core/okid/identify.hpp"

#include <algorithm>
#include <cmath>
#include <sstream>

#include "core/model/checks.hpp"
#include "core/okid/pipeline.hpp"

namespace loopid {

const char* to_string(Method method) {
  switch (method) {
    case Method::kAuto: return "auto";
    case Method::kOkid: return "okid";
    case Method::kOcid: return "ocid";
    case Method::kRecursive: return "recursive";
    case Method::kFrequency: return "frequency";
  }
  return "unknown";
}

bool parse_method(const std::string& name, Method* method) {
  for (Method m : {Method::kAuto, Method::kOkid, Method::kOcid, Method::kRecursive, Method::kFrequency})
    if (name == to_string(m)) {
      *method = m;
      return true;
    }
  return false;
}

const char* to_string(Refinement r) {
  switch (r) {
    case Refinement::kAuto: return "auto";
    case Refinement::kOn: return "on";
    case Refinement::kOff: return "off";
  }
  return "unknown";
}

bool parse_refinement(const std::string& name, Refinement* r) {
  for (Refinement x : {Refinement::kAuto, Refinement::kOn, Refinement::kOff})
    if (name == to_string(x)) {
      *r = x;
      return true;
    }
  return false;
}

bool IdentifyOptions::is_valid(std::string* why) const {
  OptionCheck check;
  check.that(method == Method::kAuto || method == Method::kOkid || method == Method::kOcid ||
                 method == Method::kRecursive || method == Method::kFrequency,
             "method", static_cast<int>(method), "a Method");
  check.nested("arx", arx);
  check.nested("era", era);
  check.at_least("controller_horizon", controller_horizon, 0);
  check.that(refine == Refinement::kAuto || refine == Refinement::kOn || refine == Refinement::kOff, "refine",
             static_cast<int>(refine), "auto, on or off");
  check.nested("pem", pem);
  check.nested("validation", validation);
  check.nested("uncertainty", uncertainty);
  return check.result(why);
}

EraOptions candidate_era_options(const EraOptions& given, const ArxResult& arx) {
  EraOptions eo = given;
  // The ARX-implied Markov sequence has McMillan degree ≤ p·q: its last
  // Hankel gap is structural, not the plant's, unless p was limited by the
  // regressor's rank (noise-free data, minimal deadbeat observer).
  // Keep the candidates to at most half of it, so the plant order sits well
  // inside the ARX-implied one.
  if (!arx.rank_limited) eo.max_order = std::max(1, std::min(eo.max_order, (arx.markov_order * arx.num_outputs) / 2));
  return eo;
}

namespace {

/// The method of the chain (auto: OCID when r or u_f is present, else OKID)
/// and why; kInvalidInput for OCID without them.
Status choose_method(const Dataset& data, Method requested, IdentifyResult* res) {
  const bool closed_loop_signals = data.has_reference() || data.has_feedback();
  Method method = requested;
  if (method == Method::kAuto) {
    method = closed_loop_signals ? Method::kOcid : Method::kOkid;
    res->method_reason = closed_loop_signals
                             ? "auto: a reference or feedback signal is present, so the controller is identified too (OCID)"
                             : "auto: no reference or feedback signal, so OKID";
  } else {
    res->method_reason = "given";
  }
  if (method == Method::kOcid && !closed_loop_signals)
    return fail(res, Status::kInvalidInput, "method ocid needs a reference r (with u) or a measured feedback signal u_f");
  res->method = method;
  return Status::kSuccess;
}

/// The equilibrium of the affine ARX in physical units (IdentifyResult::operating_point).
DetrendInfo affine_operating_point(const ArxResult& arx, const DetrendInfo& means) {
  const int m = arx.num_inputs, q = arx.num_outputs;
  Eigen::MatrixXd sum_beta = Eigen::MatrixXd::Zero(q, q);
  for (const auto& b : arx.beta) sum_beta += b;
  Eigen::VectorXd yc = Eigen::VectorXd::Zero(q);
  Eigen::FullPivLU<Eigen::MatrixXd> lu(Eigen::MatrixXd::Identity(q, q) - sum_beta);
  if (lu.isInvertible() && arx.offset.size() == q) yc = lu.solve(arx.offset);
  if (!yc.allFinite()) yc.setZero();
  DetrendInfo op = means;
  op.y_mean = means.y_mean + yc;
  if (arx.has_feedback && arx.feedback_offset.size() == m) {
    Eigen::MatrixXd sum_c = Eigen::MatrixXd::Zero(m, q);
    for (const auto& c : arx.c) sum_c += c;
    const Eigen::VectorXd uf0 = sum_c * yc + arx.feedback_offset;
    if (op.r_mean.size() == m) op.r_mean = means.r_mean - uf0;
    if (op.uf_mean.size() == m) op.uf_mean = means.uf_mean + uf0;
  }
  return op;
}

/// How many Markov parameters the ERA uses. They are estimated up to k = p;
/// beyond p the recursion only extrapolates the ARX (and grows with an
/// unstable plant), so the Hankel matrix uses k ≤ p unless the candidate
/// orders need more blocks (α q > n_max, β (m+q) > n_max), as with a minimal
/// p on noise-free data.
int markov_count(int p, int m, int q, const EraOptions& era_options) {
  const int w_in = m + q;
  const int n_cap = std::min(era_options.order > 0 ? era_options.order : era_options.max_order, p * q);
  const int blocks_needed = std::max((n_cap + q) / q, (n_cap + w_in) / w_in);
  return std::max({2 * p + 1, 2 * blocks_needed + 1, 2 * era_options.max_order + 4});
}

/// docs/math.md: p must make the Kalman predictor's transient Ā^p negligible. A
/// prediction-error criterion does not see that truncation when the
/// predictor is slow (little process noise, lightly damped or unstable
/// plants), so with an automatic p the predictor A − KC of the model just
/// found sets a floor p ≥ log(1e-2)/log ρ(A − KC) (capped by the data
/// length). Returns that floor when it is above the p used (and appends why
/// to `note`), else 0.
int predictor_order_floor(const StateSpace& model, int p, int p_data, std::string* note) {
  const double rho = (model.A - model.K * model.C).eigenvalues().cwiseAbs().maxCoeff();
  if (!(rho < 1.0) || rho <= 0.0) return 0;
  const int p_needed = std::min(p_data, static_cast<int>(std::ceil(std::log(1e-2) / std::log(rho))));
  if (p_needed <= p) return 0;
  std::ostringstream why;
  why << "; raised from p = " << p << " because the predictor radius rho(A - KC) = " << rho << " needs p >= "
      << p_needed << " for rho^p <= 1e-2";
  if (p_needed == p_data) why << " (capped by the data length)";
  *note += why.str();
  return p_needed;
}

/// ARX (OKID, or OCID with the feedback regression) → operating point →
/// Markov parameters → ERA; with an automatic p run again (at most twice)
/// with p raised to the predictor's floor. Sets `count` to the Markov
/// parameters used.
Status arx_markov_era(const Dataset& id, const IdentifyOptions& options, const CancelToken* cancel,
                      PipelineClock& clock, IdentifyResult* res, int* count) {
  ArxOptions ao = options.arx;
  ao.feedback_regression = res->method == Method::kOcid;
  const int m = id.num_inputs(), q = id.num_outputs();
  std::string p_refinement;
  for (int pass = 0;; ++pass) {
    clock.start("arx");
    res->arx = fit_arx(id, ao, cancel, &res->detrend, options.estimate_feedthrough);
    clock.stop();
    if (res->arx.status != Status::kSuccess) return fail(res, res->arx.status, res->arx.message);
    check_cancel(cancel);
    res->operating_point = affine_operating_point(res->arx, res->detrend);

    clock.start("markov");
    const int p = res->arx.markov_order;
    *count = markov_count(p, m, q, options.era);
    res->markov = recover_markov(res->arx, *count);
    clock.stop();

    clock.start("era");
    if (realize(options, id.dt, *count, res) != Status::kSuccess) return res->status;
    clock.stop();
    check_cancel(cancel);
    if (options.arx.markov_order > 0 || res->arx.rank_limited || pass >= 2) break;
    const int p_data = arx_markov_order_limit(id.samples(), m, q, ao, options.estimate_feedthrough);
    const int p_needed = predictor_order_floor(res->model, p, p_data, &p_refinement);
    if (p_needed == 0) break;
    ao.min_markov_order = p_needed;
    ao.max_markov_order = std::max(ao.max_markov_order, p_needed);
  }
  res->arx.markov_order_rule += p_refinement;
  return Status::kSuccess;
}

// F = −[W_1 … W_L] [B, AB, …, A^{L−1}B]^+ (least squares); returns the relative residual.
double controller_gain_from_markov(const MarkovParameters& mp, const Eigen::MatrixXd& A, const Eigen::MatrixXd& B,
                                   int L, Eigen::MatrixXd* F) {
  const Eigen::Index n = A.rows(), m = B.cols();
  Eigen::MatrixXd ctrb(n, m * L), W(m, m * L);
  Eigen::MatrixXd AkB = B;
  for (int k = 1; k <= L; ++k) {
    ctrb.middleCols((k - 1) * m, m) = AkB;
    W.middleCols((k - 1) * m, m) = mp.controller[k];
    AkB = A * AkB;
  }
  // Solve ctrbᵀ Fᵀ = −Wᵀ.
  Eigen::ColPivHouseholderQR<Eigen::MatrixXd> qr(ctrb.transpose());
  *F = qr.solve(Eigen::MatrixXd(-W.transpose())).transpose();
  const double wn = W.norm();
  return wn > 0 ? (W + (*F) * ctrb).norm() / wn : 0.0;
}

/// OCID: F from the controller Markov parameters over the horizon L
/// (controller_horizon, else min(p, 2n + 10); at least ceil(n/m), at most
/// the `count` estimated), and the ARX feedback regression as a controller.
void controller_stage(const IdentifyOptions& options, int count, IdentifyResult* res) {
  StateSpace& model = res->model;
  const int n = model.order(), m = model.num_inputs(), p = res->arx.markov_order;
  int L = options.controller_horizon > 0 ? options.controller_horizon : std::min(p, 2 * n + 10);
  L = std::max(L, (n + m - 1) / m);
  L = std::min(L, count);
  res->controller_fit_residual = controller_gain_from_markov(res->markov, model.A, model.B, L, &model.F);
  std::ostringstream s;
  s << "least squares F = -[W_1 .. W_" << L << "] [B, AB, .., A^" << L - 1
    << " B]^+ from the controller Markov parameters (relative residual " << res->controller_fit_residual
    << "); the joint realisation of [[Y Z],[W X]] was not used because it holds only when the rig's "
       "estimator is the Kalman filter";
  res->controller_route = s.str();
  res->identified_controller = arx_controller(res->arx.d, res->arx.c);
}

}  // namespace

// ERA on [Y_k Z_k] at the order chosen from the system Markov parameters Y_k
// alone, and the model (A, B, K, C from ERA, D from the ARX).
Status realize(const IdentifyOptions& options, double dt, int count, IdentifyResult* res) {
  const int m = res->arx.num_inputs, q = res->arx.num_outputs;
  std::vector<Eigen::MatrixXd> stacked(count + 1);
  for (int k = 0; k <= count; ++k) {
    stacked[k].resize(q, m + q);
    stacked[k] << res->markov.system[k], res->markov.kalman[k];
  }
  const EraOptions eo = candidate_era_options(options.era, res->arx);
  // Order from the Hankel singular values of the system Markov parameters
  // alone (the deterministic part: the Kalman part's HSV carry the noise
  // model and blur the gap); realisation of that order from [Y Z].
  std::vector<Eigen::MatrixXd> system_blocks(res->markov.system.begin(), res->markov.system.end());
  res->era_system = era(system_blocks, eo);
  if (res->era_system.status != Status::kSuccess) return fail(res, res->era_system.status, res->era_system.message);
  EraOptions es = eo;
  es.order = res->era_system.order;
  res->era = era(stacked, es);
  if (res->era.status != Status::kSuccess) return fail(res, res->era.status, res->era.message);
  res->era.order_rule = options.era.order > 0
                            ? std::string("given")
                            : "Hankel singular values of the system Markov parameters: " + res->era_system.order_rule;
  res->era.candidates = res->era_system.candidates;
  StateSpace& model = res->model;
  model.dt = dt;
  model.A = res->era.A;
  model.B = res->era.Bw.leftCols(m);
  model.K = res->era.Bw.rightCols(q);
  model.C = res->era.C;
  model.D = res->arx.D;
  return Status::kSuccess;
}

IdentifyResult identify(const Dataset& identification, const Dataset* validation, const IdentifyOptions& options,
                        const StateSpace* prior, const Controller* prior_controller, const CancelToken* cancel) {
  IdentifyResult res;
  run_pipeline(&res, options, [&](PipelineClock& clock) {
    if (options.method == Method::kRecursive || options.method == Method::kFrequency)
      return fail(&res, Status::kInvalidInput,
                  std::string("identify() runs the OKID/OCID chain; method ") + to_string(options.method) +
                      " has its own entry point (core/methods/recursive.hpp, core/methods/frequency.hpp)");
    identification.check_consistent();
    if (choose_method(identification, options.method, &res) != Status::kSuccess) return res.status;
    check_prior(prior, identification.num_inputs(), identification.num_outputs(), identification.dt, "the data");

    clock.start("detrend");
    res.detrend = identification_means(identification, options.detrend);
    clock.stop();
    int count = 0;
    if (arx_markov_era(identification, options, cancel, clock, &res, &count) != Status::kSuccess) return res.status;

    refine_in_time_domain(identification, options, res.method == Method::kOkid, cancel, &clock, &res);
    if (res.method == Method::kOcid) controller_stage(options, count, &res);
    res.modes = modes(res.model);
    check_assumptions(&res, identification, cancel);
    validate_identified(&res, validation, options.validation, prior, prior_controller, cancel, &clock);
    estimate_uncertainty(&res, identification, validation, options, prior_controller, count, cancel, &clock);
    return Status::kSuccess;
  }, options.on_stage);
  return res;
}

}  // namespace loopid
