// Jobs with `method: recursive` and `method: frequency` through the api layer
// (api/job.hpp, api/result_json.hpp): spec parsing and its located errors,
// FRF CSV datasets, the raw-CSV (HTTP query) path, and the result fields.
#include <catch2/catch.hpp>

#include <cmath>
#include <complex>
#include <sstream>
#include <string>

#include "api/job.hpp"
#include "api/result_json.hpp"
#include "matchers.hpp"
#include "support/closed_loop.hpp"
#include "support/input_error.hpp"
#include "support/signals_json.hpp"

namespace lt = loopid::testing;
using loopid::StateSpace;
using loopid::api::InputError;
using nlohmann::json;

namespace {

using loopid::testing::expect_input_error;

using loopid::testing::signals_json;

/// Exact FRF CSV of `P` at `count` frequencies in (0, Nyquist), 17 digits.
std::string frf_csv(const StateSpace& P, int count, double f_scale = 1.0) {
  std::ostringstream os;
  os.precision(17);
  os << "# exact FRF\nf";
  for (int i = 1; i <= P.num_outputs(); ++i)
    for (int j = 1; j <= P.num_inputs(); ++j) os << ",G" << i << j << "_re,G" << i << j << "_im";
  os << "\n";
  for (int k = 0; k < count; ++k) {
    const double f = (k + 0.5) / count * 0.5 / P.dt * f_scale;
    const Eigen::MatrixXcd G = P.frequency_response(f);
    os << f;
    for (int i = 0; i < P.num_outputs(); ++i)
      for (int j = 0; j < P.num_inputs(); ++j) os << "," << G(i, j).real() << "," << G(i, j).imag();
    os << "\n";
  }
  return os.str();
}

StateSpace plant_2x2(std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  StateSpace P = lt::random_plant(lt::mimo_2x2(4), rng);
  P.dt = 0.01;
  return P;
}

}  // namespace

TEST_CASE("A recursive job returns the model and the decimated theta trajectory", "[api][recursive]") {
  lt::ExperimentOptions eo;
  eo.samples = 6000;
  eo.dt = 0.01;
  eo.process_noise = 0.01;
  eo.measurement_noise = 0.01;
  const lt::Experiment ex = lt::make_experiment(lt::siso_stable(4), eo, 201);
  json spec = {{"dataset", signals_json(ex.data)}, {"method", "recursive"}, {"recursive", {{"memory", 300}}}};
  const loopid::api::JobSpec job = loopid::api::parse_job_spec(spec);
  CHECK(job.options.method == loopid::Method::kRecursive);
  CHECK(job.recursive.memory == 300.0);
  const json r = loopid::api::run_job(job);
  CHECK(r["method"] == "recursive");
  CHECK(r["model"]["order"] == 4);
  const json& x = r["recursive"];
  // 4200 identification samples minus the filter transient, decimated to ≤ 2000.
  REQUIRE(x["t"].is_array());
  CHECK(x["t"].size() <= 2000);
  CHECK(x["t"].size() > 1000);
  CHECK(x["theta"].size() == x["parameter_names"].size());
  CHECK(x["theta"][0].size() == x["t"].size());
  CHECK(x["memory_samples"] == 300.0);
  CHECK(x["observability_indices"] == json::array({4}));
  CHECK(x["alpha"].size() == 5);
  // A time-invariant plant: no parameter change.
  CHECK(x["parameter_change"]["detected"] == false);
  // Time axis in seconds at dt = 0.01, increasing.
  CHECK(x["t"][1].get<double>() > x["t"][0].get<double>());
  // 1 % noise at the plant: the held-out free-run fit is high.
  CHECK(r["validation"]["fit_percent"][0].get<double>() > 85.0);
  // Markov parameters of the result against the truth (5 % of the peak).
  std::vector<Eigen::MatrixXd> est;
  for (const json& Y : r["markov_parameters"]["system"]) {
    Eigen::MatrixXd M(1, 1);
    M(0, 0) = Y[0][0].get<double>();
    est.push_back(M);
  }
  const StateSpace& P = ex.truth.plant;
  const auto truth = lt::markov_sequence(P.A, P.B, P.C, P.D, 40);
  CHECK(lt::markov_relative_error(est, truth, 0, 40) < 0.05);
}

TEST_CASE("A recursive result carries its own regression facts and no ARX section", "[api][recursive]") {
  const lt::Experiment ex = lt::make_experiment(lt::siso_stable(2), lt::ExperimentOptions{}, 203);
  const json spec = {{"dataset", signals_json(ex.data)}, {"method", "recursive"}, {"order", 2}};
  const json r = loopid::api::run_job(loopid::api::parse_job_spec(spec));
  CHECK(r["arx"].is_null());
  CHECK(r["markov_order"].is_null());
  const json& x = r["recursive"];
  CHECK(x["solver"].get<std::string>().find("Kalman filter") != std::string::npos);
  // SISO, n = 2 with the offset: D1[0..1], B1[0..1], c1.
  CHECK(x["regressors"] == json::array({5}));
  CHECK(x["batch_rank"] == json::array({5}));
  CHECK(x["rows"].get<long>() + x["transient_samples"].get<long>() == r["data"]["identification"]["samples"].get<long>());
  CHECK(x["offset"].size() == 1);
  CHECK(x["batch_residual_variance"].size() == 1);
}

TEST_CASE("Recursive spec errors name the field", "[api][recursive]") {
  const lt::Experiment ex = lt::make_experiment(lt::siso_stable(4), lt::ExperimentOptions{}, 202);
  const json ds = signals_json(ex.data);
  auto field_of = [&](const json& spec) {
    const InputError e = expect_input_error([&] { loopid::api::parse_job_spec(spec); });
    return std::make_pair(e.details()[0].field, e.http_status());
  };
  CHECK(field_of({{"dataset", ds}, {"method", "recursive"}, {"recursive", {{"colour", 1}}}}) ==
        std::make_pair(std::string("recursive.colour"), 400));
  CHECK(field_of({{"dataset", ds}, {"method", "okid"}, {"recursive", {{"memory", 10}}}}) ==
        std::make_pair(std::string("recursive"), 400));
  CHECK(field_of({{"dataset", ds}, {"method", "recursive"}, {"recursive", {{"alpha_poles", {0.5, 1.0}}}}}).first ==
        "recursive.alpha_poles[1]");
  CHECK(field_of({{"dataset", ds}, {"method", "recursive"}, {"recursive", {{"observability_indices", {0}}}}}).first ==
        "recursive.observability_indices[0]");
  CHECK(field_of({{"dataset", ds}, {"method", "spectral"}}).first == "method");
  // Indices that do not match the outputs fail in the core: 422 from run_job.
  const json spec = {{"dataset", ds}, {"method", "recursive"}, {"recursive", {{"observability_indices", {2, 2}}}}};
  const loopid::api::JobSpec job = loopid::api::parse_job_spec(spec);
  const InputError e = expect_input_error([&] { loopid::api::run_job(job); });
  CHECK(e.http_status() == 422);
}

TEST_CASE("A frequency job on an FRF CSV fits the exact response of a 2x2 plant", "[api][frequency]") {
  const StateSpace P = plant_2x2(211);
  const json spec = {{"dataset", {{"csv", frf_csv(P, 150)}}}, {"method", "frequency"}, {"dt", 0.01}, {"order", 4}};
  const loopid::api::JobSpec job = loopid::api::parse_job_spec(spec);
  REQUIRE(job.frf.has_value());
  CHECK(job.frf->f.size() == 150);
  const json r = loopid::api::run_job(job);
  CHECK(r["method"] == "frequency");
  CHECK(r["model"]["order"] == 4);
  CHECK(r["model"]["dt"] == 0.01);
  const json& x = r["frequency"];
  CHECK(x["channels"] == json::array({"G11", "G12", "G21", "G22"}));
  REQUIRE(x["fit_percent"].size() == 4);
  // Exact data written with 17 digits: every channel fits to 1e-6 %.
  for (const json& f : x["fit_percent"]) CHECK(f.get<double>() > 100.0 - 1e-6);
  CHECK(x["welch"].is_null());
  CHECK(x["measured"]["re"].size() == 4);
  CHECK(x["fitted"]["im"][3].size() == 150);
  CHECK(r["validation"]["fit_percent"].is_null());  // no time data
  CHECK(r["data"]["frf"]["frequencies"] == 150);
  // Poles of the result against the plant's.
  Eigen::VectorXcd poles(4);
  REQUIRE(r["modes"].size() == 4);
  for (int i = 0; i < 4; ++i)
    poles(i) = {r["modes"][i]["eigenvalue"][0].get<double>(), r["modes"][i]["eigenvalue"][1].get<double>()};
  CHECK(lt::spectrum_distance(poles, P.poles()) < 1e-8);
}

TEST_CASE("A frequency result carries the fit's facts in `frequency`, no ARX section", "[api][frequency]") {
  const StateSpace P = plant_2x2(213);
  const std::string csv = frf_csv(P, 100);
  auto run = [&](json extra) {
    json spec = {{"dataset", {{"csv", csv}}}, {"method", "frequency"}, {"dt", 0.01}, {"order", 4}};
    for (auto it = extra.begin(); it != extra.end(); ++it) spec[it.key()] = it.value();
    return loopid::api::run_job(loopid::api::parse_job_spec(spec));
  };
  const json r = run({{"frequency", {{"degree", 2}, {"form", "lmfd"}}}});
  CHECK(r["arx"].is_null());
  CHECK(r["markov_order"].is_null());
  CHECK(r["spec"]["markov_order"].is_null());
  CHECK(r["spec"]["frequency"]["degree"] == 2);
  const json& x = r["frequency"];
  CHECK(x["degree"] == 2);
  CHECK(x["degree_rule"] == "matrix-fraction degree p of the lmfd: given");
  CHECK(x["degree_candidates"].empty());
  CHECK(x["solver"].get<std::string>().find("lmfd") != std::string::npos);
  // LMFD, p = 2, q = m = 2: 2 x 2 + 3 x 2 = 10 unknowns per column, 2 columns;
  // 2 x 100 frequencies x 2 inputs real equations.
  CHECK(x["unknowns"] == 20);
  CHECK(x["rows"] == 400);
  CHECK(x["rank"] == 10);
  // The older spelling: top-level markov_order is the degree with method frequency.
  const json old = run({{"markov_order", 2}, {"frequency", {{"form", "lmfd"}}}});
  CHECK(old["frequency"]["degree"] == 2);
  CHECK(old["spec"]["frequency"]["degree"] == 2);
  CHECK(old["model"] == r["model"]);
  CHECK(run({{"markov_order", 2}, {"frequency", {{"degree", 2}, {"form", "lmfd"}}}})["frequency"]["degree"] == 2);
  // Automatic degree: the candidates and the rule are reported.
  const json a = run(json::object());
  CHECK(a["spec"]["frequency"]["degree"] == "auto");
  CHECK_FALSE(a["frequency"]["degree_candidates"].empty());
  CHECK(a["frequency"]["degree"] == a["frequency"][a["frequency"]["form"].get<std::string>()]["degree"]);
}

TEST_CASE("frequency.degree: its errors, the conflict with markov_order, the query parameter", "[api][frequency]") {
  const StateSpace P = plant_2x2(214);
  const std::string csv = frf_csv(P, 60);
  const json base = {{"dataset", {{"csv", csv}}}, {"method", "frequency"}, {"dt", 0.01}};
  auto error_of = [&](json extra) {
    json spec = base;
    for (auto it = extra.begin(); it != extra.end(); ++it) spec[it.key()] = it.value();
    return expect_input_error([&] { loopid::api::parse_job_spec(spec); });
  };
  const InputError e = error_of({{"markov_order", 3}, {"frequency", {{"degree", 2}}}});
  CHECK(e.http_status() == 400);
  CHECK(e.details()[0].field == "frequency.degree");
  CHECK(e.details()[0].message.find("frequency.degree = 2") != std::string::npos);
  CHECK(e.details()[0].message.find("markov_order = 3") != std::string::npos);
  const InputError e_auto = error_of({{"markov_order", "auto"}, {"frequency", {{"degree", 2}}}});
  CHECK(e_auto.details()[0].message.find("markov_order = \"auto\"") != std::string::npos);
  CHECK(error_of({{"frequency", {{"degree", 0}}}}).details()[0].field == "frequency.degree");
  CHECK(error_of({{"frequency", {{"degree", 1.5}}}}).details()[0].field == "frequency.degree");
  CHECK(error_of({{"method", "okid"}, {"frequency", {{"degree", 2}}}}).details()[0].field == "frequency");
  // The raw-CSV path: ?degree=P (or auto) sets frequency.degree.
  const json spec = loopid::api::spec_from_query(csv, {{"method", "frequency"}, {"dt", "0.01"}, {"degree", "2"}});
  CHECK(spec["frequency"]["degree"] == 2);
  CHECK(loopid::api::parse_job_spec(spec).frequency.degree == 2);
  CHECK(loopid::api::spec_from_query(csv, {{"degree", "auto"}})["frequency"]["degree"] == "auto");
}

TEST_CASE("The raw-CSV path (query parameters) takes an FRF too", "[api][frequency]") {
  const StateSpace P = plant_2x2(212);
  const json spec = loopid::api::spec_from_query(frf_csv(P, 120), {{"method", "frequency"}, {"dt", "0.01"}});
  const json r = loopid::api::run_job(loopid::api::parse_job_spec(spec));
  CHECK(r["model"]["order"] == 4);  // automatic order from the Hankel singular values
  for (const json& f : r["frequency"]["fit_percent"]) CHECK(f.get<double>() > 100.0 - 1e-6);
}

TEST_CASE("FRF dataset errors: dt, Nyquist with line and column, holdout, diagnosis", "[api][frequency]") {
  const StateSpace P = plant_2x2(213);
  const std::string csv = frf_csv(P, 20);
  {
    const InputError e = expect_input_error(
        [&] { loopid::api::parse_job_spec({{"dataset", {{"csv", csv}}}, {"method", "frequency"}}); });
    CHECK(e.details()[0].field == "dt");
  }
  {
    // dt = 0.02: Nyquist 25 Hz; the data go up to 49 Hz. The first offending
    // row: f_k = (k + 0.5)/20 · 50 ≥ 25 for k = 10, file line 13 (comment, header).
    const InputError e = expect_input_error(
        [&] { loopid::api::parse_job_spec({{"dataset", {{"csv", csv}}}, {"method", "frequency"}, {"dt", 0.02}}); });
    CHECK(e.details()[0].line == 13);
    CHECK(e.details()[0].column == 1);
    CHECK(e.details()[0].message.find("Nyquist") != std::string::npos);
  }
  {
    const InputError e = expect_input_error([&] {
      loopid::api::parse_job_spec(
          {{"dataset", {{"csv", csv}}}, {"method", "frequency"}, {"dt", 0.01}, {"validation", {{"holdout", 0.3}}}});
    });
    CHECK(e.details()[0].field == "validation.holdout");
  }
  {
    const InputError e = expect_input_error([&] {
      loopid::api::parse_job_spec({{"dataset", {{"csv", csv}}}, {"method", "frequency"}, {"dt", 0.01}, {"diagnose", true}});
    });
    CHECK(e.http_status() == 422);
    CHECK(e.details()[0].field == "diagnose");
  }
  {
    const InputError e = expect_input_error([&] {
      loopid::api::parse_job_spec(
          {{"dataset", {{"csv", csv}}}, {"method", "frequency"}, {"dt", 0.01}, {"frequency", {{"form", "both"}}}});
    });
    CHECK(e.details()[0].field == "frequency.form");
  }
}

TEST_CASE("A frequency job on closed-loop time data estimates the FRF with the reference", "[api][frequency]") {
  lt::ExperimentOptions eo;
  eo.samples = 12000;
  eo.dt = 0.01;
  eo.process_noise = 0.01;
  eo.measurement_noise = 0.01;
  const lt::Experiment ex = lt::make_experiment(lt::siso_stable(4), eo, 221);
  const json spec = {{"dataset", signals_json(ex.data)},
                     {"method", "frequency"},
                     {"order", 4},
                     {"frequency", {{"segment_length", 1024}}}};
  const json r = loopid::api::run_job(loopid::api::parse_job_spec(spec));
  const json& w = r["frequency"]["welch"];
  REQUIRE(w.is_object());
  CHECK(w["segment_length"] == 1024);
  CHECK(w["window"] == "hann");
  CHECK(w["resolution_hz"].get<double>() == Approx(100.0 / 1024).epsilon(1e-12));
  CHECK(w["estimator"].get<std::string>().find("reference") != std::string::npos);
  CHECK(r["frequency"]["f"].size() == 511);
  Eigen::VectorXcd poles(4);
  REQUIRE(r["modes"].size() == 4);
  for (int i = 0; i < 4; ++i)
    poles(i) = {r["modes"][i]["eigenvalue"][0].get<double>(), r["modes"][i]["eigenvalue"][1].get<double>()};
  // 1 % noise, 8400 identification samples in 15 segments: poles within 0.02.
  INFO(lt::format_spectrum(poles) << " vs " << lt::format_spectrum(ex.truth.plant.poles()));
  CHECK(lt::spectrum_distance(poles, ex.truth.plant.poles()) < 0.02);
  CHECK(r["validation"]["fit_percent"][0].get<double>() > 80.0);
}
