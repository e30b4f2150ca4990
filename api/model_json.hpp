#pragma once
/// \file model_json.hpp
/// MODEL and CONTROLLER JSON of docs/api.md ("Model JSON"), and JSON of matrices
/// and models. Matrices are row-major nested arrays ([[a, b], [c, d]]); a bare
/// number is accepted for a 1×1 matrix. Every error names its JSON path
/// ("model.B: 3 rows, expected 4 (rows of A)").

#include <Eigen/Dense>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "api/errors.hpp"
#include "core/model/controller.hpp"
#include "core/model/dataset.hpp"
#include "core/model/state_space.hpp"

namespace loopid::api {

/// A JSON number, or null when not finite (JSON has no NaN/Inf).
nlohmann::json number_json(double v);
/// Row-major nested arrays; non-finite entries become null.
nlohmann::json matrix_json(const Eigen::MatrixXd& M);
/// A flat array; non-finite entries become null.
nlohmann::json vector_json(const Eigen::VectorXd& v);

/// Parses a row-major nested array (or a number for 1×1). Throws InputError
/// naming `field`.
Eigen::MatrixXd parse_matrix(const nlohmann::json& j, const std::string& field);

/// Parses MODEL: {"dt", "A", "B", "C", "D"?, "K"?, "F"?, "continuous"?, "order"?}.
/// D defaults to zeros. A continuous model is discretized by zero-order hold
/// at its dt (or at `default_dt` when it has none). `default_dt` also serves a
/// discrete model without "dt". Throws InputError.
StateSpace parse_model(const nlohmann::json& j, const std::string& field = "model",
                       std::optional<double> default_dt = std::nullopt);

/// {"dt", "order", "A", "B", "C", "D", "K", "F"} (K, F null when absent).
nlohmann::json model_json(const StateSpace& model);

/// Parses CONTROLLER in either form of docs/api.md for `plant` (whose A, B, C the
/// observer_state_feedback form uses) on `data` (whose reference and output
/// names resolve the state_space form's "inputs"; references default to
/// r1..rm when the data have none). Throws InputError.
Controller parse_controller(const nlohmann::json& j, const StateSpace& plant, const Dataset& data,
                            const std::string& field = "controller");

/// A prior model file: {"model": MODEL, "controller": CONTROLLER?} or a bare MODEL.
struct Prior {
  StateSpace model;
  std::optional<Controller> controller;
  std::string controller_type;  ///< "state_space", "observer_state_feedback" or ""
};

/// Parses a prior for `data` (dimensions and dt are checked against the
/// data: the model must have the data's inputs and outputs and sample time).
Prior parse_prior(const nlohmann::json& j, const Dataset& data, const std::string& field = "prior_model");

}  // namespace loopid::api
