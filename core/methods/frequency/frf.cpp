// FRF data of core/methods/frequency.hpp: consistency, a model's response,
// the Welch estimate from time data and the weighted FRF errors.
#include <unsupported/Eigen/FFT>

#include <algorithm>
#include <cmath>
#include <sstream>

#include "core/methods/frequency.hpp"
#include "core/methods/frequency/detail.hpp"
#include "core/model/checks.hpp"

namespace loopid {

using frequency_detail::cd;
using frequency_detail::kPi;
using frequency_detail::weight;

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

std::vector<Eigen::MatrixXcd> frequency_response(const StateSpace& model, const Eigen::VectorXd& f,
                                                 const CancelToken* cancel) {
  std::vector<Eigen::MatrixXcd> out;
  out.reserve(static_cast<std::size_t>(f.size()));
  CancelPoller poller(cancel, "frequency response");
  // A complex LU (n³·8/3 real multiply-adds), its solve for m columns and
  // the product with C.
  const double n = model.order(), m = model.num_inputs(), q = model.num_outputs();
  const double units = 8.0 / 3.0 * n * n * n + 4.0 * n * (n + q) * m;
  for (Eigen::Index k = 0; k < f.size(); ++k) {
    poller.work(units);
    out.push_back(model.frequency_response(f(k)));
  }
  return out;
}

// ---- Welch ------------------------------------------------------------------

bool WelchOptions::is_valid(std::string* why) const {
  OptionCheck check;
  check.that(segment_length == 0 || segment_length >= 8, "segment_length", segment_length, "0 (auto) or >= 8");
  check.that(overlap >= 0.0 && overlap < 1.0, "overlap", overlap, "in [0, 1)");
  return check.result(why);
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

Eigen::VectorXd welch_power(const Eigen::MatrixXd& x, double dt, int segment_length, Eigen::VectorXd* f,
                            const CancelToken* cancel) {
  const Eigen::Index N = x.cols();
  const int L = segment_length > 0 ? static_cast<int>(std::min<Eigen::Index>(segment_length, N)) : auto_segment_length(N);
  const Eigen::VectorXd win = hann(L);
  Eigen::FFT<double> fft;
  Eigen::VectorXd p = Eigen::VectorXd::Zero(L / 2 + 1);
  const int step = std::max(1, L / 2);
  CancelPoller poller(cancel, "Welch power");
  const double segment_units = static_cast<double>(x.rows() * L) * (std::log2(static_cast<double>(L)) + 3.0);
  for (Eigen::Index s = 0; s + L <= N; s += step) {
    poller.work(segment_units);
    const Eigen::MatrixXcd X = segment_fft(x, s, L, win, fft);
    for (int k = 0; k <= L / 2; ++k) p(k) += X.col(k).squaredNorm();
  }
  if (f) {
    f->resize(L / 2 + 1);
    for (int k = 0; k <= L / 2; ++k) (*f)(k) = k / (L * dt);
  }
  return p;
}

WelchResult estimate_frf(const Dataset& data, const WelchOptions& options, const CancelToken* cancel) {
  WelchResult res;
  if (!check_options(options, &res)) return res;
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
  CancelPoller poller(cancel, "Welch segments");
  // The FFTs of the segment's channels, and the bins' cross-spectra.
  const double segment_units = static_cast<double>((q + 2 * m) * L) * (std::log2(static_cast<double>(L)) + 2.0) +
                               4.0 * bins * static_cast<double>((q + 2 * m) * m + q);
  for (Eigen::Index s = 0; s + L <= N; s += step) {
    poller.work(segment_units);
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

// ---- FRF errors ----------------------------------------------------------------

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

}  // namespace loopid
