// libFuzzer target: MODEL and CONTROLLER JSON (api/model_json.hpp).
//
// Input: one selector byte, then JSON text. selector % 4 picks the parser:
// 0 parse_model without a default dt, 1 parse_model with the data's dt as
// default, 2 parse_prior, 3 parse_controller for a fixed plant; selector / 4
// odd gives the data two inputs, one output and no reference (else one of
// each and a reference r1). api::InputError is the expected rejection; any
// other exception, a crash, a leak or undefined behaviour is a finding, and
// so is an accepted model with a non-finite entry or one that does not read
// back from its own model_json.

#include <cstddef>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <string_view>

#include "api/model_json.hpp"

namespace {

using loopid::Dataset;
using loopid::StateSpace;

constexpr double kDt = 0.01;  // the examples' sample time

Dataset make_data(bool mimo) {
  const Eigen::Index samples = 20;
  Dataset data;
  data.dt = kDt;
  data.u = Eigen::MatrixXd::Random(mimo ? 2 : 1, samples);
  data.y = Eigen::MatrixXd::Random(1, samples);
  if (!mimo) data.r = Eigen::MatrixXd::Random(1, samples);
  data.fill_default_names();
  return data;
}

/// A second-order plant with the data's channels.
StateSpace make_plant(const Dataset& data) {
  StateSpace plant;
  plant.dt = data.dt;
  plant.A = Eigen::MatrixXd::Identity(2, 2) * 0.5;
  plant.B = Eigen::MatrixXd::Ones(2, data.num_inputs());
  plant.C = Eigen::MatrixXd::Ones(data.num_outputs(), 2);
  plant.D = Eigen::MatrixXd::Zero(data.num_outputs(), data.num_inputs());
  return plant;
}

bool all_finite(const StateSpace& m) {
  return std::isfinite(m.dt) && m.A.allFinite() && m.B.allFinite() && m.C.allFinite() && m.D.allFinite() &&
         m.K.allFinite() && m.F.allFinite();
}

bool same(const Eigen::MatrixXd& a, const Eigen::MatrixXd& b) {
  return a.rows() == b.rows() && a.cols() == b.cols() && a == b;
}

/// An accepted model is finite and reads back from its own JSON unchanged.
void check_model(const StateSpace& model) {
  if (!all_finite(model)) {
    std::fprintf(stderr, "parse_model accepted a model with a non-finite entry\n");
    std::abort();
  }
  const StateSpace again = loopid::api::parse_model(loopid::api::model_json(model), "model_json");
  if (again.dt != model.dt || !same(again.A, model.A) || !same(again.B, model.B) || !same(again.C, model.C) ||
      !same(again.D, model.D) || !same(again.K, model.K) || !same(again.F, model.F)) {
    std::fprintf(stderr, "model_json does not read back as the same model\n");
    std::abort();
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (size == 0) return 0;
  const unsigned selector = data[0];
  const std::string_view text(reinterpret_cast<const char*>(data) + 1, size - 1);
  const nlohmann::json j = nlohmann::json::parse(text, nullptr, /*allow_exceptions=*/false);
  if (j.is_discarded()) return 0;  // JSON syntax is fuzz_job_spec's (api::parse_json_text)
  static const Dataset kSiso = make_data(false), kMimo = make_data(true);
  const Dataset& dataset = (selector / 4) % 2 != 0 ? kMimo : kSiso;
  try {
    switch (selector % 4) {
      case 0: check_model(loopid::api::parse_model(j)); break;
      case 1: check_model(loopid::api::parse_model(j, "model", kDt)); break;
      case 2: check_model(loopid::api::parse_prior(j, dataset).model); break;
      default: {
        const loopid::Controller controller = loopid::api::parse_controller(j, make_plant(dataset), dataset);
        controller.check_consistent();
      }
    }
  } catch (const loopid::api::InputError&) {
    // the expected rejection
  }
  return 0;
}
