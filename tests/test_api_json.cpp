// Model / controller / prior JSON, job spec parsing, and the result JSON of a
// real identification run (api/model_json.hpp, api/job.hpp, api/result_json.hpp).
#include <catch2/catch.hpp>

#include <cmath>
#include <set>
#include <string>

#include "api/job.hpp"
#include "support/input_error.hpp"
#include "support/signals_json.hpp"
#include "api/model_json.hpp"
#include "api/result_json.hpp"
#include "matchers.hpp"
#include "support/closed_loop.hpp"

using loopid::StateSpace;
using loopid::api::InputError;
using nlohmann::json;

namespace {

using loopid::testing::expect_input_error;

json model4() {
  return json::parse(R"({
    "dt": 0.01,
    "A": [[0.9, 0.1, 0, 0], [-0.1, 0.9, 0, 0], [0, 0, 0.5, 0], [0, 0, 0, 0.2]],
    "B": [[0], [1], [0.5], [0.1]],
    "C": [[1, 0, 1, 0]],
    "D": [[0]]
  })");
}

/// A dataset with r1, u1, y1 at dt = 0.01 (values only need to vary).
loopid::Dataset small_dataset() {
  loopid::Dataset d;
  d.dt = 0.01;
  d.u = Eigen::MatrixXd::Random(1, 50);
  d.y = Eigen::MatrixXd::Random(1, 50);
  d.r = Eigen::MatrixXd::Random(1, 50);
  d.fill_default_names();
  return d;
}

std::string csv_text(int n) {
  std::string s = "t,r1,u1,y1\n";
  for (int k = 0; k < n; ++k)
    s += std::to_string(k * 0.01) + "," + std::to_string(std::sin(0.7 * k)) + "," + std::to_string(std::cos(0.3 * k)) +
         "," + std::to_string(std::sin(0.1 * k)) + "\n";
  return s;
}

using loopid::testing::signals_json;

}  // namespace

TEST_CASE("model JSON: parse, defaults and round trip", "[api][json]") {
  json j = model4();
  j.erase("D");
  const StateSpace m = loopid::api::parse_model(j);
  CHECK(m.order() == 4);
  CHECK(m.num_inputs() == 1);
  CHECK(m.num_outputs() == 1);
  CHECK(m.dt == 0.01);
  CHECK(m.D.rows() == 1);
  CHECK(m.D.cols() == 1);
  CHECK(m.D(0, 0) == 0.0);
  CHECK(m.A(1, 0) == -0.1);
  CHECK_FALSE(m.has_kalman_gain());

  const json out = loopid::api::model_json(m);
  CHECK(out["order"] == 4);
  CHECK(out["K"].is_null());
  CHECK(out["F"].is_null());
  const StateSpace back = loopid::api::parse_model(out);
  CHECK(loopid::testing::compare_matrices(back.A, m.A, 0.0));
  CHECK(loopid::testing::compare_matrices(back.B, m.B, 0.0));
  CHECK(loopid::testing::compare_matrices(back.C, m.C, 0.0));

  json with_gains = model4();
  with_gains["K"] = json::parse("[[0.1], [0.2], [0], [0]]");
  with_gains["F"] = json::parse("[[1, 2, 3, 4]]");
  const StateSpace g = loopid::api::parse_model(with_gains);
  CHECK(g.K(1, 0) == 0.2);
  CHECK(g.F(0, 3) == 4.0);
  // A bare number is a 1×1 matrix.
  const StateSpace s = loopid::api::parse_model(json::parse(R"({"dt": 1, "A": 0.5, "B": 1, "C": 2})"));
  CHECK(s.A(0, 0) == 0.5);
  CHECK(s.C(0, 0) == 2.0);
}

TEST_CASE("model JSON: continuous models are discretized by zero-order hold", "[api][json]") {
  // Double integrator: exact ZOH at dt = 0.1 is A = [[1, dt], [0, 1]], B = [dt²/2, dt].
  const StateSpace m = loopid::api::parse_model(
      json::parse(R"({"continuous": true, "dt": 0.1, "A": [[0, 1], [0, 0]], "B": [[0], [1]], "C": [[1, 0]]})"));
  Eigen::MatrixXd A(2, 2), B(2, 1);
  A << 1, 0.1, 0, 1;
  B << 0.005, 0.1;
  CHECK(loopid::testing::compare_matrices(m.A, A, 1e-14));
  CHECK(loopid::testing::compare_matrices(m.B, B, 1e-14));
  CHECK(m.dt == 0.1);
}

TEST_CASE("model JSON: a continuous model whose discretization overflows is rejected", "[api][json]") {
  // e^(1000 · 1) = inf: the discrete A would not be finite.
  const InputError e = expect_input_error(
      [] { loopid::api::parse_model(json::parse(R"({"continuous": true, "dt": 1, "A": 1000, "B": 1, "C": 1})")); });
  CHECK(e.details()[0].field == "model.A");
  CHECK(e.details()[0].message ==
        "its zero-order-hold discretization at dt = 1 is not finite (entries too large for this sample time)");
  // e^700 ≈ 1e304 is finite, the input column (e^700 − 1)/700 · 1e10 is not.
  const InputError b = expect_input_error([] {
    loopid::api::parse_model(json::parse(R"({"continuous": true, "dt": 1, "A": 700, "B": 1e10, "C": 1})"));
  });
  CHECK(b.details()[0].field == "model.B");
}

TEST_CASE("model JSON: dimension errors name the field", "[api][json]") {
  struct Case {
    const char* key;
    json value;
    std::string field;
    std::string message;
  };
  const std::vector<Case> cases = {
      {"B", json::parse("[[0], [1], [0.5]]"), "model.B", "3 rows, expected 4 (rows of A)"},
      {"C", json::parse("[[1, 0, 1]]"), "model.C", "3 columns, expected 4 (rows of A)"},
      {"D", json::parse("[[0, 1]]"), "model.D", "2 columns, expected 1 (columns of B)"},
      {"A", json::parse("[[1, 0], [0, 1, 2]]"), "model.A[1]", "3 entries, row 0 has 2"},
      {"A", json::parse("[[1, 0, 0], [0, 1, 0]]"), "model.A", "2 rows and 3 columns: A must be square"},
      {"K", json::parse("[[1], [2]]"), "model.K", "2 rows, expected 4 (rows of A)"},
      {"F", json::parse("[[1, 2]]"), "model.F", "2 columns, expected 4 (rows of A)"},
      {"B", json::parse("[[0], [\"x\"], [0], [0]]"), "model.B[1][0]", "not a number"},
  };
  for (const Case& c : cases) {
    json j = model4();
    j[c.key] = c.value;
    INFO(c.field);
    const InputError e = expect_input_error([&] { loopid::api::parse_model(j); });
    CHECK(e.details()[0].field == c.field);
    CHECK(e.details()[0].message == c.message);
  }
  json no_dt = model4();
  no_dt.erase("dt");
  CHECK(expect_input_error([&] { loopid::api::parse_model(no_dt); }).details()[0].field == "model.dt");
  CHECK(loopid::api::parse_model(no_dt, "model", 0.02).dt == 0.02);
  json extra = model4();
  extra["Q"] = 1;
  CHECK(expect_input_error([&] { loopid::api::parse_model(extra); }).details()[0].field == "model.Q");
}

TEST_CASE("non-finite numbers become null", "[api][json]") {
  Eigen::MatrixXd M(1, 3);
  M << 1.0, std::nan(""), std::numeric_limits<double>::infinity();
  const json j = loopid::api::matrix_json(M);
  CHECK(j.dump() == "[[1.0,null,null]]");
  CHECK(loopid::api::number_json(-std::numeric_limits<double>::infinity()).is_null());
}

TEST_CASE("prior files and both controller forms", "[api][json]") {
  const loopid::Dataset data = small_dataset();
  SECTION("bare model") {
    const loopid::api::Prior p = loopid::api::parse_prior(model4(), data);
    CHECK(p.model.order() == 4);
    CHECK_FALSE(p.controller.has_value());
  }
  SECTION("observer_state_feedback") {
    json j = {{"model", model4()},
              {"controller", {{"type", "observer_state_feedback"}, {"F", {{0.1, 0.2, 0.3, 0.4}}}, {"L", {{1}, {0}, {0}, {0}}}}}};
    const loopid::api::Prior p = loopid::api::parse_prior(j, data);
    REQUIRE(p.controller.has_value());
    CHECK(p.controller_type == "observer_state_feedback");
    // u = r − F x̂, x̂+ = (A − B F − L C) x̂ + B r + L y.
    Eigen::MatrixXd F(1, 4), L(4, 1);
    F << 0.1, 0.2, 0.3, 0.4;
    L << 1, 0, 0, 0;
    const Eigen::MatrixXd Ac = p.model.A - p.model.B * F - L * p.model.C;
    CHECK(loopid::testing::compare_matrices(p.controller->Ac, Ac, 1e-15));
    CHECK(loopid::testing::compare_matrices(p.controller->Cc, Eigen::MatrixXd(-F), 0.0));
    CHECK(p.controller->Dc(0, 0) == 1.0);
    CHECK(p.controller->Dc(0, 1) == 0.0);
  }
  SECTION("state_space with named inputs") {
    // A PI-like controller on y only: xc+ = xc + 0.01 y, u = -2 xc - 0.5 y (r not listed: zero column).
    json j = {{"model", model4()},
              {"controller",
               {{"type", "state_space"}, {"dt", 0.01}, {"A", {{1.0}}}, {"B", {{0.01}}}, {"C", {{-2.0}}}, {"D", {{-0.5}}},
                {"inputs", {"y1"}}}}};
    const loopid::api::Prior p = loopid::api::parse_prior(j, data);
    REQUIRE(p.controller.has_value());
    CHECK(p.controller->Bc.cols() == 2);
    CHECK(p.controller->Bc(0, 0) == 0.0);   // r1 column
    CHECK(p.controller->Bc(0, 1) == 0.01);  // y1 column
    CHECK(p.controller->Dc(0, 1) == -0.5);
    j["controller"]["inputs"] = {"r1", "y1"};
    j["controller"]["B"] = {{1.0, 0.01}};
    j["controller"]["D"] = {{1.0, -0.5}};
    const loopid::api::Prior p2 = loopid::api::parse_prior(j, data);
    CHECK(p2.controller->Bc(0, 0) == 1.0);
    CHECK(p2.controller->Dc(0, 0) == 1.0);
    SECTION("unknown signal name") {
      j["controller"]["inputs"] = {"r1", "y7"};
      const InputError e = expect_input_error([&] { loopid::api::parse_prior(j, data); });
      CHECK(e.details()[0].field == "prior_model.controller.inputs[1]");
      CHECK(e.details()[0].message.find("'y7'") != std::string::npos);
    }
    SECTION("controller dt differs from the data") {
      j["controller"]["dt"] = 0.02;
      CHECK(expect_input_error([&] { loopid::api::parse_prior(j, data); }).details()[0].field ==
            "prior_model.controller.dt");
    }
    SECTION("B columns do not match the listed inputs") {
      j["controller"]["B"] = {{1.0}};
      const InputError e = expect_input_error([&] { loopid::api::parse_prior(j, data); });
      CHECK(e.details()[0].field == "prior_model.controller.B");
      CHECK(e.details()[0].message == "1 columns, expected 2 (one column per listed input)");
    }
  }
  SECTION("model does not fit the data") {
    json j = model4();
    j["B"] = {{0, 1}, {1, 0}, {0, 0}, {0, 0}};
    j["D"] = {{0, 0}};
    const InputError e = expect_input_error([&] { loopid::api::parse_prior({{"model", j}}, data); });
    CHECK(e.details()[0].field == "prior_model.model.B");
    CHECK(e.details()[0].message.find("the data have 1 inputs") != std::string::npos);
    json k = model4();
    k["dt"] = 0.1;
    CHECK(expect_input_error([&] { loopid::api::parse_prior(k, data); }).details()[0].field == "prior_model.dt");
  }
  SECTION("unknown controller type") {
    json j = {{"model", model4()}, {"controller", {{"type", "pid"}}}};
    CHECK(expect_input_error([&] { loopid::api::parse_prior(j, data); }).details()[0].field ==
          "prior_model.controller.type");
  }
}

TEST_CASE("job spec: fields, defaults and rejections", "[api][job]") {
  const json base = {{"dataset", {{"csv", csv_text(200)}}}};
  SECTION("defaults") {
    const loopid::api::JobSpec s = loopid::api::parse_job_spec(base);
    CHECK(s.data.samples() == 200);
    CHECK(s.data.dt == Approx(0.01).epsilon(1e-9));
    CHECK(s.holdout == 0.3);
    CHECK(s.options.method == loopid::Method::kAuto);
    CHECK(s.options.era.order == 0);
    CHECK(s.options.arx.markov_order == 0);
    CHECK_FALSE(s.diagnose.has_value());
    CHECK(s.timeout_s == 600);
    CHECK(s.normalized["order"] == "auto");
    CHECK(s.normalized["validation"]["holdout"] == 0.3);
    CHECK(s.normalized["dataset"]["references"] == json({"r1"}));
  }
  SECTION("every field") {
    json j = base;
    j["method"] = "okid";
    j["order"] = 4;
    j["markov_order"] = 12;
    j["simulation"] = "open_loop";
    j["diagnose"] = false;
    j["timeout_s"] = 30;
    j["dt"] = 0.01;
    j["validation"] = {{"holdout", 0.25}};
    j["columns"] = {{"inputs", {"u1"}}};
    j["prior_model"] = model4();
    const loopid::api::JobSpec s = loopid::api::parse_job_spec(j);
    CHECK(s.options.method == loopid::Method::kOkid);
    CHECK(s.options.era.order == 4);
    CHECK(s.options.arx.markov_order == 12);
    CHECK(s.options.validation.simulation == loopid::SimulationMode::kOpenLoop);
    CHECK(s.diagnose == false);
    CHECK(s.timeout_s == 30);
    CHECK(s.holdout == 0.25);
    REQUIRE(s.prior.has_value());
    CHECK(s.prior->order() == 4);
    CHECK(s.normalized["markov_order"] == 12);
  }
  SECTION("unknown fields are rejected naming them") {
    json j = base;
    j["foo"] = 1;
    j["ordr"] = 4;
    const InputError e = expect_input_error([&] { loopid::api::parse_job_spec(j); });
    CHECK(e.http_status() == 400);
    REQUIRE(e.details().size() == 2);
    std::set<std::string> fields{e.details()[0].field, e.details()[1].field};
    CHECK(fields == std::set<std::string>{"foo", "ordr"});
    CHECK(std::string(e.what()).find("foo") != std::string::npos);
  }
  SECTION("bad values") {
    struct Case {
      const char* key;
      json value;
      const char* field;
      int status;
    };
    for (const Case& c : {Case{"order", 0, "order", 400}, Case{"order", "many", "order", 400},
                          Case{"markov_order", 2.5, "markov_order", 400}, Case{"method", "n4sid", "method", 400},
                          Case{"simulation", "sideways", "simulation", 400}, Case{"timeout_s", -1, "timeout_s", 400},
                          Case{"diagnose", "yes", "diagnose", 400}, Case{"dt", 0, "dt", 400},
                          Case{"validation", json{{"holdout", 1.5}}, "validation.holdout", 400},
                          Case{"validation", json{{"holdout", 0.3}, {"dataset", 1}}, "validation", 400}}) {
      json j = base;
      j[c.key] = c.value;
      INFO(c.key << " = " << c.value.dump());
      const InputError e = expect_input_error([&] { loopid::api::parse_job_spec(j); });
      CHECK(e.details()[0].field == c.field);
      CHECK(e.http_status() == c.status);
    }
  }
  SECTION("ocid without reference or feedback") {
    std::string csv = "t,u1,y1\n";
    for (int k = 0; k < 50; ++k) csv += std::to_string(k) + "," + std::to_string(k % 3) + "," + std::to_string(k % 5) + "\n";
    const InputError e = expect_input_error(
        [&] { loopid::api::parse_job_spec({{"dataset", {{"csv", csv}}}, {"method", "ocid"}}); });
    CHECK(e.details()[0].field == "method");
    CHECK(e.http_status() == 422);
  }
  SECTION("dataset errors carry the dataset's source") {
    std::string csv = csv_text(30);
    csv += "0.3,1,2\n";  // ragged, file line 32
    const InputError e = expect_input_error([&] { loopid::api::parse_job_spec({{"dataset", {{"csv", csv}}}}); });
    CHECK(e.details()[0].source == "dataset.csv");
    CHECK(e.details()[0].line == 32);
  }
  SECTION("dataset references need a resolver") {
    const json j = {{"dataset", {{"id", "ds_1"}}}};
    CHECK(expect_input_error([&] { loopid::api::parse_job_spec(j); }).details()[0].field == "dataset.id");
    const loopid::api::DatasetResolver resolve = [](const std::string& id) {
      if (id != "ds_1") throw InputError("unknown dataset", {loopid::api::ErrorDetail{"dataset.id", -1, -1, "no such dataset"}}, 404);
      return std::make_pair(csv_text(100), std::string("text/csv"));
    };
    CHECK(loopid::api::parse_job_spec(j, resolve).data.samples() == 100);
    const InputError e = expect_input_error(
        [&] { loopid::api::parse_job_spec({{"dataset", {{"id", "ds_2"}}}}, resolve); });
    CHECK(e.http_status() == 404);
  }
  SECTION("validation dataset must match the channels") {
    std::string csv = "t,r1,r2,u1,u2,y1\n";
    for (int k = 0; k < 50; ++k)
      csv += std::to_string(k) + "," + std::to_string(k % 3) + "," + std::to_string(k % 4) + "," + std::to_string(k % 5) +
             "," + std::to_string(k % 7) + "," + std::to_string(k % 2) + "\n";
    json j = base;
    j["validation"] = {{"dataset", {{"csv", csv}}}};
    const InputError e = expect_input_error([&] { loopid::api::parse_job_spec(j); });
    CHECK(e.details()[0].field == "validation.dataset");
    CHECK(e.details()[0].message.find("has 2 inputs") != std::string::npos);
  }
}

TEST_CASE("spec_from_query maps query parameters", "[api][job]") {
  const std::string csv = "t,u1,u2,y1\n0,1,2,3\n";
  const json s = loopid::api::spec_from_query(
      csv, {{"method", "ocid"}, {"order", "4"}, {"markov_order", "auto"}, {"dt", "0.01"}, {"holdout", "0.2"},
            {"diagnose", "false"}, {"inputs", "u1, u2"}, {"time", "t"}, {"timeout_s", "60"}, {"simulation", "closed_loop"}});
  CHECK(s["dataset"]["csv"] == csv);
  CHECK(s["method"] == "ocid");
  CHECK(s["order"] == 4);
  CHECK(s["markov_order"] == "auto");
  CHECK(s["dt"] == 0.01);
  CHECK(s["validation"]["holdout"] == 0.2);
  CHECK(s["diagnose"] == false);
  CHECK(s["timeout_s"] == 60.0);
  CHECK(s["simulation"] == "closed_loop");
  CHECK(s["columns"]["inputs"] == json({"u1", "u2"}));
  CHECK(s["columns"]["time"] == "t");
  const InputError e = expect_input_error([&] { loopid::api::spec_from_query(csv, {{"colour", "red"}}); });
  CHECK(e.details()[0].field == "colour");
  CHECK(expect_input_error([&] { loopid::api::spec_from_query(csv, {{"dt", "fast"}}); }).details()[0].field == "dt");
  CHECK(expect_input_error([&] { loopid::api::spec_from_query(csv, {{"order", "2.5"}}); }).details()[0].field == "order");
}

TEST_CASE("run_job: the result JSON has every field of docs/api.md", "[api][job][result]") {
  // 4th-order SISO stable plant under observer-based state feedback, low
  // noise (std 0.01), 4000 samples: the ARX Markov parameters are accurate to
  // a few percent of their peak (noise-driven error ~ σ/√N per coefficient
  // times the p-term recursion), which is what is asserted below.
  loopid::testing::ExperimentOptions eo;
  eo.samples = 4000;
  eo.process_noise = 0.01;
  eo.measurement_noise = 0.01;
  const loopid::testing::Experiment ex = loopid::testing::make_experiment(loopid::testing::siso_stable(4), eo, 7);
  const StateSpace& truth = ex.truth.plant;

  json spec;
  spec["dataset"] = signals_json(ex.data);
  spec["prior_model"] = {{"model", loopid::api::model_json(truth)},
                         {"controller",
                          {{"type", "observer_state_feedback"},
                           {"F", loopid::api::matrix_json(truth.F)},
                           {"L", loopid::api::matrix_json(ex.truth.L)}}}};
  const loopid::api::JobSpec job = loopid::api::parse_job_spec(spec);
  std::vector<double> progress;
  const json r = loopid::api::run_job(job, nullptr, [&](double f) { progress.push_back(f); });

  REQUIRE(progress.size() >= 3);
  CHECK(progress.front() == 0.0);
  CHECK(progress.back() == 1.0);
  // Progress advances stage by stage, never backwards; an OCID job with a
  // prior passes every stage of docs/api.md.
  CHECK(std::is_sorted(progress.begin(), progress.end()));
  std::vector<std::string> stages;
  for (double f : progress) stages.push_back(loopid::api::stage_at(f));
  CHECK(stages == std::vector<std::string>{"parse", "arx", "markov", "era", "refinement", "validation",
                                           "uncertainty", "diagnosis", "report", "done"});
  // The uncertainty section: a covariance, and one entry per mode.
  REQUIRE(r["uncertainty"].is_object());
  CHECK(r["uncertainty"]["method"] == "sandwich");
  CHECK(r["uncertainty"]["modes"].size() == r["modes"].size());
  CHECK(r["uncertainty"]["order"]["draws"].get<int>() >= 18);
  CHECK(std::is_sorted(progress.begin(), progress.end()));

  // Serialises to valid JSON and back.
  const json round = json::parse(r.dump());
  CHECK(round == r);

  CHECK(r["method"] == "ocid");
  const json& model = r["model"];
  for (const char* k : {"dt", "order", "A", "B", "C", "D", "K", "F"}) {
    INFO(k);
    CHECK(model.contains(k));
  }
  const int n = model["order"].get<int>();
  CHECK(n >= 1);
  CHECK(model["A"].size() == static_cast<std::size_t>(n));
  CHECK(model["F"].size() == 1);                       // m × n
  CHECK(model["K"].size() == static_cast<std::size_t>(n));  // n × q
  CHECK(model["dt"] == 1.0);

  CHECK(r["hankel_singular_values"].size() >= static_cast<std::size_t>(n));
  CHECK(r["hankel_singular_values"][0].get<double>() >= r["hankel_singular_values"][1].get<double>());
  CHECK(r["order_selection"]["order"] == n);
  CHECK(r["order_selection"]["rule"].is_string());
  CHECK(r["order_selection"]["candidates"].is_array());
  if (!r["order_selection"]["candidates"].empty()) {
    CHECK(r["order_selection"]["candidates"][0].contains("order"));
    CHECK(r["order_selection"]["candidates"][0].contains("score"));
  }
  REQUIRE(r["modes"].size() == static_cast<std::size_t>(n));
  for (const json& m : r["modes"]) {
    CHECK(m["eigenvalue"].size() == 2);
    CHECK(m.contains("frequency_hz"));
    CHECK(m.contains("damping_ratio"));
    CHECK(m["stable"].is_boolean());
  }

  // Markov parameters: system Y_0.. vs the true plant.
  const json& mp = r["markov_parameters"];
  REQUIRE(mp["system"].size() >= 20);
  CHECK(mp["system"].size() <= 50);
  CHECK(mp["kalman"].size() >= 20);
  CHECK(mp["controller"].size() >= 20);
  const auto true_markov = loopid::testing::markov_sequence(truth.A, truth.B, truth.C, truth.D, 20);
  double peak = 0.0, worst = 0.0;
  for (int k = 1; k < 20; ++k) peak = std::max(peak, true_markov[k].norm());
  for (int k = 1; k < 20; ++k) {
    REQUIRE(mp["system"][k].size() == 1);     // q rows
    REQUIRE(mp["system"][k][0].size() == 1);  // m columns
    worst = std::max(worst, std::abs(mp["system"][k][0][0].get<double>() - true_markov[k](0, 0)));
  }
  CHECK(worst / peak < 0.05);
  // Controller Markov W_1 = −F B.
  const double w1 = (-truth.F * truth.B)(0, 0);
  CHECK(std::abs(mp["controller"][0][0][0].get<double>() - w1) < 0.05 * std::max(1.0, std::abs(w1)));

  const json& v = r["validation"];
  REQUIRE(v["fit_percent"].size() == 1);
  CHECK(v["fit_percent"][0].get<double>() > 80.0);
  REQUIRE(v["prediction_fit_percent"].size() == 1);
  CHECK(v["prediction_fit_percent"][0].get<double>() > 80.0);
  CHECK((v["simulation"] == "open_loop" || v["simulation"] == "closed_loop"));
  CHECK(v.contains("input_fit_percent"));
  CHECK(v["x0"].size() == static_cast<std::size_t>(n));
  const json& sr = v["step_response"];
  const std::size_t n_val = static_cast<std::size_t>(std::lround(4000 * 0.3));
  CHECK(sr["t"].size() == n_val);
  CHECK(sr["t"][1].get<double>() - sr["t"][0].get<double>() == Approx(1.0));
  CHECK(sr["t"][0].get<double>() == Approx(ex.data.t0 + 2800.0));
  REQUIRE(sr["measured"].size() == 1);
  CHECK(sr["measured"][0].size() == n_val);
  CHECK(sr["measured"][0][5].get<double>() == Approx(ex.data.y(0, 2805)).margin(1e-12));
  CHECK(sr["identified"][0].size() == n_val);
  CHECK(sr["prior"][0].size() == n_val);
  const json& res = v["residuals"];
  CHECK(res["whiteness_p_value"].size() == 1);
  CHECK(res["independence_p_value"].size() == 1);
  CHECK(res["autocorrelation"].size() == 1);
  CHECK(res["autocorrelation"][0][0].get<double>() == Approx(1.0).margin(1e-9));  // normalised lag 0
  CHECK(res["cross_correlation"].size() == 1);
  CHECK(res["cross_correlation"][0].size() == 1);
  CHECK(res["confidence_95"].get<double>() == Approx(1.96 / std::sqrt(static_cast<double>(n_val))).epsilon(1e-9));
  // The prior (the true plant, with its controller) is validated the same way and fits well.
  REQUIRE(v["prior"].is_object());
  CHECK(v["prior"]["fit_percent"][0].get<double>() > 80.0);

  CHECK(r["diagnosis_requested"] == true);  // default: a prior was given
  // The prior is the true plant with its controller: nothing to find.
  REQUIRE(r["diagnosis"].is_object());
  const json& d = r["diagnosis"];
  CHECK(d["baseline"] == "prior");
  REQUIRE(d["findings"].size() == 1);
  CHECK(d["findings"][0]["cause"] == "none");
  CHECK(d["findings"][0]["evidence"].get<std::string>().find("no extension is significant") != std::string::npos);
  CHECK(d["findings"][0]["status"] == "confirmed");
  CHECK(d["findings"][0]["parameter_intervals"].is_object());
  CHECK(d["fit_percent_before"].size() == 1);
  CHECK(d["extended_model"]["A"].is_array());
  CHECK(r["timings_ms"]["total"].get<double>() > 0.0);
  CHECK(r["timings_ms"]["total"].get<double>() >= r["timings_ms"]["identify"].get<double>());
  CHECK(r["markov_order"]["p"].get<int>() >= 1);
  CHECK(r["hankel"]["block_rows"].get<int>() >= 1);
  CHECK(r["detrend"]["y_mean"].size() == 1);
  CHECK(r["controller_route"].is_string());
  CHECK(r["arx"]["solver"].is_string());
  CHECK(r["spec"]["dataset"]["samples"] == 4000);
  CHECK(r["data"]["identification"]["samples"] == 2800);
}

TEST_CASE("run_job: cancellation and identification failure", "[api][job]") {
  json spec = {{"dataset", {{"csv", csv_text(300)}}}};
  const loopid::api::JobSpec job = loopid::api::parse_job_spec(spec);
  loopid::CancelToken token;
  token.cancel();
  CHECK_THROWS_AS(loopid::api::run_job(job, &token), loopid::Cancelled);

  spec["markov_order"] = 150;  // 210 identification samples cannot support p = 150
  const loopid::api::JobSpec big = loopid::api::parse_job_spec(spec);
  try {
    loopid::api::run_job(big);
    FAIL("expected IdentificationFailed");
  } catch (const loopid::api::IdentificationFailed& e) {
    CHECK(e.status() == "not_enough_data");
    CHECK(std::string(e.what()).size() > 10);
  }
}

TEST_CASE("result_json without validation data: unit step responses; NaN written as null", "[api][result]") {
  loopid::testing::ExperimentOptions eo;
  eo.samples = 2000;
  eo.process_noise = 0.01;
  eo.measurement_noise = 0.01;
  const loopid::testing::Experiment ex = loopid::testing::make_experiment(loopid::testing::siso_stable(4), eo, 11);
  loopid::IdentifyOptions options;
  options.era.order = 4;
  loopid::IdentifyResult res = loopid::identify(ex.data, nullptr, options);
  REQUIRE(res.status == loopid::Status::kSuccess);
  REQUIRE_FALSE(res.has_validation);
  res.timings_ms["bogus"] = std::nan("");
  const json r = loopid::api::result_json(res);
  const json& sr = r["validation"]["step_response"];
  CHECK((sr["kind"] == "unit_step" || sr["kind"] == "closed_loop_unit_step"));
  REQUIRE_FALSE(res.step_identified.empty());
  const auto steps = static_cast<std::size_t>(res.step_identified.front().cols());
  CHECK(sr["t"].size() == steps);
  REQUIRE(sr["identified"].size() == 1);
  CHECK(sr["identified"][0].size() == steps);
  CHECK(sr["measured"].is_null());
  CHECK(sr["prior"].is_null());
  // The step response of the identified model at the last step is near its DC gain.
  if (sr["kind"] == "unit_step") {
    const double dc = res.model.dc_gain()(0, 0);
    CHECK(sr["identified"][0].back().get<double>() == Approx(dc).margin(0.05 * std::max(1.0, std::abs(dc))));
  }
  CHECK(r["timings_ms"]["bogus"].is_null());
  CHECK(json::parse(r.dump()) == r);
  CHECK(r["validation"]["fit_percent"].is_null());
}

TEST_CASE("columns object: unknown keys and wrong types are rejected", "[api][job]") {
  const json base = {{"dataset", {{"csv", csv_text(100)}}}};
  json j = base;
  j["columns"] = {{"inputs", {"u1"}}, {"output", {"y1"}}};
  CHECK(expect_input_error([&] { loopid::api::parse_job_spec(j); }).details()[0].field == "columns.output");
  j["columns"] = {{"inputs", "u1"}};
  CHECK(expect_input_error([&] { loopid::api::parse_job_spec(j); }).details()[0].field == "columns.inputs");
  j["columns"] = {{"inputs", {"u1"}}, {"outputs", {"y1"}}, {"references", {"r1"}}, {"time", "t"}};
  const loopid::api::JobSpec s = loopid::api::parse_job_spec(j);
  CHECK(s.data.reference_names == std::vector<std::string>{"r1"});
  CHECK(s.normalized["columns"]["time"] == "t");
}
