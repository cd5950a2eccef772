#include "calmon/svg_plot.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>

namespace calmon::svg {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

std::string num(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.1f", v);
  return buf;
}

std::string tick_label(double v, double step) {
  const int decimals = std::clamp(static_cast<int>(-std::floor(std::log10(step) + 1e-9)), 0, 9);
  if (std::abs(v) < step * 1e-6) v = 0.0;  // no "-0.000"
  char buf[48];
  std::snprintf(buf, sizeof buf, "%.*f", decimals, v);
  return buf;
}

std::string title_element(const std::string& t) { return t.empty() ? "" : "<title>" + escape(t) + "</title>"; }

// Path data of a polyline, broken at non-finite points.
template <class MapX, class MapY>
std::string path_of(const std::vector<double>& x, const std::vector<double>& y, MapX mx, MapY my) {
  std::string d;
  bool pen = false;
  for (std::size_t i = 0; i < x.size() && i < y.size(); ++i) {
    if (!std::isfinite(x[i]) || !std::isfinite(y[i])) {
      pen = false;
      continue;
    }
    // Appended piece by piece (g++ 12 warns falsely on "literal" + string here, -Wrestrict).
    d += pen ? 'L' : 'M';
    d += num(mx(x[i]));
    d += ',';
    d += num(my(y[i]));
    pen = true;
  }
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

std::vector<double> nice_ticks(double lo, double hi, int target) {
  std::vector<double> ticks;
  if (!std::isfinite(lo) || !std::isfinite(hi) || hi <= lo || target < 1) return ticks;
  const double raw = (hi - lo) / target;
  const double p = std::pow(10.0, std::floor(std::log10(raw)));
  double step = p;
  for (double m : {1.0, 2.0, 5.0, 10.0}) {
    step = m * p;
    if (step >= raw) break;
  }
  const double first = std::ceil(lo / step - 1e-9) * step;
  for (double t = first; t <= hi + step * 1e-9 && ticks.size() < 100; t += step) ticks.push_back(t);
  return ticks;
}

std::string Plot::render(const std::string& id, int width, int height) const {
  const double left = 78, right = 16, top = 26, bottom = 42;
  const double pw = width - left - right, ph = height - top - bottom;
  double xl = x_lo_, xh = x_hi_, yl = y_lo_, yh = y_hi_;
  if (!x_set_ || !y_set_) {
    double ax = std::numeric_limits<double>::infinity(), bx = -ax, ay = ax, by = -ax;
    auto see_x = [&](double v) { if (std::isfinite(v)) ax = std::min(ax, v), bx = std::max(bx, v); };
    auto see_y = [&](double v) { if (std::isfinite(v)) ay = std::min(ay, v), by = std::max(by, v); };
    for (const auto& l : lines_) {
      for (std::size_t i = 0; i < l.x.size(); ++i) {
        if (std::isfinite(l.y[i])) see_x(l.x[i]), see_y(l.y[i]);
      }
    }
    for (const auto& b : bands_) {
      for (std::size_t i = 0; i < b.x.size(); ++i) {
        if (std::isfinite(b.lo[i]) && std::isfinite(b.hi[i])) see_x(b.x[i]), see_y(b.lo[i]), see_y(b.hi[i]);
      }
    }
    for (const auto& h : hlines_) see_y(h.y);
    for (const auto& p : points_) see_x(p.x), see_y(p.y);
    for (const auto& s : spans_) see_x(s.x0), see_x(s.x1);
    if (!x_set_) xl = ax, xh = bx;
    if (!y_set_) {
      const double m = 0.05 * (by - ay);
      yl = ay - m, yh = by + m;
    }
  }
  if (!std::isfinite(xl) || !std::isfinite(xh)) xl = 0.0, xh = 1.0;
  if (!std::isfinite(yl) || !std::isfinite(yh)) yl = 0.0, yh = 1.0;
  if (xh <= xl) xh = xl + 1.0;
  if (yh <= yl) {
    const double m = std::max(std::abs(yl) * 0.1, 1e-9);
    yl -= m, yh += m;
  }
  if (equal_aspect_) {
    const double per_px = std::max((xh - xl) / pw, (yh - yl) / ph);
    const double cx = 0.5 * (xl + xh), cy = 0.5 * (yl + yh);
    xl = cx - 0.5 * per_px * pw, xh = cx + 0.5 * per_px * pw;
    yl = cy - 0.5 * per_px * ph, yh = cy + 0.5 * per_px * ph;
  }
  auto mx = [&](double x) { return left + (x - xl) / (xh - xl) * pw; };
  auto my = [&](double y) { return top + (yh - y) / (yh - yl) * ph; };
  // Far outside points are pulled in so that a path stays drawable; the clip path hides them.
  auto clampx = [&](double x) { return std::clamp(mx(x), -10.0 * width, 11.0 * width); };
  auto clampy = [&](double y) { return std::clamp(my(y), -10.0 * height, 11.0 * height); };

  std::string s;
  s += "<svg xmlns=\"http://www.w3.org/2000/svg\" class=\"plot\" id=\"" + escape(id) + "\" width=\"" +
       std::to_string(width) + "\" height=\"" + std::to_string(height) + "\" viewBox=\"0 0 " + std::to_string(width) +
       " " + std::to_string(height) + "\" role=\"img\" aria-label=\"" + escape(title_) + "\">";
  s += "<defs><clipPath id=\"" + escape(id) + "-clip\"><rect x=\"" + num(left) + "\" y=\"" + num(top) + "\" width=\"" +
       num(pw) + "\" height=\"" + num(ph) + "\"/></clipPath></defs>";
  s += "<text class=\"ptitle\" x=\"" + num(left) + "\" y=\"17\">" + escape(title_) + "</text>";
  s += "<rect class=\"frame\" x=\"" + num(left) + "\" y=\"" + num(top) + "\" width=\"" + num(pw) + "\" height=\"" +
       num(ph) + "\"/>";
  // Grid and ticks.
  const auto xt = nice_ticks(xl, xh, std::max(2, static_cast<int>(pw / 90)));
  const auto yt = nice_ticks(yl, yh, std::max(2, static_cast<int>(ph / 40)));
  const double xstep = xt.size() > 1 ? xt[1] - xt[0] : (xh - xl);
  const double ystep = yt.size() > 1 ? yt[1] - yt[0] : (yh - yl);
  for (double t : xt) {
    s += "<line class=\"grid\" x1=\"" + num(mx(t)) + "\" y1=\"" + num(top) + "\" x2=\"" + num(mx(t)) + "\" y2=\"" +
         num(top + ph) + "\"/>";
    s += "<text class=\"tick\" text-anchor=\"middle\" x=\"" + num(mx(t)) + "\" y=\"" + num(top + ph + 15) + "\">" +
         tick_label(t, xstep) + "</text>";
  }
  for (double t : yt) {
    s += "<line class=\"grid\" x1=\"" + num(left) + "\" y1=\"" + num(my(t)) + "\" x2=\"" + num(left + pw) + "\" y2=\"" +
         num(my(t)) + "\"/>";
    s += "<text class=\"tick\" text-anchor=\"end\" x=\"" + num(left - 5) + "\" y=\"" + num(my(t) + 4) + "\">" +
         tick_label(t, ystep) + "</text>";
  }
  s += "<text class=\"axis\" text-anchor=\"middle\" x=\"" + num(left + pw / 2) + "\" y=\"" + num(height - 6.0) + "\">" +
       escape(x_label_) + "</text>";
  s += "<text class=\"axis\" text-anchor=\"middle\" transform=\"translate(14," + num(top + ph / 2) +
       ") rotate(-90)\">" + escape(y_label_) + "</text>";

  s += "<g clip-path=\"url(#" + escape(id) + "-clip)\">";
  for (const auto& sp : spans_) {
    const double a = std::clamp(mx(sp.x0), left, left + pw), b = std::clamp(mx(sp.x1), left, left + pw);
    if (b <= a) continue;
    s += "<rect class=\"" + escape(sp.css) + "\" x=\"" + num(a) + "\" y=\"" + num(top) + "\" width=\"" + num(b - a) +
         "\" height=\"" + num(ph) + "\">" + title_element(sp.title) + "</rect>";
  }
  for (const auto& b : bands_) {
    // One polygon per finite run: along hi forwards, back along lo.
    std::string d;
    std::size_t i = 0;
    while (i < b.x.size()) {
      while (i < b.x.size() && !(std::isfinite(b.lo[i]) && std::isfinite(b.hi[i]))) ++i;
      const std::size_t a = i;
      while (i < b.x.size() && std::isfinite(b.lo[i]) && std::isfinite(b.hi[i])) ++i;
      if (i - a < 1) continue;
      for (std::size_t k = a; k < i; ++k) {
        d += k == a ? 'M' : 'L';
        d += num(clampx(b.x[k]));
        d += ',';
        d += num(clampy(b.hi[k]));
      }
      for (std::size_t k = i; k-- > a;) {
        d += 'L';
        d += num(clampx(b.x[k]));
        d += ',';
        d += num(clampy(b.lo[k]));
      }
      d += "Z";
    }
    if (!d.empty()) s += "<path class=\"" + escape(b.css) + "\" d=\"" + d + "\">" + title_element(b.title) + "</path>";
  }
  for (const auto& h : hlines_) {
    if (!std::isfinite(h.y)) continue;
    s += "<line class=\"" + escape(h.css) + "\" x1=\"" + num(left) + "\" y1=\"" + num(clampy(h.y)) + "\" x2=\"" +
         num(left + pw) + "\" y2=\"" + num(clampy(h.y)) + "\">" + title_element(h.title) + "</line>";
  }
  for (const auto& l : lines_) {
    const std::string d = path_of(l.x, l.y, clampx, clampy);
    if (!d.empty()) s += "<path class=\"" + escape(l.css) + "\" d=\"" + d + "\">" + title_element(l.title) + "</path>";
  }
  for (const auto& p : points_) {
    if (!std::isfinite(p.x) || !std::isfinite(p.y)) continue;
    s += "<circle class=\"" + escape(p.css) + "\" cx=\"" + num(clampx(p.x)) + "\" cy=\"" + num(clampy(p.y)) +
         "\" r=\"3.5\">" + title_element(p.title) + "</circle>";
  }
  s += "</g>";
  for (const auto& m : markers_) {
    if (!std::isfinite(m.x) || m.x < xl || m.x > xh) continue;
    const double x = mx(m.x);
    s += "<g class=\"" + escape(m.css) + "\">" + title_element(m.title) + "<line x1=\"" + num(x) + "\" y1=\"" +
         num(top) + "\" x2=\"" + num(x) + "\" y2=\"" + num(top + ph) + "\"/><path d=\"M" + num(x - 5) + "," +
         num(top - 8) + "L" + num(x + 5) + "," + num(top - 8) + "L" + num(x) + "," + num(top) + "Z\"/></g>";
  }
  if (!note_.empty()) {
    s += "<text class=\"pnote\" text-anchor=\"middle\" x=\"" + num(left + pw / 2) + "\" y=\"" + num(top + ph / 2) +
         "\">" + escape(note_) + "</text>";
  }
  s += "</svg>";
  return s;
}

void thin_line(const std::vector<double>& x, const std::vector<double>& y, double x_lo, double x_hi,
               std::size_t buckets, std::vector<double>& ox, std::vector<double>& oy) {
  ox.clear(), oy.clear();
  if (x.size() <= 3 * buckets || buckets == 0 || !(x_hi > x_lo)) {
    ox = x, oy = y;
    return;
  }
  const double w = (x_hi - x_lo) / static_cast<double>(buckets);
  std::size_t i = 0;
  while (i < x.size()) {
    if (!std::isfinite(y[i])) {
      if (!oy.empty() && std::isfinite(oy.back())) ox.push_back(x[i]), oy.push_back(kNaN);
      ++i;
      continue;
    }
    const auto b = std::floor((x[i] - x_lo) / w);
    const std::size_t first = i;
    std::size_t lo = i, hi = i;
    while (i < x.size() && std::isfinite(y[i]) && std::floor((x[i] - x_lo) / w) == b) {
      if (y[i] < y[lo]) lo = i;
      if (y[i] > y[hi]) hi = i;
      ++i;
    }
    std::vector<std::size_t> keep = {first, lo, hi, i - 1};
    std::sort(keep.begin(), keep.end());
    keep.erase(std::unique(keep.begin(), keep.end()), keep.end());
    for (std::size_t k : keep) ox.push_back(x[k]), oy.push_back(y[k]);
  }
}

void thin_band(const std::vector<double>& x, const std::vector<double>& lo, const std::vector<double>& hi, double x_lo,
               double x_hi, std::size_t buckets, Band& out) {
  out.x.clear(), out.lo.clear(), out.hi.clear();
  if (x.size() <= 2 * buckets || buckets == 0 || !(x_hi > x_lo)) {
    out.x = x, out.lo = lo, out.hi = hi;
    return;
  }
  const double w = (x_hi - x_lo) / static_cast<double>(buckets);
  std::size_t i = 0;
  auto finite = [&](std::size_t k) { return std::isfinite(lo[k]) && std::isfinite(hi[k]); };
  while (i < x.size()) {
    if (!finite(i)) {
      if (!out.lo.empty() && std::isfinite(out.lo.back())) out.x.push_back(x[i]), out.lo.push_back(kNaN), out.hi.push_back(kNaN);
      ++i;
      continue;
    }
    const auto b = std::floor((x[i] - x_lo) / w);
    const std::size_t first = i;
    double l = lo[i], h = hi[i];
    while (i < x.size() && finite(i) && std::floor((x[i] - x_lo) / w) == b) {
      l = std::min(l, lo[i]), h = std::max(h, hi[i]);
      ++i;
    }
    out.x.push_back(x[first]), out.lo.push_back(l), out.hi.push_back(h);
    if (i - 1 != first) out.x.push_back(x[i - 1]), out.lo.push_back(l), out.hi.push_back(h);
  }
}

}  // namespace calmon::svg
