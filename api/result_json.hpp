#pragma once
/// \file result_json.hpp
/// The result JSON of docs/api.md ("Result") from core::IdentifyResult, plus the
/// decisions behind it (Markov order, Hankel size, detrend means, controller
/// route, ARX solver). Non-finite numbers are written as null.

#include <nlohmann/json.hpp>

#include "core/methods/frequency.hpp"
#include "core/methods/recursive.hpp"
#include "core/model/dataset.hpp"
#include "core/okid/identify.hpp"

namespace loopid::api {

struct ResultJsonOptions {
  /// Markov parameters written per sequence (Y_0..Y_{n−1}, Z_1..Z_n, W_1..W_n).
  int max_markov_parameters = 50;
  /// Step-response / validation traces are decimated to at most this many points.
  int max_points = 2000;
  /// Hankel singular values written (all when ≤ 0).
  int max_singular_values = 200;
  /// The validation data the result was validated on (raw units), for
  /// `step_response.measured` and its time axis; null = none.
  const Dataset* validation = nullptr;
  /// The normalized job spec, echoed as `spec` (null = omitted).
  nlohmann::json spec;
};

/// Converts a successful identification into the result JSON. `arx` and
/// `markov_order` are null for the methods that run no ARX (recursive,
/// frequency): their facts are in the `recursive` / `frequency` fields.
nlohmann::json result_json(const IdentifyResult& result, const ResultJsonOptions& options = {});

/// The `recursive` field (docs/api.md): θ trajectory (one row per parameter,
/// decimated to at most `max_points` samples, times from `t0` and `dt` of the
/// identification data), innovation variances, observability indices, α and
/// every default that was applied (Q, R, memory, transient), and the
/// regression's facts (solver, regressors and batch_rank per output, rows,
/// offset, batch_residual_variance).
nlohmann::json recursive_json(const RecursiveResult& r, double t0, double dt, int max_points = 2000);

/// The change-point test of the recursive parameters (`recursive.parameter_change`).
nlohmann::json parameter_change_json(const ParameterChange& c);

/// The `frequency` field (docs/api.md): data FRF and model FRF per channel
/// ("G{i}{j}", row-major), fit per channel, the Welch settings when the FRF
/// was estimated from time data, the matrix-fraction fits, and the chosen
/// fit's facts (degree, degree_rule, degree_candidates, solver, rank,
/// unknowns, rows).
nlohmann::json frequency_json(const FrequencyIdentifyResult& r, int max_points = 2000);

/// The residual tests as `validation.residuals` writes them (max_lag,
/// confidence_95, p-values, auto- and cross-correlations).
nlohmann::json residuals_json(const ResidualAnalysis& r);

/// Modes as [{eigenvalue: [re, im], frequency_hz, damping_ratio, stable}].
nlohmann::json modes_json(const std::vector<Mode>& modes);

}  // namespace loopid::api
