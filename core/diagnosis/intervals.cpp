// Intervals of the diagnosis parameters (core/diagnosis/intervals.hpp).

#include "core/diagnosis/intervals.hpp"

#include <algorithm>
#include <cmath>
#include <complex>
#include <unsupported/Eigen/FFT>

#include "core/diagnosis/residuals.hpp"

namespace loopid::diagnosis {

namespace {

// Fourfold changes of a difference step at most, each way (linear_step).
constexpr int kStepRounds = 5;
// The departure from linearity over a step that is accepted (linear_step).
constexpr double kLinearDeparture = 0.2;

// Every value of a report, in key order, flattened.
Eigen::VectorXd flatten(const std::map<std::string, std::vector<double>>& p) {
  std::vector<double> v;
  for (const auto& [key, values] : p) v.insert(v.end(), values.begin(), values.end());
  return Eigen::Map<const Eigen::VectorXd>(v.data(), static_cast<Eigen::Index>(v.size()));
}

}  // namespace

// The Schur complement of the noise model's block (intervals.hpp): with
// w_t = A_0 (r_t − Σ_l Φ_l r_{t−l}), ∂w_t/∂Φ_l spans {A_0 M φ_t}, on the
// rows with innovation every M φ_t, so each whitened channel's row of J is
// residualised on the φ_t by least squares: normal equations accumulated in
// blocks of samples (residuals.hpp lagged_regressors), solved by a complete
// orthogonal decomposition (in closed-loop simulation the command's lags
// are the controller's response to the output's: collinear regressors,
// whose projection is still defined).
void profile_noise_model(const Eigen::MatrixXd& r, Eigen::Index p, bool joint, Eigen::MatrixXd* Jw) {
  const Eigen::Index rows = r.rows(), Nw = r.cols() - p, P = Jw->cols();
  if (p <= 0 || Nw <= (joint ? rows : 1) * p) return;
  const int order = static_cast<int>(p);
  // Row `ch` of column i of Jw, samples t0 … t0 + len − 1.
  const auto segment = [&](Eigen::Index i, Eigen::Index ch, Eigen::Index t0, Eigen::Index len) {
    return Eigen::Map<Eigen::RowVectorXd, 0, Eigen::InnerStride<>>(Jw->col(i).data() + ch + rows * t0, len,
                                                                   Eigen::InnerStride<>(rows));
  };
  // Channels [first, first + count) against the lags of `x` (a filter per
  // channel: one channel against its own past).
  const auto residualise = [&](const Eigen::MatrixXd& x, Eigen::Index first, Eigen::Index count) {
    const Eigen::Index k = x.rows() * p, K = count * P;
    Eigen::MatrixXd G = Eigen::MatrixXd::Zero(k, k), rhs = Eigen::MatrixXd::Zero(k, K);
    for (Eigen::Index t0 = 0; t0 < Nw; t0 += kRegressorBlock) {
      const Eigen::Index len = std::min(kRegressorBlock, Nw - t0);
      const Eigen::MatrixXd Z = lagged_regressors(x, order, t0, len);
      G.noalias() += Z * Z.transpose();
      for (Eigen::Index c = 0; c < count; ++c)
        for (Eigen::Index i = 0; i < P; ++i) rhs.col(c * P + i).noalias() += Z * segment(i, first + c, t0, len).transpose();
    }
    const Eigen::MatrixXd coef = G.completeOrthogonalDecomposition().solve(rhs);
    for (Eigen::Index t0 = 0; t0 < Nw; t0 += kRegressorBlock) {
      const Eigen::Index len = std::min(kRegressorBlock, Nw - t0);
      const Eigen::MatrixXd fitted = coef.transpose() * lagged_regressors(x, order, t0, len);
      for (Eigen::Index c = 0; c < count; ++c)
        for (Eigen::Index i = 0; i < P; ++i) segment(i, first + c, t0, len) -= fitted.row(c * P + i);
    }
  };
  if (joint) {
    residualise(r, 0, rows);
  } else {
    for (Eigen::Index ch = 0; ch < rows; ++ch) residualise(r.row(ch), ch, 1);
  }
}

// Xᵀ Σ X for Σ = cov r under a filter's colouring model (r_t = Σ_l Φ_l
// r_{t−l} + C ε_t, ε white in time with cov(ε_a, ε_b) = R_ab at lag 0), X
// with sample t's d rows at d·t: from the model's spectrum S(ω) = Y R Yᴴ,
// Y = Φ(ω)⁻¹ C, Φ(ω) = I − Σ_l Φ_l e^{−iωl}, by Parseval,
// Xᵀ Σ X = (1/L) Σ_k X̂(ω_k)ᴴ S(ω_k) X̂(ω_k), X̂ the DFT of X's channels
// zero-padded to L ≥ 2N (the stationary covariance at lags below L − N).
// Not by the colouring operator's adjoint run backwards in time: in
// closed-loop simulation the command's residual is the controller's
// response to the output's, the joint AR fit's regressors are collinear and
// its companion matrix has roots far outside the unit circle along
// directions C never excites (spectral radius up to 19 on 2×2 records); the
// recursion then overflows where the spectrum, the same for every such fit,
// is well defined. Non-finite when Φ(ω) is singular at a frequency.
Eigen::MatrixXd coloured_meat(const Whitening& wf, const Eigen::MatrixXd& X, Eigen::Index d, const Eigen::MatrixXd& R) {
  const Eigen::Index N = X.rows() / d, P = X.cols(), p = static_cast<Eigen::Index>(wf.Phi.size());
  const Eigen::Index L = fast_fft_size(2 * N), half = L / 2;
  // X̂ per frequency bin k ≤ L/2: column k holds its d × P block, channel a
  // of column j at a + d·j (real data: bin L − k is the conjugate of bin k).
  Eigen::MatrixXcd Xh(d * P, half + 1);
  Eigen::FFT<double> fft;
  std::vector<double> buf(static_cast<size_t>(L));
  std::vector<std::complex<double>> spec;
  for (Eigen::Index j = 0; j < P; ++j)
    for (Eigen::Index a = 0; a < d; ++a) {
      std::fill(buf.begin(), buf.end(), 0.0);
      for (Eigen::Index t = 0; t < N; ++t) buf[static_cast<size_t>(t)] = X(d * t + a, j);
      fft.fwd(spec, buf);
      for (Eigen::Index k = 0; k <= half; ++k) Xh(a + d * j, k) = spec[static_cast<size_t>(k)];
    }
  const Eigen::MatrixXcd C = wf.colouring.cast<std::complex<double>>();
  const Eigen::MatrixXcd Rc = R.cast<std::complex<double>>();
  Eigen::MatrixXd meat = Eigen::MatrixXd::Zero(P, P);
  for (Eigen::Index k = 0; k <= half; ++k) {
    const std::complex<double> z = std::polar(1.0, -2.0 * M_PI * static_cast<double>(k) / static_cast<double>(L));
    Eigen::MatrixXcd Phi = Eigen::MatrixXcd::Identity(d, d);
    std::complex<double> zl = 1.0;
    for (Eigen::Index l = 1; l <= p; ++l) {
      zl *= z;
      Phi -= zl * wf.Phi[static_cast<size_t>(l - 1)].cast<std::complex<double>>();
    }
    const Eigen::MatrixXcd T = Phi.partialPivLu().solve(C).adjoint() * Xh.col(k).reshaped(d, P);  // Yᴴ X̂
    const double weight = (k == 0 || 2 * k == L) ? 1.0 : 2.0;
    meat.noalias() += weight * (T.adjoint() * Rc * T).real();
  }
  return meat / static_cast<double>(L);
}

// The step (intervals.hpp). Two ways a forward difference fails, with
// ρ(h) = ‖d(2h) − 2 d(h)‖ / ‖2 d(h)‖ the departure from linearity:
//  - a reshuffle (a sign or a switch in a simulated loop: friction against
//    the simulated motion, a limit the closed loop hits): the residual
//    changes by about as much at any small step (friction in closed loop on
//    a stable 2×2 plant: about as much at 1e-4 of the level as at 1e-2), so
//    a fixed small step's quotient, and the information, grew as the step
//    shrank (a half-width of 1.2e-5 of a level of 0.42). The trend shows
//    over a longer step;
//  - curvature (a disturbance's frequency over a long record: the phase
//    drifts by N h): the step must shrink. Growing it there widened a
//    frequency's interval 125-fold.
// Far outside the linear range both look alike (the change about the same
// at any step), and a reshuffle can look linear again at a step so small
// that no sample flips, where the quotient ignores the jumps; so a longer
// step is tried first, and only where none is linear up to the cap, a
// shorter one. Neither: h0.
bool linear_step(const std::function<bool(double, Eigen::VectorXd*)>& change, double h0, double cap, double* h,
                 Eigen::VectorXd* dr) {
  *h = h0;
  if (!change(h0, dr)) return false;
  // Unchanged: the parameter does not act here (a limit no sample reaches);
  // another step must not make it act.
  if (dr->squaredNorm() == 0) return true;
  // ρ at step s with d(s) = ds; +inf where d(2s) cannot be evaluated.
  const auto departure = [&](double s, const Eigen::VectorXd& ds) {
    Eigen::VectorXd d2;
    if (!change(2 * s, &d2) || !(ds.squaredNorm() > 0)) return HUGE_VAL;
    return (d2 - 2 * ds).norm() / (2 * ds).norm();
  };
  if (departure(h0, *dr) <= kLinearDeparture) return true;
  for (double factor : {4.0, 0.25}) {
    double s = h0;
    for (int round = 0; round < kStepRounds; ++round) {
      s *= factor;
      Eigen::VectorXd ds;
      if (s > cap || !change(s, &ds)) break;
      if (departure(s, ds) <= kLinearDeparture) {
        *h = s;
        *dr = std::move(ds);
        return true;
      }
    }
  }
  return true;
}

std::map<std::string, ParameterInterval> fisher_intervals(const DiagnosisContext& c,
                                                          const std::function<ExtendedModel(const Eigen::VectorXd&)>& make,
                                                          const Eigen::VectorXd& theta, const Eigen::VectorXd& typical,
                                                          const ReportFn& report, bool whitened_estimate) {
  std::map<std::string, ParameterInterval> out;
  const Eigen::Index P = theta.size();
  const Eigen::Index rows = c.q + (c.closed ? c.m : 0);
  const Evaluation at = evaluate(make(theta), c.ident, c.controller, 0, false, &c.base_basis, c.cancel);
  const std::map<std::string, std::vector<double>> p0 = report(theta);
  const Eigen::VectorXd g0 = flatten(p0);
  Eigen::MatrixXd covp = Eigen::MatrixXd::Constant(g0.size(), g0.size(), HUGE_VAL);
  if (P > 0 && std::isfinite(at.fit.cost)) {
    // The fit minimises ‖r(θ)‖² (r unwhitened), so cov θ̂ = H⁻¹ (Jᵀ Σ J) H⁻¹
    // with H = JᵀJ, J = ∂r/∂θ and Σ = cov r from the channels' joint AR
    // model (per channel when the joint fit fails), r = M ε with ε of unit
    // variance, the channels' ε correlated at lag 0 (below).
    // (The whitened information alone is the covariance of the estimate that
    // minimises the whitened cost, smaller than this one's when r is coloured.)
    const Eigen::MatrixXd r0 = at.residual.reshaped(rows, c.N);
    const Whitening wf = joint_whitening(r0, kWhiteningOrder);
    const Eigen::MatrixXd w0 = wf.apply(r0);
    const double n_eff = static_cast<double>(w0.size());
    const double s2 = n_eff > 0 ? w0.squaredNorm() / n_eff : 0.0;  // about 1: the filters carry 1/σ
    const double tau = correlation_time(w0, c.cancel);
    // J and G by forward differences, each step where the response is
    // linear over it (linear_step).
    Eigen::MatrixXd J(at.residual.size(), P), G(g0.size(), P);
    bool ok = s2 > 0;
    for (Eigen::Index i = 0; i < P && ok; ++i) {
      const auto change = [&](double h, Eigen::VectorXd* dr) {
        c.check();
        Eigen::VectorXd th = theta;
        th(i) += h;
        const Evaluation e = evaluate(make(th), c.ident, c.controller, 0, false, &c.base_basis, c.cancel);
        if (!std::isfinite(e.fit.cost) || e.residual.size() != at.residual.size()) return false;
        *dr = e.residual - at.residual;
        return true;
      };
      const double scale = std::max(std::abs(theta(i)), typical(i) > 0 ? typical(i) : 1.0);
      double h = 0;
      Eigen::VectorXd dr;
      ok = linear_step(change, 1e-4 * scale, 0.1 * scale, &h, &dr);
      if (!ok) break;
      J.col(i) = dr / h;
      Eigen::VectorXd th = theta;
      th(i) += h;
      const Eigen::VectorXd gi = flatten(report(th));
      G.col(i) = gi.size() == g0.size() ? Eigen::VectorXd((gi - g0) / h) : Eigen::VectorXd::Zero(g0.size());
    }
    // The channels' whitened residuals are white in time but correlated
    // with each other at the same sample (in closed loop u and y carry the
    // same noise; outputs share process noise): R, their covariance at lag
    // 0, weighs the channel pairs of the meat below. (Per channel alone,
    // as before, the closed-loop intervals came out too narrow.)
    const Eigen::MatrixXd R = w0.cols() > 0 ? Eigen::MatrixXd(w0 * w0.transpose() / static_cast<double>(w0.cols()))
                                            : Eigen::MatrixXd::Zero(rows, rows);
    using Strided = Eigen::Map<const Eigen::MatrixXd, 0, Eigen::Stride<Eigen::Dynamic, Eigen::Dynamic>>;
    // Σ_ch,ch' R(ch, ch') X_chᵀ X_ch', X_ch the P columns of channel ch.
    const auto paired = [&](const std::vector<Eigen::MatrixXd>& X) {
      Eigen::MatrixXd m = Eigen::MatrixXd::Zero(P, P);
      for (Eigen::Index a = 0; a < rows; ++a)
        for (Eigen::Index b = 0; b < rows; ++b)
          if (X[static_cast<size_t>(a)].size() && X[static_cast<size_t>(b)].size() && R(a, b) != 0)
            m += R(a, b) * X[static_cast<size_t>(a)].transpose() * X[static_cast<size_t>(b)];
      return m;
    };
    // H⁺ on the directions the data determine (singular values above 1e-12
    // of the largest); `null`: the others (a limit no sample reaches, an
    // input offset a rank-1 B cannot separate from the other's). A reported
    // parameter that moves along them gets an infinite variance below, the
    // rest keep theirs.
    const auto pinv = [](const Eigen::MatrixXd& H, Eigen::MatrixXd* out, Eigen::MatrixXd* null) {
      Eigen::JacobiSVD<Eigen::MatrixXd> svd(H, Eigen::ComputeFullU | Eigen::ComputeFullV);
      const Eigen::VectorXd sv = svd.singularValues();
      if (!(sv.size() && sv(0) > 0 && std::isfinite(sv(0)))) return false;
      Eigen::Index r = 0;
      while (r < sv.size() && sv(r) > 1e-12 * sv(0)) ++r;
      *out = svd.matrixV().leftCols(r) * sv.head(r).cwiseInverse().asDiagonal() * svd.matrixU().leftCols(r).transpose();
      *null = svd.matrixV().rightCols(sv.size() - r);
      return true;
    };
    Eigen::MatrixXd H, Hinv, meat, null;
    // The directions the data leave undetermined before the noise model is
    // profiled out stay so (the Schur complement only loses information),
    // judged on the unprofiled information: profiling can remove most of a
    // derivative built from the measured outputs, and the rounding left of
    // two collinear columns (a rank-1 B's two friction levels) would then
    // pass the relative threshold as information.
    Eigen::MatrixXd keep;
    if (ok && whitened_estimate) {
      // θ̂ minimises ‖W r‖²: cov θ̂ = τ H⁻¹ (Σ R_ab J_w,aᵀ J_w,b) H⁻¹, J_w = W J,
      // H = J_wᵀ J_w (τ H⁻¹ s² when the channels are independent).
      Eigen::MatrixXd Jw(w0.size(), P);
      for (Eigen::Index i = 0; i < P; ++i) Jw.col(i) = wf.apply(J.col(i).reshaped(rows, c.N)).reshaped();
      const Eigen::Index Nw = w0.cols();
      Eigen::MatrixXd unused, null0;
      if (pinv(Jw.transpose() * Jw, &unused, &null0) && null0.cols() > 0)
        keep = Eigen::MatrixXd::Identity(P, P) - null0 * null0.transpose();
      if (Nw > 0) profile_noise_model(r0, c.N - Nw, !wf.A.empty(), &Jw);
      std::vector<Eigen::MatrixXd> X(static_cast<size_t>(rows));
      for (Eigen::Index ch = 0; ch < rows; ++ch)
        X[static_cast<size_t>(ch)] =
            Strided(Jw.data() + ch, Nw, P, Eigen::Stride<Eigen::Dynamic, Eigen::Dynamic>(Jw.rows(), rows));
      H = Jw.transpose() * Jw;
      if (keep.size() > 0) H = keep * H * keep;
      meat = paired(X);
    } else if (ok) {
      // θ̂ minimises ‖r‖²: cov θ̂ = τ H⁻¹ (Jᵀ Σ J) H⁻¹, H = JᵀJ, Σ = cov r from
      // the filter's colouring model (coloured_meat; a channel without
      // residual has C's row zero and adds nothing).
      H = J.transpose() * J;
      meat = coloured_meat(wf, J, rows, R);
    }
    if (ok && s2 > 0 && meat.allFinite() && pinv(H, &Hinv, &null)) {
      covp = G * (tau * Hinv * meat * Hinv) * G.transpose();
      for (Eigen::Index k = 0; k < G.rows(); ++k)
        if (null.cols() > 0 && (G.row(k) * null).norm() > 1e-6 * G.row(k).norm()) covp(k, k) = HUGE_VAL;
    }
  }
  Eigen::Index k = 0;
  for (const auto& [key, values] : p0) {
    ParameterInterval& pi = out[key];
    pi.method = whitened_estimate ? "information of the whitened simulation error (the fit's criterion)"
                                  : "sandwich covariance of the simulation-error fit, the residual's colour from its AR model";
    for (double v : values) {
      const double var = covp(k, k);
      const double half = std::isfinite(var) && var >= 0 ? 1.959963984540054 * std::sqrt(var) : HUGE_VAL;
      pi.low.push_back(v - half);
      pi.high.push_back(v + half);
      ++k;
    }
  }
  return out;
}

CostExcess::CostExcess(const Evaluation& best, Eigen::Index rows, Eigen::Index N)
    : rows_(rows), N_(N), finite_(std::isfinite(best.fit.cost)) {
  if (!finite_) return;
  const Eigen::MatrixXd rb = best.residual.reshaped(rows, N);
  filter_ = joint_whitening(rb, kWhiteningOrder);
  const Eigen::MatrixXd wb = filter_.apply(rb);
  // The channels with innovation (the joint filter gives the others 0).
  Eigen::Index live = 0;
  for (Eigen::Index i = 0; i < wb.rows(); ++i) live += wb.row(i).squaredNorm() > 0 ? 1 : 0;
  const double n_eff = static_cast<double>(live * wb.cols());
  best_cost_ = wb.squaredNorm();
  const double sigma2 = n_eff > 0 ? best_cost_ / n_eff : 0.0;
  scale_ = sigma2 * correlation_time(wb);
}

double CostExcess::operator()(const Evaluation& alternative) const {
  if (!std::isfinite(alternative.fit.cost)) return HUGE_VAL;
  if (!finite_) return 0.0;
  if (!(scale_ > 0)) return HUGE_VAL;
  return (filter_.apply(alternative.residual.reshaped(rows_, N_)).squaredNorm() - best_cost_) / scale_;
}

}  // namespace loopid::diagnosis
