// frequency_fit_covariance of core/methods/frequency.hpp: the sandwich
// covariance of an FRF fit from its own weighted least squares.
#include <algorithm>
#include <vector>
#include <sstream>

#include "core/methods/frequency.hpp"
#include "core/methods/frequency/detail.hpp"
#include "core/okid/pem_passes.hpp"

namespace loopid {

namespace {
/// W: the error variance of a frequency is pooled over its 2W + 1 nearest.
constexpr Eigen::Index kPooledFrequencies = 10;
}  // namespace

ParameterCovariance frequency_fit_covariance(const FrequencyData& data, const std::vector<Eigen::MatrixXd>& weights,
                                            const StateSpace& fitted, bool with_feedthrough) {
  ParameterCovariance out;
  out.form = CovarianceForm::kSandwich;
  out.with_feedthrough = with_feedthrough;
  StateSpace model = fitted;
  const Eigen::Index n = model.order(), q = model.num_outputs(), m = model.num_inputs(), F = data.f.size(), ch = q * m;
  model.K = Eigen::MatrixXd::Zero(n, q);  // no noise model: not a parameter of the fit
  out.model = model;
  out.x0 = Eigen::VectorXd::Zero(n);
  const pem_detail::Layout l(n, m, q, with_feedthrough);
  out.parameters = l.total;
  out.samples = out.window = F;
  // The basis-free directions among A, B, C, D: the similarity tangent has
  // no K or x̂(0) part here (both zero), so the complement is those axes plus
  // the A, B, C, D complement, which zeroing their rows leaves orthonormal.
  Eigen::MatrixXd Z = basis_free_directions(model, out.x0, with_feedthrough);
  Z.middleRows(l.k, n * q).setZero();
  Z.bottomRows(n).setZero();
  Eigen::JacobiSVD<Eigen::MatrixXd> svd(Z, Eigen::ComputeThinU);
  Eigen::Index r = 0;
  while (r < svd.singularValues().size() && svd.singularValues()(r) > 0.5) ++r;
  Z = svd.matrixU().leftCols(r);
  const Eigen::Index residuals = 2 * ch * F;
  if (residuals <= r) {
    out.status = Status::kNotEnoughData;
    out.message = "fewer FRF values than parameters";
    return out;
  }
  Eigen::MatrixXcd G;
  const Eigen::MatrixXcd grad = frequency_response_gradient(model, l, data.f, &G);
  // Per frequency k the weighted residual e_k (Re, Im of each channel) and
  // its rows J_k of the real Jacobian in the basis-free coordinates.
  std::vector<Eigen::MatrixXd> Jk(static_cast<size_t>(F), Eigen::MatrixXd(2 * ch, r));
  std::vector<Eigen::VectorXd> ek(static_cast<size_t>(F), Eigen::VectorXd(2 * ch));
  Eigen::MatrixXd Hr = Eigen::MatrixXd::Zero(r, r), Mr = Eigen::MatrixXd::Zero(r, r);
  for (Eigen::Index k = 0; k < F; ++k) {
    const double wk = frequency_detail::weight(data, k);
    Eigen::MatrixXd& J = Jk[static_cast<size_t>(k)];
    Eigen::VectorXd& e = ek[static_cast<size_t>(k)];
    for (Eigen::Index c = 0; c < ch; ++c) {
      const Eigen::Index i = c / m, j = c % m;
      const double w = wk * (weights.empty() ? 1.0 : weights[static_cast<size_t>(k)](i, j));
      const std::complex<double> ec = w * (G(c, k) - data.G[static_cast<size_t>(k)](i, j));
      const Eigen::RowVectorXcd row = w * grad.row(k * ch + c) * Z;
      J.row(2 * c) = row.real();
      J.row(2 * c + 1) = row.imag();
      e(2 * c) = ec.real();
      e(2 * c + 1) = ec.imag();
    }
    Hr.noalias() += J.transpose() * J;
  }
  // The meat Σ_k J_kᵀ diag(σ²_k) J_k with each frequency's error variance
  // σ²_k,c (per channel, Re and Im alike) pooled over the 2W + 1 nearest
  // frequencies: robust to errors whose variance changes along the band
  // (an H1 estimate's with the coherence), and stable where the fit rests
  // on a few frequencies (a lightly damped mode whose resonance falls
  // between two grid points): there the scores of those frequencies alone
  // made intervals 1.7 times too narrow (Monte-Carlo, 60 draws). The
  // residuals first have each frequency's leverage undone (HC2): the fit
  // pulls the residual of a frequency it leans on towards zero, by I − P_k,
  // P_k = J_k H⁺ J_kᵀ.
  Eigen::JacobiSVD<Eigen::MatrixXd> hs(Hr, Eigen::ComputeFullU | Eigen::ComputeFullV);
  Eigen::VectorXd hinv = hs.singularValues();
  for (Eigen::Index i = 0; i < hinv.size(); ++i)
    hinv(i) = hinv(i) > 1e-12 * hs.singularValues()(0) ? 1.0 / hinv(i) : 0.0;
  const Eigen::MatrixXd Hplus = hs.matrixV() * hinv.asDiagonal() * hs.matrixU().transpose();
  Eigen::MatrixXd sq(ch, F);  // leverage-corrected squared error per channel (Re² + Im²) / 2
  for (Eigen::Index k = 0; k < F; ++k) {
    const Eigen::MatrixXd& J = Jk[static_cast<size_t>(k)];
    const Eigen::MatrixXd B = Eigen::MatrixXd::Identity(2 * ch, 2 * ch) - J * Hplus * J.transpose();
    Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> es(0.5 * (B + B.transpose()));
    const Eigen::VectorXd lam = es.eigenvalues().cwiseMax(1e-4);  // a leverage of 1 - 1e-4 at most
    const Eigen::VectorXd e = es.eigenvectors() *
                              (lam.cwiseSqrt().cwiseInverse().asDiagonal() *
                               (es.eigenvectors().transpose() * ek[static_cast<size_t>(k)]));
    for (Eigen::Index c = 0; c < ch; ++c) sq(c, k) = 0.5 * (e(2 * c) * e(2 * c) + e(2 * c + 1) * e(2 * c + 1));
  }
  const Eigen::Index W = kPooledFrequencies;
  for (Eigen::Index k = 0; k < F; ++k) {
    const Eigen::Index a = std::max<Eigen::Index>(0, std::min(k - W, F - 1 - 2 * W)), b = std::min(F - 1, a + 2 * W);
    const Eigen::VectorXd var = sq.middleCols(a, b - a + 1).rowwise().mean();
    const Eigen::MatrixXd& J = Jk[static_cast<size_t>(k)];
    for (Eigen::Index c = 0; c < ch; ++c)
      Mr.noalias() += var(c) * (J.row(2 * c).transpose() * J.row(2 * c) + J.row(2 * c + 1).transpose() * J.row(2 * c + 1));
  }
  const double corr = 1.0;  // the leverage correction replaces the degrees-of-freedom factor
  if (!restricted_factor(Z, Hr, Mr, corr, &out)) return out;
  std::ostringstream s;
  s << "sandwich covariance of the FRF fit's A, B, C" << (with_feedthrough ? ", D" : "") << " (" << r
    << " parameters free of the state basis) from its weighted least squares on " << F
    << " frequencies (errors independent across frequencies, their variance per channel pooled over the " << 2 * kPooledFrequencies + 1 << " nearest, each frequency's leverage undone)";
  if (out.undetermined.cols() > 0)
    s << "; " << out.undetermined.cols() << " direction(s) not determined by the data: the quantities that move "
      << "along them have an infinite std";
  out.message = s.str();
  out.status = Status::kSuccess;
  return out;
}

}  // namespace loopid
