#pragma once
/// \file pem.hpp
/// Prediction-error refinement of an innovations-form model.
///
/// The realisation from the Markov parameters (ERA) is a projection of a long
/// ARX predictor onto order n. When a mode is weakly excited (a small residue,
/// a fast pole) or the Kalman predictor is slow, that projection loses the
/// accuracy the data hold. The one-step predictor of the innovations form
///   x̂(k+1) = A x̂(k) + B u(k) + K e(k),   e(k) = y(k) − C x̂(k) − D u(k),
/// uses only measured u and y, so minimising Σ‖W e(k)‖² over (A, B, C, D, K)
/// is consistent under feedback (the direct prediction-error method) as long
/// as the predictor A − K C is stable. The refinement starts from the ERA
/// model, parameterises every entry (the similarity redundancy is damped by
/// the Levenberg–Marquardt term), estimates x̂(0) with it, and keeps the
/// result only when the cost on the same data falls (on a record longer
/// than the window, over the whole record too); the controller gain is
/// re-derived afterwards by the caller.
///
/// The Jacobian is built from the sensitivity recursion of the predictor
/// (one pass over the data for all parameters, no finite differences;
/// pem_jacobian.cpp), the whole-record gradient by the adjoint recursion
/// (pem_passes.cpp), the iterations in pem.cpp:
///   ∂x̂(k+1) = Ā ∂x̂(k) + ∂Ā x̂(k) + ∂B̄ u(k) + ∂K y(k),  ∂e(k) = −C ∂x̂(k) − ∂C x̂(k) − ∂D u(k),
/// with Ā = A − K C, B̄ = B − K D.

#include <Eigen/Dense>
#include <memory>
#include <string>

#include "core/model/dataset.hpp"
#include "core/model/state_space.hpp"
#include "core/model/status.hpp"

namespace loopid {

struct PemOptions {
  int max_iterations = 12;           ///< Levenberg–Marquardt iterations (>= 0)
  /// Samples the iterations use (the first ones of the record): the cost of
  /// one iteration is O(samples · n · parameters). On a longer record the
  /// result is kept only if it also lowers the cost over the whole record. >= 1.
  Eigen::Index max_samples = 10000;
  /// Larger models are not refined (status kNotRun): the parameter count
  /// n² + n(m + 2q) + qm + n grows as n², one iteration as n⁴ (about 300
  /// parameters: n = 15 SISO, n = 12 for 2×2). >= 1.
  Eigen::Index max_parameters = 300;
  /// On a record longer than max_samples: Gauss–Newton steps on the whole
  /// record after the iterations (gradient by the adjoint recursion, about
  /// three passes over the record each; curvature from the window). 0: none. >= 0.
  int whole_record_steps = 1;
  double relative_tolerance = 1e-5;  ///< stop when the cost falls by less (>= 0)
  /// 0: on a long record the start model's whole-record cost pass runs on a
  /// second thread beside the iterations; 1: everything on this thread (a
  /// busy service). The result is the same. >= 0.
  int threads = 0;
  /// Keep the last linearisation of the iterations in the result
  /// (PemResult::linearisation: P × N q doubles), for the parameter
  /// covariance (core/okid/uncertainty.hpp).
  bool keep_linearisation = false;
  /// True when every field is in its range; otherwise `why` (may be null)
  /// gets one message per violation ("max_samples = 0, must be >= 1"),
  /// joined by "; ".
  bool is_valid(std::string* why) const;
};

/// The iterations' last linearisation on the window: the model and x̂(0) it
/// was computed at (the last accepted step's start; at convergence that step
/// is below the relative tolerance), the output weights, the weighted
/// one-step errors W e (q per sample), H = JᵀJ and Jᵀ (P × N q).
struct PemLinearisation {
  StateSpace model;
  Eigen::VectorXd x0, weights, weighted_errors;
  Eigen::MatrixXd H, jt;
  Eigen::Index samples = 0;
  bool with_feedthrough = true;
};

struct PemResult {
  Status status = Status::kNotRun;
  std::string message;
  bool applied = false;          ///< the refined model replaced the initial one
  double cost_before = 0.0;      ///< mean weighted squared one-step error
  double cost_after = 0.0;
  int iterations = 0;
  /// Samples of the window the iterations ran on (x̂(0) estimated with the
  /// other parameters).
  Eigen::Index samples = 0;
  /// With PemOptions::keep_linearisation and `applied`; else null.
  std::shared_ptr<const PemLinearisation> linearisation;
};

/// Mean weighted squared one-step prediction error of `model` on `data`
/// (deviation signals) from the predictor state x̂(0) = x0; +inf when the
/// predictor A − K C is not stable.
/// With `operating_point`, `data` are physical signals and its means are
/// removed on the fly. `cancel` (may be null) is polled between blocks of
/// samples (throws Cancelled when set).
double prediction_cost(const StateSpace& model, const Eigen::VectorXd& x0, const Dataset& data,
                       const Eigen::VectorXd& weights, const DetrendInfo* operating_point = nullptr,
                       const CancelToken* cancel = nullptr);

/// The gradient of prediction_cost from x̂(0) = 0 with respect to each
/// matrix of the innovations form (same shapes as the model's).
struct PredictionGradient {
  Eigen::MatrixXd A, B, C, D, K;
};

/// prediction_cost from x̂(0) = 0 and, by the adjoint recursion (one
/// forward and one backward pass, O(n²) per sample), its gradient.
double prediction_cost_gradient(const StateSpace& model, const Dataset& data, const Eigen::VectorXd& weights,
                                PredictionGradient* gradient, const DetrendInfo* operating_point = nullptr);

/// Refines A, B, C, K (and D) of `model` in place by Levenberg–Marquardt on
/// the weighted one-step prediction error of the first `options.max_samples`
/// samples (x̂(0) estimated with the rest; output weights: the inverse RMS of
/// the initial error per output), then, on a longer record, Gauss–Newton
/// steps on the whole record. The result replaces `model` (its F kept) only
/// when it lowers the cost: on the window, and on a longer record over the
/// whole record too (`applied`).
///
/// \param data     deviation signals, or physical signals with their
///                 `operating_point`.
/// \param model    the start (needs K); refined in place when `applied`.
///                 A start with an unstable predictor A − K C begins from
///                 K = 0 (stable A) or a stabilising Kalman gain of (A, C).
/// \param options  iterations, window, parameter cap, threads.
/// \param cancel   polled in every pass (may be null).
/// \param operating_point  its u and y means are removed on the fly, without
///                 a copy of the record (may be null).
/// \param estimate_feedthrough  refine D too; false: D is not a parameter and
///                 keeps the model's value (identify passes D = 0 then).
/// \return the costs before and after, the iterations, the samples used.
///         status:
///  - kSuccess: the iterations ran (`applied` says whether the model changed);
///  - kInvalidInput: `options` invalid (the message of `is_valid`);
///  - kNotRun: more parameters than `options.max_parameters`;
///  - kNotEnoughData: fewer than 4 samples per parameter in the window;
///  - kUnstable: A and A − K C unstable and no stabilising Kalman gain, or
///    the initial cost not finite.
/// \throws std::invalid_argument when `model` is inconsistent, has no K, or
///         its sizes differ from the data's; Cancelled when `cancel` is set.
PemResult refine_prediction_error(const Dataset& data, StateSpace* model, const PemOptions& options,
                                  const CancelToken* cancel = nullptr, const DetrendInfo* operating_point = nullptr,
                                  bool estimate_feedthrough = true);

}  // namespace loopid
