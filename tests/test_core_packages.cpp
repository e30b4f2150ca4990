// The four package headers of core/ (docs/architecture.md) are
// self-contained, and the names the packages give their enumerations are the
// ones docs/api.md and docs/options.md use, each one parsed back to itself;
// contract errors (LOOPID_THROW_UNLESS) say what, with which values, and where.

#include <catch2/catch.hpp>

#include <set>
#include <stdexcept>
#include <string>

#include "core/diagnosis/diagnosis.hpp"
#include "core/methods/methods.hpp"
#include "core/model/model.hpp"
#include "core/okid/okid.hpp"

TEST_CASE("package headers: every cause has its own docs/api.md name", "[packages][diagnose]") {
  using loopid::Cause;
  const std::set<std::string> expected = {"none",           "missing_mode",     "input_delay", "output_offset",
                                          "input_offset",   "gain_error",       "input_saturation",
                                          "friction",       "time_variation",   "periodic_disturbance"};
  std::set<std::string> names;
  for (int c = static_cast<int>(Cause::kNone); c <= static_cast<int>(Cause::kPeriodicDisturbance); ++c)
    names.insert(loopid::to_string(static_cast<Cause>(c)));
  CHECK(names == expected);
}

TEST_CASE("package headers: method, refinement and criterion names parse back", "[packages][identify]") {
  using namespace loopid;
  for (Method m : {Method::kAuto, Method::kOkid, Method::kOcid, Method::kRecursive, Method::kFrequency}) {
    Method back = Method::kAuto;
    REQUIRE(parse_method(to_string(m), &back));
    CHECK(back == m);
  }
  for (Refinement r : {Refinement::kAuto, Refinement::kOn, Refinement::kOff}) {
    Refinement back = Refinement::kAuto;
    REQUIRE(parse_refinement(to_string(r), &back));
    CHECK(back == r);
  }
  for (InformationCriterion c : {InformationCriterion::kAic, InformationCriterion::kBic}) {
    InformationCriterion back = InformationCriterion::kAic;
    REQUIRE(parse_information_criterion(to_string(c), &back));
    CHECK(back == c);
  }
  Method m;
  CHECK_FALSE(parse_method("n4sid", &m));
  InformationCriterion c;
  CHECK_FALSE(parse_information_criterion("hqc", &c));
  // The defaults of docs/options.md, as the enumerations name them.
  CHECK(std::string(to_string(ArxOptions().criterion)) == "aic");
  CHECK(std::string(to_string(IdentifyOptions().refine)) == "auto");
  CHECK(std::string(to_string(IdentifyOptions().method)) == "auto");
}

TEST_CASE("contract errors name the function, the values, the condition and its file:line", "[packages][model]") {
  // A prior with 2 inputs against data with 1 (check_prior, core/okid/pipeline.cpp).
  loopid::StateSpace prior;
  prior.dt = 0.1;
  prior.A = Eigen::MatrixXd::Identity(2, 2) * 0.5;
  prior.B = Eigen::MatrixXd::Ones(2, 2);
  prior.C = Eigen::MatrixXd::Ones(1, 2);
  prior.D = Eigen::MatrixXd::Zero(1, 2);
  std::string message;
  try {
    loopid::check_prior(&prior, 1, 1, 0.1, "the data");
  } catch (const std::invalid_argument& e) {
    message = e.what();
  }
  INFO(message);
  CHECK(message.rfind("check_prior: ", 0) == 0);
  CHECK(message.find("prior model has 2 inputs and 1 outputs, the data 1 and 1") != std::string::npos);
  CHECK(message.find("condition 'prior->num_inputs() == inputs && prior->num_outputs() == outputs' failed") !=
        std::string::npos);
  CHECK(message.find("at core/okid/pipeline.cpp:") != std::string::npos);
  // A different sample time names both values.
  prior.B = Eigen::MatrixXd::Ones(2, 1);
  prior.D = Eigen::MatrixXd::Zero(1, 1);
  message.clear();
  try {
    loopid::check_prior(&prior, 1, 1, 0.2, "the data");
  } catch (const std::invalid_argument& e) {
    message = e.what();
  }
  CHECK(message.find("prior model dt = 0.1") != std::string::npos);
  CHECK(message.find("= 0.2") != std::string::npos);
}
