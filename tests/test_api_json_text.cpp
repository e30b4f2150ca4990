// JSON read with limits and bounded error text (api/json_text.hpp,
// api/errors.hpp): the guards of docs/hardening.md at the unit level.
#include <catch2/catch.hpp>

#include <string>

#include "api/errors.hpp"
#include "api/json_text.hpp"
#include "support/input_error.hpp"

using loopid::api::excerpt;
using loopid::api::InputError;
using loopid::api::parse_json_text;
using loopid::testing::expect_input_error;

namespace {

std::string arrays(int depth) { return std::string(depth, '[') + std::string(depth, ']'); }

}  // namespace

TEST_CASE("json_text: nesting up to the limit parses, one level more is refused at its path", "[api][json][hardening]") {
  CHECK(parse_json_text(arrays(64)).is_array());
  const InputError e = expect_input_error([] { parse_json_text(arrays(65), "body"); });
  REQUIRE(e.details().size() == 1);
  CHECK(e.details()[0].message.find("nested deeper than 64") != std::string::npos);
  CHECK(e.details()[0].source == "body");
  // A limit of 3: the path names the value that opened the 4th level.
  loopid::api::JsonLimits limits;
  limits.max_depth = 3;
  const InputError f = expect_input_error([&] { parse_json_text(R"({"a": [1, {"b": {"c": 1}}]})", "", limits); });
  CHECK(f.details()[0].field == "a[1].b");
  // 100 000 levels: refused without recursion (this would overflow the stack otherwise).
  CHECK_THROWS_AS(parse_json_text(arrays(100000)), InputError);
}

TEST_CASE("json_text: numbers that overflow a double are refused naming the field", "[api][json][hardening]") {
  for (const char* text : {R"({"x": {"y": [0, 1e309]}})", R"({"x": {"y": [0, -1e400]}})"}) {
    const InputError e = expect_input_error([&] { parse_json_text(text); });
    CHECK(e.details()[0].field == "x.y[1]");
    CHECK(e.details()[0].message.find("does not fit in a double") != std::string::npos);
  }
  const std::string digits(400, '9');
  const InputError e = expect_input_error([&] { parse_json_text("{\"order\": " + digits + "}"); });
  CHECK(e.details()[0].field == "order");
  CHECK(e.details()[0].message.size() < 200);  // the literal is quoted cut
  // The largest finite double and integers beyond 64 bits that fit a double parse.
  CHECK(parse_json_text("[1.7976931348623157e308]")[0].get<double>() == 1.7976931348623157e308);
  CHECK(parse_json_text("[123456789012345678901234567890]")[0].get<double>() == Approx(1.2345678901234568e29));
}

TEST_CASE("json_text: repeated keys are refused; values are built as nlohmann builds them", "[api][json][hardening]") {
  // (Syntax errors with line and column: test_api_csv.cpp.)
  const InputError e = expect_input_error([] { parse_json_text(R"({"a": {"k": 1, "k": 2}})"); });
  CHECK(e.details()[0].field == "a.k");
  const auto j = parse_json_text(R"({"s": "t", "n": null, "b": true, "i": -3, "u": 18446744073709551615, "f": 0.5})");
  CHECK(j["s"] == "t");
  CHECK(j["n"].is_null());
  CHECK(j["b"] == true);
  CHECK(j["i"] == -3);
  CHECK(j["u"].get<unsigned long long>() == 18446744073709551615ULL);
  CHECK(j["f"] == 0.5);
}

TEST_CASE("error text is bounded whatever the input", "[api][hardening]") {
  const std::string cell(10 << 20, '\0');
  const std::string quoted = excerpt(cell);
  CHECK(quoted.size() < 64 * 4 + 40);
  CHECK(quoted.find("(10485760 bytes)") != std::string::npos);
  CHECK(quoted.substr(0, 8) == "\\x00\\x00");
  CHECK(excerpt("plain") == "plain");
  loopid::api::ErrorDetail d;
  d.field = std::string(5000, 'f');
  d.message = std::string(1 << 20, 'm');
  const InputError e(std::string(1 << 20, 't'), std::vector<loopid::api::ErrorDetail>(100, d));
  CHECK(std::string(e.what()).size() < 300);
  CHECK(e.details().size() == 32);
  for (const auto& x : e.details()) {
    CHECK(x.field.size() < 300);
    CHECK(x.message.size() < 1100);
  }
}
