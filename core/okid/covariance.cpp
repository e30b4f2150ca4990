// The covariance of the refined innovations-form parameters and the delta
// method (core/okid/uncertainty.hpp).

#include <algorithm>
#include <cmath>
#include <limits>
#include <sstream>

#include "core/model/checks.hpp"
#include "core/model/simulate.hpp"
#include "core/okid/pem_passes.hpp"
#include "core/okid/uncertainty.hpp"

namespace loopid {

using pem_detail::Layout;

const char* to_string(CovarianceForm form) {
  switch (form) {
    case CovarianceForm::kGaussian: return "gaussian";
    case CovarianceForm::kBootstrap: return "bootstrap";
    case CovarianceForm::kSandwich: break;
  }
  return "sandwich";
}

bool parse_covariance_form(const std::string& name, CovarianceForm* form) {
  for (CovarianceForm f : {CovarianceForm::kSandwich, CovarianceForm::kGaussian})
    if (name == to_string(f)) {
      *form = f;
      return true;
    }
  return false;
}

bool UncertaintyOptions::is_valid(std::string* why) const {
  OptionCheck check;
  check.that(form == CovarianceForm::kSandwich || form == CovarianceForm::kGaussian, "form", static_cast<int>(form),
             "sandwich or gaussian");
  check.at_least("lags", lags, -1);
  check.at_least("frequency_points", frequency_points, 2);
  check.at_least("band_samples", band_samples, Eigen::Index{1});
  check.at_least("order_draws", order_draws, 0);
  check.that(model_draws == 0 || model_draws >= 2, "model_draws", model_draws, "0 or >= 2");
  return check.result(why);
}

StateSpace ParameterCovariance::along(Eigen::Index j, double t) const { return moved(t * factor.col(j)); }

StateSpace ParameterCovariance::moved(const Eigen::VectorXd& dtheta) const {
  const Layout l(model.order(), model.num_inputs(), model.num_outputs(), with_feedthrough);
  StateSpace s = model;
  Eigen::VectorXd x;
  unpack(pack(model, x0, l) + dtheta, l, &s, &x);
  return s;
}

double ParameterCovariance::undetermined_step() const {
  // Of the largest std's size: a step at the smallest (some directions
  // carry next to no variance) would drown the change in rounding.
  const double largest = factor.cols() > 0 ? factor.colwise().norm().maxCoeff() : 0.0;
  return 1e-3 * (largest > 0 ? largest : 1e-3);
}

Eigen::Array<bool, Eigen::Dynamic, 1> ParameterCovariance::undetermined_rows(const Eigen::MatrixXd& D,
                                                                             const Eigen::MatrixXd& U) const {
  Eigen::Array<bool, Eigen::Dynamic, 1> out = Eigen::Array<bool, Eigen::Dynamic, 1>::Constant(D.rows(), false);
  if (U.cols() == 0) return out;
  // Per unit of parameter along each determined direction.
  Eigen::VectorXd norms = factor.colwise().norm().transpose();
  for (Eigen::Index i = 0; i < D.rows(); ++i) {
    double per_unit = 0.0;
    for (Eigen::Index j = 0; j < D.cols(); ++j)
      if (norms(j) > 0) per_unit = std::max(per_unit, std::abs(D(i, j)) / norms(j));
    const double moved_by = U.row(i).cwiseAbs().maxCoeff();
    out(i) = !(moved_by <= 1e-3 * per_unit);  // NaN counts as moved
  }
  return out;
}

namespace {

/// Columns: the similarity tangent directions at (model, x0), one per entry
/// X = e_a e_bᵀ of the generator.
Eigen::MatrixXd similarity_tangent(const StateSpace& s, const Eigen::VectorXd& x0, const Layout& l) {
  const Eigen::Index n = l.n;
  Eigen::MatrixXd T(l.total, n * n);
  StateSpace d = s;
  for (Eigen::Index b = 0; b < n; ++b)
    for (Eigen::Index a = 0; a < n; ++a) {
      Eigen::MatrixXd X = Eigen::MatrixXd::Zero(n, n);
      X(a, b) = 1.0;
      d.A = X * s.A - s.A * X;
      d.B = X * s.B;
      d.C = -s.C * X;
      d.K = X * s.K;
      d.D.setZero();
      T.col(b * n + a) = pack(d, X * x0, l);
    }
  return T;
}

/// M = Σ_{|l|≤L} w_l Σ_k s_k s_{k−l}ᵀ with the Bartlett weights
/// w_l = 1 − |l|/(L+1), for the scores s_k = Σ_i J_{k,i}ᵀ ε_{k,i} (the columns
/// of Jᵀ are sample-major, output-minor: q per sample). The Bartlett kernel is
/// the autocorrelation of a box of L+1 ones over L+1, so M = B Bᵀ/(L+1) with
/// b_t = Σ_{k=t−L}^{t} s_k, t = 0 … N+L−1 (scores outside the record zero):
/// symmetric rank updates, positive semidefinite by construction. B is built
/// and consumed a block of columns at a time, so that nothing of the record's
/// size is allocated (fresh pages cost more than the arithmetic).
Eigen::MatrixXd long_run_covariance(const Eigen::MatrixXd& jt, const Eigen::VectorXd& we, Eigen::Index q, int L) {
  const Eigen::Index P = jt.rows(), N = jt.cols() / q, W = std::max(L, 0);
  constexpr Eigen::Index kBlock = 256;
  Eigen::MatrixXd M = Eigen::MatrixXd::Zero(P, P), B(P, kBlock);
  Eigen::VectorXd run = Eigen::VectorXd::Zero(P);
  auto add_score = [&](Eigen::Index k, double sign) {
    for (Eigen::Index i = 0; i < q; ++i) run += (sign * we(k * q + i)) * jt.col(k * q + i);
  };
  Eigen::Index filled = 0;
  for (Eigen::Index t = 0; t < N + W; ++t) {
    if (t < N) add_score(t, 1.0);
    if (t - W - 1 >= 0 && t - W - 1 < N) add_score(t - W - 1, -1.0);
    B.col(filled++) = run;
    if (filled == kBlock || t + 1 == N + W) {
      M.selfadjointView<Eigen::Lower>().rankUpdate(B.leftCols(filled), 1.0 / static_cast<double>(W + 1));
      filled = 0;
    }
  }
  return M.selfadjointView<Eigen::Lower>();
}

}  // namespace

Eigen::MatrixXd basis_free_directions(const StateSpace& model, const Eigen::VectorXd& x0, bool with_feedthrough) {
  const Layout l(model.order(), model.num_inputs(), model.num_outputs(), with_feedthrough);
  const Eigen::MatrixXd T = similarity_tangent(model, x0, l);
  Eigen::ColPivHouseholderQR<Eigen::MatrixXd> qr(T);
  qr.setThreshold(1e-10);
  const Eigen::MatrixXd Q = qr.householderQ();
  return Q.rightCols(l.total - qr.rank());
}

namespace {

Status fail_cov(ParameterCovariance* c, Status s, const std::string& why) {
  c->status = s;
  c->message = why;
  return s;
}

}  // namespace

bool restricted_factor(const Eigen::MatrixXd& Z, const Eigen::MatrixXd& Hr, const Eigen::MatrixXd& Mr, double scale,
                       ParameterCovariance* out) {
  const Eigen::Index r = Z.cols();
  Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> he(0.5 * (Hr + Hr.transpose()));
  const Eigen::VectorXd hv = he.eigenvalues();  // ascending
  // Directions below 1e-10 of the largest information are not determined by
  // the data: left out of the inverse (a pseudo-inverse) and kept apart.
  Eigen::Index k = 0;
  while (k < hv.size() && !(hv(k) > 1e-10 * hv(hv.size() - 1))) ++k;
  if (hv.size() == 0 || 2 * k > r) {
    std::ostringstream s;
    s << "the information matrix restricted to the " << r << " basis-free directions is singular in " << k
      << " of them: the data do not determine the model";
    fail_cov(out, Status::kRankDeficient, s.str());
    return false;
  }
  const Eigen::MatrixXd Vd = he.eigenvectors().rightCols(r - k);
  const Eigen::MatrixXd Hinv = Vd * hv.tail(r - k).cwiseInverse().asDiagonal() * Vd.transpose();
  out->undetermined = k > 0 ? Eigen::MatrixXd(Z * he.eigenvectors().leftCols(k)) : Eigen::MatrixXd();
  const Eigen::MatrixXd cov_r = scale * Hinv * Mr * Hinv;
  Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> ce(0.5 * (cov_r + cov_r.transpose()));
  const Eigen::VectorXd cv = ce.eigenvalues().cwiseMax(0.0);
  out->factor = Z * ce.eigenvectors() * cv.cwiseSqrt().asDiagonal();
  out->free_parameters = r;
  return true;
}

ParameterCovariance prediction_error_covariance(const Dataset& data, const StateSpace& model, Eigen::Index window,
                                                const UncertaintyOptions& options, bool estimate_feedthrough,
                                                const DetrendInfo* operating_point, const CancelToken* cancel,
                                                const PemLinearisation* linearisation) {
  ParameterCovariance out;
  out.form = options.form;
  out.model = model;
  out.with_feedthrough = estimate_feedthrough;
  model.check_consistent();
  LOOPID_THROW_UNLESS(model.has_kalman_gain(), "the parameter covariance needs the Kalman gain K");
  const Eigen::Index n = model.order(), q = model.num_outputs();
  const Layout l(n, model.num_inputs(), q, estimate_feedthrough);
  out.parameters = l.total;
  const Eigen::Index N = std::min(data.samples(), std::max<Eigen::Index>(window, 1));
  out.window = N;
  out.samples = data.samples();
  if (!(pem_detail::predictor_radius(model) < 1.0)) {
    fail_cov(&out, Status::kUnstable, "the predictor A - K C is not stable");
    return out;
  }
  if (N * q < 2 * l.total) {
    fail_cov(&out, Status::kNotEnoughData, "fewer than two samples per parameter");
    return out;
  }
  const bool reuse = linearisation != nullptr && linearisation->with_feedthrough == estimate_feedthrough &&
                     linearisation->H.rows() == l.total && linearisation->model.order() == n;
  Eigen::MatrixXd own_H, own_jt;
  Eigen::VectorXd own_we;
  const StateSpace& at = reuse ? linearisation->model : model;
  if (reuse) {
    out.x0 = linearisation->x0;
    out.window = linearisation->samples;
  } else {
    const Dataset d = pem_detail::head(data, N, operating_point);
    const Eigen::VectorXd w = pem_detail::output_weights(model, d, N, cancel);
    out.x0 = estimate_initial_state_predictor(model, d.u, d.y, cancel);
    Eigen::VectorXd g;
    const double cost = pem_detail::predictor_pass(model, out.x0, d, w, 0, &l, &own_H, &g, cancel, 1, &own_jt, &own_we);
    if (!std::isfinite(cost) || !own_H.allFinite()) {
      fail_cov(&out, Status::kUnstable, "the one-step prediction errors are not finite");
      return out;
    }
  }
  const Eigen::MatrixXd& H = reuse ? linearisation->H : own_H;
  const Eigen::MatrixXd& jt = reuse ? linearisation->jt : own_jt;
  const Eigen::VectorXd& we = reuse ? linearisation->weighted_errors : own_we;
  const Eigen::Index Nw = out.window;
  check_cancel(cancel, "parameter covariance");
  // The complement of the similarity orbit.
  const Eigen::MatrixXd Z = basis_free_directions(at, out.x0, estimate_feedthrough);
  const Eigen::Index r = Z.cols();
  out.free_parameters = r;
  Eigen::MatrixXd M;
  double corr = 1.0;
  if (options.form == CovarianceForm::kGaussian) {
    // σ² H: the sandwich H⁺ (σ² H) H⁺ is σ² H⁺.
    const double dof = std::max<double>(1.0, static_cast<double>(we.size() - r));
    M = (we.squaredNorm() / dof) * (Z.transpose() * H * Z);
  } else {
    out.lags = options.lags >= 0 ? options.lags
                                 : static_cast<int>(std::floor(4.0 * std::pow(static_cast<double>(Nw) / 100.0, 2.0 / 9.0)));
    // The long-run covariance of the scores in all P coordinates (a rank
    // update over the long dimension runs near the machine's peak), then
    // restricted to the basis-free directions.
    M = Z.transpose() * long_run_covariance(jt, we, q, out.lags) * Z;
    // Small-sample correction N/(N − r) of the scores' covariance.
    corr = static_cast<double>(we.size()) / std::max<double>(1.0, static_cast<double>(we.size() - r));
  }
  if (out.samples > Nw) {
    out.scale = static_cast<double>(Nw) / static_cast<double>(out.samples);
    corr *= out.scale;
  }
  if (!restricted_factor(Z, Z.transpose() * H * Z, M, corr, &out)) return out;
  const Eigen::Index k = out.undetermined.cols();
  std::ostringstream s;
  s << to_string(options.form) << " covariance of " << l.total << " parameters (" << r
    << " free of the state basis) from the one-step prediction errors of " << Nw << " samples";
  if (reuse) s << " (the refinement's last linearisation)";
  if (options.form == CovarianceForm::kSandwich) s << ", Newey-West lags " << out.lags;
  if (out.samples > Nw) s << ", scaled by " << Nw << "/" << out.samples << " for the whole record";
  if (k > 0)
    s << "; " << k << " direction" << (k > 1 ? "s" : "")
      << " not determined by the data (the information is below 1e-10 of its largest there, as at a near pole-zero "
         "cancellation): the quantities that move along them have an infinite std";
  out.message = s.str();
  out.status = Status::kSuccess;
  return out;
}

Eigen::MatrixXd sensitivity(const ParameterCovariance& cov,
                            const std::function<Eigen::VectorXd(const StateSpace&)>& g, Eigen::VectorXd* value) {
  const Eigen::VectorXd g0 = g(cov.model);
  if (value != nullptr) *value = g0;
  Eigen::MatrixXd D(g0.size(), cov.directions());
  constexpr double h = 1e-3;
  for (Eigen::Index j = 0; j < cov.directions(); ++j) {
    const Eigen::VectorXd gp = g(cov.along(j, h));
    D.col(j) = gp.size() == g0.size() ? Eigen::VectorXd((gp - g0) / h)
                                      : Eigen::VectorXd::Constant(g0.size(), std::numeric_limits<double>::infinity());
  }
  if (cov.undetermined.cols() > 0 && D.cols() > 0) {
    const double e = cov.undetermined_step();
    Eigen::MatrixXd U(g0.size(), cov.undetermined.cols());
    for (Eigen::Index k = 0; k < U.cols(); ++k) {
      const Eigen::VectorXd gp = g(cov.moved(e * cov.undetermined.col(k)));
      U.col(k) = gp.size() == g0.size() ? Eigen::VectorXd((gp - g0) / e)
                                        : Eigen::VectorXd::Constant(g0.size(), std::numeric_limits<double>::infinity());
    }
    const auto rows = cov.undetermined_rows(D, U);
    for (Eigen::Index i = 0; i < D.rows(); ++i)
      if (rows(i)) D.row(i).setConstant(std::numeric_limits<double>::infinity());
  }
  return D;
}

Eigen::MatrixXd propagate(const ParameterCovariance& cov, const std::function<Eigen::VectorXd(const StateSpace&)>& g,
                          Eigen::VectorXd* value) {
  const Eigen::MatrixXd D = sensitivity(cov, g, value);
  return D * D.transpose();
}

Interval interval(double value, double variance) {
  Interval i;
  i.value = value;
  i.std = std::isfinite(variance) && variance >= 0 ? std::sqrt(variance) : std::numeric_limits<double>::infinity();
  i.low = value - 1.959963984540054 * i.std;
  i.high = value + 1.959963984540054 * i.std;
  return i;
}

}  // namespace loopid
