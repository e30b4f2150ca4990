#include "api/model_json.hpp"

#include <cmath>
#include <set>
#include <sstream>

namespace loopid::api {

namespace {

constexpr const char* kModelTitle = "invalid model";
constexpr const char* kControllerTitle = "invalid controller";

[[noreturn]] void fail(const std::string& field, const std::string& message, const char* title = kModelTitle) {
  ErrorDetail d;
  d.field = field;
  d.message = message;
  throw InputError(title, {d});
}

std::string fmt(double v) {
  std::ostringstream os;
  os.precision(12);
  os << v;
  return os.str();
}

void reject_unknown(const nlohmann::json& j, const std::string& field, const std::set<std::string>& allowed,
                    const char* title) {
  std::vector<ErrorDetail> unknown;
  std::string list;
  for (const auto& a : allowed) list += (list.empty() ? "" : ", ") + a;
  for (auto it = j.begin(); it != j.end(); ++it) {
    if (allowed.count(it.key()) == 0) {
      ErrorDetail d;
      d.field = field + "." + it.key();
      d.message = "unknown field '" + it.key() + "' (expected " + list + ")";
      unknown.push_back(d);
    }
  }
  if (!unknown.empty()) throw InputError(title, unknown);
}

double positive(const nlohmann::json& j, const std::string& field, const char* title) {
  if (!j.is_number()) fail(field, "must be a number", title);
  const double v = j.get<double>();
  if (!(v > 0.0) || !std::isfinite(v)) fail(field, "must be a positive finite number", title);
  return v;
}

void expect_size(const Eigen::MatrixXd& M, Eigen::Index rows, Eigen::Index cols, const std::string& field,
                 const std::string& rows_why, const std::string& cols_why, const char* title = kModelTitle) {
  if (M.rows() != rows)
    fail(field, std::to_string(M.rows()) + " rows, expected " + std::to_string(rows) + " (" + rows_why + ")", title);
  if (M.cols() != cols)
    fail(field, std::to_string(M.cols()) + " columns, expected " + std::to_string(cols) + " (" + cols_why + ")",
         title);
}

const nlohmann::json& required(const nlohmann::json& j, const char* key, const std::string& field, const char* title) {
  const auto it = j.find(key);
  if (it == j.end()) fail(field + "." + key, "required", title);
  return *it;
}

}  // namespace

nlohmann::json number_json(double v) { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(nullptr); }

nlohmann::json matrix_json(const Eigen::MatrixXd& M) {
  nlohmann::json rows = nlohmann::json::array();
  for (Eigen::Index i = 0; i < M.rows(); ++i) {
    nlohmann::json row = nlohmann::json::array();
    for (Eigen::Index k = 0; k < M.cols(); ++k) row.push_back(number_json(M(i, k)));
    rows.push_back(std::move(row));
  }
  return rows;
}

nlohmann::json vector_json(const Eigen::VectorXd& v) {
  nlohmann::json a = nlohmann::json::array();
  for (Eigen::Index i = 0; i < v.size(); ++i) a.push_back(number_json(v(i)));
  return a;
}

Eigen::MatrixXd parse_matrix(const nlohmann::json& j, const std::string& field) {
  if (j.is_number()) {
    Eigen::MatrixXd M(1, 1);
    M(0, 0) = j.get<double>();
    if (!std::isfinite(M(0, 0))) fail(field, "not a finite number");
    return M;
  }
  if (!j.is_array()) fail(field, "must be a matrix: an array of rows, e.g. [[1, 0], [0, 1]]");
  const Eigen::Index rows = static_cast<Eigen::Index>(j.size());
  Eigen::Index cols = 0;
  for (Eigen::Index i = 0; i < rows; ++i) {
    const nlohmann::json& row = j[static_cast<std::size_t>(i)];
    const std::string rf = field + "[" + std::to_string(i) + "]";
    if (!row.is_array()) fail(rf, "must be an array (a matrix row)");
    if (i == 0) cols = static_cast<Eigen::Index>(row.size());
    else if (static_cast<Eigen::Index>(row.size()) != cols)
      fail(rf, std::to_string(row.size()) + " entries, row 0 has " + std::to_string(cols));
  }
  Eigen::MatrixXd M(rows, cols);
  for (Eigen::Index i = 0; i < rows; ++i)
    for (Eigen::Index k = 0; k < cols; ++k) {
      const nlohmann::json& v = j[static_cast<std::size_t>(i)][static_cast<std::size_t>(k)];
      const std::string ef = field + "[" + std::to_string(i) + "][" + std::to_string(k) + "]";
      if (!v.is_number()) fail(ef, "not a number");
      M(i, k) = v.get<double>();
      if (!std::isfinite(M(i, k))) fail(ef, "not a finite number");
    }
  return M;
}

StateSpace parse_model(const nlohmann::json& j, const std::string& field, std::optional<double> default_dt) {
  if (!j.is_object()) fail(field, "must be an object {\"dt\", \"A\", \"B\", \"C\", \"D\"}");
  reject_unknown(j, field, {"dt", "A", "B", "C", "D", "K", "F", "continuous", "order"}, kModelTitle);
  bool continuous = false;
  if (const auto it = j.find("continuous"); it != j.end()) {
    if (!it->is_boolean()) fail(field + ".continuous", "must be true or false");
    continuous = it->get<bool>();
  }
  StateSpace model;
  if (const auto it = j.find("dt"); it != j.end() && !it->is_null()) model.dt = positive(*it, field + ".dt", kModelTitle);
  else if (default_dt) model.dt = *default_dt;
  else fail(field + ".dt", "required (the sample time in seconds)");

  model.A = parse_matrix(required(j, "A", field, kModelTitle), field + ".A");
  const Eigen::Index n = model.A.rows();
  if (n == 0) fail(field + ".A", "empty: the model order must be at least 1");
  if (model.A.cols() != n)
    fail(field + ".A", std::to_string(n) + " rows and " + std::to_string(model.A.cols()) + " columns: A must be square");
  model.B = parse_matrix(required(j, "B", field, kModelTitle), field + ".B");
  if (model.B.rows() != n)
    fail(field + ".B", std::to_string(model.B.rows()) + " rows, expected " + std::to_string(n) + " (rows of A)");
  const Eigen::Index m = model.B.cols();
  if (m == 0) fail(field + ".B", "no columns: the model needs at least one input");
  model.C = parse_matrix(required(j, "C", field, kModelTitle), field + ".C");
  if (model.C.cols() != n)
    fail(field + ".C", std::to_string(model.C.cols()) + " columns, expected " + std::to_string(n) + " (rows of A)");
  const Eigen::Index q = model.C.rows();
  if (q == 0) fail(field + ".C", "no rows: the model needs at least one output");
  if (const auto it = j.find("D"); it != j.end() && !it->is_null()) {
    model.D = parse_matrix(*it, field + ".D");
    expect_size(model.D, q, m, field + ".D", "rows of C", "columns of B");
  } else {
    model.D = Eigen::MatrixXd::Zero(q, m);
  }
  if (const auto it = j.find("K"); it != j.end() && !it->is_null()) {
    if (continuous) fail(field + ".K", "a Kalman gain is only meaningful for a discrete model");
    model.K = parse_matrix(*it, field + ".K");
    expect_size(model.K, n, q, field + ".K", "rows of A", "rows of C");
  }
  if (const auto it = j.find("F"); it != j.end() && !it->is_null()) {
    model.F = parse_matrix(*it, field + ".F");
    expect_size(model.F, m, n, field + ".F", "columns of B", "rows of A");
  }
  if (const auto it = j.find("order"); it != j.end() && !it->is_null()) {
    if (!it->is_number_integer() || it->get<long>() != static_cast<long>(n))
      fail(field + ".order", "does not match A (" + std::to_string(n) + " states)");
  }
  if (continuous) {
    const Eigen::MatrixXd F = model.F;
    model = c2d_zoh(model, model.dt);
    model.K.resize(0, 0);
    model.F = F;
    // e^(A dt) overflows for a fast enough A (or a long dt): the discrete
    // model would carry inf or NaN into every simulation.
    if (!model.A.allFinite() || !model.B.allFinite())
      fail(field + (model.A.allFinite() ? ".B" : ".A"),
           "its zero-order-hold discretization at dt = " + fmt(model.dt) +
               " is not finite (entries too large for this sample time)");
  }
  return model;
}

nlohmann::json model_json(const StateSpace& model) {
  nlohmann::json j;
  j["dt"] = number_json(model.dt);
  j["order"] = model.order();
  j["A"] = matrix_json(model.A);
  j["B"] = matrix_json(model.B);
  j["C"] = matrix_json(model.C);
  j["D"] = matrix_json(model.D);
  j["K"] = model.has_kalman_gain() ? matrix_json(model.K) : nlohmann::json(nullptr);
  j["F"] = model.has_controller_gain() ? matrix_json(model.F) : nlohmann::json(nullptr);
  return j;
}

Controller parse_controller(const nlohmann::json& j, const StateSpace& plant, const Dataset& data,
                            const std::string& field) {
  if (!j.is_object()) fail(field, "must be an object with \"type\"", kControllerTitle);
  const auto type_it = j.find("type");
  if (type_it == j.end() || !type_it->is_string())
    fail(field + ".type", "required: \"state_space\" or \"observer_state_feedback\"", kControllerTitle);
  const std::string type = type_it->get<std::string>();
  const int m = plant.num_inputs(), q = plant.num_outputs(), n = plant.order();
  if (type == "observer_state_feedback") {
    reject_unknown(j, field, {"type", "F", "L"}, kControllerTitle);
    Eigen::MatrixXd F, L;
    try {
      F = parse_matrix(required(j, "F", field, kControllerTitle), field + ".F");
      L = parse_matrix(required(j, "L", field, kControllerTitle), field + ".L");
    } catch (const InputError& e) {
      throw InputError(kControllerTitle, e.details());
    }
    expect_size(F, m, n, field + ".F", "plant inputs", "plant states", kControllerTitle);
    expect_size(L, n, q, field + ".L", "plant states", "plant outputs", kControllerTitle);
    return observer_state_feedback(plant, F, L);
  }
  if (type != "state_space")
    fail(field + ".type", "unknown controller type '" + type + "' (expected state_space or observer_state_feedback)",
         kControllerTitle);
  reject_unknown(j, field, {"type", "dt", "A", "B", "C", "D", "inputs"}, kControllerTitle);
  if (const auto it = j.find("dt"); it != j.end() && !it->is_null()) {
    const double dt = positive(*it, field + ".dt", kControllerTitle);
    if (std::abs(dt - data.dt) > 1e-6 * data.dt)
      fail(field + ".dt", "controller dt " + fmt(dt) + " differs from the data's dt " + fmt(data.dt),
           kControllerTitle);
  }
  const nlohmann::json& inputs = required(j, "inputs", field, kControllerTitle);
  if (!inputs.is_array() || inputs.empty())
    fail(field + ".inputs", "must be a non-empty array of signal names (references and outputs)", kControllerTitle);
  std::vector<std::string> rnames = data.reference_names, ynames = data.output_names;
  if (rnames.empty())
    for (int i = 0; i < m; ++i) rnames.push_back("r" + std::to_string(i + 1));
  if (ynames.empty())
    for (int i = 0; i < q; ++i) ynames.push_back("y" + std::to_string(i + 1));
  std::vector<int> input_map;
  for (std::size_t i = 0; i < inputs.size(); ++i) {
    const std::string f = field + ".inputs[" + std::to_string(i) + "]";
    if (!inputs[i].is_string()) fail(f, "must be a signal name", kControllerTitle);
    const std::string name = inputs[i].get<std::string>();
    int idx = -1;
    for (int k = 0; k < static_cast<int>(rnames.size()); ++k)
      if (rnames[k] == name) idx = k;
    for (int k = 0; k < static_cast<int>(ynames.size()) && idx < 0; ++k)
      if (ynames[k] == name) idx = m + k;
    if (idx < 0) {
      std::string known;
      for (const auto& s : rnames) known += (known.empty() ? "" : ", ") + s;
      for (const auto& s : ynames) known += ", " + s;
      fail(f, "'" + name + "' is neither a reference nor an output of the data (" + known + ")", kControllerTitle);
    }
    for (int prev : input_map)
      if (prev == idx) fail(f, "'" + name + "' is listed twice", kControllerTitle);
    input_map.push_back(idx);
  }
  const Eigen::Index w = static_cast<Eigen::Index>(input_map.size());
  Eigen::MatrixXd A, B, C, D;
  try {
    A = j.contains("A") && !j["A"].is_null() ? parse_matrix(j["A"], field + ".A") : Eigen::MatrixXd(0, 0);
    const Eigen::Index nc = A.rows();
    expect_size(A, nc, nc, field + ".A", "A must be square", "A must be square");
    if (nc > 0) {
      B = parse_matrix(required(j, "B", field, kControllerTitle), field + ".B");
      C = parse_matrix(required(j, "C", field, kControllerTitle), field + ".C");
    } else {
      B.resize(0, w);
      C.resize(m, 0);
    }
    D = j.contains("D") && !j["D"].is_null() ? parse_matrix(j["D"], field + ".D") : Eigen::MatrixXd::Zero(m, w);
    expect_size(B, nc, w, field + ".B", "rows of A", "one column per listed input", kControllerTitle);
    expect_size(C, m, nc, field + ".C", "one row per plant input", "rows of A", kControllerTitle);
    expect_size(D, m, w, field + ".D", "one row per plant input", "one column per listed input", kControllerTitle);
  } catch (const InputError& e) {
    throw InputError(kControllerTitle, e.details());
  }
  return state_space_controller(A, B, C, D, input_map, m, q);
}

Prior parse_prior(const nlohmann::json& j, const Dataset& data, const std::string& field) {
  if (!j.is_object()) fail(field, "must be a MODEL object or {\"model\": MODEL, \"controller\": CONTROLLER}");
  Prior prior;
  const nlohmann::json* model_json_ptr = &j;
  const nlohmann::json* controller_json = nullptr;
  std::string model_field = field;
  if (j.contains("model")) {
    reject_unknown(j, field, {"model", "controller"}, kModelTitle);
    model_json_ptr = &j["model"];
    model_field = field + ".model";
    if (j.contains("controller") && !j["controller"].is_null()) controller_json = &j["controller"];
  }
  prior.model = parse_model(*model_json_ptr, model_field, data.dt);
  const StateSpace& model = prior.model;
  if (std::abs(model.dt - data.dt) > 1e-6 * data.dt)
    fail(model_field + ".dt", "model dt " + fmt(model.dt) + " differs from the data's dt " + fmt(data.dt));
  if (model.num_inputs() != data.num_inputs())
    fail(model_field + ".B", std::to_string(model.num_inputs()) + " columns (inputs), the data have " +
                                 std::to_string(data.num_inputs()) + " inputs");
  if (model.num_outputs() != data.num_outputs())
    fail(model_field + ".C", std::to_string(model.num_outputs()) + " rows (outputs), the data have " +
                                 std::to_string(data.num_outputs()) + " outputs");
  if (controller_json != nullptr) {
    prior.controller = parse_controller(*controller_json, model, data, field + ".controller");
    prior.controller_type = (*controller_json)["type"].get<std::string>();
  }
  return prior;
}

}  // namespace loopid::api
