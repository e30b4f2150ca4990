#include "api/job.hpp"

#include <charconv>
#include <chrono>
#include <cmath>
#include <map>
#include <optional>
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
                                           "diagnose",   "simulation",  "timeout_s", "recursive",
                                           "frequency",  "refine",      "uncertainty"};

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
  Method method = Method::kAuto;
  if (loopid::parse_method(m, &method)) return method;
  fail(field, "unknown method '" + m + "' (expected auto, ocid, okid, frequency or recursive)");
}

void reject_unknown(const json& j, const std::string& field, const std::set<std::string>& known) {
  if (!j.is_object()) fail(field, "must be an object");
  for (auto it = j.begin(); it != j.end(); ++it)
    if (known.count(it.key()) == 0)
      fail(field + "." + it.key(), "unknown field '" + it.key() + "' (expected " + join(known) + ")");
}

std::vector<double> number_list(const json& j, const std::string& field) {
  if (!j.is_array()) fail(field, "must be an array of numbers");
  std::vector<double> out;
  for (std::size_t i = 0; i < j.size(); ++i) {
    if (!j[i].is_number() || !std::isfinite(j[i].get<double>()))
      fail(field + "[" + std::to_string(i) + "]", "must be a finite number");
    out.push_back(j[i].get<double>());
  }
  return out;
}

/// The spec's "recursive" object: observability_indices, alpha_poles, memory
/// (samples, or "inf"), process_noise, measurement_noise (per output), model_from,
/// instruments (auto|reference|input|none).
RecursiveOptions parse_recursive(const json& j, const std::string& field, json* normalized) {
  reject_unknown(j, field,
                 {"observability_indices", "alpha_poles", "memory", "process_noise", "measurement_noise", "model_from",
                  "instruments"});
  RecursiveOptions o;
  if (j.contains("observability_indices")) {
    const json& l = j["observability_indices"];
    if (!l.is_array() || l.empty()) fail(field + ".observability_indices", "must be a non-empty array of integers >= 1");
    for (std::size_t i = 0; i < l.size(); ++i) {
      if (!l[i].is_number_integer() || l[i].get<long>() < 1 || l[i].get<long>() > 1000)
        fail(field + ".observability_indices[" + std::to_string(i) + "]", "must be an integer in 1..1000");
      o.observability_indices.push_back(l[i].get<int>());
    }
  }
  if (j.contains("alpha_poles")) {
    o.alpha_poles = number_list(j["alpha_poles"], field + ".alpha_poles");
    for (std::size_t i = 0; i < o.alpha_poles.size(); ++i)
      if (!(std::abs(o.alpha_poles[i]) < 1.0))
        fail(field + ".alpha_poles[" + std::to_string(i) + "]", "must lie in (-1, 1): alpha must be stable");
  }
  if (j.contains("memory")) {
    const json& mem = j["memory"];
    if (mem.is_string() && mem.get<std::string>() == "inf") o.memory = std::numeric_limits<double>::infinity();
    else if (mem.is_string() && mem.get<std::string>() == "auto") o.memory = 0.0;
    else o.memory = positive(mem, field + ".memory");
  }
  if (j.contains("process_noise")) {
    o.process_noise = number_list(j["process_noise"], field + ".process_noise");
    for (double v : o.process_noise)
      if (v < 0) fail(field + ".process_noise", "must be >= 0");
  }
  if (j.contains("measurement_noise")) {
    o.measurement_noise = number_list(j["measurement_noise"], field + ".measurement_noise");
    for (double v : o.measurement_noise)
      if (!(v > 0)) fail(field + ".measurement_noise", "must be > 0");
  }
  if (j.contains("model_from")) {
    if (!j["model_from"].is_string()) fail(field + ".model_from", "must be \"batch\" or \"recursive\"");
    const std::string v = j["model_from"].get<std::string>();
    if (v == "batch") o.model_from_batch = true;
    else if (v == "recursive") o.model_from_batch = false;
    else fail(field + ".model_from", "must be \"batch\" or \"recursive\"");
  }
  if (j.contains("instruments")) {
    const json& v = j["instruments"];
    if (!v.is_string() || !parse_instruments(v.get<std::string>(), &o.instruments))
      fail(field + ".instruments", "must be \"auto\", \"reference\", \"input\" or \"none\"");
  }
  *normalized = j;
  return o;
}

/// The spec's "frequency" object: degree ("auto" or p >= 1), form
/// (auto|lmfd|rmfd), segment_length, overlap, use_reference, refit,
/// sk_iterations (>= 0), refine_iterations (>= 0), allow_unstable, weighting
/// (relative|absolute).
void parse_frequency(const json& j, const std::string& field, FrequencyOptions* fo, WelchOptions* wo, json* normalized) {
  reject_unknown(j, field, {"degree", "form", "segment_length", "overlap", "use_reference", "refit", "sk_iterations",
                            "refine_iterations", "allow_unstable", "weighting"});
  if (j.contains("weighting")) {
    const std::string w = j["weighting"].is_string() ? j["weighting"].get<std::string>() : std::string();
    if (w == "relative") fo->relative_weighting = true;
    else if (w == "absolute") fo->relative_weighting = false;
    else fail(field + ".weighting", "must be \"relative\" (errors relative to |G|, default) or \"absolute\"");
  }
  const auto count = [&](const char* key, int* out) {
    if (!j.contains(key)) return;
    const json& v = j[key];
    if (!v.is_number_integer() || v.get<long long>() < 0 || v.get<long long>() > 10000)
      fail(field + "." + key, std::string("must be an integer in 0..10000 (0: off)"));
    *out = static_cast<int>(v.get<long long>());
  };
  count("sk_iterations", &fo->sk_iterations);
  count("refine_iterations", &fo->refine.max_iterations);
  if (j.contains("allow_unstable")) {
    if (!j["allow_unstable"].is_boolean()) fail(field + ".allow_unstable", "must be true or false");
    fo->refine.allow_unstable = j["allow_unstable"].get<bool>();
  }
  if (j.contains("degree")) fo->degree = auto_or_int(j["degree"], field + ".degree", 1);
  if (j.contains("form")) {
    if (!j["form"].is_string()) fail(field + ".form", "must be auto, lmfd or rmfd");
    const std::string f = j["form"].get<std::string>();
    if (f == "auto") fo->both = true;
    else if (f == "lmfd") fo->both = false, fo->form = MatrixFraction::kLeft;
    else if (f == "rmfd") fo->both = false, fo->form = MatrixFraction::kRight;
    else fail(field + ".form", "must be auto, lmfd or rmfd");
  }
  if (j.contains("segment_length")) {
    const int L = auto_or_int(j["segment_length"], field + ".segment_length", 8);
    wo->segment_length = L;
  }
  if (j.contains("overlap")) {
    if (!j["overlap"].is_number()) fail(field + ".overlap", "must be a number in [0, 1)");
    wo->overlap = j["overlap"].get<double>();
    if (!(wo->overlap >= 0.0 && wo->overlap < 1.0)) fail(field + ".overlap", "must be in [0, 1)");
  }
  if (j.contains("use_reference")) {
    if (!j["use_reference"].is_boolean()) fail(field + ".use_reference", "must be true or false");
    wo->use_reference = j["use_reference"].get<bool>();
  }
  if (j.contains("refit")) {
    if (!j["refit"].is_boolean()) fail(field + ".refit", "must be true or false");
    fo->refit_input_matrices = j["refit"].get<bool>();
  }
  *normalized = j;
}

/// True when the CSV header names an FRF (a column `f` and G{i}{j}_* columns).
bool is_frf_csv(std::string_view text) {
  std::size_t pos = 0;
  while (pos < text.size()) {
    std::size_t end = text.find('\n', pos);
    if (end == std::string::npos) end = text.size();
    std::string line(text.substr(pos, end - pos));
    pos = end + 1;
    const auto b = line.find_first_not_of(" \t\r");
    if (b == std::string::npos || line[b] == '#') continue;
    bool has_f = false, has_g = false;
    std::size_t start = 0;
    while (start <= line.size()) {
      std::size_t comma = line.find(',', start);
      if (comma == std::string::npos) comma = line.size();
      std::string name = line.substr(start, comma - start);
      std::string clean;
      for (char c : name)
        if (c != '"' && c != ' ' && c != '\t' && c != '\r') clean += static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
      if (clean == "f") has_f = true;
      if (clean.size() > 2 && clean[0] == 'g' && std::isdigit(static_cast<unsigned char>(clean[1]))) has_g = true;
      start = comma + 1;
    }
    return has_f && has_g;
  }
  return false;
}

std::string auto_or_value(int v) { return v > 0 ? std::to_string(v) : std::string("\"auto\""); }

/// Method frequency: the matrix-fraction degree is `frequency.degree`; the
/// top-level `markov_order` is its older spelling (moved into
/// `job->frequency.degree`; both given and different is an error). The
/// normalized spec carries it as frequency.degree and markov_order = null.
void frequency_degree(const json& spec, JobSpec* job, json* normalized) {
  const bool has_degree = spec.contains("frequency") && spec["frequency"].is_object() && spec["frequency"].contains("degree");
  if (spec.contains("markov_order")) {
    const int p = job->options.arx.markov_order;
    if (has_degree && p != job->frequency.degree)
      fail("frequency.degree", "frequency.degree = " + auto_or_value(job->frequency.degree) + " and markov_order = " +
                                   auto_or_value(p) +
                                   " differ: with method frequency markov_order is the older spelling of "
                                   "frequency.degree; give one of them");
    job->frequency.degree = p;
    job->options.arx.markov_order = 0;
  }
  json& f = (*normalized)["frequency"];
  if (!f.is_object()) f = json::object();
  f["degree"] = job->frequency.degree > 0 ? json(job->frequency.degree) : json("auto");
}

SimulationMode parse_simulation(const std::string& s, const std::string& field) {
  if (s == "auto") return SimulationMode::kAuto;
  if (s == "open_loop") return SimulationMode::kOpenLoop;
  if (s == "closed_loop") return SimulationMode::kClosedLoop;
  fail(field, "unknown simulation '" + s + "' (expected auto, open_loop or closed_loop)");
}

using Clock = std::chrono::steady_clock;

}  // namespace

ResolvedText::ResolvedText(std::pair<std::string, std::string> text_and_type)
    : content_type(std::move(text_and_type.second)), owned_(std::move(text_and_type.first)) {}

ResolvedText::ResolvedText(std::string_view view, std::string type, std::shared_ptr<const void> owner)
    : content_type(std::move(type)), view_(view), owner_(std::move(owner)) {}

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
    const ResolvedText resolved = resolve(id);
    options.source = id;
    return parse_dataset_text(resolved.text(), resolved.content_type, options);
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
  if (spec.contains("refine") && !spec["refine"].is_null()) {
    if (!spec["refine"].is_string() || !parse_refinement(spec["refine"].get<std::string>(), &job.options.refine))
      fail("refine", "must be \"auto\", \"on\" or \"off\"");
  }
  if (spec.contains("uncertainty") && !spec["uncertainty"].is_null()) {
    const json& u = spec["uncertainty"];
    CovarianceForm form = CovarianceForm::kSandwich;
    if (u.is_string() && u.get<std::string>() == "off") job.options.uncertainty.enabled = false;
    else if (u.is_string() && parse_covariance_form(u.get<std::string>(), &form)) job.options.uncertainty.form = form;
    else fail("uncertainty", "must be \"sandwich\", \"gaussian\" or \"off\"");
  }
  if (spec.contains("simulation")) {
    if (!spec["simulation"].is_string()) fail("simulation", "must be a string");
    job.options.validation.simulation = parse_simulation(spec["simulation"].get<std::string>(), "simulation");
  }
  if (spec.contains("diagnose") && !spec["diagnose"].is_null()) {
    if (!spec["diagnose"].is_boolean()) fail("diagnose", "must be true or false");
    job.diagnose = spec["diagnose"].get<bool>();
  }
  if (spec.contains("timeout_s") && !spec["timeout_s"].is_null()) job.timeout_s = positive(spec["timeout_s"], "timeout_s");

  if (spec.contains("recursive") && !spec["recursive"].is_null()) {
    if (job.options.method != Method::kRecursive) fail("recursive", "only with method recursive");
    job.recursive = parse_recursive(spec["recursive"], "recursive", &normalized["recursive"]);
  }
  if (spec.contains("frequency") && !spec["frequency"].is_null()) {
    if (job.options.method != Method::kFrequency) fail("frequency", "only with method frequency");
    parse_frequency(spec["frequency"], "frequency", &job.frequency, &job.welch, &normalized["frequency"]);
  }
  if (job.options.method == Method::kFrequency) frequency_degree(spec, &job, &normalized);

  // Datasets.
  if (!spec.contains("dataset") || spec["dataset"].is_null()) fail("dataset", "required");
  if (job.options.method == Method::kFrequency && spec["dataset"].is_object() &&
      (spec["dataset"].contains("csv") || spec["dataset"].contains("id"))) {
    // An FRF CSV as the dataset.
    const json& dv = spec["dataset"];
    std::optional<ResolvedText> resolved;
    std::string_view text;
    std::string source;
    bool csv_text = true;
    if (dv.contains("csv") && dv.size() == 1 && dv["csv"].is_string()) {
      text = dv["csv"].get_ref<const std::string&>();
      source = "dataset.csv";
    } else if (dv.contains("id") && dv.size() == 1 && dv["id"].is_string() && resolve) {
      resolved = resolve(dv["id"].get<std::string>());
      text = resolved->text();
      source = dv["id"].get<std::string>();
      csv_text = resolved->content_type.find("json") == std::string::npos;
    } else {
      csv_text = false;
    }
    if (csv_text && is_frf_csv(text)) {
      if (!dopt.dt) fail("dt", "required for frequency-response data: the fitted model is discrete at dt", 400);
      job.frf = parse_frf_csv(text, *dopt.dt, source);
    }
  }
  if (!job.frf) {
    job.data = parse_dataset_value(spec["dataset"], "dataset", dopt, resolve);
    job.data.fill_default_names();
  } else {
    job.data.dt = job.frf->dt;
    job.data.u.resize(job.frf->num_inputs(), 0);
    job.data.y.resize(job.frf->num_outputs(), 0);
    job.data.fill_default_names();
    if (job.diagnose && *job.diagnose)
      fail("diagnose", "the diagnosis needs time-domain data; the dataset is a frequency response", 422);
    job.diagnose = false;
  }
  json vnorm;
  if (spec.contains("validation") && !spec["validation"].is_null()) {
    const json& v = spec["validation"];
    if (!v.is_object() || v.size() != 1 || !(v.contains("dataset") || v.contains("holdout")))
      fail("validation", "must be {\"dataset\": ..} or {\"holdout\": f} with 0 < f < 1");
    if (v.contains("dataset")) {
      job.validation = parse_dataset_value(v["dataset"], "validation.dataset", dopt, resolve);
      job.validation->fill_default_names();
      if (!job.frf) {
        check_same_channels(job.data, *job.validation, "validation.dataset");
      } else if (job.validation->num_inputs() != job.frf->num_inputs() ||
                 job.validation->num_outputs() != job.frf->num_outputs()) {
        fail("validation.dataset", "has " + std::to_string(job.validation->num_inputs()) + " inputs and " +
                                       std::to_string(job.validation->num_outputs()) + " outputs, the FRF " +
                                       std::to_string(job.frf->num_inputs()) + " and " +
                                       std::to_string(job.frf->num_outputs()));
      }
      vnorm["dataset"] = dataset_summary(*job.validation);
    } else {
      if (job.frf) fail("validation.holdout", "a holdout needs time-domain data; the dataset is a frequency response");
      if (!v["holdout"].is_number()) fail("validation.holdout", "must be a number in (0, 1)");
      job.holdout = v["holdout"].get<double>();
      if (!(job.holdout > 0.0 && job.holdout < 1.0)) fail("validation.holdout", "must be in (0, 1)");
    }
  }
  if (!job.validation && job.frf) {
    vnorm = nullptr;
  } else if (!job.validation) {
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
  // Method frequency runs no ARX: its degree is frequency.degree.
  normalized["markov_order"] = job.options.method == Method::kFrequency ? json(nullptr)
                               : job.options.arx.markov_order > 0     ? json(job.options.arx.markov_order)
                                                                      : json("auto");
  normalized["validation"] = vnorm;
  normalized["prior_model"] = prior_norm;
  normalized["diagnose"] = job.diagnose ? json(*job.diagnose) : json("default");
  normalized["simulation"] = to_string(job.options.validation.simulation);
  normalized["refine"] = to_string(job.options.refine);
  normalized["uncertainty"] =
      job.options.uncertainty.enabled ? json(to_string(job.options.uncertainty.form)) : json("off");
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
    if (key == "method" || key == "simulation" || key == "refine" || key == "uncertainty") {
      spec[key] = value;
    } else if (key == "order" || key == "markov_order" || key == "degree") {
      json v = "auto";
      if (value != "auto") {
        const double x = number(raw_key, value);
        if (x != std::floor(x)) fail(raw_key, "must be \"auto\" or an integer");
        v = static_cast<long>(x);
      }
      if (key == "degree") spec["frequency"]["degree"] = v;  // the matrix-fraction degree of method frequency
      else spec[key] = v;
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
                  "' (expected method, order, markov_order, degree, refine, dt, holdout, simulation, diagnose, timeout_s, time, "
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

namespace {

}  // namespace

const std::vector<JobStage>& job_stages() {
  static const std::vector<JobStage> stages = {{"parse", 0.0},       {"arx", 0.05},       {"markov", 0.3},
                                               {"era", 0.4},         {"refinement", 0.5}, {"validation", 0.7},
                                               {"uncertainty", 0.78}, {"diagnosis", 0.85},  {"report", 0.97},    {"done", 1.0}};
  return stages;
}

namespace {

// The fraction a stage of job_stages starts at.
double stage_start(const char* name) {
  for (const JobStage& s : job_stages())
    if (std::string(name) == s.name) return s.starts_at;
  return 0.0;
}

}  // namespace

const char* stage_at(double progress) {
  const char* name = job_stages().front().name;
  for (const JobStage& s : job_stages())
    if (progress >= s.starts_at) name = s.name;
  return name;
}

double stage_fraction(const std::string& timer_stage) {
  static const std::map<std::string, std::string> names = {
      {"detrend", "parse"},   {"arx", "arx"},        {"recursive", "arx"}, {"welch", "arx"},
      {"markov", "markov"},   {"era", "era"},        {"order_run", "era"}, {"ssfd", "era"},
      {"controller_run", "era"}, {"refine", "refinement"}, {"validation", "validation"},
      {"uncertainty", "uncertainty"}};
  const auto it = names.find(timer_stage);
  return it == names.end() ? -1.0 : stage_start(it->second.c_str());
}

namespace {

/// run_job's body; with `own` (the same object as `spec`) the datasets are
/// moved out of the spec instead of copied.
json run_job_impl(const JobSpec& spec, JobSpec* own, const CancelToken* cancel, const Progress& progress) {
  const auto start = Clock::now();
  // Each stage once, never backwards (a method may time a stage twice).
  double reported = -1.0;
  auto report = [&](double f) {
    if (f <= reported) return;
    reported = f;
    if (progress) progress(f);
  };
  report(0.0);
  Dataset identification, validation;
  std::string validation_source;
  if (spec.validation) {
    identification = own ? std::move(own->data) : spec.data;
    validation = own ? std::move(*own->validation) : *spec.validation;
    validation_source = "given dataset";
  } else if (spec.frf) {
    identification = own ? std::move(own->data) : spec.data;
    validation_source = "none (frequency-response data)";
  } else {
    if (own) {
      identification = std::move(own->data);
      split_in_place(&identification, spec.holdout, &validation);
    } else {
      split(spec.data, spec.holdout, &identification, &validation);
    }
    validation_source = "holdout: last " + std::to_string(static_cast<int>(std::lround(spec.holdout * 100))) +
                        " % of the samples";
  }
  check_cancel(cancel);
  report(stage_start("arx"));

  const StateSpace* prior = spec.prior ? &*spec.prior : nullptr;
  const Controller* controller = spec.prior_controller ? &*spec.prior_controller : nullptr;
  IdentifyOptions options = spec.options;
  options.on_stage = [&report](const std::string& stage) {
    const double f = stage_fraction(stage);
    if (f >= 0) report(f);
  };
  IdentifyResult res;
  json method_field;  // the `recursive` or `frequency` field
  const char* method_key = nullptr;
  try {
    if (spec.options.method == Method::kRecursive) {
      RecursiveIdentifyResult rr =
          identify_recursive(identification, &validation, options, spec.recursive, prior, controller, cancel);
      res = std::move(rr.result);
      if (res.status == Status::kSuccess) {
        method_field = recursive_json(rr.recursive, identification.t0, identification.dt);
        method_field["parameter_change"] = parameter_change_json(rr.change);
      }
      method_key = "recursive";
    } else if (spec.options.method == Method::kFrequency) {
      FrequencyIdentifyResult fr =
          spec.frf ? identify_frequency_frf(*spec.frf, spec.validation ? &validation : nullptr, options,
                                            spec.frequency, prior, controller, cancel)
                   : identify_frequency_data(identification, &validation, options, spec.frequency, spec.welch, prior,
                                             controller, cancel);
      res = std::move(fr.result);
      if (res.status == Status::kSuccess) method_field = frequency_json(fr);
      method_key = "frequency";
    } else {
      res = identify(identification, &validation, options, prior, controller, cancel);
    }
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

  ResultJsonOptions ro;
  ro.validation = res.has_validation ? &validation : nullptr;
  ro.spec = spec.normalized;
  json out = result_json(res, ro);
  if (method_key != nullptr) out[method_key] = std::move(method_field);
  out["data"] = {{"identification", dataset_summary(identification)},
                 {"validation", dataset_summary(validation)},
                 {"validation_source", validation_source}};
  if (spec.frf)
    out["data"]["frf"] = {{"frequencies", spec.frf->f.size()},
                          {"dt", spec.frf->dt},
                          {"inputs", spec.frf->num_inputs()},
                          {"outputs", spec.frf->num_outputs()},
                          {"weighted", spec.frf->w.size() > 0}};

  const bool wanted = diagnosis_wanted(spec, res);
  json diagnosis = nullptr;
  if (wanted) {
    report(stage_start("diagnosis"));
    diagnosis = run_diagnosis(spec, identification, validation, res, cancel);
  }
  report(stage_start("report"));
  out["diagnosis"] = diagnosis;
  out["diagnosis_requested"] = wanted;
  // The prior as given (the report draws its poles, zeros and Bode plots).
  out["prior_model"] = spec.prior ? model_json(*spec.prior) : json(nullptr);

  const double identify_ms = res.timings_ms.count("total") ? res.timings_ms.at("total") : 0.0;
  out["timings_ms"]["identify"] = number_json(identify_ms);
  out["timings_ms"]["total"] = number_json(std::chrono::duration<double, std::milli>(Clock::now() - start).count());
  report(1.0);
  return out;
}

}  // namespace

json run_job(const JobSpec& spec, const CancelToken* cancel, const Progress& progress) {
  return run_job_impl(spec, nullptr, cancel, progress);
}

json run_job(JobSpec&& spec, const CancelToken* cancel, const Progress& progress) {
  return run_job_impl(spec, &spec, cancel, progress);
}

}  // namespace loopid::api
