#pragma once
/// \file pem_passes.hpp
/// Internal to the prediction-error refinement (core/okid/pem.hpp): the
/// parameter layout and the passes over the data that the Levenberg–Marquardt
/// driver (pem.cpp) calls — the predictor with its sensitivity Jacobian
/// (pem_jacobian.cpp), the cost alone and the adjoint gradient
/// (pem_passes.cpp). Not part of the public interface.

#include <Eigen/Dense>

#include "core/model/dataset.hpp"
#include "core/model/state_space.hpp"
#include "core/model/status.hpp"

namespace loopid {
namespace pem_detail {

/// Parameter vector θ = [vec A; vec B; vec C; vec K; vec D (when estimated);
/// x̂(0)] (column-major), as offsets a … x0 into it.
struct Layout {
  Eigen::Index n, m, q, a, b, c, k, d, x0, total;
  Layout(Eigen::Index n_, Eigen::Index m_, Eigen::Index q_, bool with_d) : n(n_), m(m_), q(q_) {
    a = 0;
    b = a + n * n;
    c = b + n * m;
    k = c + q * n;
    d = k + n * q;
    x0 = d + (with_d ? q * m : 0);
    total = x0 + n;
  }
  bool with_d() const { return x0 > d; }
};

/// θ from the model and x̂(0), and back (unpack leaves D alone without it in the layout).
Eigen::VectorXd pack(const StateSpace& s, const Eigen::VectorXd& x0, const Layout& l);
void unpack(const Eigen::VectorXd& t, const Layout& l, StateSpace* s, Eigen::VectorXd* x0);

/// Spectral radius of the predictor A − K C (+inf when not finite).
double predictor_radius(const StateSpace& s);

/// One pass: cost, and (when H, g are given) the Gauss–Newton matrix JᵀJ and
/// gradient Jᵀ(W e) from the sensitivity recursion. The sensitivities are
/// row-major (one contiguous row per state or output over all parameters) and
/// updated row by row (combine_rows): the products are n × n times n × P with P ≫ n,
/// where a blocked matrix product costs more in packing than in arithmetic.
/// Jᵀ is stored column by column (one column per weighted output sample), in
/// `jt` when given (kept between passes: P × N q doubles, whose fresh pages
/// would be faulted in again on every pass). `weighted_errors` (may be null)
/// gets W e of the counted samples, q per sample, in the order of Jᵀ's columns.
double predictor_pass(const StateSpace& s, const Eigen::VectorXd& x0, const Dataset& data, const Eigen::VectorXd& w,
                      Eigen::Index transient, const Layout* layout, Eigen::MatrixXd* H, Eigen::VectorXd* g,
                      const CancelToken* cancel = nullptr, int threads = 1, Eigen::MatrixXd* jt = nullptr,
                      Eigen::VectorXd* weighted_errors = nullptr);

/// Output weights: the inverse RMS of the one-step error of `s` from x̂(0) = 0
/// per output over the first N samples of `d` (deviation signals), leaving
/// out the first quarter, where x̂(0) = 0 is still felt; 1 where the RMS is 0.
Eigen::VectorXd output_weights(const StateSpace& s, const Dataset& d, Eigen::Index N, const CancelToken* cancel);

/// The first `count` samples as deviation signals (the operating point removed).
Dataset head(const Dataset& data, Eigen::Index count, const DetrendInfo* op);

/// The cost of predictor_pass without the Jacobian, over blocks of samples
/// (BlockPredictor), from x̂(0) = x0 (empty: zero); the operating point `op`
/// is removed on the fly. Samples [begin, begin + count) of `data` (count <
/// 0: to the end), the first `transient` of them run but not counted.
double cost_pass(const StateSpace& s, const Eigen::VectorXd& x0, const Dataset& data, const Eigen::VectorXd& w,
                 const DetrendInfo* op, const CancelToken* cancel, Eigen::Index begin = 0, Eigen::Index count = -1,
                 Eigen::Index transient = 0);

/// Cost and gradient over samples [begin, begin + count) of `data`, predicted
/// from x̂ = x_start (empty: 0) with the first `transient` samples run but
/// not counted (a warm-up: their errors inject nothing, μ = Kᵀλ there), by the adjoint of the innovations predictor. With
/// V = ½ Σ_k ‖W e(k)‖², x̂(k+1) = A x̂(k) + B u(k) + K e(k),
/// e(k) = y(k) − C x̂(k) − D u(k), the multipliers run backwards from λ(N) = 0:
///   μ(k) = W² e(k) + Kᵀ λ(k+1),   λ(k) = Aᵀ λ(k+1) − Cᵀ μ(k) = Āᵀ λ(k+1) − Cᵀ W² e(k),
/// and ∂V/∂A = Σ λ(k+1) x̂(k)ᵀ, ∂V/∂B = Σ λ(k+1) u(k)ᵀ, ∂V/∂K = Σ λ(k+1) e(k)ᵀ,
/// ∂V/∂C = −Σ μ(k) x̂(k)ᵀ, ∂V/∂D = −Σ μ(k) u(k)ᵀ: the entries of θ before x̂(0)
/// of predictor_pass's gradient, at O(n²) per sample instead of O(n·P). The
/// forward pass keeps the state at the start of each block of samples only;
/// the backward pass recomputes a block's states from it. `gradient` gets
/// the sum over the samples (layout.x0 entries); returns the cost as
/// cost_pass does (the mean of ‖W e‖² over samples and outputs).
double adjoint_pass(const StateSpace& s, const Dataset& data, const Eigen::VectorXd& w, const DetrendInfo* op,
                    const Layout& layout, Eigen::Index begin, Eigen::Index count, Eigen::VectorXd* gradient,
                    const CancelToken* cancel, const Eigen::VectorXd& x_start = Eigen::VectorXd(),
                    Eigen::Index transient = 0);

}  // namespace pem_detail
}  // namespace loopid
