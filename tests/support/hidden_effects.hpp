#pragma once
/// \file hidden_effects.hpp
/// Closed-loop experiments with exactly one effect hidden in them, for the
/// diagnosis tests: a random nominal plant (stable SISO, open-loop-unstable
/// SISO, stable 2×2), the observer-based controller designed on it, process
/// and measurement noise, and one cause of docs/api.md with a random parameter in
/// a realistic range. The rig starts at rest (x = 0 at the first sample).
/// The prior handed to the diagnosis is the nominal model and the controller.
/// `truth` is the nominal plant extended by the true effect, in the same
/// ExtendedModel form the diagnosis uses, so the fit of a model of the truth
/// can be measured the same way.

#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "core/model/controller.hpp"
#include "core/diagnosis/diagnose.hpp"
#include "support/closed_loop.hpp"

namespace loopid {
namespace testing {

enum class HiddenPlant { kSisoStable, kSisoUnstable, kMimo };
const char* to_string(HiddenPlant kind);

struct HiddenCase {
  Cause cause = Cause::kNone;
  HiddenPlant kind = HiddenPlant::kSisoStable;
  Experiment experiment;             ///< the recorded data (and the nominal truth record)
  StateSpace nominal;                ///< the prior model
  Controller controller;             ///< the controller that ran (designed on nominal)
  ExtendedModel truth;               ///< nominal + the hidden effect
  std::map<std::string, std::vector<double>> parameters;  ///< the hidden effect's true parameters
  std::string description;           ///< for failure messages
};

/// Draws a case; deterministic in (cause, kind, seed). Draws whose closed
/// loop diverges (a delay or a saturation can destabilise it) are redrawn.
HiddenCase hidden_case(Cause cause, HiddenPlant kind, std::uint64_t seed, Eigen::Index samples = 4000);

}  // namespace testing
}  // namespace loopid
