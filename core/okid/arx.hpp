#pragma once
/// \file arx.hpp
/// Observer (OKID) and observer/controller (OCID) ARX least squares.
///
/// OKID, seed eq. (18) of closed-loop-markov-recursions.txt and §7.1 of
/// okid-ocid-ssfd-notes.txt: with v(k) = [u(k); y(k)] and the regressor
/// φ(k) = [u(k); 1; v(k−1); …; v(k−p)] (length m + 1 + p(m+q)), k = p … N−1,
///   y(k) = D u(k) + c_y + Σ_{i=1..p} ( α_i u(k−i) + β_i y(k−i) ) + ε(k),
/// α_i = C Ā^{i−1}(B − K D), β_i = C Ā^{i−1} K, Ā = A − K C.
///
/// OCID, seed eq. (19): the feedback signal as a second output with **no u(k)
/// term** (notes §8.3, D̄ = [D 0; 0 0]; docs/math.md):
///   u_f(k) = Σ_{i=1..p} ( d_i u(k−i) + c_i y(k−i) ) + η(k).
///
/// The normal equations are formed once for the largest Markov order
/// considered (Gram matrix of the column-scaled regressor) and factored by
/// Cholesky; because the regressor is nested in p, the residual covariance of
/// every p ≤ p_max follows from the same factor, which is how `markov_order`
/// auto is chosen (AIC by default, or BIC: `ArxOptions::criterion`). The
/// factorization stops at the first regressor column whose pivot falls below
/// `min_rcond` (a column that is numerically a combination of the previous
/// ones, as on noise-free data for p above the observability index); the
/// automatic choice then stays below that p. A
/// given p beyond it is solved by column-pivoted QR on the explicit
/// regressor, and the result says so (`solver`, `rank`, `message`).

#include <Eigen/Dense>
#include <string>
#include <vector>

#include "core/model/dataset.hpp"
#include "core/model/status.hpp"

namespace loopid {

/// Information criterion of the automatic Markov order: with M regression
/// rows, k = q·len parameters and Σ̂ the residual covariance,
/// AIC = M log det Σ̂ + 2k, BIC = M log det Σ̂ + k log M.
enum class InformationCriterion { kAic, kBic };
/// "aic", "bic".
const char* to_string(InformationCriterion criterion);
/// "aic" or "bic" → the criterion; false for anything else.
bool parse_information_criterion(const std::string& name, InformationCriterion* criterion);

struct ArxOptions {
  /// Observer (Markov) order p; 0 = choose by `criterion` (AIC by default) in
  /// [min_markov_order, max_markov_order]. >= 0.
  int markov_order = 0;
  /// Smallest p considered by the automatic choice; 0 = max(10, ceil(20 / q)),
  /// so that the ARX-implied order p·q leaves room above the plant order for
  /// the Hankel singular values to show a noise floor. Noise-free data lower
  /// it to where the regressor loses rank. >= 0.
  int min_markov_order = 0;
  /// Largest p considered by the automatic choice; further capped so that the
  /// number of regression rows is at least `samples_per_parameter` times the
  /// number of regressors (`arx_markov_order_limit`). >= max(1, min_markov_order).
  int max_markov_order = 60;
  /// Required ratio of rows N − p to regressors hd + p(m+q) of the automatic
  /// choice (hd: m for the u(k) term with feedthrough, 1 for the offset). A
  /// given p needs only N − p >= 2 (hd + p(m+q)). Finite, >= 1.
  double samples_per_parameter = 5.0;
  /// Also fit the feedback-signal regression (OCID). Needs u_f (or r and u).
  bool feedback_regression = false;
  /// Add a constant regressor (affine ARX) so operating-point offsets that
  /// remain after mean removal (a finite record's means are not the
  /// equilibrium) do not bias the Markov parameters.
  bool estimate_offset = true;
  /// Relative ridge on the scaled Gram matrix (λ·I added, unit diagonal
  /// scale). Finite, >= 0.
  double ridge = 0.0;
  /// Relative pivot threshold of the Cholesky factorization of the scaled Gram
  /// matrix (squared sine of the angle between a column and the span of the
  /// previous ones); below it the column counts as dependent. In [0, 1).
  double min_rcond = 1e-10;
  /// Criterion for automatic p: AIC (default: the truncation bias C Ā^p x
  /// matters more for the Markov parameters than BIC's parsimony admits) or BIC.
  InformationCriterion criterion = InformationCriterion::kAic;
  /// Threads for the Gram-matrix accumulation: 0 = automatic (the hardware
  /// threads, when the data span more than one 32768-sample chunk), 1 = the
  /// calling thread only (what a busy worker pool wants). The result does not
  /// depend on it: the chunks and the order of their reduction are fixed. >= 0.
  int threads = 0;

  /// True when every field is in its range; otherwise `why` (may be null)
  /// gets one message per violation, "markov_order = -3, must be >= 0",
  /// joined by "; ".
  bool is_valid(std::string* why) const;
};

/// Largest Markov order the automatic choice considers for `samples` samples
/// of `inputs` inputs and `outputs` outputs: the largest p with
/// N − p >= samples_per_parameter · (hd + p(m+q)), hd = m·estimate_feedthrough
/// + estimate_offset (may be below 1 for a short record).
int arx_markov_order_limit(Eigen::Index samples, int inputs, int outputs, const ArxOptions& options,
                           bool estimate_feedthrough = true);

struct ArxResult {
  Status status = Status::kNotRun;
  std::string message;
  int markov_order = 0;          ///< p used
  std::string markov_order_rule; ///< how p was chosen
  std::vector<std::pair<int, double>> markov_order_candidates;  ///< (p, criterion)
  int num_inputs = 0, num_outputs = 0;
  Eigen::MatrixXd D;              ///< q×m (zero when not estimated)
  Eigen::VectorXd offset;         ///< constant term of the y equation, q
  Eigen::VectorXd feedback_offset;  ///< constant term of the u_f equation, m
  std::vector<Eigen::MatrixXd> alpha;  ///< α_i, q×m, i = 1..p (index i−1)
  std::vector<Eigen::MatrixXd> beta;   ///< β_i, q×q
  bool has_feedback = false;
  std::vector<Eigen::MatrixXd> d;      ///< d_i, m×m (OCID)
  std::vector<Eigen::MatrixXd> c;      ///< c_i, m×q (OCID)
  Eigen::MatrixXd residual_covariance;          ///< of ε, q×q
  Eigen::MatrixXd feedback_residual_covariance; ///< of η, m×m
  int rank = 0;                   ///< numerical rank of the regressor
  int regressors = 0;             ///< columns of the regressor (y equation)
  /// Regression rows N − P, P the lags factored (p, or p + 1 with `rank_probe`).
  Eigen::Index rows = 0;
  /// Reciprocal condition estimate of the scaled Gram matrix at p, (min/max
  /// Cholesky pivot)²; 0 when solved by QR.
  double rcond = 0.0;
  std::string solver;             ///< "cholesky" or "qr"
  /// True when p was limited by the regressor losing rank (noise-free data):
  /// the observer is then deadbeat of minimal order.
  bool rank_limited = false;
  /// True when a given p was factored with one extra lag to probe for rank
  /// loss (the regression then has N − p − 1 rows).
  bool rank_probe = false;
  int threads = 0;                ///< threads used for the Gram accumulation
  /// R with R Rᵀ = G⁻¹, G = Σ φφᵀ of the y equation (regressors × regressors,
  /// lower-triangular times the column scaling): the coefficients of output
  /// i have covariance residual_covariance(i, i) R Rᵀ, and jointly
  /// Σ_ε ⊗ G⁻¹. Empty when the y equation was solved by QR (rank-deficient).
  Eigen::MatrixXd coefficient_root;
  int feedthrough_rows = 0, offset_rows = 0;  ///< leading regressor rows: u(k) (m or 0), the constant (1 or 0)
};

/// `arx` with its y-equation coefficients moved by `delta` (regressors × q,
/// in the regressor order [u(k); 1; u(k−1); y(k−1); …], so that the
/// coefficients of y_i move by delta.col(i)): D, the offset, α_i and β_i.
ArxResult perturbed_arx(const ArxResult& arx, const Eigen::MatrixXd& delta);

/// Normal equations of the ARX least squares over the rows k = P … N−1, with
/// the regressor φ(k) = [u(k) (if feedthrough); 1 (if offset); v(k−1); …;
/// v(k−P)], v = [u; y] (length hd + P(m+q), hd = m·feedthrough + offset):
///   G = Σ φφᵀ, PY = Σ φ yᵀ(k), PF = Σ φ u_fᵀ(k), YY = Σ y yᵀ, FF = Σ u_f u_fᵀ
/// (PF and FF empty when `uf` has no rows). Formed without the regressor
/// matrix: the lag-lag blocks of G are the lagged correlations
/// R_d = Σ_k v(k) v(k−d)ᵀ (d = 0 … P−1) plus the rows that enter and leave at
/// the edges, G_{i,i+d} = R_d + Σ_{s=P−i}^{P−1} v(s)v(s−d)ᵀ − Σ_{s=N−i}^{N−1} v(s)v(s−d)ᵀ,
/// so the cost is O(N (2m+q+1)(m+q) P) and the memory O(P(m+q)) per chunk.
/// The samples are split into fixed chunks summed in a fixed order, so the
/// result is the same for every `threads` (0 = automatic, see ArxOptions).
/// A non-empty `center` (m + q + rows of uf entries: u, y, u_f) is subtracted
/// from the signals as they are read, as if they had been centred first.
struct ArxNormalEquations {
  Eigen::MatrixXd G, PY, PF, YY, FF;
  Eigen::Index rows = 0;  ///< N − P
  int threads = 1;        ///< threads used
};
ArxNormalEquations arx_normal_equations(const Eigen::MatrixXd& u, const Eigen::MatrixXd& y, const Eigen::MatrixXd& uf,
                                        int P, bool feedthrough, bool offset, int threads = 0,
                                        const CancelToken* cancel = nullptr,
                                        const Eigen::VectorXd& center = Eigen::VectorXd());

/// Fits the OKID (and, with `options.feedback_regression`, OCID) ARX model
/// to `data` by least squares over the rows k = P … N−1.
///
/// \param data     u (m × N), y (q × N) and, for the feedback regression, u_f
///                 or r (u_f = u − r). Means are not removed here unless
///                 `center` is given.
/// \param options  Markov order (given or automatic), criterion, ridge, …
/// \param cancel   polled during the Gram accumulation and the factorization
///                 (may be null).
/// \param center   channel means (u_mean, y_mean, r_mean, uf_mean; may be
///                 null) subtracted from the signals on the fly: the same
///                 model as on the detrended copy, without making one.
/// \param estimate_feedthrough  estimate D (the u(k) term of the y
///                 equation); false: D = 0 exactly and no u(k) regressor.
/// \return the coefficients α_i, β_i (and d_i, c_i), D, the offsets, the p
///         used and how it was chosen, and the residual covariances. status:
///  - kSuccess;
///  - kInvalidInput: `options` invalid (the message of `is_valid`), no input
///    or no output channel, or the feedback regression without u_f (or r and u);
///  - kNoExcitation: an input or output channel is constant (named in the
///    message), or, for the feedback regression, every reference channel is;
///  - kNotEnoughData: N too small for the given p, or for any p (the numbers
///    in the message);
///  - kRankDeficient: a regressor column of the smallest model considered is
///    a combination of the previous ones (collinear or unexcited channels,
///    named in the message), or the solution is not finite.
/// A given p beyond the regressor's rank is solved by QR and still succeeds
/// (`rank`, `message` say so).
/// \throws std::invalid_argument when `data` is inconsistent
///         (Dataset::check_consistent); Cancelled when `cancel` is set.
ArxResult fit_arx(const Dataset& data, const ArxOptions& options, const CancelToken* cancel = nullptr,
                  const DetrendInfo* center = nullptr, bool estimate_feedthrough = true);

}  // namespace loopid
