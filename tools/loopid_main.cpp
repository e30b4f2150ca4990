// loopid: identification of plants under feedback from local files (no server).
//
//   loopid identify DATA.csv [options]    identify, print a summary, write the result JSON
//   loopid diagnose DATA.csv [options]    the same with the diagnosis; prints the findings table
//   loopid simulate MODEL.json INPUT.csv  free-run simulation of a model on the input columns
//
// Exit codes: 0 success, 1 internal error, 2 bad input (the message names the
// file and line/column or field), 3 identification failed.

#include <charconv>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <iomanip>
#include <iostream>
#include <map>
#include <optional>
#include <sstream>
#include <string>
#include <vector>

#include <unistd.h>

#include "api/csv.hpp"
#include "api/errors.hpp"
#include "api/job.hpp"
#include "api/report.hpp"
#include "api/mode_summary.hpp"
#include "api/model_json.hpp"
#include "api/platform.hpp"
#include "core/model/simulate.hpp"
#include "core/model/status.hpp"

namespace {

using nlohmann::json;
using loopid::api::ErrorDetail;
using loopid::api::InputError;

constexpr const char* kVersion = "0.1.0";

constexpr int kExitOk = 0;
constexpr int kExitInternal = 1;
constexpr int kExitBadInput = 2;
constexpr int kExitFailed = 3;

const char* kUsage =
    "usage:\n"
    "  loopid identify DATA.csv [options]\n"
    "  loopid diagnose DATA.csv [--prior PRIOR.json] [options]\n"
    "  loopid simulate MODEL.json INPUT.csv [--out OUT.csv] [--quiet]\n"
    "  loopid --help | --version\n"
    "\n"
    "identify / diagnose options:\n"
    "  --method ocid|okid|auto|recursive|frequency\n"
    "                                 identification method (auto: OCID when r* or uf* columns exist)\n"
    "  --order N|auto                 model order (auto: from the Hankel singular values)\n"
    "  --markov-order P|auto          observer (ARX) order p (auto: information criterion); with\n"
    "                                 --method frequency the older spelling of --degree\n"
    "  --uncertainty sandwich|gaussian|off  covariance of the refined model (default sandwich;\n"
    "                                 docs/uncertainty.md)\n"
    "  --refine auto|on|off           prediction-error refinement of the ERA model (auto: for OKID kept\n"
    "                                 only if it also simulates the identification data better)\n"
    "  --prior PRIOR.json             prior model {\"model\": MODEL, \"controller\": ..} or a bare MODEL\n"
    "  --validate STEP.csv            validation dataset (default: hold out the last 30 %)\n"
    "  --holdout F                    fraction held out for validation, 0 < F < 1 (default 0.3)\n"
    "  --dt T                         sample time [s] (needed without a 't' column)\n"
    "  --simulation auto|open_loop|closed_loop   how validation simulates the model\n"
    "  --time NAME, --inputs A,B, --outputs A,B, --references A,B, --feedback A,B\n"
    "                                 explicit column roles (default: by name prefix t, r*, u*, y*, uf*)\n"
    "  --observability-indices 2,1    recursive: observability indices (default: generic, from the order)\n"
    "  --alpha-poles 0.5,0.5          recursive: real roots of alpha (default: the real parts of the\n"
    "                                 slowest A - KC eigenvalues of an OKID/OCID run, else the output bandwidth)\n"
    "  --memory T|inf                 recursive: effective memory of the Kalman filter in samples (default N/20)\n"
    "  --model-from batch|recursive   recursive: model from the batch solve (default) or the final filter estimate\n"
    "  --instruments auto|reference|input|none  recursive: instrumental variables (auto: r when present)\n"
    "  --degree P|auto                frequency: matrix-fraction degree p (auto: information criterion)\n"
    "  --form auto|lmfd|rmfd          frequency: matrix-fraction form (default: both, the better one kept)\n"
    "  --segment-length L             frequency on time data: Welch segment length (default: 2^k <= N/8)\n"
    "  --sk-iterations K              frequency: Sanathanan-Koerner reweightings (default 20, 0 = none)\n"
    "  --refine-iterations K          frequency: Levenberg-Marquardt iterations on the FRF output error\n"
    "                                 (default 100, 0 = none)\n"
    "  --weighting relative|absolute  frequency: errors relative to |G| (default) or absolute (times w)\n"
    "  --allow-unstable               frequency: the refinement may place poles outside the unit circle\n"
    "  --out RESULT.json              write the result JSON (the same as the service's; '-' = stdout)\n"
    "  --report REPORT.html           write the report page (the service's /report; also for a failed run)\n"
    "  --quiet                        print nothing but errors\n"
    "  --no-diagnose                  identify: skip the diagnosis that runs by default when a prior is\n"
    "                                 given or the identified model fails its residual tests\n"
    "\n"
    "'loopid diagnose' runs the identification and the diagnosis: the baseline (the\n"
    "prior if given, else the identified model) is simulated as in validation, the\n"
    "residual analysed, each candidate cause fitted on the identification part and\n"
    "its fit gain measured on the validation part; prints the findings, best first.\n"
    "'loopid identify' prints them too when the diagnosis ran by default (a prior\n"
    "was given, or the identified model failed its residual tests).\n"
    "\n"
    "exit codes: 0 success, 2 bad input (file:line:column: message), 3 identification failed\n";

struct UsageError {
  std::string message;
};

std::string read_file(const std::string& path) { return std::string(loopid::api::FileText::open(path)->view()); }

bool ends_with(const std::string& s, const std::string& suffix) {
  return s.size() >= suffix.size() && s.compare(s.size() - suffix.size(), suffix.size(), suffix) == 0;
}

/// Parsed command line: positionals and --flag values.
struct Args {
  std::vector<std::string> positional;
  std::map<std::string, std::string> values;
  std::map<std::string, bool> switches;
  bool has(const std::string& k) const { return values.count(k) > 0; }
  std::string get(const std::string& k) const { return values.count(k) ? values.at(k) : std::string(); }
};

Args parse_args(int argc, char** argv, int first, const std::vector<std::string>& value_flags,
                const std::vector<std::string>& switch_flags) {
  Args args;
  auto known = [](const std::vector<std::string>& list, const std::string& f) {
    for (const auto& x : list)
      if (x == f) return true;
    return false;
  };
  for (int i = first; i < argc; ++i) {
    std::string a = argv[i];
    if (a.size() > 2 && a.compare(0, 2, "--") == 0) {
      std::string name = a.substr(2), value;
      bool inline_value = false;
      if (const auto eq = name.find('='); eq != std::string::npos) {
        value = name.substr(eq + 1);
        name = name.substr(0, eq);
        inline_value = true;
      }
      if (known(switch_flags, name)) {
        if (inline_value) throw UsageError{"option --" + name + " takes no value"};
        args.switches[name] = true;
      } else if (known(value_flags, name)) {
        if (!inline_value) {
          if (i + 1 >= argc) throw UsageError{"option --" + name + " needs a value"};
          value = argv[++i];
        }
        args.values[name] = value;
      } else {
        throw UsageError{"unknown option '" + a + "'"};
      }
    } else if (a.size() > 1 && a[0] == '-' && a != "-") {
      throw UsageError{"unknown option '" + a + "'"};
    } else {
      args.positional.push_back(a);
    }
  }
  return args;
}

double number_arg(const std::string& flag, const std::string& value) {
  double v = 0.0;
  const char* b = value.data();
  const char* e = b + value.size();
  const auto [p, ec] = std::from_chars(b, e, v);
  if (ec != std::errc() || p != e || !std::isfinite(v)) throw UsageError{"--" + flag + ": '" + value + "' is not a number"};
  return v;
}

json auto_or_int_arg(const std::string& flag, const std::string& value) {
  if (value == "auto") return "auto";
  long v = 0;
  const auto [p, ec] = std::from_chars(value.data(), value.data() + value.size(), v);
  if (ec != std::errc() || p != value.data() + value.size() || v < 1)
    throw UsageError{"--" + flag + ": '" + value + "' is not 'auto' or a positive integer"};
  return v;
}

/// A count flag (an integer >= 0).
json count_arg(const std::string& flag, const std::string& value) {
  long v = 0;
  const auto [p, ec] = std::from_chars(value.data(), value.data() + value.size(), v);
  if (ec != std::errc() || p != value.data() + value.size() || v < 0)
    throw UsageError{"--" + flag + ": '" + value + "' is not an integer >= 0"};
  return v;
}

json name_list(const std::string& value) {
  json a = json::array();
  std::stringstream ss(value);
  std::string item;
  while (std::getline(ss, item, ','))
    if (!item.empty()) a.push_back(item);
  return a;
}

/// Moves prior/validation field errors onto the file they came from.
// A progress bar with the stage's name on standard error, only when it is a
// terminal (and not --quiet); cleared when the job ends.
loopid::api::Progress progress_bar(bool quiet) {
  if (quiet || !isatty(STDERR_FILENO)) return {};
  return [](double f) {
    const int width = 30, filled = static_cast<int>(std::lround(f * width));
    std::fprintf(stderr, "\r[%s%s] %3d %% %-12s", std::string(static_cast<size_t>(filled), '#').c_str(),
                 std::string(static_cast<size_t>(width - filled), '.').c_str(), static_cast<int>(std::lround(100 * f)),
                 loopid::api::stage_at(f));
    if (f >= 1.0) std::fprintf(stderr, "\r%*s\r", width + 20, "");
    std::fflush(stderr);
  };
}

// A bad-input error as the report's problem object (its located messages).
json input_problem(const InputError& e) {
  json details = json::array();
  for (const std::string& line : e.describe_lines()) details.push_back({{"message", line}});
  return {{"title", "bad input"}, {"detail", e.what()}, {"errors", details}};
}

InputError relocate(const InputError& e, const std::string& data, const std::string& prior, const std::string& validate) {
  std::vector<ErrorDetail> details = e.details();
  for (ErrorDetail& d : details) {
    if (!d.source.empty()) continue;
    if (!prior.empty() && d.field.rfind("prior_model", 0) == 0) {
      d.source = prior;
      d.field = d.field.size() > 12 ? d.field.substr(12) : std::string();
    } else if (!validate.empty() && d.field.rfind("validation.dataset", 0) == 0) {
      d.source = validate;
      d.field = d.field.size() > 19 ? d.field.substr(19) : std::string();
    } else if (d.field.rfind("dataset", 0) == 0) {
      d.source = data;
      d.field = d.field.size() > 8 ? d.field.substr(8) : std::string();
    } else if (d.field == "validation.holdout") {
      d.field = "--holdout";
    } else if (!d.field.empty()) {
      d.field = "--" + d.field;  // a job-spec field set from a flag
      for (char& c : d.field)
        if (c == '_') c = '-';
    }
  }
  return InputError(e.what(), details, e.http_status());
}

// ---- summary printing -------------------------------------------------------

std::string fmt(const json& v, int precision = 4) {
  if (v.is_null()) return "n/a";
  if (!v.is_number()) return v.dump();
  std::ostringstream os;
  os << std::setprecision(precision) << v.get<double>();
  return os.str();
}

std::string names(const json& a) {
  std::string s;
  for (const auto& x : a) s += (s.empty() ? "" : ", ") + x.get<std::string>();
  return s;
}

std::string per_channel(const json& values, const json& channel_names, const char* unit) {
  if (!values.is_array()) return "n/a";
  std::string s;
  for (std::size_t i = 0; i < values.size(); ++i) {
    const std::string name = i < channel_names.size() ? channel_names[i].get<std::string>() : std::to_string(i + 1);
    s += (s.empty() ? "" : ", ") + name + " " + fmt(values[i], 4) + unit;
  }
  return s;
}

/// The regression behind the model: the ARX of OKID/OCID, the matrix-fraction
/// fit of method frequency, the batch least squares of method recursive.
void print_regression(const json& r, std::ostream& os) {
  if (r["arx"].is_object()) {
    const json& mo = r["markov_order"];
    os << "  markov p    " << mo["p"] << " (" << mo["rule"].get<std::string>() << ")\n";
    os << "  ARX         " << r["arx"]["rows"] << " rows x " << r["arx"]["regressors"] << " regressors, solver "
       << r["arx"]["solver"].get<std::string>() << ", rank " << r["arx"]["rank"] << ", rcond " << fmt(r["arx"]["rcond"], 3)
       << "\n";
  } else if (r.contains("frequency") && r["frequency"].is_object()) {
    const json& x = r["frequency"];
    os << "  degree p    " << x["degree"] << " (" << x["degree_rule"].get<std::string>() << ")\n";
    os << "  MFD fit     " << x["rows"] << " rows x " << x["unknowns"] << " unknowns, solver "
       << x["solver"].get<std::string>() << ", rank " << x["rank"] << "\n";
  } else if (r.contains("recursive") && r["recursive"].is_object()) {
    const json& x = r["recursive"];
    os << "  regression  " << x["rows"] << " rows x " << x["regressors"].dump() << " regressors per output, solver "
       << x["solver"].get<std::string>() << ", rank " << x["batch_rank"].dump() << "\n";
  }
}

void print_summary(const json& r, const std::string& data_path, std::ostream& os) {
  const json& data = r["data"];
  const json& id = data["identification"];
  const json& val = data["validation"];
  os << "loopid identify " << data_path << "\n";
  os << "  data        " << (id["samples"].get<long>() + val["samples"].get<long>()) << " samples, dt "
     << fmt(id["dt"], 6) << " s; identification " << id["samples"] << ", validation " << val["samples"] << " ("
     << data["validation_source"].get<std::string>() << ")\n";
  os << "              inputs [" << names(id["inputs"]) << "], outputs [" << names(id["outputs"]) << "]";
  if (!id["references"].empty()) os << ", references [" << names(id["references"]) << "]";
  if (!id["feedback"].empty()) os << ", feedback [" << names(id["feedback"]) << "]";
  os << "\n";
  os << "  method      " << r["method"].get<std::string>() << " (" << r["method_reason"].get<std::string>() << ")\n";
  if (r.contains("warnings") && r["warnings"].is_array())
    for (const json& w : r["warnings"])
      os << "  WARNING     " << w.value("code", "") << ": " << w.value("detail", "") << "\n";
  print_regression(r, os);
  os << "  Hankel      " << r["hankel"]["block_rows"] << " block rows x " << r["hankel"]["block_columns"]
     << " block columns\n";
  const json& os_ = r["order_selection"];
  os << "  order       n = " << os_["order"] << " (" << os_["rule"].get<std::string>() << ")\n";
  if (r.contains("refinement") && r["refinement"].is_object())
    os << "  refinement  " << r["refinement"].value("message", "") << "\n";
  os << "  HSV        ";
  const json& hsv = r["hankel_singular_values"];
  for (std::size_t i = 0; i < hsv.size() && i < 12; ++i) os << " " << fmt(hsv[i], 4);
  if (hsv.size() > 12) os << " ... (" << hsv.size() << ")";
  os << "\n";
  os << "  modes       " << std::left << std::setw(28) << "eigenvalue" << std::setw(22) << "Hz" << std::setw(22)
     << "damping"
     << "stable\n";
  for (const loopid::api::SummaryMode& m : loopid::api::summary_modes(r["modes"])) {
    std::ostringstream ev;
    ev << std::setprecision(6) << m.real;
    if (m.pair) ev << " +/- " << m.imag << "i";
    else if (m.imag != 0.0) ev << (m.imag < 0 ? " - " : " + ") << std::abs(m.imag) << "i";  // no conjugate listed
    const auto num = [](double x) { return std::isnan(x) ? json() : json(x); };  // null in the JSON: "n/a"
    // "value ± std" where the uncertainty section has the mode.
    const json& um = r.contains("uncertainty") && r["uncertainty"].is_object() ? r["uncertainty"].value("modes", json())
                                                                                : json();
    auto pm = [&](double x, const char* key) {
      std::string out = fmt(num(x), 4);
      if (um.is_array() && m.index < um.size() && um[m.index].contains(key) && um[m.index][key]["std"].is_number())
        out += " +- " + fmt(um[m.index][key]["std"], 2);
      return out;
    };
    os << "              " << std::setw(28) << ev.str() << std::setw(22) << pm(m.frequency_hz, "frequency_hz")
       << std::setw(22) << pm(m.damping_ratio, "damping_ratio") << (m.stable ? "yes" : "NO") << "\n";
  }
  os << std::right;
  if (r.contains("uncertainty") && r["uncertainty"].is_object()) {
    const json& u = r["uncertainty"];
    os << "  uncertainty ";
    if (u["method"].is_string()) {
      os << u["method"].get<std::string>() << " covariance (95 % intervals: value +- 1.96 std)";
      if (u["dc_gain"].is_object()) {
        os << "; DC gain";
        const json& val = u["dc_gain"]["value"];
        const json& sd = u["dc_gain"]["std"];
        for (std::size_t i = 0; i < val.size(); ++i)
          for (std::size_t j = 0; j < val[i].size(); ++j) os << " " << fmt(val[i][j], 4) << " +- " << fmt(sd[i][j], 2);
      }
    } else {
      os << "none: " << u.value("reason", "");
    }
    os << "\n";
    const json& o = u["order"];
    if (o.is_object() && o["frequency"].is_number())
      os << "              order " << o["chosen"] << " chosen in " << fmt(json(100.0 * o["frequency"].get<double>()), 3)
         << " % of " << o["draws"] << " bootstrap draws\n";
  }
  const json& v = r["validation"];
  const json& outs = id["outputs"];
  const json& ins = id["inputs"];
  os << "  simulation  " << v["simulation"].get<std::string>();
  if (v.contains("simulation_reason")) os << " (" << v["simulation_reason"].get<std::string>() << ")";
  os << "\n";
  os << "  fit         " << per_channel(v["fit_percent"], outs, " %") << "\n";
  os << "  prediction  " << per_channel(v["prediction_fit_percent"], outs, " %") << "\n";
  if (v["input_fit_percent"].is_array()) os << "  input fit   " << per_channel(v["input_fit_percent"], ins, " %") << "\n";
  if (v.contains("prior") && v["prior"].is_object()) {
    os << "  prior fit   " << per_channel(v["prior"]["fit_percent"], outs, " %");
    if (v["prior"]["input_fit_percent"].is_array())
      os << "; input " << per_channel(v["prior"]["input_fit_percent"], ins, " %");
    os << "\n";
  }
  if (v["residuals"].is_object()) {
    const json& res = v["residuals"];
    os << "  residuals   whiteness p: " << per_channel(res["whiteness_p_value"], outs, "")
       << "; independence p: " << per_channel(res["independence_p_value"], outs, "") << " (95 % band "
       << fmt(res["confidence_95"], 3) << ", " << res["max_lag"] << " lags)\n";
    bool white = true;
    for (const auto& p : res["whiteness_p_value"])
      if (!p.is_number() || p.get<double>() < 0.05) white = false;
    for (const auto& p : res["independence_p_value"])
      if (!p.is_number() || p.get<double>() < 0.05) white = false;
    os << "              " << (white ? "white and independent of u at the 5 % level" : "NOT white / independent at the 5 % level")
       << "\n";
  }
  os << "  timings     total " << fmt(r["timings_ms"]["total"], 4) << " ms (";
  bool first = true;
  for (auto it = r["timings_ms"].begin(); it != r["timings_ms"].end(); ++it) {
    if (it.key() == "total") continue;
    os << (first ? "" : ", ") << it.key() << " " << fmt(*it, 3);
    first = false;
  }
  os << ")\n";
}

/// The `recursive` and `frequency` fields of the methods that have them.
std::string fit_list(const json& a) {
  std::ostringstream o;
  o << std::fixed << std::setprecision(1);
  if (!a.is_array()) return "-";
  for (size_t i = 0; i < a.size(); ++i) {
    if (i) o << " ";
    if (a[i].is_number()) o << a[i].get<double>();
    else o << "-";
  }
  return a.empty() ? std::string("-") : o.str();
}

/// A parameter's interval as text: "[lo, hi]" per entry ("[a, b, c]" for an
/// integer parameter's set of values).
std::string interval_text(const json& iv) {
  std::ostringstream o;
  auto one = [&](const json& x) {
    if (!x.is_array() || x.empty() || x[0].is_array()) return;
    o << "[";
    for (size_t i = 0; i < x.size(); ++i) o << (i ? ", " : "") << (x[i].is_number() ? fmt(x[i], 4) : std::string("-"));
    o << "]";
  };
  if (iv.is_array() && !iv.empty() && iv[0].is_array()) {
    for (size_t i = 0; i < iv.size(); ++i) {
      if (i) o << " ";
      one(iv[i]);
    }
  } else {
    one(iv);
  }
  return o.str();
}

/// The findings table of the diagnosis (when it ran).
void print_diagnosis(const json& r, std::ostream& os) {
  if (!r.contains("diagnosis") || !r["diagnosis"].is_object()) return;
  const json& d = r["diagnosis"];
  os << "  diagnosis   baseline " << d.value("baseline", "?") << ", " << d.value("simulation", "?")
     << " simulation, fit before " << fit_list(d["fit_percent_before"]) << " %";
  if (d.contains("input_fit_percent_before") && !d["input_fit_percent_before"].empty())
    os << " (input fit " << fit_list(d["input_fit_percent_before"]) << " %)";
  os << "\n";
  os << "    " << std::left << std::setw(22) << "cause" << std::setw(13) << "status" << std::setw(8) << "score"
     << std::setw(16) << "fit after %" << std::setw(12) << "gain" << "parameters [95 % interval]\n";
  for (const json& f : d["findings"]) {
    std::ostringstream params;
    for (auto it = f["parameters"].begin(); it != f["parameters"].end(); ++it) {
      params << it.key() << "=";
      if (it.value().is_array()) {
        for (size_t i = 0; i < it.value().size(); ++i)
          params << (i ? " " : "") << (it.value()[i].is_number() ? fmt(it.value()[i], 4) : std::string("-"));
      } else if (it.value().is_number()) {
        params << fmt(it.value(), 4);
      } else if (it.value().is_string()) {
        params << it.value().get<std::string>();
      }
      if (f.contains("parameter_intervals") && f["parameter_intervals"].contains(it.key()))
        params << " " << interval_text(f["parameter_intervals"][it.key()]);
      params << " ";
    }
    std::ostringstream score;
    score << std::fixed << std::setprecision(2) << (f["score"].is_number() ? f["score"].get<double>() : 0.0);
    os << "    " << std::left << std::setw(22) << f.value("cause", "?") << std::setw(13) << f.value("status", "-")
       << std::setw(8) << score.str() << std::setw(16) << fit_list(f["fit_percent_after"]) << std::setw(12)
       << fit_list(f["gain_percent"]) << params.str() << "\n";
    if (f.contains("status_reason")) os << "      " << f["status"].get<std::string>() << ": " << f["status_reason"].get<std::string>() << "\n";
    os << "      " << f.value("evidence", "") << "\n";
  }
  os << std::right;
}

void print_method_details(const json& r, std::ostream& os) {
  if (r.contains("recursive") && r["recursive"].is_object()) {
    const json& x = r["recursive"];
    os << "  recursive   observability indices [";
    for (std::size_t i = 0; i < x["observability_indices"].size(); ++i) os << (i ? ", " : "") << x["observability_indices"][i];
    os << "] (" << x["observability_indices_rule"].get<std::string>() << ")\n";
    os << "              alpha poles [";
    for (std::size_t i = 0; i < x["alpha_poles"].size(); ++i) os << (i ? ", " : "") << fmt(x["alpha_poles"][i], 4);
    os << "] (" << x["alpha_rule"].get<std::string>() << ")\n";
    os << "              Q: " << x["Q_rule"].get<std::string>() << "; R: " << x["R_rule"].get<std::string>() << "\n";
    os << "              innovation variance";
    for (const auto& v : x["innovation_variance"]) os << " " << fmt(v, 4);
    os << "; model from " << x["model_from"].get<std::string>() << "; trajectory " << x["t"].size() << " points\n";
    if (x.contains("parameter_change") && x["parameter_change"].is_object()) {
      const json& c = x["parameter_change"];
      os << "              parameter change: "
         << (c["detected"].get<bool>() ? "DETECTED at t = " + fmt(c["change_time_s"], 6) + " s (sample " + c["change_sample"].dump() + ")"
                                       : std::string("none"))
         << " (p " << fmt(c["p_value"], 3) << ")\n";
    }
  }
  if (r.contains("frequency") && r["frequency"].is_object()) {
    const json& x = r["frequency"];
    os << "  frequency   " << x["source"].get<std::string>() << ", " << x["f"].size() << " frequencies; "
       << x["form"].get<std::string>() << " (" << x["form_rule"].get<std::string>() << ")\n";
    if (x["welch"].is_object())
      os << "              Welch " << x["welch"]["window"].get<std::string>() << " window, segments of "
         << x["welch"]["segment_length"] << " samples x " << x["welch"]["segments"] << ", resolution "
         << fmt(x["welch"]["resolution_hz"], 4) << " Hz, " << x["welch"]["estimator"].get<std::string>() << "\n";
    os << "  FRF fit    ";
    for (std::size_t i = 0; i < x["fit_percent"].size(); ++i)
      os << " " << x["channels"][i].get<std::string>() << " " << fmt(x["fit_percent"][i], 6) << " %";
    os << "\n";
  }
}

void write_text(const std::string& path, const std::string& text) {
  if (path == "-") {
    std::cout << text;
    std::cout.flush();
    return;
  }
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  if (out) out << text;
  if (!out) {
    ErrorDetail d;
    d.source = path;
    d.message = std::string("cannot write file: ") + std::strerror(errno);
    throw InputError("cannot write output", {d});
  }
}

// ---- commands ----------------------------------------------------------------

int cmd_identify(int argc, char** argv, bool diagnose) {
  const Args args = parse_args(argc, argv, 2,
                               {"method", "order", "markov-order", "degree", "refine", "uncertainty", "prior", "validate", "holdout", "dt", "simulation",
                                "out", "time", "inputs", "outputs", "references", "feedback", "observability-indices",
                                "alpha-poles", "memory", "model-from", "instruments", "form", "segment-length",
                                "sk-iterations", "refine-iterations", "weighting", "report"},
                               {"quiet", "no-diagnose", "allow-unstable"});
  if (args.positional.size() != 1)
    throw UsageError{args.positional.empty() ? "missing DATA.csv" : "more than one data file given"};
  const std::string data_path = args.positional[0];
  const bool quiet = args.switches.count("quiet") > 0;
  const std::string prior_path = args.get("prior"), validate_path = args.get("validate");
  if (args.has("validate") && args.has("holdout")) throw UsageError{"give either --validate or --holdout, not both"};

  json spec;
  spec["dataset"] = {{"id", data_path}};
  if (args.has("method")) spec["method"] = args.get("method");
  if (args.has("order")) spec["order"] = auto_or_int_arg("order", args.get("order"));
  if (args.has("markov-order")) spec["markov_order"] = auto_or_int_arg("markov-order", args.get("markov-order"));
  if (args.has("refine")) spec["refine"] = args.get("refine");
  if (args.has("uncertainty")) spec["uncertainty"] = args.get("uncertainty");
  if (args.has("dt")) spec["dt"] = number_arg("dt", args.get("dt"));
  if (args.has("simulation")) spec["simulation"] = args.get("simulation");
  if (args.has("holdout")) spec["validation"] = {{"holdout", number_arg("holdout", args.get("holdout"))}};
  if (args.has("validate")) spec["validation"] = {{"dataset", {{"id", validate_path}}}};
  json columns = json::object();
  if (args.has("time")) columns["time"] = args.get("time").empty() ? json(nullptr) : json(args.get("time"));
  for (const char* role : {"inputs", "outputs", "references", "feedback"})
    if (args.has(role)) columns[role] = name_list(args.get(role));
  if (!columns.empty()) spec["columns"] = columns;
  if (diagnose) spec["diagnose"] = true;
  if (args.switches.count("no-diagnose")) {
    if (diagnose) throw UsageError{"--no-diagnose contradicts 'loopid diagnose'"};
    spec["diagnose"] = false;
  }
  {
    json rec = json::object(), freq = json::object();
    if (args.has("observability-indices")) {
      json l = json::array();
      for (const auto& v : name_list(args.get("observability-indices")))
        l.push_back(auto_or_int_arg("observability-indices", v.get<std::string>()));
      rec["observability_indices"] = l;
    }
    if (args.has("alpha-poles")) {
      json a = json::array();
      for (const auto& v : name_list(args.get("alpha-poles"))) a.push_back(number_arg("alpha-poles", v.get<std::string>()));
      rec["alpha_poles"] = a;
    }
    if (args.has("memory"))
      rec["memory"] = args.get("memory") == "inf" || args.get("memory") == "auto" ? json(args.get("memory"))
                                                                                 : json(number_arg("memory", args.get("memory")));
    if (args.has("model-from")) rec["model_from"] = args.get("model-from");
    if (args.has("instruments")) rec["instruments"] = args.get("instruments");
    if (args.has("degree")) freq["degree"] = auto_or_int_arg("degree", args.get("degree"));
    if (args.has("form")) freq["form"] = args.get("form");
    if (args.has("segment-length")) freq["segment_length"] = auto_or_int_arg("segment-length", args.get("segment-length"));
    if (args.has("sk-iterations")) freq["sk_iterations"] = count_arg("sk-iterations", args.get("sk-iterations"));
    if (args.has("refine-iterations"))
      freq["refine_iterations"] = count_arg("refine-iterations", args.get("refine-iterations"));
    if (args.has("weighting")) freq["weighting"] = args.get("weighting");
    if (args.switches.count("allow-unstable")) freq["allow_unstable"] = true;
    if (!rec.empty()) spec["recursive"] = rec;
    if (!freq.empty()) spec["frequency"] = freq;
  }

  // The report page (--report): the result's, or why the run stopped.
  auto write_report = [&args, &data_path, quiet](const json& result, const json& error) {
    if (!args.has("report")) return;
    loopid::api::ReportJob page;
    page.title = data_path;
    page.status = result.is_object() ? "succeeded" : "failed";
    if (args.has("out") && args.get("out") != "-") page.result_href = args.get("out");
    write_text(args.get("report"), loopid::api::render_report(page, result, error));
    if (!quiet) std::cout << "  report      " << args.get("report") << "\n";
  };
  loopid::api::JobSpec job;
  double parse_ms = 0.0;
  try {
    if (!prior_path.empty()) spec["prior_model"] = loopid::api::parse_json_text(read_file(prior_path), prior_path);
    const loopid::api::DatasetResolver resolve = [](const std::string& path) {
      const std::string type = ends_with(path, ".json") ? "application/json" : "text/csv";
      const auto file = loopid::api::FileText::open(path);
      return loopid::api::ResolvedText(file->view(), type, file);
    };
    const auto parse_start = std::chrono::steady_clock::now();
    job = loopid::api::parse_job_spec(spec, resolve);
    parse_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - parse_start).count();
  } catch (const InputError& e) {
    const InputError where = relocate(e, data_path, prior_path, validate_path);
    write_report(nullptr, input_problem(where));
    throw where;
  }
  json result;
  try {
    result = loopid::api::run_job(std::move(job), nullptr, progress_bar(quiet));
  } catch (const InputError& e) {
    const InputError where = relocate(e, data_path, prior_path, validate_path);
    write_report(nullptr, input_problem(where));
    throw where;
  } catch (const loopid::api::IdentificationFailed& e) {
    write_report(nullptr, {{"title", "identification failed (" + e.status() + ")"}, {"detail", e.what()}});
    throw;
  }
  result["timings_ms"]["parse"] = parse_ms;  // reading and checking the files (before the job's total)
  if (!quiet) {
    print_summary(result, data_path, std::cout);
    print_method_details(result, std::cout);
    print_diagnosis(result, std::cout);
  }
  if (args.has("out")) {
    write_text(args.get("out"), result.dump(2) + "\n");
    if (!quiet && args.get("out") != "-") std::cout << "  result      " << args.get("out") << "\n";
  }
  write_report(result, nullptr);
  return kExitOk;
}

void append_number(std::string* out, double v) {
  char buf[64];
  const auto [p, ec] = std::to_chars(buf, buf + sizeof buf, v);
  if (ec == std::errc()) out->append(buf, p);
  else out->append("nan");
}

int cmd_simulate(int argc, char** argv) {
  const Args args = parse_args(argc, argv, 2, {"out"}, {"quiet"});
  if (args.positional.size() != 2) throw UsageError{"simulate needs MODEL.json and INPUT.csv"};
  const std::string model_path = args.positional[0], input_path = args.positional[1];
  const bool quiet = args.switches.count("quiet") > 0;

  loopid::StateSpace model;
  try {
    json j = loopid::api::parse_json_text(read_file(model_path), model_path);
    // A result file or a prior file carries the model under "model".
    if (j.is_object() && j.contains("model")) j = j["model"];
    model = loopid::api::parse_model(j, "model");
  } catch (const InputError& e) {
    std::vector<ErrorDetail> details = e.details();
    for (auto& d : details)
      if (d.source.empty()) d.source = model_path;
    throw InputError(e.what(), details);
  }
  loopid::api::DatasetOptions options;
  options.source = input_path;
  options.dt = model.dt;
  options.require_outputs = false;
  options.require_excitation = false;
  options.min_samples = 1;
  const loopid::Dataset data = loopid::api::parse_csv_dataset(loopid::api::FileText::open(input_path)->view(), options);
  if (data.num_inputs() != model.num_inputs()) {
    ErrorDetail d;
    d.source = input_path;
    d.message = std::to_string(data.num_inputs()) + " input column(s), the model has " +
                std::to_string(model.num_inputs()) + " input(s)";
    throw InputError("inputs do not match the model", {d});
  }
  const Eigen::MatrixXd y = loopid::simulate(model, data.u);

  const int m = data.num_inputs(), q = model.num_outputs();
  std::string out = "t";
  for (const auto& n : data.input_names) out += "," + n;
  for (int i = 0; i < q; ++i) out += ",y" + std::to_string(i + 1);
  out += "\n";
  out.reserve(out.size() + static_cast<std::size_t>(data.samples()) * static_cast<std::size_t>(1 + m + q) * 12);
  for (Eigen::Index k = 0; k < data.samples(); ++k) {
    append_number(&out, data.t0 + static_cast<double>(k) * data.dt);
    for (int j = 0; j < m; ++j) {
      out += ',';
      append_number(&out, data.u(j, k));
    }
    for (int i = 0; i < q; ++i) {
      out += ',';
      append_number(&out, y(i, k));
    }
    out += '\n';
  }
  const std::string out_path = args.has("out") ? args.get("out") : "-";
  write_text(out_path, out);
  if (!quiet && out_path != "-")
    std::cout << "simulated " << data.samples() << " samples of a " << model.order() << "-state model (" << m
              << " input(s), " << q << " output(s), dt " << model.dt << " s, x0 = 0) -> " << out_path << "\n";
  if (!y.allFinite()) std::cerr << "loopid: warning: the simulation diverged (non-finite outputs)\n";
  return kExitOk;
}

}  // namespace

int main(int argc, char** argv) {
  loopid::api::use_huge_pages(argv);
  std::ios::sync_with_stdio(false);
  if (argc < 2) {
    std::cerr << kUsage;
    return kExitBadInput;
  }
  const std::string command = argv[1];
  try {
    if (command == "--help" || command == "-h" || command == "help") {
      std::cout << kUsage;
      return kExitOk;
    }
    if (command == "--version") {
      std::cout << "loopid " << kVersion << "\n";
      return kExitOk;
    }
    for (int i = 2; i < argc; ++i)
      if (std::strcmp(argv[i], "--help") == 0 || std::strcmp(argv[i], "-h") == 0) {
        std::cout << kUsage;
        return kExitOk;
      }
    if (command == "identify") return cmd_identify(argc, argv, false);
    if (command == "diagnose") return cmd_identify(argc, argv, true);
    if (command == "simulate") return cmd_simulate(argc, argv);
    throw UsageError{"unknown command '" + command + "'"};
  } catch (const UsageError& e) {
    std::cerr << "loopid: " << e.message << "\n\n" << kUsage;
    return kExitBadInput;
  } catch (const InputError& e) {
    for (const std::string& line : e.describe_lines()) std::cerr << line << "\n";
    if (!e.details().empty()) std::cerr << "loopid: " << e.what() << "\n";
    return kExitBadInput;
  } catch (const loopid::api::IdentificationFailed& e) {
    std::cerr << "loopid: identification failed (" << e.status() << "): " << e.what() << "\n";
    return kExitFailed;
  } catch (const std::invalid_argument& e) {
    std::cerr << "loopid: invalid input: " << e.what() << "\n";
    return kExitBadInput;
  } catch (const std::exception& e) {
    std::cerr << "loopid: internal error: " << e.what() << "\n";
    return kExitInternal;
  }
}
