// Residual analysis of the diagnosis (core/diagnosis/residuals.hpp).

#include "core/diagnosis/residuals.hpp"

#include <algorithm>
#include <cmath>
#include <sstream>

#include <complex>
#include <unsupported/Eigen/FFT>

#include "core/diagnosis/format.hpp"

namespace loopid::diagnosis {

Eigen::Index fast_fft_size(Eigen::Index n) {
  for (Eigen::Index m = std::max<Eigen::Index>(n, 1);; ++m) {
    Eigen::Index r = m;
    for (Eigen::Index p : {2, 3, 5})
      while (r % p == 0) r /= p;
    if (r == 1) return m;
  }
}

Spectrum largest_line(const Eigen::MatrixXd& e, const CancelToken* cancel) {
  const Eigen::Index N = e.cols();
  Spectrum s;
  if (N < 16) return s;
  CancelPoller poller(cancel, "residual periodogram");
  // Zero-padded to at least 4N: bins a quarter of the DFT resolution 2π/N
  // apart, so a line between two DFT bins loses at most 3 % of its height.
  const Eigen::Index M = fast_fft_size(4 * N);
  const Eigen::Index half = M / 2;
  std::vector<double> power(static_cast<size_t>(half), 0.0);
  Eigen::FFT<double> fft;
  std::vector<double> buf(static_cast<size_t>(M), 0.0);
  std::vector<std::complex<double>> spec;
  for (Eigen::Index i = 0; i < e.rows(); ++i) {
    const Eigen::RowVectorXd row = e.row(i).array() - e.row(i).mean();
    const double var = row.squaredNorm();
    if (!(var > 0)) continue;
    poller.work(5.0 * static_cast<double>(M) * std::log2(static_cast<double>(M)));
    std::fill(buf.begin(), buf.end(), 0.0);
    for (Eigen::Index k = 0; k < N; ++k) buf[static_cast<size_t>(k)] = row(k);
    fft.fwd(spec, buf);
    for (Eigen::Index b = 0; b < half; ++b) power[static_cast<size_t>(b)] += std::norm(spec[static_cast<size_t>(b)]) / var;
  }
  // Search from one DFT bin up (below, a residual mean or drift leaks).
  const Eigen::Index first = std::max<Eigen::Index>(1, (M + N - 1) / N);
  if (first >= half - 1) return s;
  std::vector<double> sorted(power.begin() + first, power.end());
  std::nth_element(sorted.begin(), sorted.begin() + static_cast<std::ptrdiff_t>(sorted.size() / 2), sorted.end());
  const double floor = std::max(sorted[sorted.size() / 2], 1e-300);
  const auto it = std::max_element(power.begin() + first, power.end());
  const Eigen::Index b = it - power.begin();
  s.omega = 2 * M_PI * static_cast<double>(b) / static_cast<double>(M);
  s.over_floor_db = 10 * std::log10(*it / floor);
  // The contiguous run of bins above half the peak around it.
  Eigen::Index lo = b, hi = b;
  while (lo > first && power[static_cast<size_t>(lo - 1)] > 0.5 * *it) --lo;
  while (hi + 1 < half && power[static_cast<size_t>(hi + 1)] > 0.5 * *it) ++hi;
  const Eigen::Index width = hi - lo + 1;
  // Width in DFT bins of the unpadded record (a pure line: about 0.9).
  s.peak_width = std::max(1.0, width * static_cast<double>(N) / static_cast<double>(M));
  return s;
}

double line_screen_p_value(const Eigen::MatrixXd& e, double omega) {
  const Eigen::Index N = e.cols();
  if (N < 64 || !(omega > 0)) return 1.0;
  const Eigen::Index M = fast_fft_size(N);
  Eigen::FFT<double> fft;
  std::vector<double> buf(static_cast<size_t>(M), 0.0);
  std::vector<std::complex<double>> spec;
  const double bin = 2 * M_PI / static_cast<double>(M);
  const Eigen::Index at = static_cast<Eigen::Index>(std::lround(omega / bin));
  double best = 1.0;
  for (Eigen::Index i = 0; i < e.rows(); ++i) {
    const double mu = e.row(i).mean();
    std::fill(buf.begin(), buf.end(), 0.0);
    for (Eigen::Index k = 0; k < N; ++k) buf[static_cast<size_t>(k)] = e(i, k) - mu;
    fft.fwd(spec, buf);
    auto power = [&](Eigen::Index b) { return std::norm(spec[static_cast<size_t>(((b % M) + M) % M)]); };
    const double peak = std::max({power(at - 1), power(at), power(at + 1)});
    std::vector<double> local;
    for (Eigen::Index d = 3; d <= 24; ++d) {
      local.push_back(power(at - d));
      local.push_back(power(at + d));
    }
    std::nth_element(local.begin(), local.begin() + static_cast<std::ptrdiff_t>(local.size() / 2), local.end());
    const double median = local[local.size() / 2];
    if (!(median > 0)) continue;
    // peak/median = E/ln 2 for E ~ Exp(1): P(> t) = 2^−t (three bins looked at).
    best = std::min(best, std::exp2(-peak / median) * 3.0);
  }
  return std::min(1.0, best * static_cast<double>(e.rows()) * 0.5 * static_cast<double>(N));
}

double line_coherence(const Eigen::MatrixXd& e, double omega, int segments) {
  const Eigen::Index N = e.cols();
  if (segments < 2 || N < 2 * segments) return 0.0;
  const Eigen::Index L = N / segments;
  double num = 0, den = 0;
  for (Eigen::Index i = 0; i < e.rows(); ++i) {
    const double mu = e.row(i).mean();
    std::complex<double> total = 0;
    for (int s = 0; s < segments; ++s) {
      std::complex<double> z = 0;
      for (Eigen::Index k = s * L; k < (s + 1) * L; ++k)
        z += (e(i, k) - mu) * std::polar(1.0, -omega * static_cast<double>(k));
      total += z;
      den += std::norm(z);
    }
    num += std::norm(total);
  }
  return den > 0 ? num / (segments * den) : 0.0;
}

double correlation_time(const Eigen::MatrixXd& e, const CancelToken* cancel) {
  const Eigen::Index N = e.cols();
  if (N < 8) return 1.0;
  CancelPoller poller(cancel, "correlation time");
  const Eigen::Index L = std::max<Eigen::Index>(1, N / 10);
  double weighted = 0, weight = 0;
  for (Eigen::Index i = 0; i < e.rows(); ++i) {
    const Eigen::RowVectorXd r = e.row(i).array() - e.row(i).mean();
    const double c0 = r.squaredNorm();
    if (!(c0 > 0) || !std::isfinite(c0)) continue;
    double tau = 1.0;
    for (Eigen::Index l = 1; l < L; ++l) {
      poller.work(static_cast<double>(N - l));
      const double rho = r.head(N - l).dot(r.tail(N - l)) / c0;
      if (!(rho > 0)) break;
      tau += 2 * rho;
    }
    weighted += tau * c0;
    weight += c0;
  }
  return weight > 0 ? weighted / weight : 1.0;
}

Eigen::MatrixXd Whitening::apply(const Eigen::MatrixXd& e) const {
  const Eigen::Index N = e.cols();
  Eigen::MatrixXd w = Eigen::MatrixXd::Zero(e.rows(), std::max<Eigen::Index>(0, N - order));
  if (!A.empty()) {
    for (int l = 0; l <= order; ++l) w.noalias() += A[static_cast<size_t>(l)] * e.middleCols(order - l, N - order);
    return w;
  }
  for (Eigen::Index i = 0; i < e.rows(); ++i)
    for (int l = 0; l <= order; ++l)
      w.row(i) += a[static_cast<size_t>(i)](l) * e.row(i).segment(order - l, N - order);
  return w;
}

Whitening whitening(const Eigen::MatrixXd& e, int order) {
  // Burg's method per row: the reflection coefficients minimise the sum of
  // the forward and backward prediction errors at each stage, so the filter
  // is minimum phase and, unlike Yule–Walker on the biased autocorrelation
  // (which smooths the spectrum), resolves a lightly damped resonance of the
  // noise: a residual peak it cannot whiten would make a sinusoid fitted
  // inside it look significant.
  Whitening wf;
  const Eigen::Index N = e.cols();
  wf.order = static_cast<int>(std::clamp<Eigen::Index>(order, 0, N / 4));
  const int p = wf.order;
  std::vector<double> f(static_cast<size_t>(N)), b(static_cast<size_t>(N));
  for (Eigen::Index i = 0; i < e.rows(); ++i) {
    const double mu = e.row(i).mean();
    for (Eigen::Index n = 0; n < N; ++n) f[static_cast<size_t>(n)] = b[static_cast<size_t>(n)] = e(i, n) - mu;
    double err = 0;
    for (double v : f) err += v * v;
    err /= std::max<double>(1.0, static_cast<double>(N));
    const double err0 = err;
    Eigen::VectorXd a = Eigen::VectorXd::Zero(p + 1);
    a(0) = 1.0;
    for (int k = 1; k <= p && err > 1e-14 * err0; ++k) {
      double num = 0, den = 0;
      for (Eigen::Index n = k; n < N; ++n) {
        const double fn = f[static_cast<size_t>(n)], bn = b[static_cast<size_t>(n - 1)];
        num += fn * bn;
        den += fn * fn + bn * bn;
      }
      if (!(den > 0)) break;
      const double kappa = -2.0 * num / den;
      const Eigen::VectorXd prev = a;
      for (int l = 1; l <= k; ++l) a(l) = prev(l) + kappa * prev(k - l);
      for (Eigen::Index n = N - 1; n >= k; --n) {
        const double fn = f[static_cast<size_t>(n)];
        f[static_cast<size_t>(n)] = fn + kappa * b[static_cast<size_t>(n - 1)];
        b[static_cast<size_t>(n)] = b[static_cast<size_t>(n - 1)] + kappa * fn;
      }
      err *= (1 - kappa * kappa);
    }
    const double sigma = std::sqrt(std::max(err, 0.0));
    wf.a.push_back(sigma > 0 && std::isfinite(sigma) ? Eigen::VectorXd(a / sigma) : Eigen::VectorXd::Zero(p + 1));
  }
  // The same filters as a colouring model: row i's e_i,t = −Σ_l (a_l/a_0)
  // e_i,t−l + ε_i,t / a_0 (a row without residual: zero).
  const Eigen::Index d = e.rows();
  wf.Phi.assign(static_cast<size_t>(p), Eigen::MatrixXd::Zero(d, d));
  wf.colouring = Eigen::MatrixXd::Zero(d, d);
  for (Eigen::Index i = 0; i < d; ++i) {
    const Eigen::VectorXd& ai = wf.a[static_cast<size_t>(i)];
    if (!(ai(0) > 0)) continue;
    wf.colouring(i, i) = 1.0 / ai(0);
    for (int l = 1; l <= p; ++l) wf.Phi[static_cast<size_t>(l - 1)](i, i) = -ai(l) / ai(0);
  }
  return wf;
}

Eigen::MatrixXd lagged_regressors(const Eigen::MatrixXd& x, int p, Eigen::Index t0, Eigen::Index len) {
  const Eigen::Index d = x.rows();
  Eigen::MatrixXd Z(d * p, len);
  for (int l = 1; l <= p; ++l) Z.middleRows((l - 1) * d, d) = x.middleCols(p + t0 - l, len);
  return Z;
}

Whitening joint_whitening(const Eigen::MatrixXd& e, int order) {
  const Eigen::Index d = e.rows(), N = e.cols();
  if (d <= 1) return whitening(e, order);
  Whitening wf;
  wf.order = static_cast<int>(std::clamp<Eigen::Index>(order, 0, N / 4));
  const int p = wf.order;
  const Eigen::MatrixXd x = e.colwise() - e.rowwise().mean();
  const Eigen::Index T = N - p;
  // r_t = Σ_l Φ_l r_{t−l} + η_t over t = p … N−1, by least squares on the
  // lagged regressors, in blocks of samples.
  Eigen::MatrixXd Phi = Eigen::MatrixXd::Zero(d, d * p);
  Eigen::MatrixXd eta = x.middleCols(p, T);
  if (p > 0 && T > d * p) {
    constexpr Eigen::Index kBlock = kRegressorBlock;
    const auto regressors = [&](Eigen::Index t0, Eigen::Index len) { return lagged_regressors(x, p, t0, len); };
    Eigen::MatrixXd G = Eigen::MatrixXd::Zero(d * p, d * p), rhs = Eigen::MatrixXd::Zero(d * p, d);
    for (Eigen::Index t0 = 0; t0 < T; t0 += kBlock) {
      const Eigen::Index len = std::min(kBlock, T - t0);
      const Eigen::MatrixXd Z = regressors(t0, len);
      G.noalias() += Z * Z.transpose();
      rhs.noalias() += Z * eta.middleCols(t0, len).transpose();
    }
    Phi = G.ldlt().solve(rhs).transpose();
    if (!Phi.allFinite()) Phi.setZero();
    for (Eigen::Index t0 = 0; t0 < T; t0 += kBlock) {
      const Eigen::Index len = std::min(kBlock, T - t0);
      eta.middleCols(t0, len).noalias() -= Phi * regressors(t0, len);
    }
  }
  const Eigen::MatrixXd S = eta * eta.transpose() / static_cast<double>(std::max<Eigen::Index>(1, T));
  if (!S.allFinite()) return whitening(e, order);
  // S = U Λ Uᵀ; the directions of Λ below kJointRankTolerance · max carry no
  // innovation (a channel the others determine: in closed-loop simulation
  // the command's residual is the controller's response to the output's)
  // and get weight 0 instead of an amplified rounding error.
  const Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> es(S);
  const Eigen::VectorXd lambda = es.eigenvalues();
  const double top = lambda.maxCoeff();
  if (!(top > 0)) return whitening(e, order);
  Eigen::MatrixXd W0 = Eigen::MatrixXd::Zero(d, d);
  wf.colouring = Eigen::MatrixXd::Zero(d, d);
  for (Eigen::Index k = 0; k < d; ++k)
    if (lambda(k) > kJointRankTolerance * top) {
      W0.row(k) = es.eigenvectors().col(k).transpose() / std::sqrt(lambda(k));
      wf.colouring.col(k) = es.eigenvectors().col(k) * std::sqrt(lambda(k));
    }
  wf.A.push_back(W0);
  for (int l = 1; l <= p; ++l) {
    wf.Phi.push_back(Phi.middleCols((l - 1) * d, d));
    wf.A.push_back(-W0 * wf.Phi.back());
  }
  return wf;
}

namespace {

// Σ_{f < x} P[f mod M] for any x, from the running sums `cum` of P over one
// period (whole periods plus a prefix).
double circular_prefix(const std::vector<double>& cum, Eigen::Index M, Eigen::Index x) {
  const double total = cum[static_cast<size_t>(M)];
  const Eigen::Index q = x >= 0 ? x / M : -((-x + M - 1) / M);
  return static_cast<double>(q) * total + cum[static_cast<size_t>(x - q * M)];
}

}  // namespace

NoiseDensity noise_density(const Eigen::MatrixXd& w, const CancelToken* cancel) {
  // The periodogram |W|²/L of each row zero-padded to M >= 2L (so that a
  // sum against it is the linear, not circular, correlation), then two
  // estimates per frequency, the larger kept: the mean over ±8 DFT bins of
  // the record, and the mean without the bins within ±2 of f. An extension
  // removes power near its own frequencies (a fitted line leaves a hole in
  // the residual's spectrum), which would make the noise look smaller
  // exactly where its change is; and a peak the whitening left (a slow
  // drift at DC) must count.
  NoiseDensity d;
  d.L = w.cols();
  d.M = fast_fft_size(2 * d.L);
  d.sigma2 = w.size() > 0 ? w.squaredNorm() / static_cast<double>(w.size()) : 0.0;
  const Eigen::Index M = d.M, L = d.L;
  const Eigen::Index half_width = std::max<Eigen::Index>(1, 8 * M / L);
  const Eigen::Index gap = 2 * M / L;
  const double count_all = static_cast<double>(2 * half_width + 1),
               count_out = static_cast<double>(2 * (half_width - gap));
  CancelPoller poller(cancel, "noise density");
  Eigen::FFT<double> fft;
  std::vector<double> buf(static_cast<size_t>(M));
  std::vector<std::complex<double>> W;
  for (Eigen::Index i = 0; i < w.rows(); ++i) {
    poller.work(5.0 * static_cast<double>(M) * std::log2(static_cast<double>(M)));
    std::fill(buf.begin(), buf.end(), 0.0);
    for (Eigen::Index k = 0; k < L; ++k) buf[static_cast<size_t>(k)] = w(i, k);
    fft.fwd(W, buf);
    std::vector<double> cum(static_cast<size_t>(M) + 1, 0.0);
    for (Eigen::Index f = 0; f < M; ++f)
      cum[static_cast<size_t>(f) + 1] =
          cum[static_cast<size_t>(f)] + std::norm(W[static_cast<size_t>(f)]) / static_cast<double>(L);
    auto window_sum = [&](Eigen::Index lo, Eigen::Index hi) {
      return circular_prefix(cum, M, hi + 1) - circular_prefix(cum, M, lo);
    };
    std::vector<double> sf(static_cast<size_t>(M));
    for (Eigen::Index f = 0; f < M; ++f) {
      const double all = window_sum(f - half_width, f + half_width) / count_all;
      const double out = (window_sum(f - half_width, f - gap - 1) + window_sum(f + gap + 1, f + half_width)) / count_out;
      sf[static_cast<size_t>(f)] = std::max(all, out);
    }
    d.density.push_back(std::move(sf));
  }
  return d;
}

SharedWhitening shared_whitening(const Evaluation& before, Eigen::Index rows, Eigen::Index N,
                                 const CancelToken* cancel) {
  SharedWhitening s;
  const Eigen::MatrixXd rb = before.residual.reshaped(rows, N);
  s.filter = whitening(rb, kWhiteningOrder);
  s.whitened_before = s.filter.apply(rb);
  s.noise = noise_density(s.whitened_before, cancel);
  return s;
}

MatchedStatistic matched_statistic(const Evaluation& after, const Evaluation& before, Eigen::Index rows,
                                   Eigen::Index N, const CancelToken* cancel, const SharedWhitening* shared) {
  // Whitened by the extension's residual filter (AR prediction-error filter
  // per channel, unit innovation variance), e_before = n + Δ if the effect
  // is real and n if not, with Δ = ŝ_after − ŝ_before the change of the
  // simulation the extension makes (= e_before − e_after) and n the
  // whitened noise, estimated by the whitened e_after. The statistic is the
  // matched filter S = ⟨e_before, Δ⟩ / √Var⟨n, Δ⟩.
  //
  // The variance is taken where Δ lives: Var⟨n, Δ⟩ = Σ_f |Δ(f)|² s(f) / M,
  // with s(f) the smoothed spectral density of the whitened noise
  // (noise_density). For white noise this is σ²‖Δ‖²; where the whitening
  // left power (a slow drift an AR filter under-fits, which an offset or a
  // gain change lives on), the variance grows with it, and S is not
  // inflated. τ = Var / (σ² ‖Δ‖²) is reported as the effective correlation
  // time. With `shared` the filter, e_before whitened and the noise are the
  // baseline's (a small change: the screen's probes).
  MatchedStatistic m;
  const Eigen::MatrixXd ra = after.residual.reshaped(rows, N);
  Whitening own_filter;
  if (shared == nullptr) own_filter = whitening(ra, kWhiteningOrder);
  const Whitening& wf = shared != nullptr ? shared->filter : own_filter;
  m.order = wf.order;
  const Eigen::MatrixXd wa = wf.apply(ra);
  const Eigen::MatrixXd wb = shared != nullptr ? shared->whitened_before : wf.apply(before.residual.reshaped(rows, N));
  const Eigen::MatrixXd delta = wb - wa;
  const Eigen::Index L = wa.cols();
  m.samples = static_cast<double>(L);
  NoiseDensity own_noise;
  if (shared == nullptr && L >= 16) own_noise = noise_density(wa, cancel);
  const NoiseDensity& noise = shared != nullptr ? shared->noise : own_noise;
  const double sigma2 = noise.sigma2;
  const double dd = delta.squaredNorm();
  if (!(sigma2 > 0) || !(dd > 0) || !std::isfinite(dd) || L < 16 || noise.L != L) return m;
  CancelPoller poller(cancel, "matched statistic");
  const Eigen::Index M = noise.M;
  Eigen::FFT<double> fft;
  std::vector<double> buf(static_cast<size_t>(M));
  std::vector<std::complex<double>> D;
  double var = 0;
  for (Eigen::Index i = 0; i < rows; ++i) {
    poller.work(5.0 * static_cast<double>(M) * std::log2(static_cast<double>(M)));
    std::fill(buf.begin(), buf.end(), 0.0);
    for (Eigen::Index k = 0; k < L; ++k) buf[static_cast<size_t>(k)] = delta(i, k);
    fft.fwd(D, buf);
    const std::vector<double>& sf = noise.density[static_cast<size_t>(i)];
    for (Eigen::Index f = 0; f < M; ++f)
      var += std::norm(D[static_cast<size_t>(f)]) * sf[static_cast<size_t>(f)] / static_cast<double>(M);
  }
  if (!(var > 0) || !std::isfinite(var)) return m;
  // At least white along Δ: the whitening aims at a flat unit spectrum, and
  // a dip below it where Δ lives is the extension's own fingerprint (it
  // removed that power), not less noise.
  var = std::max(var, sigma2 * dd);
  m.tau = var / (sigma2 * dd);
  m.lambda = dd * dd / var;
  m.statistic = (wb.array() * delta.array()).sum() / std::sqrt(var);
  m.valid = std::isfinite(m.statistic);
  return m;
}

Significance significance(const Evaluation& after, const Evaluation& before, Eigen::Index rows, Eigen::Index N,
                          int parameters, const CancelToken* cancel) {
  // The matched-filter statistic along the change the extension made, on
  // the data it was fitted to. Without an effect the fitted change Δ lies in
  // the k-dimensional tangent space of the extension (k = its parameters),
  // and the projection of the whitened baseline residual on any direction of
  // that space is at most its projection on the whole space, whose squared
  // length is χ²_k: S² is tested as χ²_k (conservative). A negative S (the
  // baseline's residual does not lie along the change) is not significant.
  // Unlike the difference of the whitened costs, S does not turn negative
  // when the extension, fitted to the unweighted cost, overshoots in the
  // whitened metric; and the whitening filter is the extension's, so it does
  // not whiten away the effect under test.
  Significance s;
  const int k = parameters;
  if (std::isfinite(after.fit.cost) && after.fit.cost > 0 && std::isfinite(before.fit.cost) && k > 0) {
    const MatchedStatistic m = matched_statistic(after, before, rows, N, cancel);
    const double S = m.valid ? m.statistic : 0.0;
    s.chi2 = S > 0 ? S * S : 0.0;
    s.p_value = S > 0 ? chi_square_survival(s.chi2, k) : 1.0;
    s.text = std::string(S > 0 ? "" : "the baseline's residual does not lie along the fitted change: ") +
             "S = " + fmt(S, 3) + " along the fitted change, χ² = S² for " + std::to_string(k) + " parameter" +
             (k == 1 ? "" : "s") + " on the residuals whitened by an AR(" + std::to_string(m.order) + ") filter (" +
             fmt(m.samples / m.tau, 3) + " effective samples, correlation time " + fmt(m.tau, 3) + "), p = " +
             fmt(s.p_value, 2);
  } else if (!std::isfinite(before.fit.cost) && std::isfinite(after.fit.cost)) {
    s.p_value = 0.0;  // the baseline diverges, the extension does not
    s.text = "the baseline's simulation diverges on the identification data, the extension's does not";
  }
  return s;
}

HeldOut held_out_test(const Evaluation& after, const Evaluation& before, Eigen::Index rows, Eigen::Index N,
                      double level, int fitted_here, const CancelToken* cancel) {
  // On data the extension was not fitted to, S is N(0, 1) without the
  // effect and N(√λ, 1) with it: one-sided p = 1 − Φ(S). The record can test
  // the extension when the test has at least even odds of seeing it,
  // √λ ≥ z (the one-sided normal quantile of `level`).
  HeldOut h;
  h.z_needed = normal_quantile_upper(level);
  if (!(std::isfinite(after.fit.cost) && after.fit.cost > 0)) {
    h.text = "the extension's simulation diverges on the validation data";
    return h;
  }
  if (!std::isfinite(before.fit.cost)) {
    h.p_value = 0.0;
    h.testable = true;
    h.lambda = kInf;
    h.text = "the baseline's simulation diverges on the validation data, the extension's does not";
    return h;
  }
  const MatchedStatistic m = matched_statistic(after, before, rows, N, cancel);
  if (!m.valid) {
    h.text = "the extension does not change the simulation of the validation data";
    return h;
  }
  h.lambda = m.lambda;
  h.statistic = m.statistic;
  h.p_value = fitted_here > 0 ? (h.statistic > 0 ? chi_square_survival(h.statistic * h.statistic, fitted_here) : 1.0)
                              : normal_upper_tail(h.statistic);
  h.testable = std::sqrt(h.lambda) >= h.z_needed;
  h.text = "held-out test along the predicted change: S = " + fmt(h.statistic, 3) + ", p = " + fmt(h.p_value, 2) +
           " (the change it predicts is " + fmt(std::sqrt(h.lambda), 3) + " noise standard errors; " +
           fmt(h.z_needed, 3) + " needed to test it at p <= " + fmt(level, 2) + ")" +
           (fitted_here > 0 ? "; S² as χ² with the " + std::to_string(fitted_here) +
                                  " coefficients estimated on these data"
                            : "");
  return h;
}

double normal_upper_tail(double z) { return 0.5 * std::erfc(z / std::sqrt(2.0)); }

double normal_quantile_upper(double p) {
  // Bisection on the upper tail (monotone), to 1e-12.
  double lo = -40, hi = 40;
  for (int i = 0; i < 200; ++i) {
    const double mid = 0.5 * (lo + hi);
    (normal_upper_tail(mid) > p ? lo : hi) = mid;
  }
  return 0.5 * (lo + hi);
}

BaselineResidual analyze_baseline_residual(const Dataset& ident, const ExtendedSignals& sim, bool closed,
                                           int max_lag, const CancelToken* cancel) {
  BaselineResidual b;
  const Eigen::Index q = ident.num_outputs(), m = ident.num_inputs(), N = ident.samples();
  b.ey = ident.y - sim.y;
  Eigen::MatrixXd eall = b.ey;
  if (closed) {
    const Eigen::MatrixXd eu = ident.u - sim.u;
    eall.resize(q + m, N);
    eall.topRows(q) = b.ey;
    eall.bottomRows(m) = eu;
  }
  b.finite = eall.allFinite();
  if (b.finite) b.ra = analyze_residuals(b.ey, ident.u, max_lag, cancel);
  if (b.finite) b.line = largest_line(eall, cancel);
  std::ostringstream o;
  for (int i = 0; i < q && b.finite; ++i) {
    const double mu = b.ey.row(i).mean(), sd = channel_std(b.ey.row(i));
    double tau = 1.0;
    for (int k = 1; k < b.ra.autocorrelation.cols(); ++k) tau += 2 * std::max(0.0, b.ra.autocorrelation(i, k));
    const double se = sd * std::sqrt(tau / static_cast<double>(N));
    o << (i ? "; " : "") << ident.output_names.at(static_cast<size_t>(i)) << " residual mean " << fmt(mu) << " ("
      << fmt(se > 0 ? std::abs(mu) / se : 0.0, 2) << " standard errors), whiteness p = "
      << fmt(b.ra.whiteness_p_value(i), 2) << ", independence from u p = " << fmt(b.ra.independence_p_value(i), 2);
  }
  b.summary = o.str();
  return b;
}

}  // namespace loopid::diagnosis
