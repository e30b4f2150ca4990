#pragma once
/// \file diagnosis_plots.hpp
/// `diagnosis.plots` of the result (docs/api.md "Diagnosis"): what the report
/// page draws for the diagnosis, on the validation data the diagnosis
/// measured its gains on, in its frame (raw units for a prior baseline,
/// deviations from the operating point for the identified one):
///
/// - `t`, `measured`, `baseline`, `extended` (the result's extended model),
///   and in closed loop `input_measured`, `input_baseline`, `input_extended`;
/// - `residual_before` (measured − baseline) and, per finding in the order of
///   `findings`, `residual_after` (measured − that finding's extended model)
///   and `signature`: the plot that points at the cause (a periodogram of the
///   residual with the fitted frequency, its cross-correlation with the input
///   with the delay, the mean residual against the sign of the motion, the
///   command against the limit or the dead zone, the residual with the change
///   time, ...) as a generic plot {title, x_label, y_label, x, series:[{name,
///   y}], x_rules:[{at, label}], y_rules, log_y};
/// - `residual_tests`: {before, after}, the correlation tests of
///   `validation.residuals` on the baseline's and the extended model's
///   simulation errors.
///
/// Traces are min/max envelopes of at most `max_points` points
/// (api/series_json.hpp).

#include <nlohmann/json.hpp>

#include "core/diagnosis/diagnose.hpp"
#include "core/model/controller.hpp"
#include "core/model/dataset.hpp"

namespace loopid::api {

/// `controller` is the one the diagnosis closed the loop with (used only when
/// d.simulation is closed loop); `offset` the absolute index of `valid`'s
/// first sample.
nlohmann::json diagnosis_plots(const DiagnosisResult& d, const StateSpace& baseline, const Dataset& valid,
                               const Controller* controller, Eigen::Index offset, int max_points = 2000,
                               const CancelToken* cancel = nullptr);

}  // namespace loopid::api
