#include "calmon/assess_report.hpp"

#include "calmon/sortie_report.hpp"
#include "calmon/svg_plot.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
#include <map>

namespace calmon {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kDeg = 180.0 / 3.14159265358979323846;

nlohmann::json finite_or_null(double v) { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(); }

double quantile(std::vector<double> v, double q) {
  if (v.empty()) return kNaN;
  std::sort(v.begin(), v.end());
  return v[static_cast<std::size_t>(q * double(v.size() - 1) + 0.5)];
}

std::string fmt(const char* f, double v) {
  char b[64];
  std::snprintf(b, sizeof b, f, v);
  return b;
}

double num(const nlohmann::json& j, const char* k) {
  return j.contains(k) && j[k].is_number() ? j[k].get<double>() : kNaN;
}

}  // namespace

nlohmann::json assess_json(const AssessResult& r, const AssessInfo& info) {
  nlohmann::json j;
  // The trajectory's own span (a 5 ms file is 5 ms of trajectory, not the block that holds it).
  const double t0 = r.end_ns > r.start_ns ? static_cast<double>(r.start_ns) * 1e-9
                    : r.rows.empty()       ? 0.0
                                           : static_cast<double>(r.rows.front().time_ns) * 1e-9 - info.block_s;
  const double t1 = r.end_ns > r.start_ns ? static_cast<double>(r.end_ns) * 1e-9
                    : r.rows.empty()       ? 0.0
                                           : static_cast<double>(r.rows.back().time_ns) * 1e-9;
  j["trajectory"] = {{"file", info.trajectory_file}, {"start_time_s", t0}, {"end_time_s", t1}, {"duration_s", t1 - t0}};
  const AssessOptions& o = info.options;
  j["assumptions"] = {
      {"sensor_model", info.sensor_model},
      {"pulse_rate_hz", o.pulse_rate_hz},
      {"scan_rate_hz", o.scan_rate_hz},
      {"sea_surface_height_m", o.surface_height_m},
      {"sea_significant_height_m", info.sea_hs_m},
      {"sea_direction_deg", info.sea_direction_deg ? nlohmann::json(*info.sea_direction_deg) : nlohmann::json("unknown: realizations over directions")},
      {"white_roughness_m", o.roughness_m},
      {"sigma_range_m", o.sigma_range_m},
      {"sigma_scan_angle_deg", o.sigma_scan_angle_rad * kDeg},
      {"ins_white_attitude_deg", {o.ins.white_attitude_rad[0] * kDeg, o.ins.white_attitude_rad[1] * kDeg, o.ins.white_attitude_rad[2] * kDeg}},
      {"ins_slow_attitude_deg", {o.ins.slow_attitude_rad[0] * kDeg, o.ins.slow_attitude_rad[1] * kDeg, o.ins.slow_attitude_rad[2] * kDeg}},
      {"window_s", info.window_s},
      {"block_s", info.block_s},
      {"realizations", info.realizations},
  };
  j["pulses"] = r.pulses;
  j["missed"] = r.missed;
  j["outside_trajectory"] = r.outside_trajectory;
  nlohmann::json params = nlohmann::json::object();
  for (Param p : r.monitored) {
    const int i = index(p);
    std::vector<double> s;
    std::size_t judged = 0;
    for (const auto& row : r.rows) {
      if (row.judged[static_cast<std::size_t>(i)]) ++judged, s.push_back(to_display(p, row.sigma[i]));
    }
    params[std::string(name(p))] = {
        {"unit", std::string(display_unit(p))},
        {"observability_bound", to_display(p, r.bound[i])},
        {"tolerance", to_display(p, info.tolerance[i])},
        {"judged_share", r.rows.empty() ? 0.0 : double(judged) / double(r.rows.size())},
        {"sigma_median", finite_or_null(quantile(s, 0.5))},
        {"sigma_p90", finite_or_null(quantile(s, 0.9))},
    };
  }
  j["parameters"] = params;
  // Stretches: runs of updates with the same parameters judged.
  nlohmann::json stretches = nlohmann::json::array();
  std::size_t a = 0;
  while (a < r.rows.size()) {
    std::size_t b = a;
    auto mask = [&](std::size_t k) {
      std::string m;
      for (Param p : r.monitored) m += r.rows[k].judged[static_cast<std::size_t>(index(p))] ? '1' : '0';
      return m;
    };
    const std::string m = mask(a);
    while (b + 1 < r.rows.size() && mask(b + 1) == m) ++b;
    std::map<std::string, double> kinds;
    nlohmann::json judged = nlohmann::json::array(), sig = nlohmann::json::object();
    for (std::size_t k = a; k <= b; ++k) kinds[motion_kind(r.rows[k].motion, info.block_s)] += 1.0 / double(b - a + 1);
    for (Param p : r.monitored) {
      if (!r.rows[a].judged[static_cast<std::size_t>(index(p))]) continue;
      judged.push_back(std::string(name(p)));
      std::vector<double> s;
      for (std::size_t k = a; k <= b; ++k) s.push_back(to_display(p, r.rows[k].sigma[index(p)]));
      sig[std::string(name(p))] = finite_or_null(quantile(s, 0.5));
    }
    nlohmann::json motion = nlohmann::json::object();
    for (const auto& [k, v] : kinds) motion[k] = v;
    stretches.push_back({{"from_s", static_cast<double>(r.rows[a].time_ns) * 1e-9 - info.block_s - t0},
                         {"to_s", static_cast<double>(r.rows[b].time_ns) * 1e-9 - t0},
                         {"judged", judged},
                         {"sigma_median", sig},
                         {"motion", motion},
                         {"why_not", judged.size() == r.monitored.size() ? std::string()
                                     : !r.rows[b].data_problem.empty() ? r.rows[b].data_problem
                                     : a == 0 ? std::string("the window is filling: judged once its covariance is calibrated")
                                              : std::string("sigma above the observability bound")}});
    a = b + 1;
  }
  j["stretches"] = stretches;
  nlohmann::json windows = nlohmann::json::array();
  for (const auto& row : r.rows) {
    nlohmann::json w = {{"time_s", static_cast<double>(row.time_ns) * 1e-9}, {"motion", motion_kind(row.motion, info.block_s)},
                        {"roll_span_deg", row.motion.roll_span_deg}, {"heading_change_deg", row.motion.heading_change_deg}};
    nlohmann::json sig = nlohmann::json::object(), jud = nlohmann::json::object();
    for (Param p : r.monitored) {
      sig[std::string(name(p))] = finite_or_null(to_display(p, row.sigma[index(p)]));
      jud[std::string(name(p))] = bool(row.judged[static_cast<std::size_t>(index(p))]);
    }
    w["sigma"] = sig;
    w["judged"] = jud;
    if (row.position) {
      w["position"] = {{"latitude_deg", row.position->latitude_rad * kDeg},
                       {"longitude_deg", row.position->longitude_rad * kDeg},
                       {"height_m", row.position->height_m}};
    }
    windows.push_back(std::move(w));
  }
  j["windows"] = windows;
  return j;
}

std::string assess_table(const nlohmann::json& j) {
  std::string s;
  const auto& as = j["assumptions"];
  const double dur = num(j["trajectory"], "duration_s");
  s += "calmon assess: " + j["trajectory"].value("file", std::string()) + ", " +
       (dur < 10 ? fmt("%.3g s", dur) : clock_text(dur)) + " of trajectory\n";
  s += "  assumed: " + fmt("%.0f", num(as, "pulse_rate_hz")) + " Hz pulses, " + fmt("%g", num(as, "scan_rate_hz")) +
       " Hz scan, sea surface at " + fmt("%g", num(as, "sea_surface_height_m")) + " m ellipsoidal height, Hs " +
       fmt("%g", num(as, "sea_significant_height_m")) + " m wind sea (" +
       (as["sea_direction_deg"].is_number() ? "towards " + fmt("%g", as["sea_direction_deg"].get<double>()) + " deg"
                                            : std::string("direction unknown")) +
       "), " + std::to_string(as.value("realizations", 1)) + " realizations\n\n";
  s += "parameter              judged   sigma when judged (median / 90 %)   bound\n";
  for (const auto& [name, p] : j["parameters"].items()) {
    const std::string u = p.value("unit", "");
    char line[200];
    std::snprintf(line, sizeof line, "  %-20s %4.0f %%   %9.4f / %9.4f %-4s            %.4f\n", name.c_str(),
                  100 * num(p, "judged_share"), num(p, "sigma_median"), num(p, "sigma_p90"), u.c_str(),
                  num(p, "observability_bound"));
    s += line;
  }
  s += "\nstretches (sortie time from the trajectory's start):\n";
  std::size_t shown = 0;
  const auto& st = j["stretches"];
  for (const auto& x : st) {
    if (shown >= 40) {
      s += "  ... " + std::to_string(st.size() - shown) + " more in --json\n";
      break;
    }
    std::string motion;
    for (const auto& [k, v] : x["motion"].items()) motion += (motion.empty() ? "" : ", ") + k + " " + fmt("%.0f", 100 * v.get<double>()) + " %";
    std::string judged;
    for (const auto& p : x["judged"]) judged += (judged.empty() ? "" : ", ") + p.get<std::string>();
    const std::string why = x.value("why_not", "");
    if (judged.empty()) {
      judged = "nothing judged";
    } else {
      judged += " judged";
    }
    if (!why.empty()) judged += " (others: " + why + ")";
    if (x["judged"].empty() && !why.empty()) judged = "nothing judged (" + why + ")";
    s += "  " + clock_text(num(x, "from_s")) + " - " + clock_text(num(x, "to_s")) + "  " + motion + ": " + judged + "\n";
    ++shown;
  }
  return s;
}

std::string assess_html(const nlohmann::json& j) {
  const std::string file = j["trajectory"].value("file", std::string());
  const std::string table = assess_table(j);
  std::string h = html_page_head("calmon assess: " + file);
  h += "<h1>calmon assess: can this trajectory decide the calibration?</h1>\n";
  h += "<p class=\"small\">" + svg::escape(table.substr(0, table.find("\n\n"))) + "</p>\n";
  h += "<p>The monitor calmond runs, fed with returns made along this trajectory under the noise model (no sensor data): "
       "per window the sigma each monitored parameter would have and whether it would be judged.</p>\n";
  h += "<h2>Summary</h2>\n<table><tr><th>parameter</th><th>judged</th><th>sigma when judged (median)</th><th>90 %</th>"
       "<th>observability bound</th><th>tolerance</th></tr>\n";
  for (const auto& [name, p] : j["parameters"].items()) {
    h += "<tr><td>" + svg::escape(name) + "</td><td class=\"num\">" + fmt("%.0f", 100 * num(p, "judged_share")) +
         " %</td><td class=\"num\">" + fmt("%.4f", num(p, "sigma_median")) + " " + svg::escape(p.value("unit", "")) +
         "</td><td class=\"num\">" + fmt("%.4f", num(p, "sigma_p90")) + "</td><td class=\"num\">" +
         fmt("%.4f", num(p, "observability_bound")) + "</td><td class=\"num\">" + fmt("%.4f", num(p, "tolerance")) +
         "</td></tr>\n";
  }
  h += "</table>\n<h2>Predicted sigma over the trajectory</h2>\n<p class=\"legend\"><span class=\"sw sp-unobservable\">"
       "</span>not judged; dashed red: the observability bound (above it a parameter is not judged).</p>\n";
  const double t0 = num(j["trajectory"], "start_time_s");
  const double dur = num(j["trajectory"], "duration_s");
  const double scale = dur > 1200 ? 60.0 : 1.0;
  const std::string xl = dur > 1200 ? "minutes from the trajectory's start" : "seconds from the trajectory's start";
  std::size_t id = 0;
  for (const auto& [name, p] : j["parameters"].items()) {
    svg::Plot plot(name + ": predicted sigma (" + p.value("unit", "") + ")", xl, p.value("unit", ""));
    svg::Line l;
    const double bound = num(p, "observability_bound");
    double span_from = kNaN;
    const double block = num(j["assumptions"], "block_s") / scale;
    for (const auto& w : j["windows"]) {
      const double t = (num(w, "time_s") - t0) / scale;
      const auto& sg = w["sigma"][name];
      l.x.push_back(t);
      l.y.push_back(sg.is_number() ? sg.get<double>() : kNaN);
      const bool judged = w["judged"].value(name, false);
      if (!judged && std::isnan(span_from)) span_from = t - block;
      if (judged && !std::isnan(span_from)) {
        plot.add(svg::Span{span_from, t, "sp-unobservable", "not judged"});
        span_from = kNaN;
      }
    }
    if (!std::isnan(span_from) && !l.x.empty()) plot.add(svg::Span{span_from, l.x.back(), "sp-unobservable", "not judged"});
    svg::Line thin;
    if (!l.x.empty()) svg::thin_line(l.x, l.y, l.x.front(), l.x.back(), 900, thin.x, thin.y);
    thin.css = "pred";
    thin.title = name + " predicted sigma";
    plot.add(thin);
    plot.add(svg::HLine{bound, "bound", "observability bound"});
    plot.y_range(0.0, 2.0 * bound);
    if (!l.x.empty()) plot.x_range(l.x.front(), l.x.back());
    h += plot.render("assess-" + std::to_string(id++), 940, 230) + "\n";
  }
  // The track, coloured by how much is judged.
  {
    svg::Plot plot("Where the information is: the track by parameters judged (north up)", "east (km)", "north (km)");
    plot.equal_aspect();
    double lat0 = 0, lon0 = 0;
    std::size_t n = 0;
    for (const auto& w : j["windows"]) {
      if (w.contains("position")) lat0 += num(w["position"], "latitude_deg"), lon0 += num(w["position"], "longitude_deg"), ++n;
    }
    if (n > 0) {
      lat0 /= double(n), lon0 /= double(n);
      const double r = 6371.0, d = 3.14159265358979323846 / 180.0;
      const std::size_t monitored = j["parameters"].size();
      svg::Line cur;
      std::string css;
      for (const auto& w : j["windows"]) {
        if (!w.contains("position")) continue;
        std::size_t k = 0;
        for (const auto& [name, v] : w["judged"].items()) k += v.get<bool>();
        const std::string c = k == monitored ? "st-nominal" : k == 0 ? "st-unobservable" : "st-warning";
        const double x = (num(w["position"], "longitude_deg") - lon0) * d * r * std::cos(lat0 * d);
        const double y = (num(w["position"], "latitude_deg") - lat0) * d * r;
        if (c != css && !cur.x.empty()) {
          const double lx = cur.x.back(), ly = cur.y.back();
          cur.css = css;
          plot.add(cur);
          cur = svg::Line{{lx}, {ly}, "", ""};
        }
        css = c;
        cur.x.push_back(x), cur.y.push_back(y);
      }
      cur.css = css;
      plot.add(cur);
    } else {
      plot.note("no positions");
    }
    h += "<h2>Track</h2>\n" + plot.render("assess-track", 940, 420) +
         "<p class=\"legend\"><span class=\"sw st-nominal\"></span>every monitored parameter judged <span class=\"sw "
         "st-warning\"></span>some <span class=\"sw st-unobservable\"></span>none</p>\n";
  }
  h += "<h2>Stretches</h2>\n<pre class=\"small\">" + svg::escape(table.substr(table.find("\nstretches") + 1)) + "</pre>\n";
  h += html_page_tail();
  return h;
}

}  // namespace calmon
