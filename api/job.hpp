#pragma once
/// \file job.hpp
/// A job: the JSON spec of docs/api.md ("Job spec"), parsed and validated, and its
/// execution into the result JSON of docs/api.md ("Result"). The server and the
/// CLI both go through these functions, so a job gives the same result in
/// either.

#include <functional>
#include <map>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>
#include <string_view>
#include <utility>

#include "api/csv.hpp"
#include "api/errors.hpp"
#include "core/methods/frequency.hpp"
#include "core/methods/recursive.hpp"
#include "core/model/controller.hpp"
#include "core/model/dataset.hpp"
#include "core/model/status.hpp"
#include "core/okid/identify.hpp"

namespace loopid::api {

/// Everything a job needs, with datasets already parsed.
struct JobSpec {
  Dataset data;                        ///< identification (or whole) dataset
  std::optional<Dataset> validation;   ///< given validation dataset
  double holdout = 0.3;                ///< used when `validation` is empty
  IdentifyOptions options;             ///< method, order, markov_order (not with method frequency), simulation
  std::string method = "auto";         ///< as written in the spec
  std::optional<StateSpace> prior;     ///< prior (analytical) model
  std::optional<Controller> prior_controller;
  std::optional<bool> diagnose;        ///< unset = docs/api.md default
  double timeout_s = 600;
  /// `method: recursive` settings (the spec's "recursive" object).
  RecursiveOptions recursive;
  /// `method: frequency` settings (the spec's "frequency" object; `degree`
  /// from frequency.degree or the older top-level markov_order).
  FrequencyOptions frequency;
  WelchOptions welch;
  /// FRF data (an FRF CSV as the dataset, `method: frequency`); `data` is then empty.
  std::optional<FrequencyData> frf;
  nlohmann::json normalized;           ///< the spec as understood (echoed in results)
};

/// A dataset's raw text and content type ("text/csv" or "application/json"),
/// either owned or a view of memory kept alive by `owner` (a mapped file).
struct ResolvedText {
  ResolvedText(std::pair<std::string, std::string> text_and_type);  // NOLINT: implicit, owning
  ResolvedText(std::string_view view, std::string type, std::shared_ptr<const void> owner);
  std::string_view text() const { return owner_ ? view_ : std::string_view(owned_); }
  std::string content_type;

 private:
  std::string owned_;
  std::string_view view_;
  std::shared_ptr<const void> owner_;
};

/// Source of dataset references {"id": "ds_..."}: returns the stored raw text
/// and its content type, or throws InputError (404-like detail) when unknown.
/// May be empty (then ids are rejected).
using DatasetResolver = std::function<ResolvedText(const std::string& id)>;

/// Parses and validates a JSON job spec; unknown fields are rejected naming
/// them. Throws InputError.
JobSpec parse_job_spec(const nlohmann::json& spec, const DatasetResolver& resolve = {});

/// Builds the JSON spec for a raw CSV upload: the CSV text as the dataset and
/// the spec's scalar fields from query parameters (?method=ocid&order=auto&dt=..).
/// Unknown parameters are rejected. Throws InputError.
nlohmann::json spec_from_query(const std::string& csv, const std::map<std::string, std::string>& query);

/// Progress callback in [0, 1]. The job reports the fraction at which each
/// stage starts (job_stages), so the fraction names the stage (stage_at).
using Progress = std::function<void(double)>;

/// The stages of a job (docs/api.md "Job status", `stage`) in order, with the
/// progress fraction each starts at: parse 0, arx 0.05, markov 0.3, era 0.4,
/// refinement 0.5, validation 0.7, diagnosis 0.85, report 0.97, done 1.
/// (`queued` precedes them; `uncertainty` is reserved.) The recursive and
/// frequency methods report their first estimate (the recursive regression,
/// the FRF) as arx and their realisation as era.
struct JobStage {
  const char* name;
  double starts_at;
};
const std::vector<JobStage>& job_stages();

/// The stage a running job at `progress` is in (the last one started).
const char* stage_at(double progress);

/// The fraction of the stage an identification timer names (detrend, arx,
/// markov, era, refine, validation, recursive, welch, ssfd, ...), or a
/// negative number when it names none.
double stage_fraction(const std::string& timer_stage);

/// Runs the job: identification, validation, diagnosis when asked. Returns the
/// result JSON. Throws IdentificationFailed (status string from core), or
/// loopid::Cancelled when `cancel` fires at a checkpoint.
nlohmann::json run_job(const JobSpec& spec, const CancelToken* cancel = nullptr, const Progress& progress = {});

/// The same, moving the datasets out of `spec` instead of copying them (the
/// identification part of a holdout split keeps the record's storage):
/// `spec.data` and `spec.validation` are left empty.
nlohmann::json run_job(JobSpec&& spec, const CancelToken* cancel = nullptr, const Progress& progress = {});

/// Parses one dataset value of a spec ({"id"}, {"csv"}, {"dt", "signals"}) at
/// JSON path `field`, with the spec's columns and dt in `options`.
Dataset parse_dataset_value(const nlohmann::json& value, const std::string& field, const DatasetOptions& options,
                            const DatasetResolver& resolve = {});

/// Whether the diagnosis should run (docs/api.md defaults): `spec.diagnose` when
/// given, else when a prior model is given or the identified model fails its
/// residual tests (whiteness or independence p-value below 0.05).
bool diagnosis_wanted(const JobSpec& spec, const IdentifyResult& result);

/// The diagnosis of docs/api.md ("Diagnosis") for a finished identification
/// (api/diagnosis_json.cpp: the prior on the raw data, else the identified
/// model on the data about its operating point). Throws InputError (422) when
/// the requested simulation is not possible, loopid::Cancelled on cancel.
nlohmann::json run_diagnosis(const JobSpec& spec, const Dataset& identification, const Dataset& validation,
                             const IdentifyResult& result, const CancelToken* cancel = nullptr);

}  // namespace loopid::api
