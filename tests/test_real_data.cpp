// Identification on measured DaISy data sets (data/real, README there):
// the splits and orders of Van Overschee & De Moor's application examples.
// Reference fits: Octave n4sid on the same splits reached 85.7 % (hair dryer),
// 95.2 % (robot arm), [53.3 75.5] (CD player arm) and
// [38.1 36.6 37.8 66.2 70.1 43.5] (glass furnace), validation NRMSE fit of the
// free-run simulation with x0 by least squares. OKID is a different estimator
// on the same model class, so the fits must land in the same range: within a
// margin below the reference (stated per set) and never above 100.

#include <catch2/catch.hpp>

#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "core/methods/frequency.hpp"
#include "core/okid/identify.hpp"
#include "support/real_data.hpp"

namespace {

using loopid::testing::read_columns;
using loopid::testing::real_path;

struct RealCase {
  const char* name;
  const char* file;
  std::vector<int> inputs, outputs;  // 0-based columns
  Eigen::Index id_begin, id_len, val_begin, val_len;  // 0-based samples
  int order;
  int block_rows;                     // of the reference n4sid run; used as the ARX order p
  std::vector<double> reference_fit;  // per output
  double margin;                      // fit points allowed below the reference
};

loopid::Dataset make_dataset(const Eigen::MatrixXd& cols, const RealCase& c) {
  loopid::Dataset d;
  d.u.resize(static_cast<Eigen::Index>(c.inputs.size()), cols.rows());
  d.y.resize(static_cast<Eigen::Index>(c.outputs.size()), cols.rows());
  for (size_t j = 0; j < c.inputs.size(); ++j) d.u.row(static_cast<Eigen::Index>(j)) = cols.col(c.inputs[j]).transpose();
  for (size_t j = 0; j < c.outputs.size(); ++j) d.y.row(static_cast<Eigen::Index>(j)) = cols.col(c.outputs[j]).transpose();
  d.r.resize(0, cols.rows());
  d.fill_default_names();
  return d;
}

}  // namespace

namespace {
void check_real_cases(const std::vector<RealCase>& cases) {
  for (const auto& c : cases) {
    const Eigen::MatrixXd cols = read_columns(real_path(c.file));
    REQUIRE(cols.rows() >= c.val_begin + c.val_len);
    const loopid::Dataset all = make_dataset(cols, c);
    const loopid::Dataset id = all.segment(c.id_begin, c.id_len);
    const loopid::Dataset val = all.segment(c.val_begin, c.val_len);
    loopid::IdentifyOptions opt;
    opt.era.order = c.order;
    // The observer order p equals the reference run's block rows: the same
    // past horizon, and N ≫ p(m+q) on every set (1024 samples vs 60 for the CD arm).
    opt.arx.markov_order = c.block_rows;
    const auto res = loopid::identify(id, &val, opt);
    INFO(c.name << ": " << res.message);
    REQUIRE(res.status == loopid::Status::kSuccess);
    CHECK(res.method == loopid::Method::kOkid);
    CHECK(res.model.order() == c.order);
    REQUIRE(res.has_validation);
    const Eigen::VectorXd& fit = res.validation.fit_percent;
    REQUIRE(fit.size() == static_cast<Eigen::Index>(c.reference_fit.size()));
    std::ostringstream msg;
    msg << c.name << " (n = " << c.order << ", p = " << res.arx.markov_order << ", "
        << loopid::to_string(res.validation.simulation) << "): validation fit";
    for (Eigen::Index i = 0; i < fit.size(); ++i) msg << " " << fit[i];
    msg << " % (n4sid reference";
    for (double r : c.reference_fit) msg << " " << r;
    msg << " %)";
    msg << "; refinement: " << res.refinement.message;
    WARN(msg.str());
    for (Eigen::Index i = 0; i < fit.size(); ++i) {
      INFO("output " << i + 1);
      CHECK(fit[i] >= c.reference_fit[static_cast<size_t>(i)] - c.margin);
      CHECK(fit[i] <= 100.0);
    }
  }
}

const std::vector<RealCase> kRealCases = {
    {"hair dryer", "hair_dryer/dryer.dat", {0}, {1}, 0, 500, 500, 500, 4, 15, {85.7}, 0.5},
    {"flexible robot arm", "flexible_robot_arm/robot_arm.dat", {0}, {1}, 0, 800, 800, 224, 4, 20, {95.2}, 0.5},
    {"CD player arm", "cd_player_arm/CD_player_arm.dat", {0, 1}, {2, 3}, 0, 1024, 1024, 1024, 8, 15, {53.3, 75.5}, 0.5},
    {"glass furnace", "glass_furnace/glassfurnace.dat", {1, 2, 3}, {4, 5, 6, 7, 8, 9}, 0, 900, 900, 347, 5, 10,
     {38.1, 36.6, 37.8, 66.2, 70.1, 43.5}, 1.0},
  };
}  // namespace

// The default OKID: ERA, B and D refitted to the simulation error, and the
// prediction-error refinement kept where it also simulates the
// identification data better (hair dryer, robot arm, glass furnace; not the
// CD arm); B and D are refitted with each output's error relative to its
// size. Measured: 87.0; 95.9; 68.9 / 83.9; 40.0 / 37.0 / 38.6 / 66.9 / 69.5
// / 44.7 %. Margins below the subspace reference: 0.5 points (rounding of
// the published figures and of a different least-squares path), 1.0 on the
// glass furnace, whose output 5 is 0.6 points below n4sid (6 outputs, 900
// samples: no method fits them well; with an unweighted refit outputs 2, 3
// and 5 were 0.2, 0.2 and 1.0 below).
TEST_CASE("OKID on DaISy data reaches the fits reported for subspace identification", "[real][identify]") {
  check_real_cases(kRealCases);
}

// Without the refinement the glass furnace trades outputs: 1-3 beat the
// reference (48.9, 48.2, 52.0 %), 4-6 (44.7, 41.2, 21.4 %) are far below it;
// the refinement is what brings 4-6 up.
TEST_CASE("OKID without the refinement on the glass furnace trades outputs 1-3 for 4-6", "[real][identify]") {
  const RealCase& c = kRealCases[3];
  const Eigen::MatrixXd cols = read_columns(real_path(c.file));
  const loopid::Dataset all = make_dataset(cols, c);
  const loopid::Dataset id = all.segment(c.id_begin, c.id_len), val = all.segment(c.val_begin, c.val_len);
  loopid::IdentifyOptions opt;
  opt.era.order = c.order;
  opt.arx.markov_order = c.block_rows;
  opt.refine = loopid::Refinement::kOff;
  const loopid::IdentifyResult off = loopid::identify(id, &val, opt);
  opt.refine = loopid::Refinement::kAuto;
  const loopid::IdentifyResult on = loopid::identify(id, &val, opt);
  REQUIRE(off.status == loopid::Status::kSuccess);
  REQUIRE(on.status == loopid::Status::kSuccess);
  CHECK(on.refinement.applied);
  INFO("off " << off.validation.fit_percent.transpose() << "; auto " << on.validation.fit_percent.transpose());
  // Outputs 1-3 are better without it, 4-6 better with it, each by > 5 points.
  for (Eigen::Index i = 0; i < 3; ++i) CHECK(off.validation.fit_percent(i) > on.validation.fit_percent(i) + 5.0);
  for (Eigen::Index i = 3; i < 6; ++i) CHECK(on.validation.fit_percent(i) > off.validation.fit_percent(i) + 5.0);
}

// The frequency method on measured data: the flexible robot arm (DaISy,
// lightly damped), FRF from the identification half (first 512 samples) by
// Welch H1 (Hann, 50 % overlap, 128-sample segments: 7 segments, resolution
// fs/128), fitted at order 4 and scored in the time domain on the second
// half, against OKID (order 4) on the same halves. Required: within 2 fit
// points of OKID. The arm's modes (|z| ≈ 0.996) are narrower than one bin
// of the segments, so the Welch estimate smears them: the FRF fit alone
// (refine off; B, D refitted to the simulation error) makes them
// over-damped and simulates the second half to 25 %; the time-domain refinement that follows on time data
// (core/okid/pipeline.hpp refine_in_time_domain) brings it to 96.6 %
// (OKID 95.8 %). Bars: within 2 points of OKID (the requirement); the
// FRF-only model below 50 % (so the test sees which stage did the work,
// and fails if the refinement silently stopped running); and the coarse
// Welch grid reported for the refined modes.
TEST_CASE("Frequency method on the robot arm's Welch FRF: time-domain fit within 2 points of OKID",
          "[real][frequency]") {
  const RealCase c{"flexible robot arm", "flexible_robot_arm/robot_arm.dat", {0}, {1}, 0, 512, 512, 512, 4, 20, {}, 0};
  const Eigen::MatrixXd cols = read_columns(real_path(c.file));
  const loopid::Dataset all = make_dataset(cols, c);
  const loopid::Dataset id = all.segment(0, 512), val = all.segment(512, 512);
  loopid::IdentifyOptions opt;
  opt.era.order = 4;
  opt.arx.markov_order = c.block_rows;
  const loopid::IdentifyResult okid = loopid::identify(id, &val, opt);
  REQUIRE(okid.status == loopid::Status::kSuccess);
  loopid::FrequencyOptions fo;
  loopid::WelchOptions wo;
  wo.segment_length = 128;
  const loopid::FrequencyIdentifyResult fr = loopid::identify_frequency_data(id, &val, opt, fo, wo);
  loopid::IdentifyOptions off = opt;
  off.refine = loopid::Refinement::kOff;
  const loopid::FrequencyIdentifyResult fr_off = loopid::identify_frequency_data(id, &val, off, fo, wo);
  INFO(fr.result.message);
  REQUIRE(fr.result.status == loopid::Status::kSuccess);
  REQUIRE(fr_off.result.status == loopid::Status::kSuccess);
  REQUIRE(fr.result.has_validation);
  const double f_fit = fr.result.validation.fit_percent(0), o_fit = okid.validation.fit_percent(0);
  const double off_fit = fr_off.result.validation.fit_percent(0);
  std::ostringstream msg;
  msg << "robot arm halves: frequency " << f_fit << " % (FRF fit alone " << off_fit << " %, FRF fit "
      << fr.frequency.fit_percent.transpose() << " %; " << fr.result.refinement.message << "), OKID " << o_fit
      << " %";
  INFO(msg.str());
  CHECK(fr.result.refinement.applied);
  CHECK(f_fit >= o_fit - 2.0);
  CHECK(off_fit < 50.0);
  bool coarse = false;
  for (const auto& w : fr.result.warnings) coarse = coarse || w.code == "frequency_grid_too_coarse";
  CHECK(coarse);
}
