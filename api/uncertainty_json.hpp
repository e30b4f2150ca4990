#pragma once
/// \file uncertainty_json.hpp
/// The result's `uncertainty` section (docs/api.md "Uncertainty"): the
/// covariance's method and size, the modes' and DC gain's std and 95 %
/// intervals, the Markov parameters' std, the FRF and step-response bands,
/// the validation band and the order's bootstrap.

#include <nlohmann/json.hpp>

#include "core/model/dataset.hpp"
#include "core/okid/identify.hpp"

namespace loopid::api {

/// `validation` (may be null): the validation record, for the band's time
/// axis (t0, dt); `max_points` bounds each band trace as the validation
/// traces are bounded (api/series_json.hpp).
nlohmann::json uncertainty_json(const IdentifyResult& res, const Dataset* validation, int max_points);

}  // namespace loopid::api
