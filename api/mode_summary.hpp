#pragma once
/// \file mode_summary.hpp
/// Modes as a person reads them: a complex-conjugate pair of eigenvalues is
/// one mode (one frequency, one damping ratio), a real eigenvalue another.
/// The result JSON keeps one `modes` entry per eigenvalue (docs/api.md); the CLI
/// summary and the report list the summary modes.

#include <nlohmann/json.hpp>
#include <vector>

namespace loopid::api {

struct SummaryMode {
  double real = 0.0;       ///< Re λ
  double imag = 0.0;       ///< |Im λ| of a pair (re ± imag·i); Im λ of a lone eigenvalue
  bool pair = false;       ///< a complex-conjugate pair (imag > 0)
  double frequency_hz = 0.0, damping_ratio = 0.0;  ///< NaN where the JSON has null
  bool stable = true;
  std::size_t index = 0;   ///< the entry of `modes` it comes from (uncertainty.modes matches it)
};

/// The modes of a result's `modes` array (entries {eigenvalue: [re, im],
/// frequency_hz, damping_ratio, stable}), in their order, with the entry of
/// negative imaginary part dropped when its conjugate is in the list (within
/// 1e-9 relative). An eigenvalue whose conjugate is missing stays (as its own
/// line, pair = false). Non-arrays give an empty list.
std::vector<SummaryMode> summary_modes(const nlohmann::json& modes);

}  // namespace loopid::api
