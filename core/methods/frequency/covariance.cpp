// frequency_fit_covariance of core/methods/frequency.hpp: the sandwich
// covariance of an FRF fit from its own weighted least squares.
#include <algorithm>
#include <sstream>

#include "core/methods/frequency.hpp"
#include "core/methods/frequency/detail.hpp"
#include "core/okid/pem_passes.hpp"

namespace loopid {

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
  Eigen::MatrixXd Hr = Eigen::MatrixXd::Zero(r, r), Mr = Eigen::MatrixXd::Zero(r, r);
  for (Eigen::Index k = 0; k < F; ++k) {
    Eigen::VectorXd score = Eigen::VectorXd::Zero(r);
    const double wk = frequency_detail::weight(data, k);
    for (Eigen::Index c = 0; c < ch; ++c) {
      const Eigen::Index i = c / m, j = c % m;
      const double w = wk * (weights.empty() ? 1.0 : weights[static_cast<size_t>(k)](i, j));
      const std::complex<double> e = w * (G(c, k) - data.G[static_cast<size_t>(k)](i, j));
      const Eigen::RowVectorXcd row = w * grad.row(k * ch + c) * Z;
      const Eigen::RowVectorXd re = row.real(), im = row.imag();
      Hr += re.transpose() * re + im.transpose() * im;
      score += re.transpose() * e.real() + im.transpose() * e.imag();
    }
    Mr += score * score.transpose();
  }
  const double corr = static_cast<double>(residuals) / static_cast<double>(residuals - r);
  if (!restricted_factor(Z, Hr, Mr, corr, &out)) return out;
  std::ostringstream s;
  s << "sandwich covariance of the FRF fit's A, B, C" << (with_feedthrough ? ", D" : "") << " (" << r
    << " parameters free of the state basis) from its weighted least squares on " << F
    << " frequencies (errors independent across frequencies)";
  if (out.undetermined.cols() > 0)
    s << "; " << out.undetermined.cols() << " direction(s) not determined by the data: the quantities that move "
      << "along them have an infinite std";
  out.message = s.str();
  out.status = Status::kSuccess;
  return out;
}

}  // namespace loopid
