#include "calmon/sortie_report.hpp"

#include "calmon/atomic_file.hpp"
#include "calmon/svg_plot.hpp"
#include "calmon/track.hpp"

#include <nlohmann/json.hpp>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <ctime>
#include <fstream>
#include <limits>
#include <map>
#include <stdexcept>
#include <string>
#include <vector>

namespace calmon {
namespace {

namespace fs = std::filesystem;
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr std::size_t kBuckets = 900;  // points per series drawn at most (~ one per plot pixel)

double number(const nlohmann::json& j, const char* key, double fallback = kNaN) {
  if (!j.is_object() || !j.contains(key) || !j[key].is_number()) return fallback;
  return j[key].get<double>();
}

std::string fmt(const char* f, double v) {
  char buf[64];
  std::snprintf(buf, sizeof buf, f, v);
  return buf;
}

std::string esc(const std::string& s) { return svg::escape(s); }

// GPS seconds (sensor time base) as UTC; 18 leap seconds (valid since 2017-01-01).
std::string utc_of_gps(double gps_s) {
  if (!std::isfinite(gps_s) || gps_s < 0 || gps_s > 1e11) return "?";
  const auto t = static_cast<std::time_t>(std::floor(gps_s)) + 315964800 - 18;
  std::tm tm{};
  gmtime_r(&t, &tm);
  char buf[40];
  std::strftime(buf, sizeof buf, "%Y-%m-%d %H:%M:%S UTC", &tm);
  return buf;
}

bool judged(const std::string& state) { return state == "nominal" || state == "warning" || state == "drift"; }

struct Series {
  std::string name, unit;
  std::vector<double> t, value, sigma, reference, tolerance;
  std::vector<std::string> state;
};

struct Axis {
  double t0 = 0.0, scale = 1.0;  // x = (time_s - t0) / scale
  std::string label;
  double x(double time_s) const { return (time_s - t0) / scale; }
};

// The stretches in which a parameter was in each non-nominal state, as shaded spans.
void add_state_spans(svg::Plot& plot, const Series& s, const Axis& ax) {
  std::size_t i = 0;
  while (i < s.t.size()) {
    const std::string st = s.state[i];
    std::size_t j = i;
    while (j + 1 < s.t.size() && s.state[j + 1] == st) ++j;
    if (st != "nominal") {
      // A health line reports the window ending at its time: the state holds from the previous line.
      const double from = i > 0 ? s.t[i - 1] : s.t[i] - 1.0;
      svg::Span span{ax.x(from), ax.x(s.t[j]), "sp-" + st, ""};
      span.title = s.name + " " + st + " from " + clock_text(from - ax.t0) + " to " + clock_text(s.t[j] - ax.t0);
      plot.add(span);
    }
    i = j + 1;
  }
}

std::string parameter_plot(const Series& s, const Axis& ax, double k, const std::vector<nlohmann::json>& alerts,
                           std::size_t index) {
  svg::Plot plot(s.name + " (" + s.unit + ")", ax.label, s.unit);
  const std::size_t n = s.t.size();
  std::vector<double> x(n), v(n), lo1(n), hi1(n), lok(n), hik(n), tlo(n), thi(n), ref(n);
  double ylo = std::numeric_limits<double>::infinity(), yhi = -ylo;
  std::size_t judged_count = 0;
  for (std::size_t i = 0; i < n; ++i) {
    x[i] = ax.x(s.t[i]);
    ref[i] = s.reference[i];
    tlo[i] = s.reference[i] - s.tolerance[i];
    thi[i] = s.reference[i] + s.tolerance[i];
    const bool ok = judged(s.state[i]) && std::isfinite(s.value[i]) && std::isfinite(s.sigma[i]);
    v[i] = ok ? s.value[i] : kNaN;
    lo1[i] = ok ? s.value[i] - s.sigma[i] : kNaN;
    hi1[i] = ok ? s.value[i] + s.sigma[i] : kNaN;
    lok[i] = ok ? s.value[i] - k * s.sigma[i] : kNaN;
    hik[i] = ok ? s.value[i] + k * s.sigma[i] : kNaN;
    if (ok) {
      ++judged_count;
      ylo = std::min({ylo, lok[i], tlo[i]});
      yhi = std::max({yhi, hik[i], thi[i]});
    }
  }
  add_state_spans(plot, s, ax);
  const double x0 = n > 0 ? x.front() : 0.0, x1 = n > 0 ? x.back() : 1.0;
  svg::Band tol{{}, {}, {}, "tol", "tolerance about the installed value"};
  svg::thin_band(x, tlo, thi, x0, x1, kBuckets, tol);
  tol.css = "tol";
  tol.title = "tolerance about the installed value";
  plot.add(tol);
  svg::Band bk;
  svg::thin_band(x, lok, hik, x0, x1, kBuckets, bk);
  bk.css = "ksig";
  bk.title = "estimate +/- " + fmt("%g", k) + " sigma (drift when this band leaves the tolerance)";
  plot.add(bk);
  svg::Band b1;
  svg::thin_band(x, lo1, hi1, x0, x1, kBuckets, b1);
  b1.css = "sig1";
  b1.title = "estimate +/- 1 sigma";
  plot.add(b1);
  svg::Line r{x, ref, "ref", "installed value"};
  plot.add(r);
  svg::Line est;
  svg::thin_line(x, v, x0, x1, kBuckets, est.x, est.y);
  est.css = "est";
  est.title = s.name + " estimate";
  plot.add(est);
  for (const auto& a : alerts) {
    if (a.value("parameter", "") != s.name) continue;
    const std::string level = a.value("level", "");
    if (level != "warning" && level != "drift" && level != "blind") continue;
    plot.add(svg::Marker{ax.x(number(a, "time_s")), "mk-" + level, a.value("message", "")});
  }
  if (judged_count == 0) {
    plot.note("not judged during the sortie: see the stretches' reasons in the alerts");
    double r0 = n > 0 ? s.reference[0] : 0.0, t0 = n > 0 ? s.tolerance[0] : 1.0;
    if (!std::isfinite(r0)) r0 = 0.0;
    if (!std::isfinite(t0) || t0 <= 0) t0 = 1.0;
    plot.y_range(r0 - 3 * t0, r0 + 3 * t0);
  } else {
    const double m = 0.08 * (yhi - ylo);
    plot.y_range(ylo - m, yhi + m);
  }
  if (n > 0) plot.x_range(x0, x1);
  return plot.render("param-" + std::to_string(index), 940, 250);
}

// Blocks used and excluded, by reason, per time bin (stacked).
std::string blocks_plot(const std::vector<nlohmann::json>& health, const Axis& ax) {
  static const std::array<std::string, 6> keys = {"used", "rough_surface", "too_many_outliers", "too_few_returns",
                                                  "surface_undetermined", "no_returns"};
  std::vector<double> t;
  std::vector<std::array<double, 6>> cum;
  for (const auto& h : health) {
    if (!h.contains("sortie_blocks") || !h["sortie_blocks"].is_object()) continue;
    const auto& b = h["sortie_blocks"];
    std::array<double, 6> c{};
    c[0] = number(b, "used", 0.0);
    if (b.contains("excluded_by_reason")) {
      for (std::size_t k = 1; k < keys.size(); ++k) c[k] = number(b["excluded_by_reason"], keys[k].c_str(), 0.0);
    }
    t.push_back(number(h, "time_s"));
    cum.push_back(c);
  }
  svg::Plot plot("Blocks used and excluded, by reason", ax.label, "blocks per bin");
  if (t.size() < 2) {
    plot.note("too few estimates");
    return plot.render("blocks", 940, 220);
  }
  const double span_s = t.back() - t.front();
  double bin = 1.0;
  for (double w : {1.0, 2.0, 5.0, 10.0, 15.0, 30.0, 60.0, 120.0, 300.0, 600.0, 900.0, 1800.0, 3600.0}) {
    bin = w;
    if (span_s / w <= 120.0) break;
  }
  const double first = std::floor(t.front() / bin) * bin;
  const auto nbins = static_cast<std::size_t>(std::floor((t.back() - first) / bin)) + 1;
  std::vector<std::array<double, 6>> per(nbins, std::array<double, 6>{});
  for (std::size_t i = 1; i < t.size(); ++i) {
    const auto b = static_cast<std::size_t>(std::clamp(std::floor((t[i] - first) / bin), 0.0, double(nbins - 1)));
    for (std::size_t k = 0; k < keys.size(); ++k) per[b][k] += std::max(0.0, cum[i][k] - cum[i - 1][k]);
  }
  std::vector<double> base(nbins, 0.0);
  for (std::size_t k = 0; k < keys.size(); ++k) {
    svg::Band band;
    double total = 0.0;
    for (std::size_t b = 0; b < nbins; ++b) {
      const double a = ax.x(first + double(b) * bin), e = ax.x(first + double(b + 1) * bin);
      band.x.insert(band.x.end(), {a, e});
      band.lo.insert(band.lo.end(), {base[b], base[b]});
      band.hi.insert(band.hi.end(), {base[b] + per[b][k], base[b] + per[b][k]});
      base[b] += per[b][k];
      total += per[b][k];
    }
    band.css = "bk-" + keys[k];
    band.title = keys[k] + ": " + fmt("%.0f", total) + " blocks";
    if (total > 0 || k == 0) plot.add(band);
  }
  plot.add(svg::HLine{0.0, "zero", ""});
  plot.x_range(ax.x(first), ax.x(first + double(nbins) * bin));
  return plot.render("blocks", 940, 220) + "<p class=\"legend\">Bins of " + fmt("%g", bin) +
         " s. <span class=\"sw bk-used\"></span>used <span class=\"sw bk-rough_surface\"></span>rough surface "
         "<span class=\"sw bk-too_many_outliers\"></span>too many outliers <span class=\"sw "
         "bk-too_few_returns\"></span>too few returns <span class=\"sw bk-surface_undetermined\"></span>surface "
         "undetermined <span class=\"sw bk-no_returns\"></span>no returns</p>";
}

std::string tpu_plot(const std::vector<nlohmann::json>& health, const Axis& ax, const char* key, const char* title,
                     const char* id) {
  svg::Line l;
  for (const auto& h : health) {
    const double v = number(h, key);
    const bool valid = !h.contains("valid") || h["valid"] == true;
    l.x.push_back(ax.x(number(h, "time_s")));
    l.y.push_back(valid && std::isfinite(v) ? v : kNaN);
  }
  // The scale of the sortie, not of its first blocks (a window of one block has a TPU ten times
  // the steady one): up to twice the 95th percentile; what is higher leaves the plot at its top.
  std::vector<double> finite;
  for (double v : l.y) {
    if (std::isfinite(v)) finite.push_back(v);
  }
  double hi = 1.0;
  std::string t = title;
  if (!finite.empty()) {
    std::sort(finite.begin(), finite.end());
    const double p95 = finite[static_cast<std::size_t>(0.95 * double(finite.size() - 1))];
    hi = std::min(2.0 * p95, finite.back() * 1.08);
    if (finite.back() > hi) t += " (up to " + fmt("%.3g", finite.back()) + " m while the window filled)";
    if (!(hi > 0)) hi = 1.0;
  }
  svg::Plot plot(t, ax.label, "m (1 sigma)");
  svg::Line thin;
  if (!l.x.empty()) svg::thin_line(l.x, l.y, l.x.front(), l.x.back(), kBuckets / 2, thin.x, thin.y);
  thin.css = "tpu";
  thin.title = title;
  plot.add(thin);
  plot.y_range(0.0, hi);
  if (!l.x.empty()) plot.x_range(l.x.front(), l.x.back());
  return plot.render(id, 462, 220);
}

std::string track_plot(const nlohmann::json& track) {
  svg::Plot plot("Flight track, coloured by the worst state (north up)", "east (km)", "north (km)");
  plot.equal_aspect();
  double lat0 = 0.0, lon0 = 0.0;
  std::size_t n = 0;
  for (const auto& f : track["features"]) {
    if (f["geometry"]["type"] != "LineString") continue;
    for (const auto& c : f["geometry"]["coordinates"]) lon0 += c[0].get<double>(), lat0 += c[1].get<double>(), ++n;
  }
  if (n == 0) {
    plot.note("no positions in the logs");
    return plot.render("track", 940, 420);
  }
  lat0 /= double(n), lon0 /= double(n);
  const double deg = 3.14159265358979323846 / 180.0;
  const double r = 6371.0;  // km: a drawing scale, not geodesy
  auto east = [&](double lon) { return (lon - lon0) * deg * r * std::cos(lat0 * deg); };
  auto north = [&](double lat) { return (lat - lat0) * deg * r; };
  for (const auto& f : track["features"]) {
    const auto& g = f["geometry"];
    const auto& p = f["properties"];
    if (p.value("kind", "") == "track" && g["type"] == "LineString") {
      svg::Line l;
      for (const auto& c : g["coordinates"]) l.x.push_back(east(c[0].get<double>())), l.y.push_back(north(c[1].get<double>()));
      std::string st = p.value("state", "no estimate");
      l.css = "st-" + (st == "no estimate" ? std::string("none") : st);
      l.title = st + " from " + fmt("%.0f", number(p, "from_time_s")) + " to " + fmt("%.0f", number(p, "to_time_s")) + " s";
      plot.add(l);
    } else if (p.value("kind", "") == "alert" && g["type"] == "Point") {
      const auto& c = g["coordinates"];
      plot.add(svg::Point{east(c[0].get<double>()), north(c[1].get<double>()), "al-" + p.value("level", ""),
                          p.value("message", "")});
    }
  }
  return plot.render("track", 940, 420) +
         "<p class=\"legend\"><span class=\"sw st-nominal\"></span>nominal <span class=\"sw st-warning\"></span>warning "
         "<span class=\"sw st-drift\"></span>drift <span class=\"sw st-blind\"></span>blind <span class=\"sw "
         "st-unobservable\"></span>not judged (unobservable) <span class=\"sw st-none\"></span>no estimate yet; "
         "circles: alerts (hover for the message). The same track is in track.geojson for QGIS or Google Earth.</p>";
}

}  // namespace

std::string html_page_head(const std::string& title) {
  return "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\n<title>" + esc(title) +
         "</title>\n<style>\n"
         "body{font-family:'DejaVu Sans',Arial,sans-serif;margin:18px 28px;color:#222;background:#fff;max-width:980px}\n"
         "h1{font-size:22px;margin:4px 0}h2{font-size:17px;margin:22px 0 6px;border-bottom:1px solid #ccc}\n"
         "table{border-collapse:collapse;font-size:13px;margin:6px 0}td,th{border:1px solid #ccc;padding:3px 7px;"
         "text-align:left;vertical-align:top}th{background:#f1f1f1}td.num{text-align:right;font-variant-numeric:"
         "tabular-nums}\n"
         ".banner{padding:8px 12px;margin:10px 0;border-radius:4px;font-size:15px}\n"
         ".banner.nominal{background:#e5f3e6}.banner.warning{background:#fff0dd}.banner.drift{background:#fbe1e1}"
         ".banner.blind{background:#efe3f6}.banner.unobservable{background:#eee}\n"
         "svg.plot{display:block;margin:4px 0}svg.plot text{font-size:11px;fill:#333}svg.plot .ptitle{font-size:13px;"
         "font-weight:bold}\n"
         ".frame{fill:none;stroke:#888}.grid{stroke:#e4e4e4}.pnote{font-size:13px;fill:#555}\n"
         ".tol{fill:#4caf50;fill-opacity:.18}.ksig{fill:#64b5f6;fill-opacity:.35}.sig1{fill:#1e88e5;fill-opacity:.45}"
         ".est{fill:none;stroke:#0d2c6b;stroke-width:1.4}.ref{fill:none;stroke:#2e7d32;stroke-width:1.2;"
         "stroke-dasharray:6 4}\n"
         ".sp-unobservable{fill:#9e9e9e;fill-opacity:.22}.sp-blind{fill:#8e24aa;fill-opacity:.22}"
         ".sp-warning{fill:#ff9800;fill-opacity:.16}.sp-drift{fill:#e53935;fill-opacity:.14}\n"
         ".mk-warning{stroke:#ef6c00;fill:#ef6c00;stroke-width:1.5}.mk-drift{stroke:#c62828;fill:#c62828;"
         "stroke-width:1.5}.mk-blind{stroke:#6a1b9a;fill:#6a1b9a;stroke-width:1.5}\n"
         ".bk-used{fill:#66bb6a}.bk-rough_surface{fill:#29b6f6}.bk-too_many_outliers{fill:#ef5350}"
         ".bk-too_few_returns{fill:#ffca28}.bk-surface_undetermined{fill:#ab47bc}.bk-no_returns{fill:#8d6e63}"
         ".zero{stroke:#888}\n"
         ".tpu{fill:none;stroke:#37474f;stroke-width:1.3}.pred{fill:none;stroke:#0d2c6b;stroke-width:1.4}"
         ".bound{fill:none;stroke:#c62828;stroke-width:1.2;stroke-dasharray:6 4}\n"
         ".hbar{fill:none;stroke:#1e88e5;stroke-width:1.6}.hpt{fill:#0d2c6b;stroke:none}.hthis{fill:#ff6f00;stroke:#000;"
         "stroke-width:1}.trend{fill:none;stroke:#37474f;stroke-width:1.3;stroke-dasharray:4 3}.trend.creep{stroke:"
         "#c62828;stroke-width:2}span.sw.hthis{background:#ff6f00}\n"
         ".st-nominal{fill:none;stroke:#2e7d32;stroke-width:3}.st-warning{fill:none;stroke:#ef6c00;stroke-width:3}"
         ".st-drift{fill:none;stroke:#c62828;stroke-width:3}.st-blind{fill:none;stroke:#8e24aa;stroke-width:3}"
         ".st-unobservable{fill:none;stroke:#9e9e9e;stroke-width:3}.st-none{fill:none;stroke:#cfcfcf;stroke-width:3}\n"
         ".al-warning{fill:#ef6c00;stroke:#fff}.al-drift{fill:#c62828;stroke:#fff}.al-blind{fill:#6a1b9a;stroke:#fff}\n"
         ".legend{font-size:12px;color:#444;margin:2px 0 10px}.sw{display:inline-block;width:14px;height:10px;"
         "margin:0 3px 0 10px;border:1px solid #999;vertical-align:middle}\n"
         "span.sw.st-nominal{background:#2e7d32}span.sw.st-warning{background:#ef6c00}span.sw.st-drift{background:"
         "#c62828}span.sw.st-blind{background:#8e24aa}span.sw.st-unobservable{background:#9e9e9e}span.sw.st-none{"
         "background:#cfcfcf}span.sw.tol{background:rgba(76,175,80,.3)}span.sw.ksig{background:rgba(100,181,246,.5)}"
         "span.sw.sig1{background:rgba(30,136,229,.7)}span.sw.sp-unobservable{background:rgba(158,158,158,.35)}"
         "span.sw.sp-blind{background:rgba(142,36,170,.35)}\n"
         "span.sw.bk-used{background:#66bb6a}span.sw.bk-rough_surface{background:#29b6f6}span.sw.bk-too_many_outliers{"
         "background:#ef5350}span.sw.bk-too_few_returns{background:#ffca28}span.sw.bk-surface_undetermined{"
         "background:#ab47bc}span.sw.bk-no_returns{background:#8d6e63}\n"
         ".lvl-drift{color:#c62828;font-weight:bold}.lvl-warning{color:#ef6c00;font-weight:bold}.lvl-blind{color:"
         "#6a1b9a;font-weight:bold}.lvl-nominal{color:#2e7d32}.small{font-size:12px;color:#555}\n"
         "</style></head><body>\n";
}

std::string clock_text(double s) {
  if (!std::isfinite(s)) return "?";
  const long v = std::lround(s);
  char buf[40];
  std::snprintf(buf, sizeof buf, "%ld:%02ld:%02ld", v / 3600, (v / 60) % 60, v % 60);
  return buf;
}

std::string html_page_tail() { return "</body></html>\n"; }

std::string sortie_report_html(const fs::path& dir, SortieReportSummary* out) {
  return sortie_report_html(dir, read_sortie_logs(dir), out);
}

// One parameter across sorties: each sortie's estimate +- 1 sigma, this sortie marked, the
// installed value +- tolerance, and the weighted trend line with its creep test.
std::string history_plot(const HistoryView::Parameter& p, std::size_t index) {
  const double t_first = p.sorties.front().mid_time_s;
  svg::Plot plot(p.name + " across sorties (" + p.unit + ")", "days since " + utc_of_gps(t_first).substr(0, 10), p.unit);
  const auto day = [&](double t) { return (t - t_first) / 86400.0; };
  svg::Line bars;
  bars.css = "hbar";
  bars.title = "sortie estimate +/- 1 sigma";
  double ylo = p.reference - p.tolerance, yhi = p.reference + p.tolerance;
  double x1 = 0.0;
  for (const auto& s : p.sorties) {
    const double x = day(s.mid_time_s);
    x1 = std::max(x1, x);
    bars.x.insert(bars.x.end(), {x, x, kNaN});
    bars.y.insert(bars.y.end(), {s.value - s.sigma, s.value + s.sigma, kNaN});
    ylo = std::min(ylo, s.value - s.sigma);
    yhi = std::max(yhi, s.value + s.sigma);
  }
  const double xr = x1 > 0 ? x1 : 1.0;
  const double pad = 0.04 * xr;
  if (std::isfinite(p.reference) && std::isfinite(p.tolerance)) {
    plot.add(svg::Band{{-pad, xr + pad}, {p.reference - p.tolerance, p.reference - p.tolerance},
                       {p.reference + p.tolerance, p.reference + p.tolerance}, "tol", "installed value +/- tolerance"});
    plot.add(svg::HLine{p.reference, "ref", "installed value"});
  }
  plot.add(bars);
  if (p.has_trend) {
    const auto at = [&](double x) { return p.trend_intercept + p.trend_slope_per_day * (x - day(p.trend_t0_s)); };
    const std::string title = "weighted trend " + fmt("%+.3g", p.trend_slope_per_day) + " " + p.unit + "/day +/- " +
                              fmt("%.2g", p.trend_sigma_slope_per_day) + (p.creep ? ": CREEP" : "");
    plot.add(svg::Line{{0.0, xr}, {at(0.0), at(xr)}, p.creep ? "trend creep" : "trend", title});
  }
  for (const auto& s : p.sorties) {
    plot.add(svg::Point{day(s.mid_time_s), s.value, s.this_sortie ? "hthis" : "hpt",
                        s.sortie_id + ": " + fmt("%+.5f", s.value) + " +/- " + fmt("%.5f", s.sigma) + " " + p.unit});
  }
  const double m = 0.08 * (yhi - ylo);
  plot.y_range(ylo - m, yhi + m);
  plot.x_range(-pad, xr + pad);
  return plot.render("hist-" + std::to_string(index), 940, 220);
}

std::string history_section(const HistoryView* history) {
  std::string h = "<h2>Across sorties</h2>\n";
  if (history == nullptr) return h + "<p class=\"small\">No history database was given.</p>\n";
  if (!history->problem.empty()) return h + "<p class=\"small\">No history: " + esc(history->problem) + ".</p>\n";
  h += "<p class=\"legend\">Each sortie's estimate (its judged windows, independent ones combined) &plusmn; 1 &sigma; "
       "from " + esc(history->store) + "; <span class=\"sw hthis\"></span>this sortie, <span class=\"sw tol\"></span>"
       "installed value &plusmn; tolerance; the line: the weighted trend (red when the creep test flags it).</p>\n";
  std::size_t i = 0;
  for (const auto& p : history->parameters) {
    if (p.sorties.empty()) continue;
    h += history_plot(p, i++) + "\n";
    if (p.has_trend) {
      h += "<p class=\"small\">" + esc(p.name) + ": " + std::to_string(p.sorties.size()) + " sorties, trend " +
           fmt("%+.3g", p.trend_slope_per_day) + " &plusmn; " + fmt("%.2g", p.trend_sigma_slope_per_day) + " " +
           esc(p.unit) + " per day, |" + fmt("%.2f", p.trend_statistic) + "| " +
           (p.creep ? "&gt; " : "&le; ") + fmt("%.2f", p.trend_critical) +
           (p.creep ? ": <span class=\"lvl-drift\">CREEP</span>; plan a calibration (calmon history trend " + esc(p.name) +
                          ")"
                    : ": no significant creep") +
           ".</p>\n";
    } else {
      h += "<p class=\"small\">" + esc(p.name) + ": " + std::to_string(p.sorties.size()) +
           " sorties with an estimate; a trend needs three.</p>\n";
    }
  }
  if (i == 0) h += "<p class=\"small\">No sortie of this sensor had an estimate yet.</p>\n";
  return h;
}

std::string sortie_report_html(const fs::path& dir, const SortieLogs& logs, SortieReportSummary* out,
                               const HistoryView* history) {
  SortieReportSummary sum;
  sum.unreadable_lines = logs.unreadable_lines;
  const auto& health = logs.health;
  const auto& alerts = logs.alerts;
  nlohmann::json summary = nlohmann::json::object();
  if (fs::exists(dir / "summary.json")) {
    std::ifstream in(dir / "summary.json");
    summary = nlohmann::json::parse(in, nullptr, false);
    if (summary.is_discarded() || !summary.is_object()) {
      summary = nlohmann::json::object();
      ++sum.unreadable_lines;
    } else {
      sum.closed = true;
    }
  }
  const nlohmann::json track = sortie_track(logs);

  // Parameters in the order the logs name them; their series over the health lines.
  std::vector<Series> series;
  std::map<std::string, std::size_t> at;
  for (const auto& h : health) {
    const double t = number(h, "time_s");
    if (!std::isfinite(t) || !h.contains("parameters") || !h["parameters"].is_object()) continue;
    ++sum.estimates;
    for (const auto& [name, p] : h["parameters"].items()) {
      if (!p.is_object()) continue;
      auto it = at.find(name);
      if (it == at.end()) {
        it = at.emplace(name, series.size()).first;
        series.push_back(Series{name, p.value("unit", ""), {}, {}, {}, {}, {}, {}});
      }
      Series& s = series[it->second];
      s.t.push_back(t);
      s.value.push_back(number(p, "value"));
      s.sigma.push_back(number(p, "sigma"));
      s.reference.push_back(number(p, "reference", 0.0));
      s.tolerance.push_back(number(p, "tolerance", kNaN));
      s.state.push_back(p.contains("state") && p["state"].is_string() ? p["state"].get<std::string>() : "unobservable");
    }
  }
  sum.parameters = series.size();

  const std::string sensor = summary.value("sensor_id", dir.parent_path().filename().string());
  const std::string sortie = summary.value("sortie_id", dir.filename().string());
  double t_start = number(summary, "start_time_s");
  double t_end = number(summary, "end_time_s");
  if (!std::isfinite(t_start) && !health.empty()) t_start = number(health.front(), "time_s");
  if (!std::isfinite(t_end) && !health.empty()) t_end = number(health.back(), "time_s");
  if (!std::isfinite(t_start)) t_start = 0.0;
  Axis ax;
  ax.t0 = t_start;
  const double dur = std::isfinite(t_end) ? t_end - t_start : 0.0;
  if (dur > 1200.0) {
    ax.scale = 60.0;
    ax.label = "sortie time (minutes from " + utc_of_gps(t_start) + ")";
  } else {
    ax.label = "sortie time (seconds from " + utc_of_gps(t_start) + ")";
  }
  double k_drift = 4.0;
  bool k_known = false;
  if (summary.contains("thresholds") && summary["thresholds"].is_object()) {
    const double k = number(summary["thresholds"], "k_drift");
    if (std::isfinite(k) && k > 0) k_drift = k, k_known = true;
  }

  // The worst final state, for the banner.
  auto rank = [](const std::string& s) {
    return s == "drift" ? 5 : s == "warning" ? 4 : s == "blind" ? 3 : s == "unobservable" ? 2 : s == "nominal" ? 1 : 0;
  };
  std::size_t n_drift = 0, n_warning = 0, n_blind = 0;
  for (const auto& a : alerts) {
    const std::string l = a.value("level", "");
    n_drift += l == "drift", n_warning += l == "warning", n_blind += l == "blind";
  }
  sum.alerts = n_drift + n_warning + n_blind;
  std::string worst = "nominal";
  for (const auto& s : series) {
    if (!s.state.empty() && rank(s.state.back()) > rank(worst)) worst = s.state.back();
  }
  if (series.empty()) worst = "unobservable";

  std::string h = html_page_head("calmon sortie " + sortie + " (" + sensor + ")");
  h += "<h1>calmon sortie report: " + esc(sortie) + ", sensor " + esc(sensor) + "</h1>\n";
  h += "<p class=\"small\">From " + esc(utc_of_gps(t_start)) + " for " + clock_text(dur) + " (GPS time " +
       fmt("%.3f", t_start) + " s to " + fmt("%.3f", std::isfinite(t_end) ? t_end : t_start) + " s); " +
       std::to_string(sum.estimates) + " estimates. Written by calmon from " + esc(dir.string()) + ".</p>\n";
  if (!sum.closed) {
    h += "<div class=\"banner warning\">No summary.json: the sortie was not closed (still running, or the daemon "
         "stopped without closing it). This report is drawn from health.jsonl and alerts.jsonl as they are.</div>\n";
  }
  {
    std::string text;
    if (n_drift + n_warning + n_blind == 0) {
      text = worst == "nominal" ? "No alerts: every monitored parameter ended the sortie within its tolerance."
                                : "No alerts; at the end of the sortie the calibration was " + worst + ".";
    } else {
      text = std::to_string(n_drift) + " drift, " + std::to_string(n_warning) + " warning and " + std::to_string(n_blind) +
             " blind alerts; at the end of the sortie the worst state was " + worst + ".";
    }
    h += "<div class=\"banner " + esc(worst) + "\">" + esc(text) + "</div>\n";
  }

  // Summary table.
  h += "<h2>Summary</h2>\n<table><tr><th>parameter</th><th>final estimate</th><th>installed</th><th>tolerance</th>"
       "<th>final state</th><th>judged</th><th>worst deviation</th><th>alerts</th></tr>\n";
  for (const auto& s : series) {
    std::size_t j = 0;
    for (const auto& st : s.state) j += judged(st);
    const double share = s.state.empty() ? 0.0 : 100.0 * double(j) / double(s.state.size());
    const std::size_t last = s.t.size() - 1;
    std::string fin = "?";
    if (summary.contains("final_estimate") && summary["final_estimate"].contains(s.name)) {
      const auto& f = summary["final_estimate"][s.name];
      fin = fmt("%+.4f", number(f, "value")) + " &plusmn; " + fmt("%.4f", number(f, "sigma"));
    } else if (!s.t.empty()) {
      fin = fmt("%+.4f", s.value[last]) + " &plusmn; " + fmt("%.4f", s.sigma[last]);
    }
    std::string worst_dev = "";
    if (summary.contains("worst_deviation") && summary["worst_deviation"].contains(s.name)) {
      const auto& w = summary["worst_deviation"][s.name];
      const double st = number(w, "statistic");
      worst_dev = st > 0 ? fmt("%.1f", st) + " &sigma; beyond tolerance at " + clock_text(number(w, "time_s") - t_start)
                         : "within tolerance (" + fmt("%.1f", st) + " &sigma;)";
    }
    std::size_t na = 0;
    for (const auto& a : alerts) {
      const std::string l = a.value("level", "");
      na += a.value("parameter", "") == s.name && (l == "drift" || l == "warning" || l == "blind");
    }
    const std::string fstate = s.state.empty() ? "?" : s.state.back();
    h += "<tr><td>" + esc(s.name) + "</td><td class=\"num\">" + fin + " " + esc(s.unit) + "</td><td class=\"num\">" +
         fmt("%+.4f", s.reference[last]) + "</td><td class=\"num\">&plusmn;" + fmt("%.4f", s.tolerance[last]) +
         "</td><td class=\"lvl-" + esc(fstate) + "\">" + esc(fstate) + "</td><td class=\"num\">" + fmt("%.0f", share) +
         " %</td><td>" + worst_dev + "</td><td class=\"num\">" + std::to_string(na) + "</td></tr>\n";
  }
  h += "</table>\n";
  if (summary.contains("coverage")) {
    const auto& c = summary["coverage"];
    h += "<p class=\"small\">Blocks used " + fmt("%.0f", number(c, "blocks_used", 0)) + ", excluded " +
         fmt("%.0f", number(c, "blocks_excluded", 0)) + "; returns released " +
         fmt("%.0f", number(c, "returns_released", 0)) + ", dropped " + fmt("%.0f", number(c, "returns_dropped", 0)) +
         ", refused " + fmt("%.0f", number(c, "returns_refused", 0));
    if (summary.contains("transport")) {
      h += "; samples lost in transport " + fmt("%.0f", number(summary["transport"], "samples_lost", 0)) +
           ", invalid returns " + fmt("%.0f", number(summary["transport"], "invalid_returns", 0));
    }
    h += "; daemon restarts " + fmt("%.0f", number(summary, "daemon_restarts", 0)) + ".</p>\n";
  }

  // Per parameter.
  h += "<h2>Calibration over the sortie</h2>\n<p class=\"legend\"><span class=\"sw tol\"></span>installed value "
       "&plusmn; tolerance <span class=\"sw ksig\"></span>estimate &plusmn; " +
       fmt("%g", k_drift) + " &sigma; (drift when it lies outside the tolerance)" +
       (k_known ? "" : " [k_drift not in the logs: the default]") +
       " <span class=\"sw sig1\"></span>&plusmn; 1 &sigma; <span class=\"sw sp-unobservable\"></span>not judged "
       "<span class=\"sw sp-blind\"></span>blind; triangles: alerts (hover for the message).</p>\n";
  for (std::size_t i = 0; i < series.size(); ++i) h += parameter_plot(series[i], ax, k_drift, alerts, i) + "\n";

  h += history_section(history);
  h += "<h2>Data used</h2>\n" + blocks_plot(health, ax) + "\n";
  h += "<h2>Total propagated uncertainty of the soundings (the window's)</h2>\n<div style=\"display:flex;gap:16px\">" +
       tpu_plot(health, ax, "tpu_vertical_m", "TPU vertical", "tpu-v") +
       tpu_plot(health, ax, "tpu_horizontal_m", "TPU horizontal", "tpu-h") + "</div>\n";
  h += "<h2>Track</h2>\n" + track_plot(track) + "\n";

  h += "<h2>Alerts</h2>\n";
  if (alerts.empty()) {
    h += "<p>None.</p>\n";
  } else {
    h += "<table><tr><th>time</th><th>level</th><th>parameter</th><th>message</th></tr>\n";
    for (const auto& a : alerts) {
      const std::string l = a.value("level", "");
      std::string msg = a.value("message", "");
      const std::string reason = a.value("reason", ""), advice = a.value("advice", "");
      if (!reason.empty()) msg += " " + reason + ".";
      if (!advice.empty()) msg += " " + advice + ".";
      h += "<tr><td class=\"num\">" + clock_text(number(a, "time_s") - t_start) + "</td><td class=\"lvl-" + esc(l) +
           "\">" + esc(l) + "</td><td>" + esc(a.value("parameter", "")) + "</td><td>" + esc(msg) + "</td></tr>\n";
    }
    h += "</table>\n";
  }
  if (sum.unreadable_lines > 0) {
    h += "<p class=\"small\">" + std::to_string(sum.unreadable_lines) + " log lines could not be read and were skipped.</p>\n";
  }
  h += "<p class=\"small\">Sigmas are the monitor's honest ones (sensor, sea and INS errors, shared INS errors "
       "included). Times are sortie time from its start; GPS time in the logs.</p>\n";
  h += html_page_tail();
  if (out != nullptr) *out = sum;
  return h;
}

SortieReportSummary write_sortie_report(const fs::path& dir, const fs::path& file) {
  return write_sortie_report(dir, read_sortie_logs(dir), file);
}

SortieReportSummary write_sortie_report(const fs::path& dir, const SortieLogs& logs, const fs::path& file,
                                        const HistoryView* history) {
  SortieReportSummary s;
  const std::string html = sortie_report_html(dir, logs, &s, history);
  write_file_atomically(file, html);
  return s;
}

}  // namespace calmon
