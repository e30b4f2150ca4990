#pragma once
/// \file svg_chart.hpp
/// Static SVG charts for the report page (api/report.hpp): line and marker
/// series on linear or logarithmic axes, with 1-2-5 ticks, a legend, marker
/// lines, shaded bands and an optional unit circle. The output is plain SVG (no script), so
/// the page keeps a script-free Content-Security-Policy, opens from disk and
/// prints as drawn. A series with more points than twice the plot width is
/// reduced to the minimum and maximum of each pixel column (in the order they
/// occur), so peaks survive and a chart stays small whatever the record's
/// length. Non-finite values break a line; on a log axis so do values ≤ 0.
/// Every text is XML-escaped.

#include <string>
#include <vector>

namespace loopid::api::svg {

enum class Marker { kNone, kCross, kCircle, kDot };

struct Series {
  std::string name;        ///< legend text (empty: not in the legend)
  std::vector<double> x, y;
  std::string color = "#1f77b4";
  bool line = true;        ///< joined by a line
  bool dashed = false;
  Marker marker = Marker::kNone;
};

/// A shaded band between two curves sampled at the same x (a confidence
/// band), drawn under the series. Non-finite values break it; a band with
/// more points than twice the plot width is reduced to the widest extent of
/// each pixel column (the maximum of `high`, the minimum of `low`).
struct Band {
  std::string name;  ///< legend text (empty: not in the legend)
  std::vector<double> x, low, high;
  std::string color = "#1f77b4";
};

/// A vertical (x) or horizontal (y) line across the plot, with a label.
struct Rule {
  double at = 0.0;
  std::string label;
  std::string color = "#888888";
};

struct Chart {
  std::string title, x_label, y_label;
  bool log_x = false, log_y = false;
  std::vector<Series> series;
  std::vector<Band> bands;
  std::vector<Rule> x_rules, y_rules;
  bool unit_circle = false;   ///< draws |z| = 1 and keeps the aspect ratio 1
  int width = 760, height = 260;
};

/// The chart as an <svg> element (class "chart"); an empty plot says so.
std::string render(const Chart& chart);

/// Text escaped for XML/HTML content and attribute values.
std::string escape(const std::string& text);

/// The indices that keep a series of `n` points on a plot `columns` wide:
/// all of them when n ≤ 2·columns, else per column the first, the minimum
/// and the maximum of `y` and the last (in sample order, duplicates removed).
std::vector<size_t> column_envelope(const std::vector<double>& x, const std::vector<double>& y, int columns,
                                    bool log_x);

}  // namespace loopid::api::svg
