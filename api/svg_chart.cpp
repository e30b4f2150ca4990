#include "api/svg_chart.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>

namespace loopid::api::svg {

namespace {

constexpr int kLeft = 64, kRight = 14, kTop = 26, kBottom = 40;

std::string num(double v, const char* format = "%.1f") {
  char b[48];
  std::snprintf(b, sizeof b, format, v);
  return b;
}

// A tick label: short, without trailing zeros.
std::string tick_text(double v) {
  if (v == 0.0) return "0";
  char b[48];
  std::snprintf(b, sizeof b, "%.3g", v);
  return b;
}

struct Axis {
  double lo = 0, hi = 1;
  bool log = false;
  double map(double v, double p0, double p1) const {
    const double a = log ? std::log10(lo) : lo, b = log ? std::log10(hi) : hi;
    const double w = log ? std::log10(v) : v;
    return p0 + (w - a) / (b - a) * (p1 - p0);
  }
  bool usable(double v) const { return std::isfinite(v) && (!log || v > 0); }
};

// The range of the usable values, widened when degenerate; log axes to
// whole decades when they span more than one.
Axis make_axis(const std::vector<const std::vector<double>*>& values, const std::vector<double>& extra, bool log,
               bool pad) {
  Axis a;
  a.log = log;
  double lo = std::numeric_limits<double>::infinity(), hi = -lo;
  auto take = [&](double v) {
    if (!a.usable(v)) return;
    lo = std::min(lo, v);
    hi = std::max(hi, v);
  };
  for (const auto* vs : values)
    for (double v : *vs) take(v);
  for (double v : extra) take(v);
  if (!(lo <= hi)) {
    lo = log ? 0.1 : 0.0;
    hi = log ? 10.0 : 1.0;
  }
  if (log) {
    if (hi <= lo * 1.0001) {
      lo /= 2;
      hi *= 2;
    }
    const double dl = std::floor(std::log10(lo)), dh = std::ceil(std::log10(hi));
    if (dh - dl >= 1.0) {
      lo = std::pow(10.0, dl);
      hi = std::pow(10.0, dh);
    }
  } else {
    if (hi - lo <= 1e-12 * std::max(1.0, std::abs(hi))) {
      const double d = std::max(std::abs(hi) * 0.1, 1e-9);
      lo -= d;
      hi += d;
    } else if (pad) {
      const double d = 0.05 * (hi - lo);
      lo -= d;
      hi += d;
    }
  }
  a.lo = lo;
  a.hi = hi;
  return a;
}

std::vector<double> ticks(const Axis& a) {
  std::vector<double> t;
  if (a.log) {
    const int d0 = static_cast<int>(std::ceil(std::log10(a.lo) - 1e-9));
    const int d1 = static_cast<int>(std::floor(std::log10(a.hi) + 1e-9));
    const int step = std::max(1, (d1 - d0 + 1) / 8);
    for (int d = d0; d <= d1; d += step) t.push_back(std::pow(10.0, d));
    if (t.size() < 2) t = {a.lo, a.hi};
    return t;
  }
  const double span = a.hi - a.lo;
  const double raw = span / 6.0;
  const double mag = std::pow(10.0, std::floor(std::log10(raw)));
  double step = mag;
  for (double f : {1.0, 2.0, 5.0, 10.0})
    if (f * mag >= raw) {
      step = f * mag;
      break;
    }
  for (double v = std::ceil(a.lo / step) * step; v <= a.hi + 1e-9 * step; v += step)
    t.push_back(std::abs(v) < 1e-12 * step ? 0.0 : v);
  return t;
}

std::string marker_svg(Marker m, double x, double y, const std::string& color) {
  switch (m) {
    case Marker::kCross:
      return "<path d=\"M" + num(x - 4) + " " + num(y - 4) + "L" + num(x + 4) + " " + num(y + 4) + "M" + num(x - 4) +
             " " + num(y + 4) + "L" + num(x + 4) + " " + num(y - 4) + "\" stroke=\"" + color +
             "\" stroke-width=\"1.5\" fill=\"none\"/>";
    case Marker::kCircle:
      return "<circle cx=\"" + num(x) + "\" cy=\"" + num(y) + "\" r=\"4\" stroke=\"" + color +
             "\" stroke-width=\"1.5\" fill=\"none\"/>";
    case Marker::kDot:
      return "<circle cx=\"" + num(x) + "\" cy=\"" + num(y) + "\" r=\"2.5\" fill=\"" + color + "\"/>";
    case Marker::kNone: break;
  }
  return "";
}

// The band's polygons in pixels: one per run of usable points, the upper
// edge forward and the lower edge back; long bands reduced per pixel column.
std::string band_path(const Band& b, const Axis& ax, const Axis& ay, double x0, double x1, double py0, double py1,
                      size_t* points) {
  const size_t n = std::min({b.x.size(), b.low.size(), b.high.size()});
  const double columns = std::max(1.0, x1 - x0);
  const bool reduce = static_cast<double>(n) > 2.0 * columns;
  std::string d;
  std::vector<double> px, hi, lo;
  auto close_run = [&]() {
    for (size_t k = 0; k < px.size(); ++k) d += (k ? "L" : "M") + num(px[k]) + " " + num(hi[k]);
    for (size_t k = px.size(); k-- > 0;) d += "L" + num(px[k]) + " " + num(lo[k]);
    if (!px.empty()) d += "Z";
    *points += px.size();
    px.clear();
    hi.clear();
    lo.clear();
  };
  auto clamp_y = [&](double v) { return std::clamp(ay.map(v, py0, py1), py1 - 2.0, py0 + 2.0); };
  for (size_t k = 0; k < n; ++k) {
    if (!ax.usable(b.x[k]) || !ay.usable(b.low[k]) || !ay.usable(b.high[k])) {
      close_run();
      continue;
    }
    const double x = ax.map(b.x[k], x0, x1);
    // Pixel y grows downwards: the upper edge is the smallest y.
    const double top = clamp_y(std::max(b.low[k], b.high[k])), bottom = clamp_y(std::min(b.low[k], b.high[k]));
    if (reduce && !px.empty() && std::floor(x) == std::floor(px.back())) {
      hi.back() = std::min(hi.back(), top);
      lo.back() = std::max(lo.back(), bottom);
      continue;
    }
    px.push_back(x);
    hi.push_back(top);
    lo.push_back(bottom);
  }
  close_run();
  return d;
}

}  // namespace

std::string escape(const std::string& text) {
  std::string out;
  out.reserve(text.size());
  for (char c : text) {
    switch (c) {
      case '&': out += "&amp;"; break;
      case '<': out += "&lt;"; break;
      case '>': out += "&gt;"; break;
      case '"': out += "&quot;"; break;
      case '\'': out += "&#39;"; break;
      default: out += c;
    }
  }
  return out;
}

std::vector<size_t> column_envelope(const std::vector<double>& x, const std::vector<double>& y, int columns,
                                    bool log_x) {
  const size_t n = std::min(x.size(), y.size());
  std::vector<size_t> keep;
  if (n <= 2 * static_cast<size_t>(std::max(1, columns))) {
    for (size_t k = 0; k < n; ++k) keep.push_back(k);
    return keep;
  }
  double lo = std::numeric_limits<double>::infinity(), hi = -lo;
  for (size_t k = 0; k < n; ++k)
    if (std::isfinite(x[k]) && (!log_x || x[k] > 0)) {
      const double v = log_x ? std::log10(x[k]) : x[k];
      lo = std::min(lo, v);
      hi = std::max(hi, v);
    }
  if (!(hi > lo)) {
    for (size_t k = 0; k < n; ++k) keep.push_back(k);
    return keep;
  }
  long column = -1;
  size_t first = 0, last = 0, imin = 0, imax = 0;
  bool open = false;
  auto flush = [&]() {
    if (!open) return;
    std::vector<size_t> c = {first, imin, imax, last};
    std::sort(c.begin(), c.end());
    c.erase(std::unique(c.begin(), c.end()), c.end());
    keep.insert(keep.end(), c.begin(), c.end());
    open = false;
  };
  for (size_t k = 0; k < n; ++k) {
    const bool usable = std::isfinite(x[k]) && (!log_x || x[k] > 0) && std::isfinite(y[k]);
    if (!usable) {
      flush();
      keep.push_back(k);  // keeps the break in the line
      continue;
    }
    const double v = log_x ? std::log10(x[k]) : x[k];
    const long col = static_cast<long>(std::floor((v - lo) / (hi - lo) * columns));
    if (!open || col != column) {
      flush();
      column = col;
      first = last = imin = imax = k;
      open = true;
      continue;
    }
    last = k;
    if (y[k] < y[imin]) imin = k;
    if (y[k] > y[imax]) imax = k;
  }
  flush();
  return keep;
}

std::string render(const Chart& c) {
  const int W = c.width, H = c.height;
  const double px0 = kLeft, px1 = W - kRight, py0 = H - kBottom, py1 = kTop;
  std::vector<const std::vector<double>*> xs, ys;
  for (const Series& s : c.series) {
    xs.push_back(&s.x);
    ys.push_back(&s.y);
  }
  for (const Band& b : c.bands) {
    xs.push_back(&b.x);
    ys.push_back(&b.low);
    ys.push_back(&b.high);
  }
  std::vector<double> xr, yr;
  for (const Rule& r : c.x_rules) xr.push_back(r.at);
  for (const Rule& r : c.y_rules) yr.push_back(r.at);
  if (c.unit_circle) {
    xr.insert(xr.end(), {-1.05, 1.05});
    yr.insert(yr.end(), {-1.05, 1.05});
  }
  Axis ax = make_axis(xs, xr, c.log_x, false);
  Axis ay = make_axis(ys, yr, c.log_y, true);
  double plot_x0 = px0, plot_x1 = px1;
  if (c.unit_circle) {
    // Equal scales: a square data box centred in the plot area.
    const double half = std::max({std::abs(ax.lo), std::abs(ax.hi), std::abs(ay.lo), std::abs(ay.hi)});
    ax.lo = ay.lo = -half;
    ax.hi = ay.hi = half;
    const double side = py0 - py1, mid = 0.5 * (px0 + px1);
    plot_x0 = mid - side / 2;
    plot_x1 = mid + side / 2;
  }
  std::string o;
  o += "<svg class=\"chart\" xmlns=\"http://www.w3.org/2000/svg\" width=\"" + std::to_string(W) + "\" height=\"" +
       std::to_string(H) + "\" viewBox=\"0 0 " + std::to_string(W) + " " + std::to_string(H) +
       "\" role=\"img\" aria-label=\"" + escape(c.title) + "\" font-family=\"sans-serif\" font-size=\"11\">\n";
  o += "<rect x=\"0\" y=\"0\" width=\"" + std::to_string(W) + "\" height=\"" + std::to_string(H) +
       "\" fill=\"#ffffff\"/>\n";
  o += "<text x=\"" + num(plot_x0) + "\" y=\"16\" font-size=\"12\" font-weight=\"bold\">" + escape(c.title) +
       "</text>\n";
  // Grid and ticks.
  for (double t : ticks(ax)) {
    const double x = ax.map(t, plot_x0, plot_x1);
    o += "<line x1=\"" + num(x) + "\" y1=\"" + num(py1) + "\" x2=\"" + num(x) + "\" y2=\"" + num(py0) +
         "\" stroke=\"#e5e5e5\"/><text x=\"" + num(x) + "\" y=\"" + num(py0 + 14) + "\" text-anchor=\"middle\">" +
         escape(tick_text(t)) + "</text>\n";
  }
  for (double t : ticks(ay)) {
    const double y = ay.map(t, py0, py1);
    o += "<line x1=\"" + num(plot_x0) + "\" y1=\"" + num(y) + "\" x2=\"" + num(plot_x1) + "\" y2=\"" + num(y) +
         "\" stroke=\"#e5e5e5\"/><text x=\"" + num(plot_x0 - 4) + "\" y=\"" + num(y + 4) +
         "\" text-anchor=\"end\">" + escape(tick_text(t)) + "</text>\n";
  }
  o += "<rect x=\"" + num(plot_x0) + "\" y=\"" + num(py1) + "\" width=\"" + num(plot_x1 - plot_x0) + "\" height=\"" +
       num(py0 - py1) + "\" fill=\"none\" stroke=\"#999999\"/>\n";
  o += "<text x=\"" + num(0.5 * (plot_x0 + plot_x1)) + "\" y=\"" + num(H - 6.0) + "\" text-anchor=\"middle\">" +
       escape(c.x_label) + "</text>\n";
  o += "<text transform=\"translate(12 " + num(0.5 * (py0 + py1)) + ") rotate(-90)\" text-anchor=\"middle\">" +
       escape(c.y_label) + "</text>\n";
  if (c.unit_circle) {
    const double cx = ax.map(0, plot_x0, plot_x1), cy = ay.map(0, py0, py1);
    const double r = ax.map(1, plot_x0, plot_x1) - cx;
    o += "<circle cx=\"" + num(cx) + "\" cy=\"" + num(cy) + "\" r=\"" + num(r) +
         "\" fill=\"none\" stroke=\"#888888\" stroke-dasharray=\"3 3\"/>\n";
  }
  for (const Rule& r : c.x_rules) {
    if (!ax.usable(r.at)) continue;
    const double x = ax.map(r.at, plot_x0, plot_x1);
    o += "<line class=\"rule\" x1=\"" + num(x) + "\" y1=\"" + num(py1) + "\" x2=\"" + num(x) + "\" y2=\"" + num(py0) +
         "\" stroke=\"" + escape(r.color) + "\" stroke-dasharray=\"5 3\"/><text x=\"" + num(x + 3) + "\" y=\"" +
         num(py1 + 11) + "\" fill=\"" + escape(r.color) + "\">" + escape(r.label) + "</text>\n";
  }
  for (const Rule& r : c.y_rules) {
    if (!ay.usable(r.at)) continue;
    const double y = ay.map(r.at, py0, py1);
    o += "<line class=\"rule\" x1=\"" + num(plot_x0) + "\" y1=\"" + num(y) + "\" x2=\"" + num(plot_x1) + "\" y2=\"" +
         num(y) + "\" stroke=\"" + escape(r.color) + "\" stroke-dasharray=\"5 3\"/>";
    if (!r.label.empty())
      o += "<text x=\"" + num(plot_x1 - 3) + "\" y=\"" + num(y - 3) + "\" text-anchor=\"end\" fill=\"" +
           escape(r.color) + "\">" + escape(r.label) + "</text>";
    o += "\n";
  }
  // Bands under the series.
  bool any_point = false;
  for (const Band& b : c.bands) {
    size_t points = 0;
    const std::string d = band_path(b, ax, ay, plot_x0, plot_x1, py0, py1, &points);
    if (points == 0) continue;
    any_point = true;
    o += "<g class=\"band\" data-name=\"" + escape(b.name) + "\" data-points=\"" + std::to_string(points) +
         "\"><path d=\"" + d + "\" fill=\"" + escape(b.color) + "\" fill-opacity=\"0.2\" stroke=\"none\"/></g>\n";
  }
  // Series (y held within 2 px of the box; x spans the data).
  const int columns = static_cast<int>(plot_x1 - plot_x0);
  for (const Series& s : c.series) {
    const std::vector<size_t> keep = s.line ? column_envelope(s.x, s.y, columns, c.log_x)
                                            : column_envelope(s.x, s.y, 1 << 20, c.log_x);
    std::string d, marks;
    bool pen = false;
    size_t points = 0;
    for (size_t k : keep) {
      const double xv = s.x[k], yv = s.y[k];
      if (!ax.usable(xv) || !ay.usable(yv)) {
        pen = false;
        continue;
      }
      const double x = ax.map(xv, plot_x0, plot_x1);
      const double y = std::clamp(ay.map(yv, py0, py1), py1 - 2.0, py0 + 2.0);
      ++points;
      if (s.line) {
        d += (pen ? "L" : "M") + num(x) + " " + num(y);
        pen = true;
      }
      if (s.marker != Marker::kNone) marks += marker_svg(s.marker, x, y, escape(s.color));
    }
    if (points == 0) continue;
    any_point = true;
    o += "<g class=\"series\" data-name=\"" + escape(s.name) + "\" data-points=\"" + std::to_string(points) + "\">";
    if (s.line && !d.empty())
      o += "<path d=\"" + d + "\" fill=\"none\" stroke=\"" + escape(s.color) + "\" stroke-width=\"1.3\"" +
           (s.dashed ? " stroke-dasharray=\"6 3\"" : "") + "/>";
    o += marks + "</g>\n";
  }
  if (!any_point)
    o += "<text x=\"" + num(0.5 * (plot_x0 + plot_x1)) + "\" y=\"" + num(0.5 * (py0 + py1)) +
         "\" text-anchor=\"middle\" fill=\"#888888\">no finite data</text>\n";
  // Legend, top right, filled from the right: the bands, then the series.
  double lx = plot_x1 - 6, ly = py1 + 14;
  auto place = [&](const std::string& name) {
    const double w = 7.0 * static_cast<double>(name.size()) + 26;
    lx -= w;
    if (lx < plot_x0 + 40) {
      lx = plot_x1 - 6 - w;
      ly += 14;
    }
  };
  for (auto it = c.bands.rbegin(); it != c.bands.rend(); ++it) {
    if (it->name.empty()) continue;
    place(it->name);
    o += "<g class=\"legend\"><rect x=\"" + num(lx) + "\" y=\"" + num(ly - 9) + "\" width=\"16\" height=\"10\" fill=\"" +
         escape(it->color) + "\" fill-opacity=\"0.2\"/><text x=\"" + num(lx + 20) + "\" y=\"" + num(ly) + "\">" +
         escape(it->name) + "</text></g>\n";
  }
  for (auto it = c.series.rbegin(); it != c.series.rend(); ++it) {
    if (it->name.empty()) continue;
    place(it->name);
    o += "<g class=\"legend\"><line x1=\"" + num(lx) + "\" y1=\"" + num(ly - 4) + "\" x2=\"" + num(lx + 16) +
         "\" y2=\"" + num(ly - 4) + "\" stroke=\"" + escape(it->color) + "\" stroke-width=\"2\"" +
         (it->dashed ? " stroke-dasharray=\"4 2\"" : "") + "/>" +
         (it->marker != Marker::kNone ? marker_svg(it->marker, lx + 8, ly - 4, escape(it->color)) : "") +
         "<text x=\"" + num(lx + 20) + "\" y=\"" + num(ly) + "\">" + escape(it->name) + "</text></g>\n";
  }
  o += "</svg>\n";
  return o;
}

}  // namespace loopid::api::svg
