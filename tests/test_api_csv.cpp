// Dataset parsing (api/csv.hpp): CSV and JSON forms, FRF CSV, located errors.
#include <catch2/catch.hpp>

#include <charconv>
#include <cmath>
#include <cstdio>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "api/csv.hpp"
#include "api/errors.hpp"
#include "support/input_error.hpp"

using loopid::Dataset;
using loopid::api::DatasetOptions;
using loopid::api::ErrorDetail;
using loopid::api::InputError;
using loopid::api::parse_csv_dataset;
using loopid::api::parse_json_dataset;

namespace {

/// Rows "t,<cols...>" with t = k·dt and channel c = sin(0.3·k·(c+1)) + c,
/// so every channel varies and values are known.
double value(int k, int c) { return std::sin(0.3 * k * (c + 1)) + c; }

std::string make_csv(const std::string& header, int rows, int value_cols, double dt = 0.01, bool time = true,
                     const std::string& eol = "\n") {
  std::ostringstream os;
  os.precision(17);
  os << header << eol;
  for (int k = 0; k < rows; ++k) {
    bool first = true;
    if (time) {
      os << k * dt;
      first = false;
    }
    for (int c = 0; c < value_cols; ++c) {
      os << (first ? "" : ",") << value(k, c);
      first = false;
    }
    os << eol;
  }
  return os.str();
}

using loopid::testing::expect_input_error;

/// Replaces the `index`-th (0-based) data row of a CSV by `row`.
std::string replace_row(const std::string& csv, int index, const std::string& row) {
  std::istringstream in(csv);
  std::ostringstream out;
  std::string line;
  int n = -1;  // header = -1
  while (std::getline(in, line)) {
    out << (n == index ? row : line) << "\n";
    ++n;
  }
  return out.str();
}

}  // namespace

TEST_CASE("csv: prefix roles, dt and t0 from the time column", "[api][csv]") {
  const std::string csv = make_csv("t,r1,u1,y1,uf1", 50, 4, 0.01);
  const Dataset d = parse_csv_dataset(csv);
  CHECK(d.samples() == 50);
  CHECK(d.num_inputs() == 1);
  CHECK(d.num_outputs() == 1);
  CHECK(d.r.rows() == 1);
  CHECK(d.uf.rows() == 1);
  CHECK(d.dt == Approx(0.01).epsilon(1e-12));
  CHECK(d.t0 == 0.0);
  CHECK(d.reference_names == std::vector<std::string>{"r1"});
  CHECK(d.input_names == std::vector<std::string>{"u1"});
  CHECK(d.output_names == std::vector<std::string>{"y1"});
  CHECK(d.feedback_names == std::vector<std::string>{"uf1"});
  // Channel-major: column order r1 (c = 0), u1 (1), y1 (2), uf1 (3).
  for (int k : {0, 7, 49}) {
    CHECK(d.r(0, k) == Approx(value(k, 0)).margin(1e-15));
    CHECK(d.u(0, k) == Approx(value(k, 1)).margin(1e-15));
    CHECK(d.y(0, k) == Approx(value(k, 2)).margin(1e-15));
    CHECK(d.uf(0, k) == Approx(value(k, 3)).margin(1e-15));
  }
}

TEST_CASE("csv: uf wins over u, channels keep header order", "[api][csv]") {
  const Dataset d = parse_csv_dataset(make_csv("t,uf1,u2,u1,y1,uf2", 20, 5));
  REQUIRE(d.num_inputs() == 2);
  CHECK(d.input_names == std::vector<std::string>{"u2", "u1"});
  CHECK(d.feedback_names == std::vector<std::string>{"uf1", "uf2"});
  CHECK(d.u(0, 3) == Approx(value(3, 1)).margin(1e-15));
  CHECK(d.u(1, 3) == Approx(value(3, 2)).margin(1e-15));
  CHECK(d.uf(1, 3) == Approx(value(3, 4)).margin(1e-15));
}

TEST_CASE("csv: u = r + uf when only r and uf are given", "[api][csv]") {
  const Dataset d = parse_csv_dataset(make_csv("t,r1,uf1,y1", 20, 3));
  REQUIRE(d.num_inputs() == 1);
  CHECK(d.input_names == std::vector<std::string>{"u1"});
  for (int k : {0, 11}) CHECK(d.u(0, k) == Approx(value(k, 0) + value(k, 1)).margin(1e-14));
}

TEST_CASE("csv: CRLF, quotes, comments, blank lines, BOM, leading plus", "[api][csv]") {
  const std::string text =
      "\xEF\xBB\xBF# rig 7, run 3\r\n"
      "# second comment\r\n"
      "\r\n"
      "\"t\", \"u1\" ,\"y1\"\r\n"
      "0,\"1.5\",+2e-1\r\n"
      "0.5, -1.5 ,\"0.25\"\r\n"
      "\r\n"
      "1.0,2.5,1E1\r\n"
      "1.5,3,4\r\n"
      "2.0,4,5\r\n"
      "2.5,5,6\r\n"
      "3.0,6,7\r\n"
      "3.5,7,8\r\n"
      "4.0,8,9\r\n"
      "4.5,9,10\r\n";
  const Dataset d = parse_csv_dataset(text);
  REQUIRE(d.samples() == 10);
  CHECK(d.dt == Approx(0.5).epsilon(1e-12));
  CHECK(d.u(0, 0) == 1.5);
  CHECK(d.u(0, 1) == -1.5);
  CHECK(d.y(0, 0) == Approx(0.2).epsilon(1e-15));
  CHECK(d.y(0, 1) == 0.25);
  CHECK(d.y(0, 2) == 10.0);
  CHECK(d.input_names == std::vector<std::string>{"u1"});
}

TEST_CASE("csv: line numbers count comments and blank lines", "[api][csv]") {
  std::string text = "# c\n\nt,u1,y1\n";
  for (int k = 0; k < 12; ++k) text += std::to_string(k) + "," + std::to_string(k % 3) + ",1\n";
  text += "12,abc,1\n";  // physical line 16
  const InputError e = expect_input_error([&] { parse_csv_dataset(text); });
  CHECK(e.details()[0].line == 16);
  CHECK(e.details()[0].column == 2);
  CHECK(e.details()[0].field == "u1");
}

TEST_CASE("csv: explicit column map; unlisted columns are ignored", "[api][csv]") {
  DatasetOptions opt;
  loopid::api::ColumnMap map;
  map.time = "time_s";
  map.inputs = std::vector<std::string>{"cmd"};
  map.outputs = std::vector<std::string>{"meas"};
  opt.columns = map;
  const Dataset d = parse_csv_dataset(make_csv("time_s,cmd,meas,temperature", 30, 3, 0.02), opt);
  CHECK(d.num_inputs() == 1);
  CHECK(d.num_outputs() == 1);
  CHECK_FALSE(d.has_reference());
  CHECK(d.dt == Approx(0.02).epsilon(1e-12));
  CHECK(d.u(0, 5) == Approx(value(5, 0)).margin(1e-15));
  CHECK(d.y(0, 5) == Approx(value(5, 1)).margin(1e-15));

  // The same map from JSON, with a role left to the prefix rule.
  DatasetOptions opt2;
  opt2.columns = loopid::api::parse_column_map(nlohmann::json{{"inputs", {"cmd"}}, {"time", nullptr}});
  const Dataset d2 = parse_csv_dataset(make_csv("cmd,y_pos,extra", 30, 3, 0.0, false), [&] {
    DatasetOptions o = opt2;
    o.dt = 0.1;
    return o;
  }());
  CHECK(d2.output_names == std::vector<std::string>{"y_pos"});
  CHECK(d2.input_names == std::vector<std::string>{"cmd"});
  CHECK(d2.dt == 0.1);
}

TEST_CASE("csv: dt given without a time column, and agreeing with one", "[api][csv]") {
  DatasetOptions opt;
  opt.dt = 0.005;
  const Dataset d = parse_csv_dataset(make_csv("u1,y1", 20, 2, 0.0, false), opt);
  CHECK(d.dt == 0.005);
  CHECK(d.t0 == 0.0);
  opt.dt = 0.01 * (1 + 1e-8);  // within 1e-6 relative of the t column
  const Dataset d2 = parse_csv_dataset(make_csv("t,u1,y1", 20, 2, 0.01), opt);
  CHECK(d2.dt == Approx(0.01).epsilon(1e-7));
}

TEST_CASE("csv: ragged rows", "[api][csv]") {
  const std::string good = make_csv("t,u1,y1", 20, 2);
  SECTION("too few fields") {
    const InputError e = expect_input_error([&] { parse_csv_dataset(replace_row(good, 4, "0.04,1")); });
    CHECK(e.details()[0].line == 6);
    CHECK(e.details()[0].column == 3);
    CHECK(e.details()[0].message.find("ragged") != std::string::npos);
  }
  SECTION("too many fields") {
    const InputError e = expect_input_error([&] { parse_csv_dataset(replace_row(good, 9, "0.09,1,2,3")); });
    CHECK(e.details()[0].line == 11);
    CHECK(e.details()[0].column == 4);
    CHECK(e.details()[0].message.find("4 fields") != std::string::npos);
  }
}

TEST_CASE("csv: non-numeric, empty, NaN and Inf cells", "[api][csv]") {
  const std::string good = make_csv("t,u1,y1", 20, 2);
  struct Case {
    std::string row;
    int column;
    std::string needle;
  };
  for (const Case& c : {Case{"0.03,abc,1", 2, "non-numeric cell 'abc' in column u1"}, Case{"0.03,1,", 3, "empty cell"},
                        Case{"0.03,1,NaN", 3, "NaN"}, Case{"0.03,inf,1", 2, "NaN or Inf"},
                        Case{"0.03,1,1.2.3", 3, "non-numeric"}, Case{"0.03,1,1e999", 3, "out of range"}}) {
    INFO(c.row);
    const InputError e = expect_input_error([&] { parse_csv_dataset(replace_row(good, 3, c.row)); });
    CHECK(e.details()[0].line == 5);
    CHECK(e.details()[0].column == c.column);
    CHECK(e.details()[0].message.find(c.needle) != std::string::npos);
  }
}

TEST_CASE("csv: non-uniform and non-increasing time", "[api][csv]") {
  const std::string good = make_csv("t,u1,y1", 20, 2, 0.01);
  SECTION("one late sample") {
    const InputError e = expect_input_error([&] { parse_csv_dataset(replace_row(good, 7, "0.0705,0.1,0.2")); });
    CHECK(e.details()[0].line == 9);
    CHECK(e.details()[0].field == "t");
    CHECK(e.details()[0].message.find("non-uniform") != std::string::npos);
  }
  SECTION("time goes back") {
    const InputError e = expect_input_error([&] { parse_csv_dataset(replace_row(good, 5, "0.03,0.1,0.2")); });
    CHECK(e.details()[0].line == 7);
    CHECK(e.details()[0].message.find("does not increase") != std::string::npos);
  }
  SECTION("dt disagrees with the time column") {
    DatasetOptions opt;
    opt.dt = 0.02;
    const InputError e = expect_input_error([&] { parse_csv_dataset(good, opt); });
    CHECK(e.details()[0].field == "dt");
    CHECK(e.details()[0].message.find("disagrees") != std::string::npos);
  }
  SECTION("no time column and no dt") {
    const InputError e = expect_input_error([&] { parse_csv_dataset(make_csv("u1,y1", 20, 2, 0.0, false)); });
    CHECK(e.details()[0].field == "dt");
  }
}

TEST_CASE("csv: header problems", "[api][csv]") {
  SECTION("duplicated column name") {
    const InputError e = expect_input_error([&] { parse_csv_dataset(make_csv("t,u1,y1,u1", 20, 3)); });
    CHECK(e.details()[0].line == 1);
    CHECK(e.details()[0].column == 4);
    CHECK(e.details()[0].message.find("duplicated") != std::string::npos);
  }
  SECTION("unknown role") {
    const InputError e = expect_input_error([&] { parse_csv_dataset(make_csv("t,u1,y1,pressure", 20, 3)); });
    CHECK(e.details()[0].column == 4);
    CHECK(e.details()[0].field == "pressure");
    CHECK(e.details()[0].message.find("unknown column role") != std::string::npos);
  }
  SECTION("empty file") {
    const InputError e = expect_input_error([&] { parse_csv_dataset(""); });
    CHECK(e.details()[0].line == 1);
    CHECK(e.details()[0].message.find("empty") != std::string::npos);
  }
  SECTION("only comments") {
    const InputError e = expect_input_error([&] { parse_csv_dataset("# a\n# b\n"); });
    CHECK(e.details()[0].line == 2);
    CHECK(e.details()[0].message.find("header") != std::string::npos);
  }
  SECTION("no output column") {
    const InputError e = expect_input_error([&] { parse_csv_dataset(make_csv("t,u1,r1", 20, 2)); });
    CHECK(e.details()[0].message.find("no output column") != std::string::npos);
  }
  SECTION("no input column") {
    const InputError e = expect_input_error([&] { parse_csv_dataset(make_csv("t,y1,y2", 20, 2)); });
    CHECK(e.details()[0].message.find("no input column") != std::string::npos);
  }
  SECTION("reference count differs from input count") {
    const InputError e = expect_input_error([&] { parse_csv_dataset(make_csv("t,r1,r2,u1,y1", 20, 4)); });
    CHECK(e.details()[0].column == 2);
    CHECK(e.details()[0].message.find("2 reference column(s) but 1 input") != std::string::npos);
  }
  SECTION("unterminated quote") {
    const InputError e = expect_input_error([&] { parse_csv_dataset("t,\"u1,y1\n0,1,2\n"); });
    CHECK(e.details()[0].line == 1);
    CHECK(e.details()[0].column == 2);
  }
  SECTION("mapped column not in the header") {
    DatasetOptions opt;
    loopid::api::ColumnMap map;
    map.inputs = std::vector<std::string>{"u9"};
    opt.columns = map;
    const InputError e = expect_input_error([&] { parse_csv_dataset(make_csv("t,u1,y1", 20, 2), opt); });
    CHECK(e.details()[0].field == "columns.inputs[0]");
    CHECK(e.details()[0].message.find("'u9' not found") != std::string::npos);
  }
}

TEST_CASE("csv: too few samples and no excitation", "[api][csv]") {
  SECTION("9 samples") {
    const InputError e = expect_input_error([&] { parse_csv_dataset(make_csv("t,u1,y1", 9, 2)); });
    CHECK(e.details()[0].message.find("too few samples: 9") != std::string::npos);
  }
  SECTION("10 samples are enough") { CHECK(parse_csv_dataset(make_csv("t,u1,y1", 10, 2)).samples() == 10); }
  SECTION("constant input") {
    std::string text = "t,u1,u2,y1\n";
    for (int k = 0; k < 20; ++k) text += std::to_string(k) + "," + std::to_string(k % 2) + ",3.5," + std::to_string(k) + "\n";
    const InputError e = expect_input_error([&] { parse_csv_dataset(text); });
    CHECK(e.details()[0].field == "u2");
    CHECK(e.details()[0].column == 3);
    CHECK(e.details()[0].message == "input u2 is constant: no excitation");
  }
}

TEST_CASE("csv: a large file parses exactly", "[api][csv]") {
  const int N = 100000;
  const Dataset d = parse_csv_dataset(make_csv("t,r1,u1,y1", N, 3, 0.001));
  REQUIRE(d.samples() == N);
  double expected = 0.0, got = 0.0;
  for (int k = 0; k < N; ++k) {
    expected += value(k, 2);
    got += d.y(0, k);
  }
  CHECK(got == Approx(expected).epsilon(1e-13));  // values printed with 17 digits round-trip
  CHECK(d.dt == Approx(0.001).epsilon(1e-9));
}

TEST_CASE("json dataset form", "[api][csv]") {
  nlohmann::json j;
  j["dt"] = 0.1;
  for (const char* name : {"u2", "u10", "y1"}) {
    nlohmann::json a = nlohmann::json::array();
    for (int k = 0; k < 12; ++k) a.push_back(std::sin(k + std::string(name).size()) + (name[0] == 'u' ? k : 0));
    j["signals"][name] = a;
  }
  SECTION("good; natural channel order") {
    const Dataset d = parse_json_dataset(j);
    CHECK(d.samples() == 12);
    CHECK(d.dt == 0.1);
    CHECK(d.input_names == std::vector<std::string>{"u2", "u10"});
    CHECK(d.u(1, 3) == Approx(std::sin(3 + 3) + 3).margin(1e-15));
  }
  SECTION("ragged signals") {
    j["signals"]["y1"].erase(0);
    const InputError e = expect_input_error([&] { parse_json_dataset(j); });
    CHECK(e.details()[0].field == "dataset.signals.y1");
    CHECK(e.details()[0].message.find("11 samples") != std::string::npos);
  }
  SECTION("non-numeric entry") {
    j["signals"]["y1"][3] = "x";
    const InputError e = expect_input_error([&] { parse_json_dataset(j, {}, "validation.dataset"); });
    CHECK(e.details()[0].field == "validation.dataset.signals.y1[3]");
  }
  SECTION("unknown field") {
    j["sample_time"] = 1;
    const InputError e = expect_input_error([&] { parse_json_dataset(j); });
    CHECK(e.details()[0].field == "dataset.sample_time");
  }
  SECTION("dt disagrees with the job's dt") {
    DatasetOptions opt;
    opt.dt = 0.2;
    const InputError e = expect_input_error([&] { parse_json_dataset(j, opt); });
    CHECK(e.details()[0].field == "dataset.dt");
  }
  SECTION("constant input") {
    j["signals"]["u2"] = std::vector<double>(12, 1.0);
    const InputError e = expect_input_error([&] { parse_json_dataset(j); });
    CHECK(e.details()[0].field == "dataset.signals.u2");
    CHECK(e.details()[0].message == "input u2 is constant: no excitation");
  }
}

TEST_CASE("dataset text dispatch and JSON syntax errors", "[api][csv]") {
  const Dataset d = loopid::api::parse_dataset_text(R"({"dt": 1, "signals": {"u1": [1,2,3,4,5,6,7,8,9,0], "y1": [0,0,0,0,0,0,0,0,0,1]}})",
                                                    "application/octet-stream");
  CHECK(d.samples() == 10);
  CHECK(d.y(0, 9) == 1.0);
  const InputError e = expect_input_error([] { loopid::api::parse_json_text("{\n  \"a\": 1,\n  \"b\": ]\n}", "p.json"); });
  CHECK(e.details()[0].line == 3);
  CHECK(e.details()[0].column == 8);
  CHECK(e.details()[0].source == "p.json");
}

TEST_CASE("InputError::describe names source, line and column", "[api][csv]") {
  loopid::api::DatasetOptions opt;
  opt.source = "run.csv";
  const std::string bad = replace_row(make_csv("t,u1,y1", 20, 2), 15, "0.15,1,abc");
  const InputError e = expect_input_error([&] { parse_csv_dataset(bad, opt); });
  REQUIRE(e.describe_lines().size() == 1);
  CHECK(e.describe_lines()[0] == "run.csv:17:3: non-numeric cell 'abc' in column y1");
  CHECK(e.describe() == "invalid dataset: run.csv:17:3: non-numeric cell 'abc' in column y1");
  ErrorDetail d;
  d.field = "model.B";
  d.message = "3 rows, expected 4";
  CHECK(InputError("invalid model", {d}).describe("prior.json") == "invalid model: prior.json: model.B: 3 rows, expected 4");
}

TEST_CASE("frequency-response CSV", "[api][csv]") {
  const std::string text =
      "f,G11_re,G11_im,G12_mag_db,G12_phase_deg,w\n"
      "0.5,1.0,-0.5,0,90,1\n"
      "1.0,0.8,-0.7,-20,180,2\n"
      "2.0,0.1,-0.9,20,-90,1\n";
  const loopid::FrequencyData frf = loopid::api::parse_frf_csv(text, 0.1);
  REQUIRE(frf.G.size() == 3);
  CHECK(frf.dt == 0.1);
  CHECK(frf.num_outputs() == 1);
  CHECK(frf.num_inputs() == 2);
  CHECK(frf.f(2) == 2.0);
  CHECK(frf.w(1) == 2.0);
  CHECK(frf.G[0](0, 0).real() == 1.0);
  CHECK(frf.G[0](0, 0).imag() == -0.5);
  CHECK(frf.G[0](0, 1).real() == Approx(0.0).margin(1e-15));  // 0 dB at +90°: j
  CHECK(frf.G[0](0, 1).imag() == Approx(1.0).epsilon(1e-15));
  CHECK(frf.G[1](0, 1).real() == Approx(-0.1).epsilon(1e-14));  // −20 dB at 180°
  CHECK(frf.G[2](0, 1).imag() == Approx(-10.0).epsilon(1e-14));
  SECTION("frequency at or above Nyquist") {
    const InputError e = expect_input_error([&] { loopid::api::parse_frf_csv(text, 0.25); });  // Nyquist 2 Hz
    CHECK(e.details()[0].line == 4);
    CHECK(e.details()[0].field == "f");
  }
  SECTION("missing part") {
    const InputError e = expect_input_error([] { loopid::api::parse_frf_csv("f,G11_re\n1,2\n2,3\n", 0.1); });
    CHECK(e.details()[0].message.find("G11") != std::string::npos);
  }
}

namespace {

/// A CSV body above the two-thread size (≈ 3 MB) with comment and blank
/// lines between rows; `lines[k]` is the physical line of data row k.
struct Annotated {
  std::string text;
  std::vector<long> lines;
};

Annotated annotated_csv(int rows, int bad_row = -1, const std::string& bad = "", int bad_row2 = -1,
                        const std::string& bad2 = "") {
  std::ostringstream os;
  os.precision(17);
  Annotated a;
  long line = 0;
  os << "# recorded on the rig\n";
  ++line;
  os << "t,r1,u1,y1\n";
  ++line;
  for (int k = 0; k < rows; ++k) {
    if (k % 997 == 5) {
      os << "# segment " << k << "\n\n";
      line += 2;
    }
    if (k == bad_row) os << bad;
    else if (k == bad_row2) os << bad2;
    else os << k * 0.001 << ',' << value(k, 0) << ',' << value(k, 1) << ',' << value(k, 2);
    os << "\n";
    a.lines.push_back(++line);
  }
  a.text = os.str();
  return a;
}

DatasetOptions with_threads(int threads) {
  DatasetOptions o;
  o.threads = threads;
  return o;
}

}  // namespace

TEST_CASE("csv: a large body parsed in two halves gives the same table and errors as one pass", "[api][csv]") {
  const int N = 60000;
  const Annotated good = annotated_csv(N);
  REQUIRE(good.text.size() > (std::size_t{1} << 21));  // well above the two-thread size (1 MiB)
  const Dataset one = parse_csv_dataset(good.text, with_threads(1));
  const Dataset two = parse_csv_dataset(good.text, with_threads(2));
  REQUIRE(two.samples() == N);
  // The same cells parsed by the same routine: bitwise equal (tolerance 0).
  CHECK((one.u.array() == two.u.array()).all());
  CHECK((one.y.array() == two.y.array()).all());
  CHECK((one.r.array() == two.r.array()).all());
  CHECK(two.y(0, N - 1) == Approx(value(N - 1, 2)).epsilon(1e-15));
  CHECK(two.dt == Approx(0.001).epsilon(1e-9));

  SECTION("a bad cell in the second half names its line in the file") {
    const int k = N - 1234;  // well past the middle
    const Annotated bad = annotated_csv(N, k, "0.5,1,x2,3");
    for (int threads : {1, 2}) {
      INFO("threads " << threads);
      const InputError e = expect_input_error([&] { parse_csv_dataset(bad.text, with_threads(threads)); });
      REQUIRE(e.details().size() == 1);
      CHECK(e.details()[0].line == bad.lines[static_cast<std::size_t>(k)]);
      CHECK(e.details()[0].column == 3);
      CHECK(e.details()[0].field == "u1");
    }
  }
  SECTION("a ragged row in the second half") {
    const int k = (3 * N) / 4;
    const Annotated bad = annotated_csv(N, k, "0.5,1");
    const InputError e = expect_input_error([&] { parse_csv_dataset(bad.text, with_threads(2)); });
    CHECK(e.details()[0].line == bad.lines[static_cast<std::size_t>(k)]);
    CHECK(e.details()[0].column == 3);
    CHECK(e.details()[0].message.find("ragged") != std::string::npos);
  }
  SECTION("errors in both halves: the first in the file is reported") {
    const int k1 = N / 5, k2 = N - 10;
    const Annotated bad = annotated_csv(N, k1, "0.5,,2,3", k2, "0.5,1,2,nan");
    const InputError e = expect_input_error([&] { parse_csv_dataset(bad.text, with_threads(2)); });
    CHECK(e.details()[0].line == bad.lines[static_cast<std::size_t>(k1)]);
    CHECK(e.details()[0].column == 2);
    CHECK(e.details()[0].message.find("empty") != std::string::npos);
  }
  SECTION("a time error found after parsing, in the second half, names its line") {
    // Row k repeats the time of row k − 1: "time does not increase" at row k.
    const int k = N - 77;
    std::ostringstream row;
    row.precision(17);
    row << (k - 1) * 0.001 << ",0.1,0.2,0.3";
    const Annotated bad = annotated_csv(N, k, row.str());
    const InputError e = expect_input_error([&] { parse_csv_dataset(bad.text, with_threads(2)); });
    CHECK(e.details()[0].line == bad.lines[static_cast<std::size_t>(k)]);
    CHECK(e.details()[0].column == 1);
    CHECK(e.details()[0].message.find("does not increase") != std::string::npos);
  }
}

TEST_CASE("csv: numbers parse to exactly the value std::from_chars gives, in every notation", "[api][csv]") {
  // The row parser takes a fast path for short decimals (Clinger's exact
  // case) and std::from_chars for the rest; both must give the same double,
  // bit for bit, on decimals of 1 to 17 significant digits in fixed and
  // exponent notation, from 1e-30 to 1e30, with signs and leading zeros.
  std::mt19937_64 rng(20261213);
  std::uniform_real_distribution<double> mantissa(-1.0, 1.0);
  std::uniform_int_distribution<int> decade(-30, 30), digits(1, 17), style(0, 4);
  std::vector<std::string> cells;
  for (int i = 0; i < 20000; ++i) {
    const double x = mantissa(rng) * std::pow(10.0, decade(rng));
    const int d = digits(rng);
    char buf[128];
    switch (style(rng)) {
      case 0: std::snprintf(buf, sizeof buf, "%.*g", d, x); break;
      case 1: std::snprintf(buf, sizeof buf, "%.*e", d - 1, x); break;
      case 2: std::snprintf(buf, sizeof buf, "%.*f", d, x); break;
      case 3: std::snprintf(buf, sizeof buf, "%.*E", d - 1, x); break;
      default: std::snprintf(buf, sizeof buf, "00%.*f", d, std::abs(x)); break;
    }
    cells.push_back(buf);
  }
  cells.push_back("-0");
  cells.push_back("0.0000000000000000000001");
  cells.push_back("9007199254740993");   // 2^53 + 1: not exact, from_chars' rounding
  cells.push_back("12345678901234567890");  // 20 digits
  cells.push_back("1e22");
  cells.push_back("1e23");
  std::string csv = "u1,y1\n";
  for (std::size_t i = 0; i < cells.size(); ++i) csv += cells[i] + ",1\n";
  loopid::api::DatasetOptions opt;
  opt.dt = 1.0;
  opt.require_excitation = false;
  const loopid::Dataset d = loopid::api::parse_csv_dataset(csv, opt);
  REQUIRE(d.samples() == static_cast<Eigen::Index>(cells.size()));
  int mismatches = 0;
  for (std::size_t i = 0; i < cells.size(); ++i) {
    double expected = 0.0;
    const std::string& c = cells[i];
    std::from_chars(c.data(), c.data() + c.size(), expected);
    const double got = d.u(0, static_cast<Eigen::Index>(i));
    if (!(got == expected && std::signbit(got) == std::signbit(expected))) {
      if (mismatches++ < 5) WARN(c << ": parsed " << got << ", from_chars " << expected);
    }
  }
  CHECK(mismatches == 0);
}

TEST_CASE("csv: roles parsed into their own blocks on two threads, with mapped, ignored and derived columns",
          "[api][csv]") {
  // Columns out of role order, an ignored one between them, u derived from
  // r + uf, and comment lines in both halves: each role's block must hold
  // exactly the generated values (they are written with 17 digits, so they
  // parse back exactly), the same on one thread and on two.
  const int N = 50000;
  std::ostringstream os;
  os.precision(17);
  os << "y_b,noise,time,uf1,y_a,r1\n";
  for (int k = 0; k < N; ++k) {
    if (k % 1201 == 7) os << "# pause " << k << "\n\n";
    os << value(k, 0) << ',' << value(k, 5) << ',' << k * 0.01 << ',' << value(k, 1) << ',' << value(k, 2) << ','
       << value(k, 3) << '\n';
  }
  const std::string text = os.str();
  REQUIRE(text.size() > (std::size_t{1} << 21));
  loopid::api::ColumnMap map;
  map.time = "time";
  map.outputs = std::vector<std::string>{"y_a", "y_b"};
  map.references = std::vector<std::string>{"r1"};
  map.feedback = std::vector<std::string>{"uf1"};
  for (int threads : {1, 2}) {
    INFO("threads " << threads);
    DatasetOptions opt = with_threads(threads);
    opt.columns = map;
    const Dataset d = parse_csv_dataset(text, opt);
    REQUIRE(d.samples() == N);
    CHECK(d.output_names == std::vector<std::string>{"y_a", "y_b"});
    CHECK(d.dt == Approx(0.01).epsilon(1e-9));
    bool exact = true;
    for (int k = 0; k < N && exact; ++k)
      exact = d.y(0, k) == value(k, 2) && d.y(1, k) == value(k, 0) && d.r(0, k) == value(k, 3) &&
              d.uf(0, k) == value(k, 1) && d.u(0, k) == value(k, 3) + value(k, 1);
    CHECK(exact);
  }
}
