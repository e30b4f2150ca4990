#pragma once
/// \file report_parts.hpp
/// Internal to the report page (api/report.hpp): the helpers its sections
/// share and the plot sections (api/report_sections.cpp).

#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "api/svg_chart.hpp"

namespace loopid::api::report {

/// The node at `path` in `root`, or null.
const nlohmann::json& at(const nlohmann::json& root, std::initializer_list<const char*> path);
/// Escaped text.
std::string esc(const std::string& s);
/// v with `digits` decimals / significant digits; "n/a" when not finite.
std::string fixed(double v, int digits);
std::string general(double v, int digits);
/// A number of the result as the page prints it: <span class="num"
/// data-path=JSON pointer data-digits data-format>, "n/a" when not a number.
std::string num(const nlohmann::json& value, const std::string& path, int digits, bool fixed_point);
/// A JSON value as escaped text.
std::string text(const nlohmann::json& value);
/// Names from a JSON string list, else prefix1..prefixN.
std::vector<std::string> names(const nlohmann::json& list, size_t n, const char* prefix);
/// A JSON number array as doubles (NaN for null).
std::vector<double> numbers(const nlohmann::json& a);
/// A chart series from JSON x and y arrays.
svg::Series series(const std::string& name, const nlohmann::json& x, const nlohmann::json& y,
                   const std::string& color, bool dashed = false);
/// A matrix as a table.
std::string matrix_table(const nlohmann::json& M);

// Colours of the curves, the same on every plot.
inline const char* const kMeasured = "#555555";
inline const char* const kIdentified = "#1f77b4";
inline const char* const kPrior = "#d95f02";
inline const char* const kExtended = "#1a9850";

void compare_section(std::string& o, const nlohmann::json& r);
void diagnosis_section(std::string& o, const nlohmann::json& r);
void order_section(std::string& o, const nlohmann::json& r);
void residuals_section(std::string& o, const nlohmann::json& r);
void poles_section(std::string& o, const nlohmann::json& r);
void frequency_section(std::string& o, const nlohmann::json& r);

}  // namespace loopid::api::report
