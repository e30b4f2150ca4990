#pragma once
/// \file family.hpp
/// Internal to core/diagnosis: candidate families θ ↦ ExtendedModel and their
/// fit on the identification data.
///
/// fit_family minimises the evaluation cost J(θ) (core/diagnosis/evaluation.hpp)
/// by Levenberg–Marquardt with forward-difference Jacobians, step
/// h_i = 1e-5·max(|θ_i|, typical_i); the initial state is re-fitted at every
/// point (variable projection). The damping λ starts at 1e-3, is divided by 4
/// on an accepted step and multiplied by 8 on a rejected one (8 tries per
/// iteration); the fit stops when no step is accepted or the relative cost
/// decrease falls below 1e-7. A non-negative family (Family::nonnegative)
/// takes projected steps.

#include <Eigen/Dense>
#include <functional>

#include "core/diagnosis/evaluation.hpp"

namespace loopid::diagnosis {

struct DiagnosisContext;

struct Family {
  Cause cause = Cause::kNone;
  Eigen::VectorXd theta0;
  Eigen::VectorXd typical;  ///< scale of each parameter (finite-difference steps)
  /// Every entry of θ is a magnitude (a level, a width, a limit): θ0 ≥ 0, and
  /// the fit keeps θ ≥ 0 by projected steps (an entry on 0 that would step
  /// below it is held there and the step solved for the others).
  bool nonnegative = false;
  /// The extension's own input depends on the measured outputs (friction
  /// against the measured motion): the loop's noise reaches it, so also in
  /// closed-loop simulation the plain estimate is biased and whitened_refit
  /// runs.
  bool endogenous = false;
  std::function<ExtendedModel(const Eigen::VectorXd&)> make;
};

struct Fitted {
  Eigen::VectorXd theta;
  ExtendedModel model;
  double cost = kInf;  ///< J at theta on the identification data (the plain one, also when whitened)
  bool whitened = false;  ///< theta minimises the whitened criterion (whitened_refit)
};

/// Fits `f` on the identification data of `cx` (at most `max_iterations` LM
/// iterations). `shared`: the state basis to use for every θ (else one is
/// computed from the model at θ0). Throws Cancelled when cx.cancel is set.
Fitted fit_family(const Family& f, const DiagnosisContext& cx, int max_iterations,
                  const StateBasis* shared = nullptr);

/// Rounds of whitened_refit at most (each refits the filter).
constexpr int kWhitenedRounds = 4;

/// The fit carried on to the whitened criterion: Levenberg–Marquardt on
/// ‖W r(θ)‖² from `fit`, W the channels' joint AR whitening filter
/// (residuals.hpp joint_whitening, order kWhiteningOrder) of the residual
/// at the current estimate, at most `max_iterations` iterations (-1:
/// options.max_iterations) per round; the filter is refitted at each
/// round's estimate, up to kWhitenedRounds rounds (till θ moves by less
/// than 1e-4 of its scale). On
/// closed-loop data simulated on the measured u (open loop) the loop has
/// correlated u with the output noise, and the plain simulation-error
/// estimate is biased (the direct method without a noise model); with the
/// AR noise model the whitened errors are nearly the innovations, which u_t
/// does not depend on: a prediction-error estimate, consistent. In
/// closed-loop simulation from r the plain estimate is consistent already
/// (r does not see the noise) and is returned as it is, unless the family
/// is endogenous (Family::endogenous). The fits of
/// a cause's final estimate go through it; searches over grids do not.
/// Fitted::cost stays the plain J; Fitted::whitened is set. The refit is
/// kept only when it keeps 90 % of the plain fit's reduction of the
/// baseline's cost (cx.before): a filter that whitened part of the effect
/// itself (a resonance left in the residual) would let it drop what the
/// plain fit explains; or when it moves the simulation further from the
/// baseline's than the plain fit did and still lowers the baseline's cost
/// (the plain estimate's feedback bias points toward the baseline); else
/// `fit` is returned as it was.
///
/// With WhitenedChoice::kLikelihood the refit is kept instead when its
/// prediction-error criterion is lower than the plain fit's: N log det of
/// the innovation covariance of the channels' joint AR model fitted to each
/// one's own residual (innovation_log_det), the concentrated likelihood of
/// the model with an AR noise model. When the noise also runs through the
/// effect (process noise on an added mode's states, which rings with it),
/// the consistent estimate can simulate the identification data worse than
/// the baseline does, and the plain-cost rule above rejects it.
enum class WhitenedChoice { kPlainCost, kLikelihood };
Fitted whitened_refit(const Family& f, const DiagnosisContext& cx, Fitted fit, const StateBasis* shared,
                      int max_iterations = -1, WhitenedChoice choice = WhitenedChoice::kPlainCost);

/// N log det of the innovation covariance of the channels' joint AR model
/// (joint_whitening, order kWhiteningOrder) of `model`'s residual on the
/// identification data (directions without innovation left out).
double innovation_log_det(const ExtendedModel& model, const DiagnosisContext& cx, const StateBasis* basis);

/// Sets the noise levels at a nonlinearity's input on a model (ExtendedModel::
/// input_noise, output_noise), computed from a fit's evaluation.
using NoiseSetter = std::function<void(ExtendedModel&)>;

/// The fit carried on with the noise the simulation does not carry at the
/// nonlinearity's input (core/diagnosis/noise_expectation.hpp): `levels`
/// computes them from the fit and the evaluation at it (the simulation and
/// its residual), `*f` becomes θ ↦ levels applied to the original f.make(θ), and
/// is fitted again from fit.theta (fit_family, then whitened_refit), `rounds`
/// times, the levels from the latest fit each time. The levels are
/// plug-in estimates, not parameters of the fit.
Fitted noise_refit(Family* f, const DiagnosisContext& cx, Fitted fit,
                   const std::function<NoiseSetter(const Fitted&, const Evaluation&)>& levels, int rounds = 2);

/// The noise of each command at the input stage in closed-loop simulation:
/// the standard deviation of u − û (the measured command less the
/// simulated one) at an evaluation; in open-loop simulation the stage acts on
/// the measured command itself, and the setter sets nothing.
NoiseSetter command_noise(const DiagnosisContext& cx, const Evaluation& at);

/// The family "the baseline with one vector-valued part set to θ" (an offset,
/// the input gain).
Family part_family(const DiagnosisContext& cx, Cause cause, Eigen::VectorXd ExtendedModel::*field,
                   const Eigen::VectorXd& theta0, const Eigen::VectorXd& typical);

/// The family "the baseline with one non-negative vector part set to θ" (a
/// limit, a width) fitted from the best point of a grid θ = frac · scale
/// (scale over `scales`, frac over `fractions`, one common to every entry),
/// with the baseline's basis, `typical` as the parameters' scales and
/// options.max_iterations, then whitened_refit; for an input nonlinearity
/// (`input_stage`) then noise_refit with command_noise. `family` (may be
/// null) gets the family.
Fitted fit_magnitude_part(const DiagnosisContext& cx, Cause cause, Eigen::VectorXd ExtendedModel::*field,
                          const std::vector<Eigen::VectorXd>& scales, const std::vector<double>& fractions,
                          const Eigen::VectorXd& typical, Family* family, bool input_stage = false);

/// The intervals of a family's reported parameters at its optimum `theta`
/// (fisher_intervals, core/diagnosis/intervals.hpp), computed when called.
/// `report` maps θ to the parameters; `cx` must outlive the result.
std::function<std::map<std::string, ParameterInterval>()> family_intervals(
    const DiagnosisContext& cx, const Family& f, const Eigen::VectorXd& theta,
    std::function<std::map<std::string, std::vector<double>>(const Eigen::VectorXd&)> report);
/// The same at a fit's optimum, with the information of the criterion the
/// fit minimised (Fitted::whitened: fisher_intervals).
std::function<std::map<std::string, ParameterInterval>()> family_intervals(
    const DiagnosisContext& cx, const Family& f, const Fitted& fit,
    std::function<std::map<std::string, std::vector<double>>(const Eigen::VectorXd&)> report);

/// part_family fitted from θ0 with the baseline's basis and
/// options.max_iterations.
Fitted fit_part(const DiagnosisContext& cx, Cause cause, Eigen::VectorXd ExtendedModel::*field,
                const Eigen::VectorXd& theta0, const Eigen::VectorXd& typical);

/// Golden-section minimisation of a scalar function on [a, b] (`iterations`
/// reductions of the bracket).
double golden(const std::function<double(double)>& f, double a, double b, int iterations);

}  // namespace loopid::diagnosis
