#include "history_cli.hpp"

#include "calmon/config.hpp"
#include "calmon/history.hpp"

#include <nlohmann/json.hpp>

#include <cmath>
#include <cstdio>
#include <ctime>
#include <iomanip>
#include <iostream>
#include <memory>
#include <set>
#include <sstream>

namespace calmon {

namespace {

namespace fs = std::filesystem;
using nlohmann::json;
using namespace history;

constexpr double kGpsMinusUnix = -315964800.0 + 18.0;  // GPS seconds = Unix seconds + this (18 leap seconds since 2017)

// "2026-12-01" or "2026-12-01T06:30:00Z" (UTC) as GPS seconds, the sensor time of the sorties.
double gps_of_date(const std::string& text) {
  std::tm tm{};
  std::istringstream in(text);
  in >> std::get_time(&tm, text.size() > 10 ? "%Y-%m-%dT%H:%M:%S" : "%Y-%m-%d");
  if (in.fail()) throw CLI::ValidationError("--since/--until", "\"" + text + "\" is not a date (YYYY-MM-DD or YYYY-MM-DDTHH:MM:SSZ, UTC)");
  return static_cast<double>(timegm(&tm)) + kGpsMinusUnix;
}

std::string date_of_gps(double gps_s) {
  if (!std::isfinite(gps_s)) return "?";
  const auto t = static_cast<std::time_t>(std::floor(gps_s - kGpsMinusUnix));
  std::tm tm{};
  gmtime_r(&t, &tm);
  char buf[32];
  std::strftime(buf, sizeof buf, "%Y-%m-%dT%H:%M:%SZ", &tm);
  return buf;
}

std::string fixed(double v, int decimals) {
  if (!std::isfinite(v)) return "-";
  char buf[64];
  std::snprintf(buf, sizeof buf, "%+.*f", decimals, v);
  return buf;
}

json opt(const std::optional<double>& v) { return v && std::isfinite(*v) ? json(*v) : json(nullptr); }
json num(double v) { return std::isfinite(v) ? json(v) : json(nullptr); }

struct Args {
  std::string db, config, sensor, since, until, to, parameter;
  fs::path log_dir;
  bool json_out = false;
  double alpha = 0.01;
};

std::string store_spec(const Args& a) {
  if (!a.db.empty()) return a.db;
  if (!a.config.empty()) return load_config(a.config).history_store();
  return Config{}.history_store();
}

Filter filter_of(const Args& a) {
  Filter f;
  f.sensor_id = a.sensor;
  if (!a.since.empty()) f.since_time_s = gps_of_date(a.since);
  if (!a.until.empty()) f.until_time_s = gps_of_date(a.until) + (a.until.size() <= 10 ? 86400.0 : 0.0);
  return f;
}

int import_command(const Args& a) {
  const auto store = Store::open(store_spec(a));
  const ImportResult r = import_log_dir(*store, a.log_dir, a.sensor);
  for (const std::string& p : r.problems) std::cerr << "calmon history import: not imported: " << p << '\n';
  std::cout << store->name() << ": " << r.stored << " sorties stored, " << r.replaced << " updated, " << r.already_stored
            << " already stored, " << r.unreadable << " unreadable\n";
  return r.unreadable > 0 ? 3 : 0;
}

int list_command(const Args& a) {
  const auto store = Store::open(store_spec(a), Store::Mode::existing);
  const std::vector<Sortie> sorties = store->list(filter_of(a));
  if (a.json_out) {
    json out = json::array();
    for (const Sortie& s : sorties) {
      json j = {{"sensor_id", s.sensor_id},         {"sortie_id", s.sortie_id},
                {"start_time_s", s.start_time_s},   {"end_time_s", s.end_time_s},
                {"start_utc", date_of_gps(s.start_time_s)},
                {"closed", s.closed},               {"estimates", s.estimates},
                {"blocks_used", s.blocks_used},     {"blocks_excluded", s.blocks_excluded},
                {"returns_released", s.returns_released},
                {"alerts", {{"warning", s.alerts_warning}, {"drift", s.alerts_drift}, {"blind", s.alerts_blind}}},
                {"daemon_restarts", s.daemon_restarts}, {"origin", s.origin}};
      json ex = json::object();
      for (const auto& [reason, n] : s.excluded_by_reason) ex[reason] = n;
      j["excluded_by_reason"] = ex;
      json ps = json::object();
      for (const Parameter& p : s.parameters) {
        ps[p.name] = {{"unit", p.unit},
                      {"final_value", num(p.final_value)},
                      {"final_sigma", num(p.final_sigma)},
                      {"final_state", p.final_state},
                      {"reference", num(p.reference)},
                      {"tolerance", num(p.tolerance)},
                      {"sortie_value", opt(p.sortie_value)},
                      {"sortie_sigma", opt(p.sortie_sigma)},
                      {"windows_combined", p.windows_combined},
                      {"judged_share", p.judged_share},
                      {"worst_statistic", opt(p.worst_statistic)}};
      }
      j["parameters"] = ps;
      out.push_back(std::move(j));
    }
    std::cout << out.dump(2) << '\n';
    return 0;
  }
  std::cout << store->name() << ": " << sorties.size() << " sorties\n";
  std::printf("%-10s %-22s %-20s %7s %6s %6s %5s  %s\n", "sensor", "sortie", "start (UTC)", "hours", "used", "excl",
              "drift", "state at end");
  for (const Sortie& s : sorties) {
    std::string states;
    for (const Parameter& p : s.parameters) states += (states.empty() ? "" : " ") + p.name + "=" + p.final_state;
    std::printf("%-10s %-22s %-20s %7.2f %6lld %6lld %5lld  %s%s\n", s.sensor_id.c_str(), s.sortie_id.c_str(),
                date_of_gps(s.start_time_s).c_str(), (s.end_time_s - s.start_time_s) / 3600.0,
                static_cast<long long>(s.blocks_used), static_cast<long long>(s.blocks_excluded),
                static_cast<long long>(s.alerts_drift), states.c_str(), s.closed ? "" : " (not closed)");
  }
  return 0;
}

int trend_command(const Args& a) {
  const auto store = Store::open(store_spec(a), Store::Mode::existing);
  const std::vector<ParameterHistory> h = store->parameter_history(a.parameter, filter_of(a));
  // A trend is of one instrument: a fleet database holds several.
  std::set<std::string> sensors;
  for (const ParameterHistory& r : h) sensors.insert(r.sensor_id);
  if (sensors.size() > 1) {
    std::string list;
    for (const std::string& s : sensors) list += (list.empty() ? "" : ", ") + s;
    std::cerr << "calmon history trend: " << store->name() << " holds " << a.parameter << " of " << sensors.size()
              << " sensors (" << list << "): choose one with --sensor\n";
    return 2;
  }
  TrendOptions to;
  to.alpha = a.alpha;
  const ParameterTrend pt = parameter_trend(h, to);
  if (a.json_out) {
    json rows = json::array();
    for (std::size_t i = 0; i < pt.rows.size(); ++i) {
      const ParameterHistory& r = pt.rows[i];
      rows.push_back({{"sensor_id", r.sensor_id},
                      {"sortie_id", r.sortie_id},
                      {"start_utc", date_of_gps(r.start_time_s)},
                      {"t_days", pt.points[i].t},
                      {"value", *r.parameter.sortie_value},
                      {"sigma", *r.parameter.sortie_sigma},
                      {"windows_combined", r.parameter.windows_combined},
                      {"reference", num(r.parameter.reference)},
                      {"tolerance", num(r.parameter.tolerance)},
                      {"final_state", r.parameter.final_state},
                      {"alerts_drift", r.alerts_drift}});
    }
    json j = {{"parameter", a.parameter},
              {"unit", pt.rows.empty() ? "" : pt.rows.back().parameter.unit},
              {"sorties", h.size()},
              {"sorties_with_estimate", pt.rows.size()},
              {"alpha", a.alpha},
              {"rows", rows},
              {"detectable_creep_per_sortie", {{"within_10", num(pt.detectable_per_sortie_10)},
                                               {"within_30", num(pt.detectable_per_sortie_30)},
                                               {"power", to.power}}}};
    if (pt.trend) {
      const Trend& t = *pt.trend;
      j["trend"] = {{"slope_per_day", t.slope},
                    {"sigma_slope_per_day", t.sigma_slope},
                    {"slope_per_sortie", t.slope * pt.mean_spacing_days},
                    {"value_at_last", t.value_at(pt.points.back().t)},
                    {"sigma_at_last", t.sigma_at(pt.points.back().t)},
                    {"chi2", t.chi2},
                    {"dof", t.dof},
                    {"scale", t.scale},
                    {"test", t.student ? "student_t" : "normal"},
                    {"statistic", t.statistic},
                    {"critical", t.critical},
                    {"p_value", t.p_value},
                    {"creep", t.creep},
                    {"mean_spacing_days", pt.mean_spacing_days},
                    {"crossing_sortie", opt(pt.crossing_sortie)},
                    {"crossing_utc", pt.crossing_time_s ? json(date_of_gps(*pt.crossing_time_s)) : json(nullptr)}};
    } else {
      j["trend"] = nullptr;
    }
    std::cout << j.dump(2) << '\n';
    return pt.trend ? 0 : 3;
  }
  const std::string unit = pt.rows.empty() ? "" : pt.rows.back().parameter.unit;
  const int dec = unit == "deg" ? 4 : unit == "m" ? 3 : 5;
  std::cout << a.parameter << " over " << h.size() << " sorties in " << store->name() << " (" << pt.rows.size()
            << " with an estimate; each sortie's judged windows, a window apart, combined)\n";
  std::printf("%-4s %-10s %-22s %-20s %11s %9s %6s  %s\n", "#", "sensor", "sortie", "start (UTC)", ("value " + unit).c_str(),
              "sigma", "wins", "state at end");
  for (std::size_t i = 0; i < pt.rows.size(); ++i) {
    const ParameterHistory& r = pt.rows[i];
    std::printf("%-4zu %-10s %-22s %-20s %11s %9.*f %6lld  %s\n", i + 1, r.sensor_id.c_str(), r.sortie_id.c_str(),
                date_of_gps(r.start_time_s).c_str(), fixed(*r.parameter.sortie_value, dec).c_str(), dec + 1,
                *r.parameter.sortie_sigma, static_cast<long long>(r.parameter.windows_combined),
                r.parameter.final_state.c_str());
  }
  if (!pt.trend) {
    std::cout << "no trend: it needs at least three sorties with an estimate, at two or more times\n";
    return 3;
  }
  const Trend& t = *pt.trend;
  std::printf("trend: %s %s per day +/- %.2g (%s per sortie at the mean spacing of %.2f days); chi2 %.1f on %d dof%s\n",
              fixed(t.slope, dec + 2).c_str(), unit.c_str(), t.sigma_slope, fixed(t.slope * pt.mean_spacing_days, dec + 2).c_str(),
              pt.mean_spacing_days, t.chi2, t.dof,
              t.student ? ", sigmas widened by its excess (Student t test)" : "");
  std::printf("creep test at level %.3g: |%.2f| %s %.2f, p = %.3g: %s\n", a.alpha, t.statistic,
              t.creep ? ">" : "<=", t.critical, t.p_value, t.creep ? "CREEP" : "no significant creep");
  if (pt.crossing_sortie && std::isfinite(pt.reference) && std::isfinite(pt.tolerance)) {
    std::printf("the line leaves the installed %s +/- %s %s at sortie %.1f (about %s)\n", fixed(pt.reference, dec).c_str(),
                fixed(pt.tolerance, dec).c_str() + 1, unit.c_str(), *pt.crossing_sortie,
                date_of_gps(*pt.crossing_time_s).substr(0, 10).c_str());
  }
  std::printf("this history's median sigma lets the test detect (90 %% of the time) a creep of %.2g %s per sortie within 10 "
              "sorties, %.2g within 30\n",
              pt.detectable_per_sortie_10, unit.c_str(), pt.detectable_per_sortie_30);
  return 0;
}

int sync_command(const Args& a) {
  const auto from = Store::open(store_spec(a), Store::Mode::existing);
  const auto to = Store::open(a.to);
  const SyncResult r = sync(*from, *to, filter_of(a));
  std::cout << from->name() << " -> " << to->name() << ": " << r.stored << " sorties stored, " << r.replaced
            << " updated, " << r.already_stored << " already there\n";
  return 0;
}

}  // namespace

std::function<int()> add_history_command(CLI::App& app) {
  auto args = std::make_shared<Args>();
  CLI::App* h = app.add_subcommand("history", "Calibration health across sorties: the sortie database, trends and creep");
  h->require_subcommand(1);
  const auto common = [&args](CLI::App* c) {
    c->add_option("--db", args->db,
                  "The database: an SQLite file or a postgresql:// URL (default: history.database of --config, "
                  "else history.sqlite in the default log directory)");
    c->add_option("--config,-c", args->config, "calmond's configuration, for its history database")->check(CLI::ExistingFile);
    c->add_option("--sensor", args->sensor, "Only this sensor id");
  };
  const auto dates = [&args](CLI::App* c) {
    c->add_option("--since", args->since, "Only sorties starting on or after this UTC date (YYYY-MM-DD[THH:MM:SSZ])");
    c->add_option("--until", args->until, "Only sorties starting on or before this UTC date");
  };
  CLI::App* imp = h->add_subcommand("import", "Store the sorties of a log directory (<sensor>/<sortie>/); idempotent");
  imp->add_option("log_dir", args->log_dir, "calmond's log directory")->required()->check(CLI::ExistingDirectory);
  common(imp);
  CLI::App* lst = h->add_subcommand("list", "The stored sorties");
  common(lst);
  dates(lst);
  lst->add_flag("--json", args->json_out, "Print JSON instead of a table");
  CLI::App* tr = h->add_subcommand("trend", "One parameter across sorties: the estimates, a weighted linear trend, the creep test");
  tr->add_option("parameter", args->parameter, "A parameter name (CONVENTIONS.md), e.g. boresight_roll")->required();
  common(tr);
  dates(tr);
  tr->add_option("--alpha", args->alpha, "False-alarm probability of the creep test")->check(CLI::Range(1e-6, 0.5))->capture_default_str();
  tr->add_flag("--json", args->json_out, "Print JSON instead of a table");
  CLI::App* sy = h->add_subcommand("sync", "Copy the sorties of this database to another (a laptop's SQLite to the fleet PostgreSQL)");
  sy->add_option("--to", args->to, "The target database: a postgresql:// URL or an SQLite file")->required();
  common(sy);
  dates(sy);
  return [args, imp, lst, tr, sy]() -> int {
    try {
      if (*imp) return import_command(*args);
      if (*lst) return list_command(*args);
      if (*tr) return trend_command(*args);
      if (*sy) return sync_command(*args);
    } catch (const HistoryError& e) {
      std::cerr << "calmon history: " << e.what() << '\n';
      return 2;
    }
    return 2;
  };
}

}  // namespace calmon
