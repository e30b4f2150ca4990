// The table of causes (core/diagnosis/causes.hpp): one entry per cause, its
// fit function in core/diagnosis/causes/<name>.cpp.

#include "core/diagnosis/causes.hpp"

namespace loopid::diagnosis {

const std::vector<CauseEntry>& cause_table() {
  // Evaluation order. No cause reads another's candidates, so the
  // order matters only for the ranking: findings whose gains are equal keep
  // this order (stable sort), and the results are compared bit for bit.
  // The first three are linear in θ in open loop (one LM step converges).
  static const std::vector<CauseEntry> table = {
      {Cause::kOutputOffset, "output_offset", fit_output_offset, [](int, int q) { return q; }, probe_output_offset},
      {Cause::kInputOffset, "input_offset", fit_input_offset, [](int m, int) { return m; }, probe_input_offset},
      {Cause::kGainError, "gain_error", fit_gain_error, [](int m, int) { return m; }, probe_gain_error},
      // One delay per input (grid-searched).
      {Cause::kInputDelay, "input_delay", fit_input_delay, [](int m, int) { return m; }, probe_input_delay},
      {Cause::kInputSaturation, "input_saturation", fit_input_saturation, [](int m, int) { return m; },
       probe_input_saturation},
      // A half-width per input.
      {Cause::kDeadZone, "dead_zone", fit_dead_zone, [](int m, int) { return m; }, probe_dead_zone},
      // A limit per output (one side, typically); screened by its fit (it
      // quits at once without a plateau at the measurement's extreme).
      {Cause::kOutputSaturation, "output_saturation", fit_output_saturation, [](int, int q) { return q; }},
      // A level per input, the choice of the motion and the noise on it.
      {Cause::kFriction, "friction", fit_friction, [](int m, int) { return m + 2; }, probe_friction},
      // A ratio per input, and the change time.
      {Cause::kTimeVariation, "time_variation", fit_time_variation, [](int m, int) { return m + 1; },
       probe_time_variation, nullptr, true},
      // The frequency, and a cosine and a sine coefficient per output.
      {Cause::kPeriodicDisturbance, "periodic_disturbance", fit_periodic_disturbance,
       [](int, int q) { return 1 + 2 * q; }, nullptr,
       screen_periodic_disturbance},
      // The pole (modulus and angle) and its 2×m input matrix (the output
      // matrix is the seed's).
      {Cause::kMissingMode, "missing_mode", fit_missing_mode, [](int m, int) { return 2 + 2 * m; }, probe_missing_mode},
  };
  return table;
}

const CauseEntry* find_cause(Cause cause) {
  for (const CauseEntry& e : cause_table())
    if (e.cause == cause) return &e;
  return nullptr;
}

}  // namespace loopid::diagnosis
