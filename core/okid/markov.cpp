#include "core/okid/markov.hpp"

#include "core/model/status.hpp"

namespace loopid {

MarkovParameters recover_markov(const ArxResult& arx, int count) {
  LOOPID_THROW_UNLESS(arx.status == Status::kSuccess,
                      std::string("the ARX fit has status ") + to_string(arx.status) + ", not success");
  LOOPID_THROW_UNLESS(count >= 1, "count = " + std::to_string(count) + ", must be >= 1");
  const int p = arx.markov_order, m = arx.num_inputs, q = arx.num_outputs;
  MarkovParameters mp;
  mp.system.assign(count + 1, Eigen::MatrixXd::Zero(q, m));
  mp.kalman.assign(count + 1, Eigen::MatrixXd::Zero(q, q));
  mp.system[0] = arx.D;
  // Y_k = α_k + Σ_{i=1..min(k,p)} β_i Y_{k−i};   Z_k = β_k + Σ_{i=1..min(k−1,p)} β_i Z_{k−i}.
  for (int k = 1; k <= count; ++k) {
    Eigen::MatrixXd Y = k <= p ? arx.alpha[k - 1] : Eigen::MatrixXd::Zero(q, m);
    Eigen::MatrixXd Z = k <= p ? arx.beta[k - 1] : Eigen::MatrixXd::Zero(q, q);
    for (int i = 1; i <= std::min(k, p); ++i) Y.noalias() += arx.beta[i - 1] * mp.system[k - i];
    for (int i = 1; i <= std::min(k - 1, p); ++i) Z.noalias() += arx.beta[i - 1] * mp.kalman[k - i];
    mp.system[k] = Y;
    mp.kalman[k] = Z;
  }
  if (arx.has_feedback) {
    mp.controller.assign(count + 1, Eigen::MatrixXd::Zero(m, m));
    mp.controller_kalman.assign(count + 1, Eigen::MatrixXd::Zero(m, q));
    // W_k = d_k + Σ_{i=1..min(k,p)} c_i Y_{k−i};   X_k = c_k + Σ_{i=1..min(k−1,p)} c_i Z_{k−i}.
    for (int k = 1; k <= count; ++k) {
      Eigen::MatrixXd W = k <= p ? arx.d[k - 1] : Eigen::MatrixXd::Zero(m, m);
      Eigen::MatrixXd X = k <= p ? arx.c[k - 1] : Eigen::MatrixXd::Zero(m, q);
      for (int i = 1; i <= std::min(k, p); ++i) W.noalias() += arx.c[i - 1] * mp.system[k - i];
      for (int i = 1; i <= std::min(k - 1, p); ++i) X.noalias() += arx.c[i - 1] * mp.kalman[k - i];
      mp.controller[k] = W;
      mp.controller_kalman[k] = X;
    }
  }
  return mp;
}

}  // namespace loopid
