#pragma once
/// \file hidden_effects.hpp
/// Closed-loop experiments with effects hidden in them, for the diagnosis
/// tests: a random nominal plant, a controller designed on it, process and
/// measurement noise, and one (or two) causes of docs/api.md with random
/// parameters. The rig starts at rest (x = 0 at the first sample). The prior
/// handed to the diagnosis is the nominal model and the controller. `truth`
/// is the nominal plant extended by the true effects, in the same
/// ExtendedModel form the diagnosis uses, so the fit of a model of the truth
/// can be measured the same way.
///
/// Two generators share the effects:
/// - hidden_case: the narrow family (4th-order plants, dt = 1, 4000 samples,
///   observer-based controller, effect sizes in one band per cause), kept
///   stable so the default suite's seeds mean the same from run to run;
/// - broad_hidden_case: everything drawn from the seed — plant order 2–8
///   (MIMO 2–6), damping ratios 0.01–0.3 log-uniform, mode angles 5–45 % of
///   Nyquist, dt from 1 ms to 1 s, 4000–12000 samples, noise 0.01–0.15,
///   observer-based or PID (decentralised) controller, validation by a
///   holdout of the record or by a separate step test, and an effect size
///   ("strength" in [0, 1]) from barely visible to strong.

#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "core/diagnosis/diagnose.hpp"
#include "core/model/controller.hpp"
#include "support/closed_loop.hpp"

namespace loopid {
namespace testing {

enum class HiddenPlant {
  kSisoStable,
  kSisoUnstable,
  kMimo,           ///< stable 2×2
  kMimoDeficient,  ///< stable 2×2 whose B has rank 1 (broad generator only)
  kMimo3x2,        ///< stable, 3 outputs and 2 inputs (broad generator only)
};
const char* to_string(HiddenPlant kind);
/// Every kind, in the broad board's order.
const std::vector<HiddenPlant>& all_kinds();

struct HiddenCase {
  Cause cause = Cause::kNone;
  std::vector<Cause> causes;         ///< every hidden cause (one, or two for a pair)
  HiddenPlant kind = HiddenPlant::kSisoStable;
  Experiment experiment;             ///< the recorded data (and the nominal truth record)
  /// The identification and validation data as the diagnosis gets them.
  Dataset ident, valid;
  /// The validation data continue the record (a holdout) rather than a
  /// separate step test (DiagnosisOptions::validation_continues).
  bool validation_continues = true;
  StateSpace nominal;                ///< the prior model
  Controller controller;             ///< the controller that ran (designed on nominal)
  ExtendedModel truth;               ///< nominal + the hidden effects
  std::map<std::string, std::vector<double>> parameters;  ///< the true parameters (of every cause)
  double strength = 1.0;             ///< the effect size drawn, 0 = barely visible, 1 = strong
  std::string description;           ///< for failure messages
};

/// The narrow family: deterministic in (cause, kind, seed); kinds kSisoStable,
/// kSisoUnstable, kMimo. Validation is the last 30 % of the record. Draws
/// whose closed loop diverges (a delay or a saturation can destabilise it)
/// are redrawn.
HiddenCase hidden_case(Cause cause, HiddenPlant kind, std::uint64_t seed, Eigen::Index samples = 4000);

/// The narrow family's plant and effect, identified on the whole record and
/// validated on a separate step test from rest whose steps reach
/// `step_amplitude` standard deviations of the record's r (small: a limit
/// the record reaches, the step test does not).
HiddenCase hidden_case_step_test(Cause cause, HiddenPlant kind, std::uint64_t seed, double step_amplitude);

/// The broad family (see the file comment): deterministic in (causes, kind,
/// seed); one cause, or two distinct causes hidden at once.
/// `noise_redraw` > 1: the same case (plant, loop, effect and its size) with
/// the recorded run's reference and noise drawn afresh (its seed plus
/// `noise_redraw`; 1 would reuse the step test's, 0 is the case as the board
/// draws it).
HiddenCase broad_hidden_case(const std::vector<Cause>& causes, HiddenPlant kind, std::uint64_t seed,
                             std::uint64_t noise_redraw = 0);

}  // namespace testing
}  // namespace loopid
