#pragma once
/// \file uncertainty.hpp
/// How far to trust an identified model: the covariance of the refined
/// innovations-form parameters and its propagation to every quantity that
/// does not depend on the state basis (docs/uncertainty.md).
///
/// Parameter covariance (Ljung, System Identification, 2nd ed., eq. 9.11 and
/// 9.29–9.31; the sandwich form is eq. 9.29 without the assumption that the
/// weighted errors are white with the weighting's covariance). θ packs
/// (A, B, C, K, D, x̂(0)) as the refinement does (core/okid/pem.hpp); with
/// ε_k = W e_k(θ̂) the weighted one-step errors on the N_w samples the
/// refinement iterated on, J_k = ∂ε_k/∂θ from the same sensitivity recursion,
/// H = Σ J_kᵀ J_k and the scores s_k = J_kᵀ ε_k,
///   gaussian:  cov θ̂ = σ̂² H⁻¹,          σ̂² = Σ‖ε_k‖² / (N_w q − r),
///   sandwich:  cov θ̂ = H⁻¹ M H⁻¹,       M = Σ_{|l|≤L} (1 − |l|/(L+1)) Σ_k s_k s_{k−l}ᵀ
/// (Newey–West with Bartlett weights, L = ⌊4 (N_w/100)^{2/9}⌋: the scores
/// are a martingale difference when the innovations are white, so M is then
/// the plain Σ s_k s_kᵀ; the lags keep the interval honest when the loop
/// leaves the residuals coloured). The full parameterisation is redundant
/// along the similarity orbit (T A T⁻¹, T B, C T⁻¹, D, T K, T x̂(0)): its n²
/// tangent directions δA = XA − AX, δB = XB, δC = −CX, δK = XK, δx̂(0) = X x̂(0)
/// span the null space of H. H and M are restricted to the orthogonal
/// complement Z (r = P − n² directions), cov θ̂ = Z (ZᵀHZ)⁻¹ ZᵀMZ (ZᵀHZ)⁻¹ Zᵀ;
/// any quantity that is the same in every basis is blind to the orbit, so
/// its variance does not depend on this choice of inverse. On a record
/// longer than the window (N > N_w) the estimate is the whole record's (the
/// refinement's Gauss–Newton steps on all samples), and the covariance is
/// scaled by N_w / N.
///
/// Propagation (the delta method): cov θ̂ = Σ_j l_j l_jᵀ with l_j the scaled
/// eigenvectors of the restricted covariance; a quantity g(θ) gets
/// cov g = Σ_j (∂g/∂l_j)(∂g/∂l_j)ᵀ, each directional derivative by forward
/// differences at 10⁻³ l_j (the validation band's from the validation's
/// fitted initial state; exact derivatives for the frequency response,
/// dG = dC X + W dA X + W dB + dD with X = (zI − A)⁻¹B, W = C(zI − A)⁻¹).
/// Intervals are value ± 1.96 std.

#include <Eigen/Dense>
#include <functional>
#include <map>
#include <string>
#include <vector>

#include "core/model/dataset.hpp"
#include "core/model/state_space.hpp"
#include "core/model/status.hpp"
#include "core/okid/pem.hpp"

namespace loopid {

/// kBootstrap: where the refinement did not run, the sample covariance of
/// the ERA model over draws of the ARX coefficients from their least-squares
/// covariance (not requested: chosen then in place of the other two).
enum class CovarianceForm { kSandwich, kGaussian, kBootstrap };
const char* to_string(CovarianceForm form);
bool parse_covariance_form(const std::string& name, CovarianceForm* form);

struct UncertaintyOptions {
  bool enabled = true;                            ///< false: nothing is computed (status kNotRun)
  CovarianceForm form = CovarianceForm::kSandwich;
  /// Newey–West lags of the sandwich; -1: ⌊4 (N_w/100)^{2/9}⌋. >= -1.
  int lags = -1;
  int frequency_points = 240;  ///< log-spaced FRF band points, 10⁻³ … 1 × Nyquist (>= 2; the report's grid)
  /// Samples of the validation data the band covers (the first ones): each
  /// of its r directions is one simulation. >= 1.
  Eigen::Index band_samples = 20000;
  /// Draws of the parametric bootstrap of the order choice (the ARX
  /// coefficients from their least-squares covariance). 0: not run. >= 0.
  int order_draws = 20;
  /// Draws of the model bootstrap where the refinement did not run (refine
  /// off): each is an ARX draw, its Markov parameters and one ERA at the
  /// chosen order. 0: no covariance there; else >= 2.
  int model_draws = 50;
  unsigned seed = 1;  ///< of the bootstraps
  bool is_valid(std::string* why) const;
};

/// The covariance of the refined parameters, as a factor: cov θ̂ = L Lᵀ.
struct ParameterCovariance {
  Status status = Status::kNotRun;
  std::string message;  ///< why not (status != kSuccess), else a note
  CovarianceForm form = CovarianceForm::kSandwich;
  StateSpace model;     ///< θ̂ (F ignored)
  Eigen::VectorXd x0;   ///< x̂(0) of the window
  bool with_feedthrough = true;
  Eigen::MatrixXd factor;  ///< P × r
  /// P × k orthonormal directions (k = 0 normally) along which the data do
  /// not determine the model: the information matrix restricted to the
  /// basis-free directions is singular there (a near pole-zero cancellation
  /// of the model, say). A quantity that moves along one has an infinite
  /// std (`sensitivity` marks it); the rest are determined and unaffected.
  Eigen::MatrixXd undetermined;
  Eigen::Index parameters = 0, free_parameters = 0, samples = 0, window = 0;
  int lags = 0;
  double scale = 1.0;  ///< N_w / N applied

  /// θ̂ + t · l_j as a model (its K, D carried; F of `model`).
  StateSpace along(Eigen::Index j, double t) const;
  /// θ̂ + dθ as a model.
  StateSpace moved(const Eigen::VectorXd& dtheta) const;
  /// Per row of a sensitivity `D` (a quantity's derivative along each
  /// column of the factor) and its derivative `U` along each undetermined
  /// direction (k columns, per unit of parameter): true where the quantity
  /// moves along an undetermined direction by more than 10⁻³ of its largest
  /// change per unit along a determined one.
  Eigen::Array<bool, Eigen::Dynamic, 1> undetermined_rows(const Eigen::MatrixXd& D, const Eigen::MatrixXd& U) const;
  /// The step along undetermined directions: 10⁻³ of the largest factor column's norm.
  double undetermined_step() const;
  Eigen::Index directions() const { return factor.cols(); }
};

/// The covariance of the innovations-form parameters of `model` from its
/// one-step prediction errors on the first `window` samples of `data`
/// (deviation signals, or physical ones with `operating_point`). `record`
/// is the samples the estimate used (scale window / record when larger).
/// status kSuccess; kUnstable when A − K C is not stable; kNotEnoughData
/// when fewer samples than parameters; kRankDeficient when H restricted to
/// the complement of the similarity orbit is singular (the message names
/// the cause). With `linearisation` (the refinement's last, for this model's
/// window; may be null) its H, Jᵀ and errors are used instead of a new pass:
/// the covariance at the refinement's last step, applied about `model`.
/// Throws Cancelled when `cancel` is set.
ParameterCovariance prediction_error_covariance(const Dataset& data, const StateSpace& model, Eigen::Index window,
                                                const UncertaintyOptions& options, bool estimate_feedthrough,
                                                const DetrendInfo* operating_point = nullptr,
                                                const CancelToken* cancel = nullptr,
                                                const PemLinearisation* linearisation = nullptr);

/// The factor of cov θ̂ = scale · Z H⁺ M H⁺ Zᵀ into `out->factor`, with `Hr`
/// and `Mr` the information and the scores' covariance restricted to the
/// basis-free directions `Z` (r columns), H⁺ the inverse on the directions
/// whose information is above 1e-10 of the largest; the others go to
/// `out->undetermined` (Z times them). Sets `free_parameters`. false (status
/// kRankDeficient, the message says why) when more than half are undetermined.
bool restricted_factor(const Eigen::MatrixXd& Z, const Eigen::MatrixXd& Hr, const Eigen::MatrixXd& Mr, double scale,
                       ParameterCovariance* out);

/// An orthonormal basis (columns) of the complement of the similarity
/// orbit's tangent at (model, x0) in the packed parameters (r = P − n²
/// columns): the directions that change the model, not its basis.
Eigen::MatrixXd basis_free_directions(const StateSpace& model, const Eigen::VectorXd& x0, bool with_feedthrough);

/// ∂g/∂θ · L, g's sensitivity along each direction of the factor (the
/// columns): forward differences of 1e-3 standard deviations, so that the
/// second-order term is 1e-3 of the first at the curvature of one standard
/// deviation. `value` (may be null) gets g at θ̂. With undetermined
/// directions, the rows of the quantities that move along them are +inf.
Eigen::MatrixXd sensitivity(const ParameterCovariance& cov,
                            const std::function<Eigen::VectorXd(const StateSpace&)>& g,
                            Eigen::VectorXd* value = nullptr);

/// The covariance of g(model) for θ ~ cov (delta method): D Dᵀ, D the sensitivity.
Eigen::MatrixXd propagate(const ParameterCovariance& cov, const std::function<Eigen::VectorXd(const StateSpace&)>& g,
                          Eigen::VectorXd* value = nullptr);

namespace pem_detail {
struct Layout;
}

/// ∂G_ij(z_k)/∂θ for the packed parameters of `l` (columns; K and x̂(0)
/// columns zero) at z_k = exp(j2π f_k dt): row k·(q m) + i·m + j. `G`
/// (q m × F) gets the FRF. The exact derivatives dG = dC X + W dA X + W dB
/// + dD, X = (zI − A)⁻¹B, W = C(zI − A)⁻¹.
Eigen::MatrixXcd frequency_response_gradient(const StateSpace& model, const pem_detail::Layout& l,
                                             const Eigen::VectorXd& f, Eigen::MatrixXcd* G);

struct Interval {
  double value = 0.0, std = 0.0, low = 0.0, high = 0.0;  ///< std +inf: not determined
};
Interval interval(double value, double variance);

struct ModeUncertainty {
  Interval frequency_hz, damping_ratio;
};

/// One entry per `modes` entry (core/model/state_space.hpp modes(), same
/// order): each eigenvalue of every perturbed A is matched to the nearest one
/// of θ̂ (the perturbation is 10⁻³ σ); frequency and damping from
/// s = ln(λ)/dt as `modes` computes them.
std::vector<ModeUncertainty> mode_uncertainty(const ParameterCovariance& cov, const std::vector<Mode>& modes);

/// The FRF's magnitude (dB) and phase (degrees, unwrapped from the value's)
/// intervals at each frequency of `f`: channel i·m + j (output i, input j) ×
/// frequency.
struct ResponseBand {
  Eigen::VectorXd f;
  Eigen::MatrixXd magnitude_db_low, magnitude_db_high, phase_deg_low, phase_deg_high;
  Eigen::MatrixXd magnitude_db_std, phase_deg_std;
};
ResponseBand frequency_response_band(const ParameterCovariance& cov, const Eigen::VectorXd& f);

/// `points` log-spaced frequencies from 10⁻³ to 1 times the Nyquist frequency 0.5/dt.
Eigen::VectorXd bode_grid(double dt, int points);

/// The order choice's confidence: a parametric bootstrap that draws the ARX
/// coefficients of the y equation from their least-squares covariance
/// Σ_ε ⊗ G⁻¹ (ArxResult::coefficient_root), recovers the system Markov
/// parameters and chooses the order by the same rule.
struct OrderUncertainty {
  Status status = Status::kNotRun;
  std::string method, reason;
  int chosen = 0, draws = 0;
  std::map<int, int> counts;        ///< order → draws that chose it
  double frequency = 0.0;           ///< of the chosen order
  Eigen::VectorXd hsv_std;          ///< std of the leading Hankel singular values over the draws
};

/// Everything the result reports (core/okid/identify.cpp fills it).
struct ModelUncertainty {
  Status status = Status::kNotRun;
  std::string method;        ///< "sandwich" or "gaussian" when status is kSuccess
  std::string reason;        ///< why not, or a note
  std::string covariance_of = "refined innovations-form parameters";
  ParameterCovariance covariance;
  std::vector<ModeUncertainty> modes;
  bool has_dc_gain = false;
  Eigen::MatrixXd dc_gain, dc_gain_std;
  std::vector<Eigen::MatrixXd> markov_std;  ///< std of the model's D, CB, CAB, … (impulse response band)
  ResponseBand frequency_response;
  std::vector<Eigen::MatrixXd> step_std;    ///< per input: q × steps, std of the step response
  bool step_closed_loop = false;            ///< step_std is of the closed-loop step (an unstable model)
  /// On the first band_samples samples of the validation data: simulated ±
  /// 1.96 std (q × samples), the simulation as validation ran it.
  Eigen::MatrixXd band_low, band_high;
  OrderUncertainty order;
  double ms = 0.0;
};

}  // namespace loopid
