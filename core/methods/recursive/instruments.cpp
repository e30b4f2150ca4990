// The instrumental-variable stages of core/methods/recursive.hpp: the
// instrument basis z from a signal independent of the noise, the stage-1
// projection ζ_i = Γ_i z (two-stage least squares) and the stage-2 refined IV
// of all outputs with the VAR whitening of the residual.
#include <algorithm>
#include <cmath>
#include <sstream>

#include "core/methods/recursive.hpp"
#include "core/methods/recursive/regressors.hpp"

namespace loopid::recursive_detail {

namespace {

/// Samples per block of the Gram sums (bounds the work between checkpoints).
constexpr Eigen::Index kBlock = 512;

/// Σ_k a(k) b(k)ᵀ over the columns [start, N) of a (ra × N) and b (rb × N), in blocks.
Eigen::MatrixXd cross_sum(const Eigen::MatrixXd& a, const Eigen::MatrixXd& b, Eigen::Index start, CancelPoller& poller) {
  Eigen::MatrixXd s = Eigen::MatrixXd::Zero(a.rows(), b.rows());
  for (Eigen::Index k = start; k < a.cols(); k += kBlock) {
    const Eigen::Index len = std::min(kBlock, a.cols() - k);
    poller.work(static_cast<double>(a.rows() * b.rows() * len));
    s.noalias() += a.middleCols(k, len) * b.middleCols(k, len).transpose();
  }
  return s;
}

/// Solves the symmetric positive semi-definite G x = b (diagonal scaling,
/// complete orthogonal decomposition: the minimum-norm solution when singular).
Eigen::MatrixXd gram_solve(const Eigen::MatrixXd& G, const Eigen::MatrixXd& b) {
  Eigen::VectorXd sc = G.diagonal().cwiseAbs().cwiseSqrt();
  for (Eigen::Index j = 0; j < sc.size(); ++j)
    if (!(sc(j) > 0)) sc(j) = 1.0;
  const Eigen::MatrixXd Gs = sc.cwiseInverse().asDiagonal() * G * sc.cwiseInverse().asDiagonal();
  Eigen::CompleteOrthogonalDecomposition<Eigen::MatrixXd> cod(Gs);
  cod.setThreshold(1e-12);
  return sc.cwiseInverse().asDiagonal() * cod.solve(Eigen::MatrixXd(sc.cwiseInverse().asDiagonal() * b));
}

/// The residual v(k) = [y_i(k) − φ_i(k)ᵀθ_i] (q × N; zero before `start`).
Eigen::MatrixXd residual(const FreeRegressors& reg, const Eigen::MatrixXd& y, const std::vector<Eigen::VectorXd>& theta,
                         Eigen::Index start) {
  Eigen::MatrixXd v = Eigen::MatrixXd::Zero(y.rows(), y.cols());
  const Eigen::Index rows = y.cols() - start;
  for (Eigen::Index i = 0; i < y.rows(); ++i)
    v.row(i).tail(rows) =
        y.row(i).tail(rows) - theta[static_cast<std::size_t>(i)].transpose() * reg.phi[static_cast<std::size_t>(i)].rightCols(rows);
  return v;
}

/// The VAR(p) whitening filter of v over [start, N): the coefficients [A_1 … A_p]
/// (q × qp) and the Cholesky factor L of the innovation covariance; false when
/// that covariance is singular (relative to the variance of v) or v is at
/// round-off (rms below 1e−9 of `y_rms`).
bool fit_whitening(const Eigen::MatrixXd& v, Eigen::Index start, int p, double y_rms, CancelPoller& poller,
                   Eigen::MatrixXd* Acoef, Eigen::MatrixXd* L) {
  const Eigen::Index q = v.rows(), N = v.cols(), first = start + p;
  if (N - first < 4 * q * p + 10) return false;
  Eigen::MatrixXd G = Eigen::MatrixXd::Zero(q * p, q * p), b = Eigen::MatrixXd::Zero(q * p, q);
  Eigen::VectorXd lagged(q * p);
  CancelStride stride(poller, static_cast<double>(q * p * (q * p + q)));
  for (Eigen::Index k = first; k < N; ++k) {
    stride.at(k - first);
    for (int s = 1; s <= p; ++s) lagged.segment((s - 1) * q, q) = v.col(k - s);
    G.selfadjointView<Eigen::Lower>().rankUpdate(lagged);
    b.noalias() += lagged * v.col(k).transpose();
  }
  G = G.selfadjointView<Eigen::Lower>();
  *Acoef = gram_solve(G, b).transpose();
  Eigen::MatrixXd S = Eigen::MatrixXd::Zero(q, q);
  const double v2 = v.rightCols(N - first).squaredNorm() / static_cast<double>((N - first) * q);
  for (Eigen::Index k = first; k < N; ++k) {
    stride.at(k - first);
    for (int s = 1; s <= p; ++s) lagged.segment((s - 1) * q, q) = v.col(k - s);
    const Eigen::VectorXd e = v.col(k) - *Acoef * lagged;
    S.noalias() += e * e.transpose();
  }
  S /= static_cast<double>(N - first);
  Eigen::LLT<Eigen::MatrixXd> llt(S);
  // Round-off residuals (noise-free data, the fit exact already): nothing to whiten.
  if (llt.info() != Eigen::Success || !(std::sqrt(v2) > 1e-9 * y_rms)) return false;
  *L = llt.matrixL();
  return L->diagonal().minCoeff() > 1e-7 * std::sqrt(v2) && Acoef->allFinite();
}

/// W(q)[e_i x](k) = L⁻¹ (e_i x(k) − Σ_s A_s[:, i] x(k − s)) for k in [k0, k0 + len): q × len,
/// x the row `row` of X (read in place).
Eigen::MatrixXd whiten_channel(const Eigen::MatrixXd& Acoef, const Eigen::MatrixXd& Linv, int i, const Eigen::MatrixXd& X,
                               Eigen::Index row, Eigen::Index k0, Eigen::Index len) {
  const Eigen::Index q = Acoef.rows();
  const int p = static_cast<int>(Acoef.cols() / q);
  Eigen::MatrixXd out = Eigen::MatrixXd::Zero(q, len);
  out.row(i) = X.row(row).segment(k0, len);
  for (int s = 1; s <= p; ++s) out.noalias() -= Acoef.col((s - 1) * q + i) * X.row(row).segment(k0 - s, len);
  return Linv * out;
}

}  // namespace

Eigen::MatrixXd instrument_basis(const Eigen::MatrixXd& s, const std::vector<double>& alpha_poles, int lags,
                                 bool offset, const CancelToken* cancel) {
  const Eigen::Index ms = s.rows(), N = s.cols();
  const Eigen::VectorXd alpha = poly_from_roots(alpha_poles);
  const int nbar = static_cast<int>(alpha_poles.size());
  CancelPoller poller(cancel, "recursive instrument basis");
  Eigen::MatrixXd sf(ms, N);
  for (Eigen::Index c = 0; c < ms; ++c) {
    poller.work(static_cast<double>(N * (nbar + 1)));
    for (Eigen::Index k = 0; k < N; ++k) {
      double v = s(c, k);
      for (int j = 1; j <= nbar && j <= k; ++j) v -= alpha(j) * sf(c, k - j);
      sf(c, k) = v;
    }
  }
  Eigen::MatrixXd z = Eigen::MatrixXd::Zero(ms * lags + (offset ? 1 : 0), N);
  for (Eigen::Index c = 0; c < ms; ++c)
    for (int l = 1; l <= lags; ++l) {
      poller.work(static_cast<double>(N));
      if (N > l) z.row(c * lags + l - 1).tail(N - l) = sf.row(c).head(N - l);
    }
  if (offset) z.row(z.rows() - 1).setOnes();
  return z;
}

std::vector<Eigen::MatrixXd> projected_instruments(const FreeRegressors& reg, const Eigen::MatrixXd& z, Eigen::Index start,
                                                   const CancelToken* cancel) {
  CancelPoller poller(cancel, "recursive instrument projection");
  const Eigen::MatrixXd Gzz = cross_sum(z, z, start, poller);
  std::vector<Eigen::MatrixXd> zeta;
  for (const Eigen::MatrixXd& phi : reg.phi) {
    const Eigen::MatrixXd Gzphi = cross_sum(z, phi, start, poller);  // Σ z φᵀ
    const Eigen::MatrixXd Gamma = gram_solve(Gzz, Gzphi).transpose();  // d_i × n_z
    Eigen::MatrixXd zi(phi.rows(), phi.cols());
    for (Eigen::Index k = 0; k < z.cols(); k += kBlock) {
      const Eigen::Index len = std::min(kBlock, z.cols() - k);
      poller.work(static_cast<double>(Gamma.size() * len));
      zi.middleCols(k, len).noalias() = Gamma * z.middleCols(k, len);
    }
    zeta.push_back(std::move(zi));
  }
  return zeta;
}

std::vector<Eigen::MatrixXd> tracking_instruments(const FreeRegressors& reg, const Eigen::MatrixXd& z, Eigen::Index start,
                                                  double memory, const std::vector<Eigen::MatrixXd>& global,
                                                  const CancelToken* cancel) {
  CancelPoller poller(cancel, "recursive tracking instruments");
  const Eigen::Index N = z.cols(), rows = N - start;
  const double lambda = 1.0 - 1.0 / memory;
  const Eigen::Index every = std::max<Eigen::Index>(1, static_cast<Eigen::Index>(memory / 40.0));
  const double prior = memory / static_cast<double>(std::max<Eigen::Index>(1, rows));
  Eigen::MatrixXd Szz = prior * cross_sum(z, z, start, poller);
  std::vector<Eigen::MatrixXd> Szphi, zeta = global;
  for (const Eigen::MatrixXd& phi : reg.phi) Szphi.push_back(prior * cross_sum(z, phi, start, poller));
  const std::size_t q = reg.phi.size();
  for (Eigen::Index k = start; k < N; k += every) {
    const Eigen::Index len = std::min(every, N - k);
    poller.work(static_cast<double>(Szz.size() * (Szz.rows() + 2 * len)));
    // ζ over the block from the sums of the samples before it.
    Eigen::MatrixXd weights(1, len);
    for (Eigen::Index j = 0; j < len; ++j) weights(0, j) = std::pow(lambda, static_cast<double>(len - 1 - j));
    const Eigen::MatrixXd zb = z.middleCols(k, len);
    const Eigen::MatrixXd zw = zb.array().rowwise() * weights.row(0).array();
    const double decay = std::pow(lambda, static_cast<double>(len));
    // One factorisation of S_zz for every output: [Γ_1ᵀ … Γ_qᵀ] = S_zz⁺ [S_zφ,1 … S_zφ,q].
    Eigen::MatrixXd rhs(Szz.rows(), reg.parameters());
    for (std::size_t i = 0, at = 0; i < q; at += static_cast<std::size_t>(Szphi[i].cols()), ++i)
      rhs.middleCols(static_cast<Eigen::Index>(at), Szphi[i].cols()) = Szphi[i];
    const Eigen::MatrixXd gammas = gram_solve(Szz, rhs);
    for (std::size_t i = 0, at = 0; i < q; at += static_cast<std::size_t>(Szphi[i].cols()), ++i) {
      zeta[i].middleCols(k, len).noalias() =
          gammas.middleCols(static_cast<Eigen::Index>(at), Szphi[i].cols()).transpose() * zb;  // Γ_i z
      Szphi[i] = decay * Szphi[i] + zw * reg.phi[i].middleCols(k, len).transpose();
    }
    Szz = decay * Szz + zw * zb.transpose();
  }
  return zeta;
}

FeedbackLaw fit_feedback_law(const Eigen::MatrixXd& u, const Eigen::MatrixXd& r, const Eigen::MatrixXd& y, int lags,
                             Eigen::Index start, const CancelToken* cancel) {
  const Eigen::Index m = u.rows(), q = y.rows(), N = u.cols();
  const Eigen::Index w = lags * (2 * m + q) + q;
  FeedbackLaw law;
  law.lags = lags;
  const Eigen::Index first = std::max<Eigen::Index>(start, lags);
  if (N - first < 2 * w + 10) return law;
  const Eigen::MatrixXd uf = u - r;
  CancelPoller poller(cancel, "recursive feedback law");
  CancelStride stride(poller, static_cast<double>(w * (w + m)));
  Eigen::MatrixXd G = Eigen::MatrixXd::Zero(w, w), b = Eigen::MatrixXd::Zero(w, m);
  Eigen::VectorXd x(w);
  auto regressor = [&](Eigen::Index k) {
    for (int s = 1; s <= lags; ++s) {
      const Eigen::Index at = (s - 1) * (2 * m + q);
      x.segment(at, m) = uf.col(k - s);
      x.segment(at + m, m) = u.col(k - s);
      x.segment(at + 2 * m, q) = y.col(k - s);
    }
    x.tail(q) = y.col(k);
  };
  for (Eigen::Index k = first; k < N; ++k) {
    stride.at(k - first);
    regressor(k);
    G.selfadjointView<Eigen::Lower>().rankUpdate(x);
    b.noalias() += x * uf.col(k).transpose();
  }
  G = G.selfadjointView<Eigen::Lower>();
  law.coefficients = gram_solve(G, b).transpose();
  double rss = 0.0, total = 0.0;
  for (Eigen::Index k = first; k < N; ++k) {
    stride.at(k - first);
    regressor(k);
    rss += (uf.col(k) - law.coefficients * x).squaredNorm();
    total += uf.col(k).squaredNorm();
  }
  law.relative_residual = total > 0 ? std::sqrt(rss / total) : 1.0;
  law.exact = law.coefficients.allFinite() && law.relative_residual < 1e-6;
  return law;
}

bool simulate_noise_free(const StateSpace& model, const FeedbackLaw* law, const Eigen::MatrixXd& s, double y_rms,
                         Eigen::MatrixXd* u0, Eigen::MatrixXd* y0, const CancelToken* cancel) {
  const Eigen::Index n = model.A.rows(), m = model.B.cols(), q = model.C.rows(), N = s.cols();
  u0->setZero(m, N);
  y0->setZero(q, N);
  Eigen::MatrixXd uf0 = Eigen::MatrixXd::Zero(m, N);
  Eigen::VectorXd x = Eigen::VectorXd::Zero(n);
  const double bound = 1e6 * std::max(y_rms, 1e-300);
  const int p = law != nullptr ? law->lags : 0;
  CancelPoller poller(cancel, "recursive noise-free simulation");
  CancelStride stride(poller, static_cast<double>(n * (n + m) + q * n + (law ? m * (p * (2 * m + q) + q) : 0)));
  for (Eigen::Index k = 0; k < N; ++k) {
    stride.at(k);
    y0->col(k) = model.C * x;
    Eigen::VectorXd f = Eigen::VectorXd::Zero(m);
    if (law != nullptr) {
      const Eigen::MatrixXd& c = law->coefficients;
      for (int l = 1; l <= p && l <= k; ++l) {
        const Eigen::Index at = (l - 1) * (2 * m + q);
        f.noalias() += c.middleCols(at, m) * uf0.col(k - l) + c.middleCols(at + m, m) * u0->col(k - l) +
                       c.middleCols(at + 2 * m, q) * y0->col(k - l);
      }
      f.noalias() += c.rightCols(q) * y0->col(k);
    }
    uf0.col(k) = f;
    u0->col(k) = s.col(k) + f;
    x = model.A * x + model.B * u0->col(k);
    if (!(y0->col(k).cwiseAbs().maxCoeff() < bound)) return false;
  }
  return true;
}

int refine_instruments(const FreeRegressors& reg, std::vector<Eigen::MatrixXd> zeta, const Eigen::MatrixXd& y,
                       Eigen::Index start, int order, int passes,
                       const std::function<bool(const std::vector<Eigen::VectorXd>&, std::vector<Eigen::MatrixXd>*)>& instruments,
                       std::vector<Eigen::VectorXd>* theta, std::string* rule, const CancelToken* cancel) {
  const Eigen::Index q = y.rows(), N = y.cols();
  const Eigen::Index d = reg.parameters();
  const Eigen::Index first = start + order;  // the first sample with p past residuals
  CancelPoller poller(cancel, "recursive refined instruments");
  const double y_rms = std::sqrt(y.rightCols(N - start).squaredNorm() / static_cast<double>(q * (N - start)));
  std::ostringstream why;
  int done = 0;
  for (int pass = 0; pass < passes; ++pass) {
    Eigen::MatrixXd Acoef, L;
    if (!fit_whitening(residual(reg, y, *theta, start), start, order, y_rms, poller, &Acoef, &L)) {
      why << "stage 2 stopped before pass " << pass + 1
          << ": the residual covariance is singular (noise-free data) or the record too short for the VAR";
      break;
    }
    if (instruments) instruments(*theta, &zeta);
    const Eigen::MatrixXd Linv = L.triangularView<Eigen::Lower>().solve(Eigen::MatrixXd::Identity(q, q));
    Eigen::MatrixXd H = Eigen::MatrixXd::Zero(d, d);
    Eigen::VectorXd g = Eigen::VectorXd::Zero(d);
    Eigen::MatrixXd Psi(d, 0), Xi(d, 0);
    for (Eigen::Index k = first; k < N; k += kBlock) {
      const Eigen::Index len = std::min(kBlock, N - k);
      poller.work(static_cast<double>(d * q * len * (2 * order + 2 + d)));
      Psi.resize(d, q * len);
      Xi.resize(d, q * len);
      Eigen::MatrixXd yw = Eigen::MatrixXd::Zero(q, len);
      Eigen::Index row = 0;
      for (Eigen::Index i = 0; i < q; ++i) {
        yw += whiten_channel(Acoef, Linv, static_cast<int>(i), y, i, k, len);
        const Eigen::MatrixXd& phi = reg.phi[static_cast<std::size_t>(i)];
        const Eigen::MatrixXd& zi = zeta[static_cast<std::size_t>(i)];
        for (Eigen::Index j = 0; j < phi.rows(); ++j, ++row) {
          const Eigen::MatrixXd wp = whiten_channel(Acoef, Linv, static_cast<int>(i), phi, j, k, len);
          const Eigen::MatrixXd wz = whiten_channel(Acoef, Linv, static_cast<int>(i), zi, j, k, len);
          Psi.row(row) = Eigen::Map<const Eigen::RowVectorXd>(wp.data(), q * len);
          Xi.row(row) = Eigen::Map<const Eigen::RowVectorXd>(wz.data(), q * len);
        }
      }
      H.noalias() += Xi * Psi.transpose();
      g.noalias() += Xi * Eigen::Map<const Eigen::VectorXd>(yw.data(), q * len);
    }
    // Σ Ξᵀ Ψ is square but not symmetric: column-scaled full-pivot LU.
    Eigen::VectorXd sc = H.colwise().norm().transpose();
    for (Eigen::Index j = 0; j < sc.size(); ++j)
      if (!(sc(j) > 0)) sc(j) = 1.0;
    Eigen::FullPivLU<Eigen::MatrixXd> lu(H * sc.cwiseInverse().asDiagonal());
    const Eigen::VectorXd t = sc.cwiseInverse().asDiagonal() * lu.solve(g);
    if (!lu.isInvertible() || !t.allFinite()) {
      why << "stage 2 stopped at pass " << pass + 1 << ": the instrument cross moment is singular";
      break;
    }
    Eigen::Index at = 0;
    for (std::size_t i = 0; i < theta->size(); ++i) {
      const Eigen::Index di = reg.phi[i].rows();
      (*theta)[i] = t.segment(at, di);
      at += di;
    }
    ++done;
  }
  if (done == passes) why << passes << " pass(es) of the refined IV with the VAR(" << order << ") whitening of the residual";
  *rule = why.str();
  return done;
}

}  // namespace loopid::recursive_detail
