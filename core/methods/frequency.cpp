#include "core/methods/frequency.hpp"

#include <unsupported/Eigen/FFT>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <sstream>

namespace loopid {

namespace {

constexpr double kPi = 3.14159265358979323846;
using cd = std::complex<double>;

double weight(const FrequencyData& d, Eigen::Index k) { return d.w.size() > 0 ? d.w(k) : 1.0; }

}  // namespace

void FrequencyData::check_consistent() const {
  LOOPID_THROW_UNLESS(dt > 0.0, "dt = " + std::to_string(dt) + " must be > 0");
  LOOPID_THROW_UNLESS(static_cast<std::size_t>(f.size()) == G.size(),
                      std::to_string(f.size()) + " frequencies but " + std::to_string(G.size()) + " responses");
  LOOPID_THROW_UNLESS(w.size() == 0 || w.size() == f.size(),
                      std::to_string(w.size()) + " weights for " + std::to_string(f.size()) + " frequencies");
  LOOPID_THROW_UNLESS(!G.empty(), "no frequencies");
  for (std::size_t k = 0; k < G.size(); ++k) {
    LOOPID_THROW_UNLESS(G[k].rows() == G[0].rows() && G[k].cols() == G[0].cols() && G[0].size() > 0,
                        "response " + std::to_string(k) + " is " + std::to_string(G[k].rows()) + "x" +
                            std::to_string(G[k].cols()) + ", the first " + std::to_string(G[0].rows()) + "x" +
                            std::to_string(G[0].cols()));
    const double fk = f(static_cast<Eigen::Index>(k));
    LOOPID_THROW_UNLESS(fk >= 0.0 && fk < 0.5 / dt, "frequency " + std::to_string(fk) + " Hz outside [0, Nyquist)");
  }
}

std::vector<Eigen::MatrixXcd> frequency_response(const StateSpace& model, const Eigen::VectorXd& f) {
  std::vector<Eigen::MatrixXcd> out;
  out.reserve(static_cast<std::size_t>(f.size()));
  for (Eigen::Index k = 0; k < f.size(); ++k) out.push_back(model.frequency_response(f(k)));
  return out;
}

// ---- Welch ------------------------------------------------------------------

bool WelchOptions::is_valid(std::string* why) const {
  std::ostringstream s;
  if (segment_length != 0 && segment_length < 8) s << "segment_length must be 0 (auto) or >= 8; ";
  if (!(overlap >= 0.0 && overlap < 1.0)) s << "overlap must be in [0, 1); ";
  if (why) *why = s.str();
  return s.str().empty();
}

namespace {

int auto_segment_length(Eigen::Index N) {
  int L = 32;
  while (2 * L <= N / 8) L *= 2;
  return static_cast<int>(std::min<Eigen::Index>(L, N));
}

Eigen::VectorXd hann(int L) {
  Eigen::VectorXd w(L);
  for (int n = 0; n < L; ++n) w(n) = 0.5 * (1.0 - std::cos(2.0 * kPi * n / L));
  return w;
}

/// FFT of each row of a segment (mean removed, windowed): rows × L complex.
Eigen::MatrixXcd segment_fft(const Eigen::MatrixXd& x, Eigen::Index start, int L, const Eigen::VectorXd& win,
                             Eigen::FFT<double>& fft) {
  Eigen::MatrixXcd out(x.rows(), L);
  std::vector<double> buf(static_cast<std::size_t>(L));
  std::vector<cd> spec;
  for (Eigen::Index i = 0; i < x.rows(); ++i) {
    const double mean = x.row(i).segment(start, L).mean();
    for (int n = 0; n < L; ++n) buf[static_cast<std::size_t>(n)] = (x(i, start + n) - mean) * win(n);
    fft.fwd(spec, buf);
    for (int n = 0; n < L; ++n) out(i, n) = n < static_cast<int>(spec.size()) ? spec[static_cast<std::size_t>(n)] : cd(0, 0);
  }
  return out;
}

}  // namespace

Eigen::VectorXd welch_power(const Eigen::MatrixXd& x, double dt, int segment_length, Eigen::VectorXd* f) {
  const Eigen::Index N = x.cols();
  const int L = segment_length > 0 ? static_cast<int>(std::min<Eigen::Index>(segment_length, N)) : auto_segment_length(N);
  const Eigen::VectorXd win = hann(L);
  Eigen::FFT<double> fft;
  Eigen::VectorXd p = Eigen::VectorXd::Zero(L / 2 + 1);
  const int step = std::max(1, L / 2);
  for (Eigen::Index s = 0; s + L <= N; s += step) {
    const Eigen::MatrixXcd X = segment_fft(x, s, L, win, fft);
    for (int k = 0; k <= L / 2; ++k) p(k) += X.col(k).squaredNorm();
  }
  if (f) {
    f->resize(L / 2 + 1);
    for (int k = 0; k <= L / 2; ++k) (*f)(k) = k / (L * dt);
  }
  return p;
}

WelchResult estimate_frf(const Dataset& data, const WelchOptions& options) {
  WelchResult res;
  std::string why;
  if (!options.is_valid(&why)) {
    res.status = Status::kInvalidInput;
    res.message = why;
    return res;
  }
  data.check_consistent();
  const Eigen::Index N = data.samples();
  const int m = data.num_inputs(), q = data.num_outputs();
  const bool reference = options.use_reference && (data.has_reference() || data.has_feedback());
  const Eigen::MatrixXd x = reference ? data.reference() : data.u;
  const int L = options.segment_length > 0 ? options.segment_length : auto_segment_length(N);
  if (L > N || L < 8) {
    res.status = Status::kNotEnoughData;
    res.message = "Welch segment length " + std::to_string(L) + " needs at least that many samples (have " +
                  std::to_string(N) + ")";
    return res;
  }
  const int step = std::max(1, static_cast<int>(std::lround(L * (1.0 - options.overlap))));
  const Eigen::VectorXd win = hann(L);
  Eigen::FFT<double> fft;
  const int bins = L / 2 - 1;
  std::vector<Eigen::MatrixXcd> Syx(bins, Eigen::MatrixXcd::Zero(q, m)), Sux(bins, Eigen::MatrixXcd::Zero(m, m)),
      Sxx(bins, Eigen::MatrixXcd::Zero(m, m));
  Eigen::MatrixXd Syy = Eigen::MatrixXd::Zero(q, bins);
  int segments = 0;
  for (Eigen::Index s = 0; s + L <= N; s += step) {
    const Eigen::MatrixXcd Y = segment_fft(data.y, s, L, win, fft);
    const Eigen::MatrixXcd U = segment_fft(data.u, s, L, win, fft);
    const Eigen::MatrixXcd X = reference ? segment_fft(x, s, L, win, fft) : U;
    for (int b = 0; b < bins; ++b) {
      const int k = b + 1;
      Syx[b] += Y.col(k) * X.col(k).adjoint();
      Sux[b] += U.col(k) * X.col(k).adjoint();
      Sxx[b] += X.col(k) * X.col(k).adjoint();
      Syy.col(b) += Y.col(k).cwiseAbs2();
    }
    ++segments;
  }
  res.segment_length = L;
  res.segments = segments;
  res.overlap = 1.0 - static_cast<double>(step) / L;
  res.resolution_hz = 1.0 / (L * data.dt);
  res.estimator = reference ? "S_yr S_ur^-1 (cross-spectra with the reference r: unbiased under feedback)"
                            : "H1: S_yu S_uu^-1";
  res.frf.dt = data.dt;
  res.frf.f.resize(bins);
  res.frf.G.resize(static_cast<std::size_t>(bins));
  res.coherence.resize(q, bins);
  for (int b = 0; b < bins; ++b) {
    res.frf.f(b) = (b + 1) / (L * data.dt);
    Eigen::FullPivLU<Eigen::MatrixXcd> lu(Sux[b]);
    // G = S_yx S_ux^-1  ⇔  S_uxᵀ Gᵀ = S_yxᵀ.
    Eigen::FullPivLU<Eigen::MatrixXcd> lut(Sux[b].transpose());
    res.frf.G[static_cast<std::size_t>(b)] = lut.solve(Eigen::MatrixXcd(Syx[b].transpose())).transpose();
    Eigen::FullPivLU<Eigen::MatrixXcd> lxx(Sxx[b]);
    const Eigen::MatrixXcd explained = Syx[b] * lxx.solve(Eigen::MatrixXcd(Syx[b].adjoint()));
    for (int i = 0; i < q; ++i) res.coherence(i, b) = Syy(i, b) > 0 ? std::real(explained(i, i)) / Syy(i, b) : 0.0;
  }
  for (const auto& G : res.frf.G)
    if (!G.allFinite()) {
      res.status = Status::kNoExcitation;
      res.message = std::string("the cross-spectrum of ") + (reference ? "u with r" : "u") +
                    " is singular at some frequency: the excitation does not reach every bin";
      return res;
    }
  res.status = Status::kSuccess;
  return res;
}

// ---- matrix-fraction fits -----------------------------------------------------

const char* to_string(MatrixFraction form) { return form == MatrixFraction::kLeft ? "lmfd" : "rmfd"; }

MfdFit fit_matrix_fraction(const FrequencyData& data, MatrixFraction form, int p) {
  data.check_consistent();
  LOOPID_THROW_UNLESS(p >= 1, "degree p = " + std::to_string(p) + " must be >= 1");
  const int q = data.num_outputs(), m = data.num_inputs();
  const Eigen::Index K = data.f.size();
  MfdFit fit;
  fit.form = form;
  fit.degree = p;
  const bool left = form == MatrixFraction::kLeft;
  // Left: equations X Θ̄ᵀ = Y, one row pair per (k, input j): X row = Φ̄_k(:, j)ᵀ.
  // Right: X Θ = Y, one row pair per (k, output i): X row = Φ_k(i, :).
  const int d = left ? p * q + (p + 1) * m : p * m + (p + 1) * q;
  const int per = left ? m : q;   // equation rows per frequency (complex)
  const int rhs = left ? q : m;
  Eigen::MatrixXd X(2 * K * per, d), Y(2 * K * per, rhs);
  for (Eigen::Index k = 0; k < K; ++k) {
    const double wk = weight(data, k);
    const cd z = std::polar(1.0, 2.0 * kPi * data.f(k) * data.dt);
    const Eigen::MatrixXcd& G = data.G[static_cast<std::size_t>(k)];
    Eigen::MatrixXcd Phi(left ? d : q, left ? m : d);
    Phi.setZero();
    cd zi(1.0, 0.0);
    if (left) {
      for (int i = 1; i <= p; ++i) {
        zi /= z;
        Phi.middleRows((i - 1) * q, q) = G * zi;
      }
      zi = cd(1.0, 0.0);
      for (int i = 0; i <= p; ++i) {
        Phi.middleRows(p * q + i * m, m) = Eigen::MatrixXcd::Identity(m, m) * zi;
        zi /= z;
      }
      // rows (k, j): Φ̄_k(:, j)ᵀ; rhs G(:, j)ᵀ.
      for (int j = 0; j < m; ++j) {
        const Eigen::Index r = 2 * (k * per + j);
        X.row(r) = wk * Phi.col(j).real().transpose();
        X.row(r + 1) = wk * Phi.col(j).imag().transpose();
        Y.row(r) = wk * G.col(j).real().transpose();
        Y.row(r + 1) = wk * G.col(j).imag().transpose();
      }
    } else {
      for (int i = 1; i <= p; ++i) {
        zi /= z;
        Phi.middleCols((i - 1) * m, m) = G * zi;
      }
      zi = cd(1.0, 0.0);
      for (int i = 0; i <= p; ++i) {
        Phi.middleCols(p * m + i * q, q) = Eigen::MatrixXcd::Identity(q, q) * zi;
        zi /= z;
      }
      for (int i = 0; i < q; ++i) {
        const Eigen::Index r = 2 * (k * per + i);
        X.row(r) = wk * Phi.row(i).real();
        X.row(r + 1) = wk * Phi.row(i).imag();
        Y.row(r) = wk * G.row(i).real();
        Y.row(r + 1) = wk * G.row(i).imag();
      }
    }
  }
  // Column scaling, then a rank-revealing minimum-norm solve (an over-specified
  // degree leaves a null space: common factors of Q and R).
  Eigen::VectorXd sc = X.colwise().norm().transpose();
  for (Eigen::Index i = 0; i < sc.size(); ++i)
    if (!(sc(i) > 0)) sc(i) = 1.0;
  const Eigen::MatrixXd Xs = X * sc.cwiseInverse().asDiagonal();
  Eigen::CompleteOrthogonalDecomposition<Eigen::MatrixXd> cod(Xs);
  cod.setThreshold(1e-13);
  const Eigen::MatrixXd T = sc.cwiseInverse().asDiagonal() * cod.solve(Y);
  fit.rank = static_cast<int>(cod.rank());
  fit.unknowns = d * rhs;
  const double yn = Y.norm();
  fit.weighted_residual = yn > 0 ? (X * T - Y).norm() / yn : 0.0;
  // Θ̄ = Tᵀ = [−Q̄_1 … −Q̄_p R̄_0 … R̄_p]; Θ = T = [−Q_1; …; −Q_p; R_0; …; R_p].
  if (left) {
    const Eigen::MatrixXd Th = T.transpose();  // q × d
    for (int i = 0; i < p; ++i) fit.Q.push_back(-Th.middleCols(i * q, q));
    for (int i = 0; i <= p; ++i) fit.R.push_back(Th.middleCols(p * q + i * m, m));
  } else {
    for (int i = 0; i < p; ++i) fit.Q.push_back(-T.middleRows(i * m, m));
    for (int i = 0; i <= p; ++i) fit.R.push_back(T.middleRows(p * m + i * q, q));
  }
  return fit;
}

std::vector<Eigen::MatrixXd> mfd_markov(const MfdFit& fit, int count) {
  const int p = fit.degree;
  std::vector<Eigen::MatrixXd> Y;
  Y.reserve(static_cast<std::size_t>(count) + 1);
  for (int k = 0; k <= count; ++k) {
    Eigen::MatrixXd Yk = k <= p ? fit.R[static_cast<std::size_t>(k)] : Eigen::MatrixXd::Zero(fit.R[0].rows(), fit.R[0].cols());
    for (int i = 1; i <= std::min(k, p); ++i) {
      const Eigen::MatrixXd& Qi = fit.Q[static_cast<std::size_t>(i - 1)];
      if (fit.form == MatrixFraction::kLeft) Yk -= Qi * Y[static_cast<std::size_t>(k - i)];
      else Yk -= Y[static_cast<std::size_t>(k - i)] * Qi;
    }
    Y.push_back(std::move(Yk));
  }
  return Y;
}

StateSpace canonical_realization(const MfdFit& fit, double dt) {
  const int p = fit.degree;
  const Eigen::Index q = fit.R[0].rows(), m = fit.R[0].cols();
  StateSpace s;
  s.dt = dt;
  const Eigen::MatrixXd& D = fit.R[0];
  s.D = D;
  if (fit.form == MatrixFraction::kLeft) {
    // States x_1 … x_p (q each); z x_1 = −Q̄_p x_p + (R̄_p − Q̄_p D) u,
    // z x_j = x_{j−1} − Q̄_{p−j+1} x_p + (R̄_{p−j+1} − Q̄_{p−j+1} D) u, y = x_p + D u.
    const Eigen::Index n = p * q;
    s.A = Eigen::MatrixXd::Zero(n, n);
    s.B = Eigen::MatrixXd::Zero(n, m);
    s.C = Eigen::MatrixXd::Zero(q, n);
    for (int j = 1; j <= p; ++j) {
      const int idx = p - j + 1;  // Q̄ index of block row j
      const Eigen::MatrixXd& Qi = fit.Q[static_cast<std::size_t>(idx - 1)];
      s.A.block((j - 1) * q, (p - 1) * q, q, q) = -Qi;
      if (j > 1) s.A.block((j - 1) * q, (j - 2) * q, q, q) = Eigen::MatrixXd::Identity(q, q);
      s.B.middleRows((j - 1) * q, q) = fit.R[static_cast<std::size_t>(idx)] - Qi * D;
    }
    s.C.rightCols(q) = Eigen::MatrixXd::Identity(q, q);
  } else {
    // States X_1 … X_p (m each); z X_j = X_{j+1}, z X_p = −Σ Q_i X_{p−i+1} + u,
    // y = Σ (R_i − R_0 Q_i) X_{p−i+1} + R_0 u.
    const Eigen::Index n = p * m;
    s.A = Eigen::MatrixXd::Zero(n, n);
    s.B = Eigen::MatrixXd::Zero(n, m);
    s.C = Eigen::MatrixXd::Zero(q, n);
    for (int j = 1; j < p; ++j) s.A.block((j - 1) * m, j * m, m, m) = Eigen::MatrixXd::Identity(m, m);
    for (int i = 1; i <= p; ++i) {
      const Eigen::MatrixXd& Qi = fit.Q[static_cast<std::size_t>(i - 1)];
      s.A.block((p - 1) * m, (p - i) * m, m, m) = -Qi;
      s.C.middleCols((p - i) * m, m) = fit.R[static_cast<std::size_t>(i)] - D * Qi;
    }
    s.B.bottomRows(m) = Eigen::MatrixXd::Identity(m, m);
  }
  return s;
}

double frf_relative_error(const FrequencyData& data, const std::vector<Eigen::MatrixXcd>& fitted) {
  double num = 0.0, den = 0.0;
  for (std::size_t k = 0; k < data.G.size(); ++k) {
    const double w2 = std::pow(weight(data, static_cast<Eigen::Index>(k)), 2);
    num += w2 * (data.G[k] - fitted[k]).squaredNorm();
    den += w2 * data.G[k].squaredNorm();
  }
  return den > 0 ? std::sqrt(num / den) : std::sqrt(num);
}

Eigen::VectorXd frf_fit_percent(const FrequencyData& data, const std::vector<Eigen::MatrixXcd>& fitted) {
  const int q = data.num_outputs(), m = data.num_inputs();
  Eigen::VectorXd fit(q * m);
  for (int i = 0; i < q; ++i)
    for (int j = 0; j < m; ++j) {
      double num = 0.0, den = 0.0;
      for (std::size_t k = 0; k < data.G.size(); ++k) {
        const double w2 = std::pow(weight(data, static_cast<Eigen::Index>(k)), 2);
        num += w2 * std::norm(data.G[k](i, j) - fitted[k](i, j));
        den += w2 * std::norm(data.G[k](i, j));
      }
      fit(i * m + j) = den > 0 ? 100.0 * (1.0 - std::sqrt(num / den)) : (num > 0 ? -100.0 : 100.0);
    }
  return fit;
}

// ---- SSFD pipeline ------------------------------------------------------------

bool FrequencyOptions::is_valid(std::string* why) const {
  std::string e;
  const bool ok = era.is_valid(&e);
  std::ostringstream s;
  s << e;
  if (order < 0) s << "order must be >= 0 (0 = auto); ";
  if (degree < 0) s << "degree must be >= 0 (0 = auto); ";
  if (why) *why = s.str();
  return ok && s.str().empty();
}

namespace {

/// Weighted LS refit of B, D with A, C fixed: G(z_k) = C (z_k I − A)⁻¹ B + D.
bool refit_b_d(const FrequencyData& data, bool feedthrough, StateSpace* model) {
  const Eigen::Index K = data.f.size();
  const int q = data.num_outputs(), m = data.num_inputs();
  const Eigen::Index n = model->order();
  const Eigen::Index d = n + (feedthrough ? q : 0);
  Eigen::MatrixXd X(2 * K * q, d), Y(2 * K * q, m);
  const Eigen::MatrixXcd I = Eigen::MatrixXcd::Identity(n, n);
  const Eigen::MatrixXcd Ac = model->A.cast<cd>();
  for (Eigen::Index k = 0; k < K; ++k) {
    const double wk = weight(data, k);
    const cd z = std::polar(1.0, 2.0 * kPi * data.f(k) * data.dt);
    // F = C (zI − A)⁻¹: solve (zI − A)ᵀ Fᵀ = Cᵀ.
    const Eigen::MatrixXcd F =
        Eigen::PartialPivLU<Eigen::MatrixXcd>((z * I - Ac).transpose()).solve(model->C.cast<cd>().transpose()).transpose();
    const Eigen::MatrixXcd& G = data.G[static_cast<std::size_t>(k)];
    const Eigen::Index r = 2 * k * q;
    X.block(r, 0, q, n) = wk * F.real();
    X.block(r + q, 0, q, n) = wk * F.imag();
    if (feedthrough) {
      X.block(r, n, q, q) = wk * Eigen::MatrixXd::Identity(q, q);
      X.block(r + q, n, q, q).setZero();
    }
    Y.middleRows(r, q) = wk * G.real();
    Y.middleRows(r + q, q) = wk * G.imag();
  }
  if (!X.allFinite()) return false;
  Eigen::VectorXd sc = X.colwise().norm().transpose();
  for (Eigen::Index i = 0; i < sc.size(); ++i)
    if (!(sc(i) > 0)) sc(i) = 1.0;
  Eigen::ColPivHouseholderQR<Eigen::MatrixXd> qr(X * sc.cwiseInverse().asDiagonal());
  const Eigen::MatrixXd T = sc.cwiseInverse().asDiagonal() * qr.solve(Y);
  if (!T.allFinite()) return false;
  model->B = T.topRows(n);
  model->D = feedthrough ? Eigen::MatrixXd(T.bottomRows(q)) : Eigen::MatrixXd::Zero(q, m);
  return true;
}

FrequencyFitSummary fit_form(const FrequencyData& data, MatrixFraction form, const FrequencyOptions& options,
                             const CancelToken* cancel) {
  FrequencyFitSummary s;
  const int q = data.num_outputs(), m = data.num_inputs();
  const Eigen::Index K = data.f.size();
  const bool left = form == MatrixFraction::kLeft;
  const int rows_dim = left ? q : m;  // the degree multiplies this dimension in the McMillan bound
  const int per = left ? m : q, rhs = left ? q : m;
  const double equations = 2.0 * static_cast<double>(K) * per;
  const int n_target = options.era.order > 0 ? options.era.order : options.era.max_order;
  if (options.degree > 0) {
    s.fit = fit_matrix_fraction(data, form, options.degree);
    s.degree_rule = "given";
  } else {
    const int p_max_order = (n_target + rows_dim - 1) / rows_dim;
    int p_max = p_max_order;
    // At least twice as many real equations (per right-hand side) as unknowns.
    while (p_max > 1 && (left ? p_max * q + (p_max + 1) * m : p_max * m + (p_max + 1) * q) * 2 > equations) --p_max;
    if (p_max < 1) p_max = 1;
    const int p_min = options.era.order > 0 ? std::min(p_max, (options.era.order + rows_dim - 1) / rows_dim) : 1;
    double best = std::numeric_limits<double>::infinity();
    std::ostringstream why;
    const double Kp = equations * rhs;
    for (int p = p_min; p <= p_max; ++p) {
      check_cancel(cancel);
      MfdFit f = fit_matrix_fraction(data, form, p);
      const double rss = std::max(f.weighted_residual * f.weighted_residual, 1e-300);
      const double crit = Kp * std::log(rss / Kp) + 2.0 * f.unknowns;
      s.degree_candidates.emplace_back(p, crit);
      const bool exact = f.weighted_residual < 1e-10;
      if (crit < best || exact) {
        best = crit;
        s.fit = f;
      }
      if (exact) {
        why << "smallest p in " << p_min << ".." << p_max << " with an exact fit (relative residual "
            << f.weighted_residual << " < 1e-10)";
        break;
      }
    }
    if (why.str().empty())
      why << "minimum of K' log(RSS/K') + 2 x unknowns over p = " << p_min << ".." << p_max << " (K' = " << Kp
          << " real equations)";
    s.degree_rule = why.str();
  }
  const int p = s.fit.degree;
  // ERA on the system Markov parameters Y_1 …; the McMillan degree of the fit is ≤ p·rows_dim.
  EraOptions eo = options.era;
  eo.max_order = std::max(1, std::min(eo.max_order, p * rows_dim));
  const int n_cap = eo.order > 0 ? eo.order : eo.max_order;
  const int blocks = std::max((n_cap + q) / q + 1, (n_cap + m) / m + 1);
  const int count = std::max({2 * p + 2, 2 * blocks + 2, 40});
  const std::vector<Eigen::MatrixXd> markov = mfd_markov(s.fit, count);
  s.era = era(markov, eo);
  if (s.era.status != Status::kSuccess) {
    s.message = s.era.message;
    return s;
  }
  s.model.dt = data.dt;
  s.model.A = s.era.A;
  s.model.B = s.era.Bw;
  s.model.C = s.era.C;
  s.model.D = options.estimate_feedthrough ? markov[0] : Eigen::MatrixXd::Zero(q, m);
  const double before = frf_relative_error(data, frequency_response(s.model, data.f));
  if (options.refit_input_matrices) {
    StateSpace refit = s.model;
    if (refit_b_d(data, options.estimate_feedthrough, &refit)) {
      const double after = frf_relative_error(data, frequency_response(refit, data.f));
      if (after <= before) s.model = refit;
    }
  }
  s.model_error = frf_relative_error(data, frequency_response(s.model, data.f));
  const StateSpace canon = canonical_realization(s.fit, data.dt);
  s.canonical_error = frf_relative_error(data, frequency_response(canon, data.f));
  s.ok = s.model.A.allFinite() && s.model.B.allFinite() && std::isfinite(s.model_error);
  if (!s.ok) s.message = "the realisation is not finite";
  return s;
}

}  // namespace

FrequencyResult identify_frequency(const FrequencyData& data, const FrequencyOptions& options,
                                   const CancelToken* cancel) {
  FrequencyResult res;
  std::string why;
  if (!options.is_valid(&why)) {
    res.status = Status::kInvalidInput;
    res.message = why;
    return res;
  }
  data.check_consistent();
  const std::vector<MatrixFraction> forms =
      options.both ? std::vector<MatrixFraction>{MatrixFraction::kLeft, MatrixFraction::kRight}
                   : std::vector<MatrixFraction>{options.form};
  const FrequencyFitSummary* best = nullptr;
  for (MatrixFraction form : forms) {
    FrequencyFitSummary& s = form == MatrixFraction::kLeft ? res.lmfd : res.rmfd;
    s = fit_form(data, form, options, cancel);
    if (s.ok && (best == nullptr || s.model_error < best->model_error)) best = &s;
  }
  if (best == nullptr) {
    res.status = Status::kRankDeficient;
    res.message = "no matrix-fraction fit could be realised: " + (options.both ? res.lmfd.message + "; " + res.rmfd.message
                                                                               : (options.form == MatrixFraction::kLeft ? res.lmfd.message : res.rmfd.message));
    return res;
  }
  res.chosen = best->fit.form;
  res.chosen_rule = options.both ? std::string("both fitted; the one whose realisation has the smaller weighted FRF error")
                                 : std::string("given");
  res.model = best->model;
  res.era = best->era;
  res.markov = mfd_markov(best->fit, std::max(2 * best->fit.degree + 2, 40));
  res.input_matrices_refit = options.refit_input_matrices;
  res.fitted = frequency_response(res.model, data.f);
  res.fit_percent = frf_fit_percent(data, res.fitted);
  res.relative_error = frf_relative_error(data, res.fitted);
  res.status = Status::kSuccess;
  return res;
}

}  // namespace loopid

#include "core/methods/recursive.hpp"

namespace loopid {

namespace {

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) { return std::chrono::duration<double, std::milli>(Clock::now() - t0).count(); }

/// Fills the IdentifyResult part from a successful SSFD fit.
void fill_result(const FrequencyResult& fr, IdentifyResult* res) {
  res->model = fr.model;
  res->era_system = fr.era;
  res->era = fr.era;
  const FrequencyFitSummary& s = fr.chosen == MatrixFraction::kLeft ? fr.lmfd : fr.rmfd;
  res->era_system.order_rule = (fr.era.order_rule.empty() ? std::string("given") : fr.era.order_rule) +
                               " (Hankel singular values of the " + to_string(fr.chosen) + " Markov parameters)";
  res->era.order_rule = res->era_system.order_rule;
  res->markov.system = fr.markov;
  res->arx.markov_order = s.fit.degree;
  res->arx.markov_order_rule = std::string("matrix-fraction degree p of the ") + to_string(fr.chosen) + ": " + s.degree_rule;
  res->arx.markov_order_candidates = s.degree_candidates;
  res->arx.solver = std::string("real-coefficient least squares of the stacked Re/Im ") + to_string(fr.chosen) +
                    " equations (complete orthogonal decomposition)";
  res->arx.rank = s.fit.rank;
  res->arx.regressors = s.fit.unknowns;
  res->arx.rows = static_cast<Eigen::Index>(fr.fitted.size());
  res->modes = modes(res->model);
}

FrequencyOptions merged(const IdentifyOptions& options, const FrequencyOptions& frequency) {
  FrequencyOptions fo = frequency;
  if (fo.era.order == 0) fo.era.order = options.era.order;
  if (fo.degree == 0) fo.degree = options.arx.markov_order;
  fo.estimate_feedthrough = fo.estimate_feedthrough && options.estimate_feedthrough;
  return fo;
}

}  // namespace

FrequencyIdentifyResult identify_frequency_frf(const FrequencyData& frf, const IdentifyOptions& options,
                                               const FrequencyOptions& frequency, const StateSpace* prior,
                                               const CancelToken* cancel) {
  const auto t0 = Clock::now();
  FrequencyIdentifyResult out;
  IdentifyResult& res = out.result;
  res.method = Method::kFrequency;
  res.method_reason = "given (frequency-response data)";
  out.frf = frf;
  try {
    frf.check_consistent();
    const int q = frf.num_outputs(), m = frf.num_inputs();
    if (prior) {
      prior->check_consistent();
      LOOPID_THROW_UNLESS(prior->num_inputs() == m && prior->num_outputs() == q,
                          "prior model has " + std::to_string(prior->num_inputs()) + " inputs and " +
                              std::to_string(prior->num_outputs()) + " outputs, the FRF " + std::to_string(m) + " and " +
                              std::to_string(q));
      LOOPID_THROW_UNLESS(std::abs(prior->dt - frf.dt) <= 1e-6 * frf.dt,
                          "prior model dt = " + std::to_string(prior->dt) + " differs from dt = " + std::to_string(frf.dt));
    }
    res.detrend.u_mean = Eigen::VectorXd::Zero(m);
    res.detrend.y_mean = Eigen::VectorXd::Zero(q);
    res.operating_point = res.detrend;
    auto t = Clock::now();
    out.frequency = identify_frequency(frf, merged(options, frequency), cancel);
    res.timings_ms["ssfd"] = ms_since(t);
    if (out.frequency.status != Status::kSuccess) {
      res.status = out.frequency.status;
      res.message = out.frequency.message;
      return out;
    }
    fill_result(out.frequency, &res);
    validate_identified(&res, nullptr, options.validation, prior, nullptr, cancel);
    res.status = Status::kSuccess;
  } catch (const Cancelled&) {
    res.status = Status::kCancelled;
    res.message = "cancelled";
  }
  res.timings_ms["total"] = ms_since(t0);
  return out;
}

FrequencyIdentifyResult identify_frequency_data(const Dataset& identification, const Dataset* validation,
                                                const IdentifyOptions& options, const FrequencyOptions& frequency,
                                                const WelchOptions& welch, const StateSpace* prior,
                                                const Controller* prior_controller, const CancelToken* cancel) {
  const auto t0 = Clock::now();
  FrequencyIdentifyResult out;
  IdentifyResult& res = out.result;
  res.method = Method::kFrequency;
  try {
    identification.check_consistent();
    if (prior) {
      prior->check_consistent();
      LOOPID_THROW_UNLESS(prior->num_inputs() == identification.num_inputs() &&
                              prior->num_outputs() == identification.num_outputs(),
                          "prior model has " + std::to_string(prior->num_inputs()) + " inputs and " +
                              std::to_string(prior->num_outputs()) + " outputs, the data " +
                              std::to_string(identification.num_inputs()) + " and " +
                              std::to_string(identification.num_outputs()));
    }
    const Dataset id = detrend(identification, &res.detrend);
    res.operating_point = res.detrend;
    auto t = Clock::now();
    out.welch = estimate_frf(id, welch);
    res.timings_ms["welch"] = ms_since(t);
    if (out.welch.status != Status::kSuccess) {
      res.status = out.welch.status;
      res.message = out.welch.message;
      return out;
    }
    out.estimated = true;
    out.frf = out.welch.frf;
    res.method_reason = "given (FRF estimated from the time data: " + out.welch.estimator + ")";
    t = Clock::now();
    out.frequency = identify_frequency(out.frf, merged(options, frequency), cancel);
    res.timings_ms["ssfd"] = ms_since(t);
    if (out.frequency.status != Status::kSuccess) {
      res.status = out.frequency.status;
      res.message = out.frequency.message;
      return out;
    }
    fill_result(out.frequency, &res);
    if ((identification.has_reference() || identification.has_feedback()) &&
        (prior_controller == nullptr || prior_controller->empty())) {
      // The controller that closes the loop in validation: OCID's feedback regression.
      IdentifyOptions pre = options;
      pre.method = Method::kOcid;
      t = Clock::now();
      const IdentifyResult p = identify(identification, nullptr, pre, nullptr, nullptr, cancel);
      res.timings_ms["controller_run"] = ms_since(t);
      if (p.status == Status::kCancelled) throw Cancelled();
      if (p.status == Status::kSuccess) res.identified_controller = p.identified_controller;
    }
    t = Clock::now();
    validate_identified(&res, validation, options.validation, prior, prior_controller, cancel);
    res.timings_ms["validation"] = ms_since(t);
    res.status = Status::kSuccess;
  } catch (const Cancelled&) {
    res.status = Status::kCancelled;
    res.message = "cancelled";
  }
  res.timings_ms["total"] = ms_since(t0);
  return out;
}

}  // namespace loopid
