#include "api/job.hpp"

#include <charconv>
#include <chrono>
#include <cmath>
#include <set>

#include "api/model_json.hpp"
#include "api/result_json.hpp"

namespace loopid::api {

namespace {

using nlohmann::json;
constexpr const char* kSpecTitle = "invalid job spec";

[[noreturn]] void fail(const std::string& field, const std::string& message, int status = 400) {
  ErrorDetail d;
  d.field = field;
  d.message = message;
  throw InputError(kSpecTitle, {d}, status);
}

double positive(const json& j, const std::string& field) {
  if (!j.is_number()) fail(field, "must be a number");
  const double v = j.get<double>();
  if (!(v > 0.0) || !std::isfinite(v)) fail(field, "must be a positive finite number");
  return v;
}

/// "auto" → 0, or an integer ≥ minimum.
int auto_or_int(const json& j, const std::string& field, int minimum) {
  if (j.is_string() && j.get<std::string>() == "auto") return 0;
  bool integral = j.is_number_integer();
  if (j.is_number_float()) {
    const double v = j.get<double>();
    integral = std::isfinite(v) && v == std::floor(v) && std::abs(v) < 1e9;
  }
  if (!integral) fail(field, "must be \"auto\" or an integer >= " + std::to_string(minimum));
  const double v = j.get<double>();
  if (v < minimum || v > 1e6) fail(field, "must be \"auto\" or an integer >= " + std::to_string(minimum));
  return static_cast<int>(v);
}

const std::set<std::string> kSpecFields = {"dataset",    "columns",     "dt",       "method",
                                           "order",      "markov_order", "validation", "prior_model",
                                           "diagnose",   "simulation",  "timeout_s"};

std::string join(const std::set<std::string>& s) {
  std::string out;
  for (const auto& x : s) out += (out.empty() ? "" : ", ") + x;
  return out;
}

void check_same_channels(const Dataset& a, const Dataset& b, const std::string& field) {
  auto count = [&](std::size_t na, std::size_t nb, const char* what) {
    if (na != nb)
      fail(field, "has " + std::to_string(nb) + " " + what + ", the identification data " + std::to_string(na));
  };
  count(static_cast<std::size_t>(a.num_inputs()), static_cast<std::size_t>(b.num_inputs()), "inputs");
  count(static_cast<std::size_t>(a.num_outputs()), static_cast<std::size_t>(b.num_outputs()), "outputs");
  if (a.has_reference() != b.has_reference())
    fail(field, b.has_reference() ? "has reference columns, the identification data none"
                                  : "has no reference columns, the identification data do");
  if (a.has_feedback() != b.has_feedback())
    fail(field, b.has_feedback() ? "has feedback columns, the identification data none"
                                 : "has no feedback columns, the identification data do");
  if (std::abs(a.dt - b.dt) > 1e-6 * a.dt)
    fail(field, "dt " + std::to_string(b.dt) + " differs from the identification data's " + std::to_string(a.dt));
}

Method parse_method(const std::string& m, const std::string& field) {
  if (m == "auto") return Method::kAuto;
  if (m == "ocid") return Method::kOcid;
  if (m == "okid") return Method::kOkid;
  if (m == "frequency" || m == "recursive")
    fail(field, "method '" + m + "' is not implemented yet (use auto, ocid or okid)", 422);
  fail(field, "unknown method '" + m + "' (expected auto, ocid, okid, frequency or recursive)");
}

SimulationMode parse_simulation(const std::string& s, const std::string& field) {
  if (s == "auto") return SimulationMode::kAuto;
  if (s == "open_loop") return SimulationMode::kOpenLoop;
  if (s == "closed_loop") return SimulationMode::kClosedLoop;
  fail(field, "unknown simulation '" + s + "' (expected auto, open_loop or closed_loop)");
}

using Clock = std::chrono::steady_clock;

}  // namespace

Dataset parse_dataset_value(const json& value, const std::string& field, const DatasetOptions& base,
                            const DatasetResolver& resolve) {
  if (!value.is_object())
    fail(field, "must be {\"id\": ..}, {\"csv\": \"..\"} or {\"dt\": .., \"signals\": {..}}");
  DatasetOptions options = base;
  if (value.contains("id")) {
    if (value.size() != 1) fail(field, "{\"id\": ..} takes no other fields");
    if (!value["id"].is_string()) fail(field + ".id", "must be a string");
    const std::string id = value["id"].get<std::string>();
    if (!resolve) fail(field + ".id", "dataset references are not available here", 400);
    const auto [text, type] = resolve(id);
    options.source = id;
    return parse_dataset_text(text, type, options);
  }
  if (value.contains("csv")) {
    if (value.size() != 1) fail(field, "{\"csv\": ..} takes no other fields");
    if (!value["csv"].is_string()) fail(field + ".csv", "must be the CSV text as a string");
    options.source = field + ".csv";
    const std::string& text = value["csv"].get_ref<const std::string&>();
    return parse_csv_dataset(text, options);
  }
  if (value.contains("signals")) return parse_json_dataset(value, options, field);
  fail(field, "must be {\"id\": ..}, {\"csv\": \"..\"} or {\"dt\": .., \"signals\": {..}}");
}

JobSpec parse_job_spec(const json& spec, const DatasetResolver& resolve) {
  if (!spec.is_object()) fail("", "the job spec must be a JSON object");
  {
    std::vector<ErrorDetail> unknown;
    for (auto it = spec.begin(); it != spec.end(); ++it)
      if (kSpecFields.count(it.key()) == 0) {
        ErrorDetail d;
        d.field = it.key();
        d.message = "unknown field '" + it.key() + "' (expected " + join(kSpecFields) + ")";
        unknown.push_back(d);
      }
    if (!unknown.empty()) {
      std::string names;
      for (const auto& d : unknown) names += (names.empty() ? "" : ", ") + d.field;
      throw InputError("unknown field(s) in the job spec: " + names, unknown, 400);
    }
  }
  JobSpec job;
  json normalized;
  DatasetOptions dopt;
  if (spec.contains("columns") && !spec["columns"].is_null()) {
    dopt.columns = parse_column_map(spec["columns"], "columns");
    normalized["columns"] = to_json(*dopt.columns);
  } else {
    normalized["columns"] = nullptr;
  }
  if (spec.contains("dt") && !spec["dt"].is_null()) dopt.dt = positive(spec["dt"], "dt");

  if (spec.contains("method")) {
    if (!spec["method"].is_string()) fail("method", "must be a string");
    job.method = spec["method"].get<std::string>();
    job.options.method = parse_method(job.method, "method");
  }
  if (spec.contains("order")) job.options.era.order = auto_or_int(spec["order"], "order", 1);
  if (spec.contains("markov_order")) job.options.arx.markov_order = auto_or_int(spec["markov_order"], "markov_order", 1);
  if (spec.contains("simulation")) {
    if (!spec["simulation"].is_string()) fail("simulation", "must be a string");
    job.options.validation.simulation = parse_simulation(spec["simulation"].get<std::string>(), "simulation");
  }
  if (spec.contains("diagnose") && !spec["diagnose"].is_null()) {
    if (!spec["diagnose"].is_boolean()) fail("diagnose", "must be true or false");
    job.diagnose = spec["diagnose"].get<bool>();
  }
  if (spec.contains("timeout_s") && !spec["timeout_s"].is_null()) job.timeout_s = positive(spec["timeout_s"], "timeout_s");

  // Datasets.
  if (!spec.contains("dataset") || spec["dataset"].is_null()) fail("dataset", "required");
  job.data = parse_dataset_value(spec["dataset"], "dataset", dopt, resolve);
  job.data.fill_default_names();
  json vnorm;
  if (spec.contains("validation") && !spec["validation"].is_null()) {
    const json& v = spec["validation"];
    if (!v.is_object() || v.size() != 1 || !(v.contains("dataset") || v.contains("holdout")))
      fail("validation", "must be {\"dataset\": ..} or {\"holdout\": f} with 0 < f < 1");
    if (v.contains("dataset")) {
      job.validation = parse_dataset_value(v["dataset"], "validation.dataset", dopt, resolve);
      job.validation->fill_default_names();
      check_same_channels(job.data, *job.validation, "validation.dataset");
      vnorm["dataset"] = dataset_summary(*job.validation);
    } else {
      if (!v["holdout"].is_number()) fail("validation.holdout", "must be a number in (0, 1)");
      job.holdout = v["holdout"].get<double>();
      if (!(job.holdout > 0.0 && job.holdout < 1.0)) fail("validation.holdout", "must be in (0, 1)");
    }
  }
  if (!job.validation) {
    const auto N = static_cast<double>(job.data.samples());
    const auto n_val = static_cast<long>(N * job.holdout + 0.5);
    const long n_id = static_cast<long>(N) - n_val;
    if (n_val < 10 || n_id < 10)
      fail("validation.holdout", "holdout " + std::to_string(job.holdout) + " of " + std::to_string(job.data.samples()) +
                                     " samples leaves " + std::to_string(n_id) + " for identification and " +
                                     std::to_string(n_val) + " for validation (at least 10 each)");
    vnorm["holdout"] = job.holdout;
  }
  if (job.options.method == Method::kOcid && !job.data.has_reference() && !job.data.has_feedback())
    fail("method", "ocid needs a reference (r*) or feedback (uf*) column in the dataset", 422);
  if (job.options.validation.simulation == SimulationMode::kClosedLoop && !job.data.has_reference() &&
      !job.data.has_feedback())
    fail("simulation", "closed_loop simulation is driven by the reference: the dataset needs r* or uf* columns", 422);

  // Prior model and controller.
  json prior_norm = nullptr;
  if (spec.contains("prior_model") && !spec["prior_model"].is_null()) {
    Prior prior = parse_prior(spec["prior_model"], job.data, "prior_model");
    job.prior = prior.model;
    if (prior.controller) job.prior_controller = prior.controller;
    prior_norm = {{"order", prior.model.order()},
                  {"controller", prior.controller_type.empty() ? json(nullptr) : json(prior.controller_type)}};
  }

  normalized["dataset"] = dataset_summary(job.data);
  normalized["dt"] = job.data.dt;
  normalized["method"] = job.method;
  normalized["order"] = job.options.era.order > 0 ? json(job.options.era.order) : json("auto");
  normalized["markov_order"] = job.options.arx.markov_order > 0 ? json(job.options.arx.markov_order) : json("auto");
  normalized["validation"] = vnorm;
  normalized["prior_model"] = prior_norm;
  normalized["diagnose"] = job.diagnose ? json(*job.diagnose) : json("default");
  normalized["simulation"] = to_string(job.options.validation.simulation);
  normalized["timeout_s"] = job.timeout_s;
  job.normalized = std::move(normalized);
  return job;
}

json spec_from_query(const std::string& csv, const std::map<std::string, std::string>& query) {
  json spec;
  spec["dataset"] = {{"csv", csv}};
  json columns = json::object();
  auto number = [](const std::string& key, const std::string& value) {
    double v = 0.0;
    const char* b = value.data();
    const char* e = b + value.size();
    if (b != e && *b == '+') ++b;
    const auto [p, ec] = std::from_chars(b, e, v);
    if (ec != std::errc() || p != e || !std::isfinite(v)) fail(key, "'" + value + "' is not a number");
    return v;
  };
  auto list = [](const std::string& value) {
    json a = json::array();
    std::size_t start = 0;
    while (start <= value.size()) {
      std::size_t comma = value.find(',', start);
      if (comma == std::string::npos) comma = value.size();
      std::string item = value.substr(start, comma - start);
      const auto b = item.find_first_not_of(" \t");
      const auto e = item.find_last_not_of(" \t");
      item = b == std::string::npos ? std::string() : item.substr(b, e - b + 1);
      if (!item.empty()) a.push_back(item);
      start = comma + 1;
    }
    return a;
  };
  std::vector<ErrorDetail> unknown;
  for (const auto& [raw_key, value] : query) {
    std::string key = raw_key;
    if (key.rfind("columns.", 0) == 0) key = key.substr(8);
    if (key == "method" || key == "simulation") {
      spec[key] = value;
    } else if (key == "order" || key == "markov_order") {
      if (value == "auto") spec[key] = "auto";
      else {
        const double v = number(raw_key, value);
        if (v != std::floor(v)) fail(raw_key, "must be \"auto\" or an integer");
        spec[key] = static_cast<long>(v);
      }
    } else if (key == "dt" || key == "timeout_s") {
      spec[key] = number(raw_key, value);
    } else if (key == "holdout") {
      spec["validation"] = {{"holdout", number(raw_key, value)}};
    } else if (key == "diagnose") {
      if (value == "true" || value == "1") spec["diagnose"] = true;
      else if (value == "false" || value == "0") spec["diagnose"] = false;
      else fail(raw_key, "must be true or false");
    } else if (key == "time") {
      columns["time"] = value.empty() ? json(nullptr) : json(value);
    } else if (key == "inputs" || key == "outputs" || key == "references" || key == "feedback") {
      columns[key] = list(value);
    } else {
      ErrorDetail d;
      d.field = raw_key;
      d.message = "unknown query parameter '" + raw_key +
                  "' (expected method, order, markov_order, dt, holdout, simulation, diagnose, timeout_s, time, "
                  "inputs, outputs, references, feedback)";
      unknown.push_back(d);
    }
  }
  if (!unknown.empty()) throw InputError("unknown query parameter(s)", unknown, 400);
  if (!columns.empty()) spec["columns"] = columns;
  return spec;
}

bool diagnosis_wanted(const JobSpec& spec, const IdentifyResult& result) {
  if (spec.diagnose) return *spec.diagnose;
  if (spec.prior) return true;
  if (!result.has_validation) return false;
  const ResidualAnalysis& r = result.validation.residuals;
  for (Eigen::Index i = 0; i < r.whiteness_p_value.size(); ++i)
    if (!(r.whiteness_p_value(i) >= 0.05)) return true;
  for (Eigen::Index i = 0; i < r.independence_p_value.size(); ++i)
    if (!(r.independence_p_value(i) >= 0.05)) return true;
  return false;
}

json run_job(const JobSpec& spec, const CancelToken* cancel, const Progress& progress) {
  const auto start = Clock::now();
  auto report = [&](double f) {
    if (progress) progress(f);
  };
  report(0.0);
  Dataset identification, validation;
  std::string validation_source;
  if (spec.validation) {
    identification = spec.data;
    validation = *spec.validation;
    validation_source = "given dataset";
  } else {
    split(spec.data, spec.holdout, &identification, &validation);
    validation_source = "holdout: last " + std::to_string(static_cast<int>(std::lround(spec.holdout * 100))) +
                        " % of the samples";
  }
  check_cancel(cancel);
  report(0.05);

  const StateSpace* prior = spec.prior ? &*spec.prior : nullptr;
  const Controller* controller = spec.prior_controller ? &*spec.prior_controller : nullptr;
  IdentifyResult res;
  try {
    res = identify(identification, &validation, spec.options, prior, controller, cancel);
  } catch (const std::invalid_argument& e) {
    ErrorDetail d;
    d.message = e.what();
    throw InputError("inconsistent job", {d}, 422);
  }
  if (res.status == Status::kCancelled) throw Cancelled();
  if (res.status != Status::kSuccess)
    throw IdentificationFailed(to_string(res.status), res.message.empty() ? to_string(res.status) : res.message);
  if (res.has_validation && res.validation.status == Status::kInvalidInput) {
    ErrorDetail d;
    d.field = "simulation";
    d.message = res.validation.message;
    throw InputError("validation not possible", {d}, 422);
  }
  check_cancel(cancel);
  report(0.8);

  ResultJsonOptions ro;
  ro.validation = &validation;
  ro.spec = spec.normalized;
  json out = result_json(res, ro);
  out["data"] = {{"identification", dataset_summary(identification)},
                 {"validation", dataset_summary(validation)},
                 {"validation_source", validation_source}};

  const bool wanted = diagnosis_wanted(spec, res);
  json diagnosis = nullptr;
  if (wanted) {
    report(0.85);
    diagnosis = run_diagnosis(spec, identification, validation, res, cancel);
  }
  out["diagnosis"] = diagnosis;
  out["diagnosis_requested"] = wanted;
  if (wanted && diagnosis.is_null()) out["diagnosis_note"] = "diagnosis not available yet";

  const double identify_ms = res.timings_ms.count("total") ? res.timings_ms.at("total") : 0.0;
  out["timings_ms"]["identify"] = number_json(identify_ms);
  out["timings_ms"]["total"] = number_json(std::chrono::duration<double, std::milli>(Clock::now() - start).count());
  report(1.0);
  return out;
}

}  // namespace loopid::api
