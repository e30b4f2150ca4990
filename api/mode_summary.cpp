#include "api/mode_summary.hpp"

#include <cmath>
#include <limits>

namespace loopid::api {

namespace {

double number(const nlohmann::json& v) {
  return v.is_number() ? v.get<double>() : std::numeric_limits<double>::quiet_NaN();
}

bool conjugates(double re_a, double im_a, double re_b, double im_b) {
  const double scale = std::max({1.0, std::abs(re_a), std::abs(im_a)});
  return std::abs(re_a - re_b) <= 1e-9 * scale && std::abs(im_a + im_b) <= 1e-9 * scale;
}

}  // namespace

std::vector<SummaryMode> summary_modes(const nlohmann::json& modes) {
  std::vector<SummaryMode> out;
  if (!modes.is_array()) return out;
  std::vector<double> re, im;
  for (const auto& m : modes) {
    const nlohmann::json ev = m.is_object() ? m.value("eigenvalue", nlohmann::json()) : nlohmann::json();
    re.push_back(ev.is_array() && ev.size() == 2 ? number(ev[0]) : std::numeric_limits<double>::quiet_NaN());
    im.push_back(ev.is_array() && ev.size() == 2 ? number(ev[1]) : std::numeric_limits<double>::quiet_NaN());
  }
  for (std::size_t i = 0; i < modes.size(); ++i) {
    bool has_conjugate = false;
    if (im[i] != 0.0 && std::isfinite(im[i]))
      for (std::size_t j = 0; j < modes.size() && !has_conjugate; ++j)
        has_conjugate = j != i && conjugates(re[i], im[i], re[j], im[j]);
    if (has_conjugate && im[i] < 0) continue;  // listed with its partner
    const nlohmann::json& m = modes[i];
    SummaryMode s;
    s.real = re[i];
    s.imag = has_conjugate ? std::abs(im[i]) : im[i];
    s.pair = has_conjugate;
    s.index = i;
    if (m.is_object()) {
      s.frequency_hz = number(m.value("frequency_hz", nlohmann::json()));
      s.damping_ratio = number(m.value("damping_ratio", nlohmann::json()));
      s.stable = m.value("stable", nlohmann::json(true)) != nlohmann::json(false);
    }
    out.push_back(s);
  }
  return out;
}

}  // namespace loopid::api
