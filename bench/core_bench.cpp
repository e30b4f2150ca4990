// The identification core alone, without process start-up or JSON output.
//
//   bench_core synth DATA.csv P [REPEATS] [THREADS]
//     Maps DATA.csv (read_ms) and parses it (parse_ms; then once more on one
//     thread, parse_1thread_ms), holds out the last 30 % for validation (as
//     `loopid identify` does by default), runs OCID with markov order P
//     REPEATS times (default 3) and prints one line of key=value pairs: the
//     parse time, the best identify time, the best with --refine off
//     (identify_era_ms, the ERA chain alone), the best time of the ARX step alone
//     (fit_arx, the Gram matrix and its factor), the identify step timings,
//     the order and the eigenvalues of the identified A ("eig=re,im;re,im;...").
//     THREADS sets ArxOptions::threads (0 = automatic).
//
//   bench_core parse DATA.csv
//     Reads and parses DATA.csv only; prints the two times.
//
//   bench_core daisy SHARED_DATA_REAL_DIR
//     The DaISy sets with Van Overschee & De Moor's splits and orders (as in
//     tests/test_real_data.cpp): prints "name fit1 fit2 ..." per set, the
//     validation NRMSE fit [%] of the free-run simulation with x0 by least squares.

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <iostream>
#include <sstream>
#include <string>
#include <vector>

#include "api/csv.hpp"
#include "api/platform.hpp"
#include "core/okid/arx.hpp"
#include "core/okid/identify.hpp"

namespace {

using Clock = std::chrono::steady_clock;
double ms(Clock::time_point a, Clock::time_point b) { return std::chrono::duration<double, std::milli>(b - a).count(); }


int synth(const std::string& path, int p, int repeats, int threads) {
  const auto t0 = Clock::now();
  const auto file = loopid::api::FileText::open(path);
  const std::string_view text = file->view();
  const auto tr = Clock::now();
  loopid::api::DatasetOptions dopt;
  dopt.source = path;
  const loopid::Dataset all = loopid::api::parse_csv_dataset(text, dopt);
  const auto t1 = Clock::now();
  double parse_1thread = 0.0;
  {
    loopid::api::DatasetOptions one = dopt;
    one.threads = 1;
    const auto a = Clock::now();
    const loopid::Dataset again = loopid::api::parse_csv_dataset(text, one);
    parse_1thread = ms(a, Clock::now());
    if (again.samples() != all.samples()) return 3;
  }
  const Eigen::Index N = all.samples();
  const Eigen::Index n_val = static_cast<Eigen::Index>(0.3 * static_cast<double>(N));
  const loopid::Dataset id = all.segment(0, N - n_val);
  const loopid::Dataset val = all.segment(N - n_val, n_val);

  loopid::IdentifyOptions opt;
  opt.method = loopid::Method::kOcid;
  opt.arx.markov_order = p;
  opt.arx.threads = threads;
  double best_identify = 1e300, best_arx = 1e300;
  loopid::IdentifyResult res;
  for (int r = 0; r < repeats; ++r) {
    const auto a = Clock::now();
    res = loopid::identify(id, &val, opt);
    best_identify = std::min(best_identify, ms(a, Clock::now()));
    if (res.status != loopid::Status::kSuccess) {
      std::cerr << "identify failed: " << res.message << "\n";
      return 3;
    }
  }
  double best_era = 1e300;  // the ERA chain alone (no prediction-error refinement)
  {
    loopid::IdentifyOptions era = opt;
    era.refine = loopid::Refinement::kOff;
    for (int r = 0; r < repeats; ++r) {
      const auto a = Clock::now();
      const loopid::IdentifyResult e = loopid::identify(id, &val, era);
      best_era = std::min(best_era, ms(a, Clock::now()));
      if (e.status != loopid::Status::kSuccess) return 3;
    }
  }
  {
    const loopid::DetrendInfo means = loopid::channel_means(id);
    loopid::ArxOptions ao = opt.arx;
    ao.feedback_regression = true;
    for (int r = 0; r < repeats; ++r) {
      const auto a = Clock::now();
      const loopid::ArxResult ar = loopid::fit_arx(id, ao, nullptr, &means);
      best_arx = std::min(best_arx, ms(a, Clock::now()));
      if (ar.status != loopid::Status::kSuccess) return 3;
    }
  }
  std::printf(
      "samples=%ld read_ms=%.2f parse_ms=%.2f parse_1thread_ms=%.2f identify_ms=%.2f identify_era_ms=%.2f arx_ms=%.2f "
      "order=%d",
      static_cast<long>(N), ms(t0, tr), ms(tr, t1), parse_1thread, best_identify, best_era, best_arx,
      res.model.order());
  for (const auto& [k, v] : res.timings_ms) std::printf(" t_%s=%.2f", k.c_str(), v);
  if (res.has_validation)
    for (Eigen::Index i = 0; i < res.validation.fit_percent.size(); ++i)
      std::printf(" fit%ld=%.2f", static_cast<long>(i + 1), res.validation.fit_percent(i));
  const Eigen::VectorXcd ev = res.model.A.eigenvalues();
  std::printf(" eig=");
  for (Eigen::Index i = 0; i < ev.size(); ++i)
    std::printf("%s%.12g,%.12g", i ? ";" : "", ev(i).real(), ev(i).imag());
  std::printf("\n");
  return 0;
}

Eigen::MatrixXd read_columns(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw std::runtime_error("cannot open " + path);
  std::vector<std::vector<double>> rows;
  std::string line;
  while (std::getline(in, line)) {
    std::istringstream ls(line);
    std::vector<double> row;
    double v;
    while (ls >> v) row.push_back(v);
    if (!row.empty()) rows.push_back(row);
  }
  Eigen::MatrixXd m(static_cast<Eigen::Index>(rows.size()), static_cast<Eigen::Index>(rows.front().size()));
  for (std::size_t i = 0; i < rows.size(); ++i)
    for (std::size_t j = 0; j < rows[i].size(); ++j)
      m(static_cast<Eigen::Index>(i), static_cast<Eigen::Index>(j)) = rows[i][j];
  return m;
}

struct RealCase {
  const char* name;
  const char* file;
  std::vector<int> inputs, outputs;  // 0-based columns
  Eigen::Index id_begin, id_len, val_begin, val_len;
  int order, block_rows;
};

int daisy(const std::string& dir) {
  const std::vector<RealCase> cases = {
      {"hair_dryer", "hair_dryer/dryer.dat", {0}, {1}, 0, 500, 500, 500, 4, 15},
      {"robot_arm", "flexible_robot_arm/robot_arm.dat", {0}, {1}, 0, 800, 800, 224, 4, 20},
      {"cd_player_arm", "cd_player_arm/CD_player_arm.dat", {0, 1}, {2, 3}, 0, 1024, 1024, 1024, 8, 15},
      {"glass_furnace", "glass_furnace/glassfurnace.dat", {1, 2, 3}, {4, 5, 6, 7, 8, 9}, 0, 900, 900, 347, 5, 10},
  };
  for (const auto& c : cases) {
    const Eigen::MatrixXd cols = read_columns(dir + "/" + c.file);
    loopid::Dataset all;
    all.u.resize(static_cast<Eigen::Index>(c.inputs.size()), cols.rows());
    all.y.resize(static_cast<Eigen::Index>(c.outputs.size()), cols.rows());
    for (std::size_t j = 0; j < c.inputs.size(); ++j)
      all.u.row(static_cast<Eigen::Index>(j)) = cols.col(c.inputs[j]).transpose();
    for (std::size_t j = 0; j < c.outputs.size(); ++j)
      all.y.row(static_cast<Eigen::Index>(j)) = cols.col(c.outputs[j]).transpose();
    all.r.resize(0, cols.rows());
    all.fill_default_names();
    const loopid::Dataset id = all.segment(c.id_begin, c.id_len);
    const loopid::Dataset val = all.segment(c.val_begin, c.val_len);
    loopid::IdentifyOptions opt;
    opt.era.order = c.order;
    opt.arx.markov_order = c.block_rows;
    const auto res = loopid::identify(id, &val, opt);
    std::printf("%s", c.name);
    if (res.status != loopid::Status::kSuccess || !res.has_validation) {
      std::printf(" failed: %s\n", res.message.c_str());
      continue;
    }
    for (Eigen::Index i = 0; i < res.validation.fit_percent.size(); ++i)
      std::printf(" %.1f", res.validation.fit_percent(i));
    std::printf("\n");
  }
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  loopid::api::use_huge_pages(argv);  // as the loopid program does
  try {
    const std::string mode = argc > 1 ? argv[1] : "";
    if (mode == "synth" && argc >= 4)
      return synth(argv[2], std::atoi(argv[3]), argc > 4 ? std::max(1, std::atoi(argv[4])) : 3,
                   argc > 5 ? std::atoi(argv[5]) : 0);
    if (mode == "daisy" && argc >= 3) return daisy(argv[2]);
    if (mode == "parse" && argc >= 3) {
      const auto t0 = Clock::now();
      const auto file = loopid::api::FileText::open(argv[2]);
      const std::string_view text = file->view();
      const auto t1 = Clock::now();
      loopid::api::DatasetOptions dopt;
      const loopid::Dataset d = loopid::api::parse_csv_dataset(text, dopt);
      std::printf("samples=%ld read_ms=%.2f parse_ms=%.2f\n", static_cast<long>(d.samples()), ms(t0, t1),
                  ms(t1, Clock::now()));
      return 0;
    }
  } catch (const std::exception& e) {
    std::cerr << "bench_core: " << e.what() << "\n";
    return 1;
  }
  std::cerr << "usage: bench_core synth DATA.csv P [REPEATS] [THREADS] | bench_core daisy DIR\n";
  return 2;
}
