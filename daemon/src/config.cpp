#include "calmon/config.hpp"

#include <toml++/toml.h>

#include <algorithm>
#include <cctype>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <map>
#include <numbers>
#include <set>
#include <sstream>

namespace calmon {
namespace {

constexpr double kDeg = std::numbers::pi / 180.0;

// Reads one table and remembers which keys were used, so that the rest can be reported.
class TableReader {
 public:
  TableReader(const toml::table& table, std::string path, const std::string& source)
      : table_(table), path_(std::move(path)), source_(source) {}

  [[noreturn]] void fail(const toml::node* node, std::string_view key, const std::string& msg) const {
    std::ostringstream os;
    os << source_;
    if (node != nullptr && node->source().begin.line > 0) {
      os << ':' << node->source().begin.line << ':' << node->source().begin.column;
    }
    os << ": " << path_ << (path_.empty() ? "" : ".") << key << ": " << msg;
    throw ConfigError(os.str());
  }

  const toml::node* find(std::string_view key) {
    used_.insert(std::string(key));
    return table_.get(key);
  }

  bool has(std::string_view key) const { return table_.contains(key); }

  void number(std::string_view key, double& out, double scale = 1.0, double min = -1e300,
              double max = 1e300) {
    const toml::node* n = find(key);
    if (n == nullptr) return;
    const auto v = n->value<double>();
    if (!v || !n->is_number()) fail(n, key, "expected a number");
    if (!std::isfinite(*v) || *v < min || *v > max) {
      std::ostringstream os;
      os << "value " << *v << " outside [" << min << ", " << max << "]";
      fail(n, key, os.str());
    }
    out = *v * scale;
  }

  // A positive number no larger than max (in the file's units).
  void positive(std::string_view key, double& out, double scale, double max) {
    number(key, out, scale, 0.0, max);
    if (has(key) && !(out > 0.0)) fail(table_.get(key), key, "must be positive");
  }

  void integer(std::string_view key, std::int64_t& out, std::int64_t min, std::int64_t max) {
    const toml::node* n = find(key);
    if (n == nullptr) return;
    const auto v = n->value_exact<std::int64_t>();
    if (!v) fail(n, key, "expected an integer");
    if (*v < min || *v > max) fail(n, key, "value out of range");
    out = *v;
  }

  void boolean(std::string_view key, bool& out) {
    const toml::node* n = find(key);
    if (n == nullptr) return;
    const auto v = n->value_exact<bool>();
    if (!v) fail(n, key, "expected true or false");
    out = *v;
  }

  void string(std::string_view key, std::string& out, std::initializer_list<std::string_view> allowed = {},
              bool allow_empty = false) {
    const toml::node* n = find(key);
    if (n == nullptr) return;
    const auto v = n->value_exact<std::string>();
    if (!v) fail(n, key, "expected a string");
    if (allowed.size() > 0 &&
        std::find(allowed.begin(), allowed.end(), std::string_view(*v)) == allowed.end()) {
      std::string list;
      for (auto a : allowed) list += (list.empty() ? "" : ", ") + std::string(a);
      fail(n, key, "'" + *v + "' is not one of: " + list);
    }
    if (v->empty() && !allow_empty) fail(n, key, "must not be empty");
    out = *v;
  }

  // An identifier: a DDS key of at most 31 characters and a directory name, so only
  // letters, digits, '.', '_' and '-' (and not "." or "..").
  void identifier(std::string_view key, std::string& out, bool allow_empty = false) {
    const toml::node* n = table_.get(key);
    string(key, out, {}, allow_empty);
    if (n == nullptr || out.empty()) return;
    if (out.size() > 31) fail(n, key, "'" + out + "' is longer than the 31 characters of a DDS key");
    const bool ok = std::all_of(out.begin(), out.end(), [](char c) {
      return std::isalnum(static_cast<unsigned char>(c)) || c == '.' || c == '_' || c == '-';
    });
    if (!ok || out == "." || out == "..") fail(n, key, "'" + out + "' may hold only letters, digits, '.', '_' and '-'");
  }

  const toml::table* subtable(std::string_view key) {
    const toml::node* n = find(key);
    if (n == nullptr) return nullptr;
    if (!n->is_table()) fail(n, key, "expected a table");
    return n->as_table();
  }

  void reject_unknown() const {
    for (auto&& [k, v] : table_) {
      if (!used_.contains(std::string(k.str()))) fail(&v, k.str(), "unknown key");
    }
  }

 private:
  const toml::table& table_;
  std::string path_;
  const std::string& source_;
  std::set<std::string> used_;
};

void read_parameters(const toml::table& params, const std::string& source, Config& c) {
  TableReader tr(params, "parameters", source);
  for (auto&& [k, v] : params) {
    const auto p = param_from_name(k.str());
    if (!p) {
      std::string names;
      for (Param q : all_params()) names += (names.empty() ? "" : ", ") + std::string(name(q));
      tr.fail(&v, k.str(), "unknown calibration parameter (known: " + names + ")");
    }
    const toml::table* t = tr.subtable(k.str());
    TableReader pr(*t, "parameters." + std::string(k.str()), source);
    const std::string unit(display_unit(*p));
    const double scale = kind(*p) == ParamKind::angle ? kDeg : 1.0;
    const std::size_t i = static_cast<std::size_t>(index(*p));
    bool est = c.estimate[i];
    pr.boolean("estimate", est);
    c.estimate[i] = est;
    // Angles within 180 degrees, lengths within 100 m, times within 10 s.
    const double limit = kind(*p) == ParamKind::angle ? 180.0 : kind(*p) == ParamKind::length ? 100.0 : 10.0;
    pr.number("reference_" + unit, c.reference[index(*p)], scale, -limit, limit);
    pr.positive("sigma_" + unit, c.reference_sigma[index(*p)], scale, limit);
    pr.positive("tolerance_" + unit, c.tolerance[index(*p)], scale, limit);
    for (auto&& [key, node] : *t) {
      const std::string_view ks = key.str();
      for (std::string_view stem : {"reference_", "sigma_", "tolerance_"}) {
        if (ks.starts_with(stem) && ks.substr(stem.size()) != unit) {
          pr.fail(&node, ks, std::string(name(*p)) + " is in " + unit + ": use " + std::string(stem) + unit);
        }
      }
    }
    pr.reject_unknown();
  }
}

Config parse_table(const toml::table& root, const std::string& source) {
  Config c;
  c.source = source;
  TableReader top(root, "", source);
  if (const toml::table* t = top.subtable("sensor")) {
    TableReader r(*t, "sensor", source);
    r.identifier("id", c.sensor_id);
    r.string("model", c.sensor_model, {"palmer", "multibeam_fan"});
    r.number("nadir_angle_deg", c.nadir_angle_rad, kDeg, 0.0, 80.0);
    r.positive("sigma_range_m", c.sigma_range_m, 1.0, 100.0);
    r.positive("sigma_scan_angle_deg", c.sigma_scan_angle_rad, kDeg, 10.0);
    r.number("transducer_draft_m", c.transducer_draft_m, 1.0, 0.0, 1000.0);
    r.number("sound_speed_mps", c.sound_speed_mps, 1.0, 1000.0, 2000.0);
    r.number("steering_sound_speed_error_mps", c.steering_sound_speed_error_mps, 1.0, -100.0, 100.0);
    r.reject_unknown();
  }
  if (const toml::table* t = top.subtable("ins")) {
    TableReader r(*t, "ins", source);
    r.positive("sigma_roll_deg", c.ins_sigma_attitude_rad[0], kDeg, 10.0);
    r.positive("sigma_pitch_deg", c.ins_sigma_attitude_rad[1], kDeg, 10.0);
    r.positive("sigma_heading_deg", c.ins_sigma_attitude_rad[2], kDeg, 10.0);
    r.positive("sigma_north_m", c.ins_sigma_position_m[0], 1.0, 1000.0);
    r.positive("sigma_east_m", c.ins_sigma_position_m[1], 1.0, 1000.0);
    r.positive("sigma_down_m", c.ins_sigma_position_m[2], 1.0, 1000.0);
    r.number("max_gap_s", c.ins_max_gap_s, 1.0, 0.001, 10.0);
    r.number("sbet_time_offset_s", c.sbet_time_offset_s, 1.0, -9e9, 9e9);
    r.number("correlated_sigma_roll_deg", c.ins_correlated_attitude_rad[0], kDeg, 0.0, 10.0);
    r.number("correlated_sigma_pitch_deg", c.ins_correlated_attitude_rad[1], kDeg, 0.0, 10.0);
    r.number("correlated_sigma_heading_deg", c.ins_correlated_attitude_rad[2], kDeg, 0.0, 10.0);
    r.number("correlated_sigma_north_m", c.ins_correlated_position_m[0], 1.0, 0.0, 1000.0);
    r.number("correlated_sigma_east_m", c.ins_correlated_position_m[1], 1.0, 0.0, 1000.0);
    r.number("correlated_sigma_down_m", c.ins_correlated_position_m[2], 1.0, 0.0, 1000.0);
    r.number("correlation_s", c.ins_correlation_s, 1.0, 0.1, 1e5);
    r.number("position_correlation_s", c.ins_position_correlation_s, 1.0, 0.1, 1e6);
    r.number("max_lag_s", c.ins_max_lag_s, 1.0, 0.001, 60.0);
    r.number("max_time_jump_s", c.max_time_jump_s, 1.0, 1.0, 1e6);
    r.reject_unknown();
  }
  if (const toml::table* t = top.subtable("surface")) {
    TableReader r(*t, "surface", source);
    r.number("segment_s", c.segment_s, 1.0, 0.1, 3600.0);
    r.number("roughness_m", c.roughness_m, 1.0, 1e-4, 10.0);
    if (const toml::node* n = t->get("tilt_prior_sigma_deg"); n && n->is_string()) {
      r.find("tilt_prior_sigma_deg");
      if (n->value_exact<std::string>() != "free") {
        r.fail(n, "tilt_prior_sigma_deg", "expected a number of degrees or \"free\"");
      }
      c.tilt_prior_sigma_rad = kNoPrior;
    } else {
      r.positive("tilt_prior_sigma_deg", c.tilt_prior_sigma_rad, kDeg, 90.0);
    }
    r.boolean("require_surface_flag", c.require_surface_flag);
    r.reject_unknown();
  }
  if (const toml::table* t = top.subtable("adjustment")) {
    TableReader r(*t, "adjustment", source);
    std::int64_t it = c.max_iterations, mr = static_cast<std::int64_t>(c.min_returns_per_segment);
    r.integer("max_iterations", it, 1, 1000);
    r.number("gate_sigma", c.gate_sigma, 1.0, 1.0, 1000.0);
    r.integer("min_returns_per_segment", mr, 4, 100'000'000);
    r.boolean("shared_ins_weighting", c.shared_ins_weighting);
    std::int64_t bm = static_cast<std::int64_t>(c.batch_means_min_segments);
    r.integer("batch_means_min_segments", bm, 2, 1'000'000);
    c.max_iterations = static_cast<int>(it);
    c.min_returns_per_segment = static_cast<std::size_t>(mr);
    c.batch_means_min_segments = static_cast<std::size_t>(bm);
    r.reject_unknown();
  }
  if (const toml::table* t = top.subtable("observability")) {
    TableReader r(*t, "observability", source);
    r.positive("max_sigma_angle_deg", c.observability.max_sigma_angle_rad, kDeg, 90.0);
    r.positive("max_sigma_length_m", c.observability.max_sigma_length_m, 1.0, 1000.0);
    r.positive("max_sigma_time_s", c.observability.max_sigma_time_s, 1.0, 10.0);
    r.number("max_correlation", c.observability.max_correlation, 1.0, 0.5, 1.0);
    r.reject_unknown();
  }
  if (const toml::table* t = top.subtable("window")) {
    TableReader r(*t, "window", source);
    r.number("window_s", c.window_s, 1.0, 1.0, 3600.0);
    r.number("block_s", c.block_s, 1.0, 0.05, 60.0);
    std::int64_t mr = static_cast<std::int64_t>(c.min_returns_per_block), pr = static_cast<std::int64_t>(c.provisional_returns);
    r.integer("min_returns_per_block", mr, 4, 100'000'000);
    r.integer("provisional_returns", pr, 4, 1'000'000);
    c.min_returns_per_block = static_cast<std::size_t>(mr);
    c.provisional_returns = static_cast<std::size_t>(pr);
    r.number("max_outlier_fraction", c.max_outlier_fraction, 1.0, 0.0, 1.0);
    r.number("max_residual_scale", c.max_residual_scale, 1.0, 1.0, 1000.0);
    r.number("max_roughness_m", c.max_roughness_m, 1.0, 0.001, 100.0);
    r.boolean("estimate_roughness", c.estimate_roughness);
    r.boolean("honest_covariance", c.honest_covariance);
    r.boolean("detect_changes", c.detect_changes);
    r.number("change_alpha", c.change_alpha, 1.0, 1e-15, 0.1);
    r.reject_unknown();
    if (c.block_s > c.window_s) r.fail(t->get("block_s"), "block_s", "must not exceed window_s");
    if (c.window_s / c.block_s > 3600.0) r.fail(t->get("block_s"), "block_s", "more than 3600 blocks per window");
  }
  if (const toml::table* t = top.subtable("detection")) {
    TableReader r(*t, "detection", source);
    r.number("k_drift", c.detection.k_drift, 1.0, 0.1, 100.0);
    r.number("k_warning", c.detection.k_warning, 1.0, 0.1, 100.0);
    std::int64_t pe = c.detection.persistence, cp = c.detection.clear_persistence;
    r.integer("persistence", pe, 1, 1000);
    r.integer("clear_persistence", cp, 1, 1000);
    c.detection.persistence = static_cast<int>(pe);
    c.detection.clear_persistence = static_cast<int>(cp);
    r.number("hysteresis", c.detection.hysteresis, 1.0, 0.0, 100.0);
    r.number("chi2_alpha", c.detection.chi2_alpha, 1.0, 1e-12, 0.5);
    r.number("blind_after_s", c.detection.blind_after_s, 1.0, 1.0, 86400.0);
    r.number("observability_hysteresis", c.detection.observability_hysteresis, 1.0, 1.0, 10.0);
    r.reject_unknown();
  }
  if (const toml::table* t = top.subtable("dds")) {
    TableReader r(*t, "dds", source);
    std::int64_t d = c.dds_domain_id;
    r.integer("domain_id", d, 0, 232);
    c.dds_domain_id = static_cast<std::uint32_t>(d);
    r.string("topic_prefix", c.dds_topic_prefix);
    if (c.dds_topic_prefix.size() > 64 ||
        !std::all_of(c.dds_topic_prefix.begin(), c.dds_topic_prefix.end(), [](char ch) {
          return std::isalnum(static_cast<unsigned char>(ch)) || ch == '_' || ch == '/';
        })) {
      r.fail(t->get("topic_prefix"), "topic_prefix", "at most 64 letters, digits, '_' and '/'");
    }
    r.identifier("ins_id", c.dds_ins_id, true);  // "" = any INS
    r.reject_unknown();
  }
  if (const toml::table* t = top.subtable("daemon")) {
    TableReader r(*t, "daemon", source);
    r.string("log_dir", c.log_dir);
    r.number("publish_rate_hz", c.publish_rate_hz, 1.0, 0.01, 100.0);
    r.number("health_rate_hz", c.health_rate_hz, 1.0, 0.01, 100.0);
    r.number("sortie_idle_s", c.sortie_idle_s, 1.0, 1.0, 86400.0);
    r.number("return_rate_hz", c.return_rate_hz, 1.0, 1.0, 1e7);
    std::int64_t q = static_cast<std::int64_t>(c.queue_returns);
    r.integer("queue_returns", q, 100'000, 100'000'000);
    c.queue_returns = static_cast<std::size_t>(q);
    std::int64_t th = c.estimator_threads;
    r.integer("estimator_threads", th, 1, 2);
    c.estimator_threads = static_cast<int>(th);
    r.number("stream_silence_s", c.stream_silence_s, 1.0, 0.1, 3600.0);
    r.reject_unknown();
  }
  if (const toml::table* t = top.subtable("history")) {
    TableReader r(*t, "history", source);
    r.string("database", c.history_database, {}, true);  // "" = history.sqlite in log_dir
    r.number("series_interval_s", c.history_series_interval_s, 1.0, 1.0, 3600.0);
    r.reject_unknown();
  }
  if (const toml::table* t = top.subtable("parameters")) read_parameters(*t, source, c);
  top.reject_unknown();
  return c;
}

}  // namespace

ParamVector Config::default_tolerance() { return calmon::default_tolerance(); }

Config parse_config(std::string_view text, const std::string& source) {
  try {
    const toml::table root = toml::parse(text, source);
    return parse_table(root, source);
  } catch (const toml::parse_error& e) {
    std::ostringstream os;
    os << source << ':' << e.source().begin.line << ':' << e.source().begin.column << ": "
       << e.description();
    throw ConfigError(os.str());
  }
}

Config load_config(const std::filesystem::path& file) {
  // A directory or an empty file is no configuration (read as one, it would reset every key).
  std::error_code ec;
  if (std::filesystem::is_directory(file, ec)) throw ConfigError(file.string() + ": is a directory, not a configuration file");
  std::ifstream in(file, std::ios::binary);
  if (!in) throw ConfigError(file.string() + ": cannot open the configuration file");
  std::ostringstream text;
  text << in.rdbuf();
  if (text.str().find_first_not_of(" \t\r\n") == std::string::npos) {
    throw ConfigError(file.string() + ": the configuration file is empty");
  }
  return parse_config(text.str(), file.string());
}

std::string Config::history_store() const {
  return history_database.empty() ? (std::filesystem::path(log_dir) / "history.sqlite").string() : history_database;
}

std::vector<std::string> config_warnings(const Config& c) {
  std::vector<std::string> out;
  for (Param p : all_params()) {
    const auto i = static_cast<std::size_t>(index(p));
    if (c.estimate[i] && c.reference_sigma[index(p)] > c.tolerance[index(p)]) {
      std::ostringstream m;
      m << name(p) << ": reference sigma " << to_display(p, c.reference_sigma[index(p)]) << ' ' << display_unit(p)
        << " exceeds its tolerance " << to_display(p, c.tolerance[index(p)]) << ' ' << display_unit(p)
        << ": drift of it cannot be detected; give the installed calibration's own uncertainty";
      out.push_back(m.str());
    }
  }
  return out;
}

namespace {
// toml++ (Debian's 3.3, built without floating-point to_chars) prints every float with 17
// significant digits: 0.049 comes out as 0.049000000000000002. Rewrites each float literal
// outside strings and comments in its shortest form that reads back as the same double
// (std::to_chars), so the printed configuration is what a person wrote and still exact.
std::string shortest_floats(const std::string& text) {
  std::string out;
  out.reserve(text.size());
  bool in_string = false, in_comment = false;
  for (std::size_t i = 0; i < text.size();) {
    const char c = text[i];
    if (in_comment) {
      out += c;
      in_comment = c != '\n';
      ++i;
      continue;
    }
    if (in_string) {
      out += c;
      if (c == '\\' && i + 1 < text.size()) {
        out += text[i + 1];
        i += 2;
        continue;
      }
      in_string = c != '"';
      ++i;
      continue;
    }
    if (c == '"') in_string = true;
    if (c == '#') in_comment = true;
    const bool starts = (std::isdigit(static_cast<unsigned char>(c)) != 0 || c == '-' || c == '+') &&
                        (i == 0 || text[i - 1] == ' ' || text[i - 1] == '[' || text[i - 1] == '=');
    if (!starts) {
      out += c;
      ++i;
      continue;
    }
    std::size_t j = i;
    while (j < text.size() && (std::isdigit(static_cast<unsigned char>(text[j])) != 0 || text[j] == '.' ||
                               text[j] == 'e' || text[j] == 'E' || text[j] == '-' || text[j] == '+')) {
      ++j;
    }
    const std::string token = text.substr(i, j - i);
    double v = 0.0;
    const char* first = token.data() + (token[0] == '+' ? 1 : 0);
    const auto parsed = std::from_chars(first, token.data() + token.size(), v);
    if (token.find_first_of(".eE") == std::string::npos || parsed.ec != std::errc{} ||
        parsed.ptr != token.data() + token.size()) {
      out += token;  // an integer, a date or anything else: as printed
    } else {
      char buf[64];
      const auto printed = std::to_chars(buf, buf + sizeof buf, v);
      std::string shortest(buf, printed.ptr);
      if (shortest.find_first_of(".eEn") == std::string::npos) shortest += ".0";  // stays a float
      out += shortest;
    }
    i = j;
  }
  return out;
}

// Twelve significant digits: what a person wrote, without the binary tail of a conversion.
double tidy(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.12g", v);
  return std::strtod(buf, nullptr);
}

}  // namespace

std::string to_toml(const Config& c) {
  toml::table root;
  auto deg = [](double rad) { return tidy(rad / kDeg); };
  root.insert("sensor", toml::table{{"id", c.sensor_id},
                                    {"model", c.sensor_model},
                                    {"nadir_angle_deg", deg(c.nadir_angle_rad)},
                                    {"sigma_range_m", c.sigma_range_m},
                                    {"sigma_scan_angle_deg", deg(c.sigma_scan_angle_rad)},
                                    {"transducer_draft_m", c.transducer_draft_m},
                                    {"sound_speed_mps", c.sound_speed_mps},
                                    {"steering_sound_speed_error_mps", c.steering_sound_speed_error_mps}});
  root.insert("ins", toml::table{{"sigma_roll_deg", deg(c.ins_sigma_attitude_rad[0])},
                                 {"sigma_pitch_deg", deg(c.ins_sigma_attitude_rad[1])},
                                 {"sigma_heading_deg", deg(c.ins_sigma_attitude_rad[2])},
                                 {"sigma_north_m", c.ins_sigma_position_m[0]},
                                 {"sigma_east_m", c.ins_sigma_position_m[1]},
                                 {"sigma_down_m", c.ins_sigma_position_m[2]},
                                 {"max_gap_s", c.ins_max_gap_s},
                                 {"sbet_time_offset_s", c.sbet_time_offset_s},
                                 {"correlated_sigma_roll_deg", deg(c.ins_correlated_attitude_rad[0])},
                                 {"correlated_sigma_pitch_deg", deg(c.ins_correlated_attitude_rad[1])},
                                 {"correlated_sigma_heading_deg", deg(c.ins_correlated_attitude_rad[2])},
                                 {"correlated_sigma_north_m", tidy(c.ins_correlated_position_m[0])},
                                 {"correlated_sigma_east_m", tidy(c.ins_correlated_position_m[1])},
                                 {"correlated_sigma_down_m", tidy(c.ins_correlated_position_m[2])},
                                 {"correlation_s", c.ins_correlation_s},
                                 {"position_correlation_s", c.ins_position_correlation_s},
                                 {"max_lag_s", c.ins_max_lag_s},
                                 {"max_time_jump_s", c.max_time_jump_s}});
  toml::table surface{{"segment_s", c.segment_s},
                      {"roughness_m", c.roughness_m},
                      {"require_surface_flag", c.require_surface_flag}};
  if (std::isfinite(c.tilt_prior_sigma_rad)) {
    surface.insert("tilt_prior_sigma_deg", deg(c.tilt_prior_sigma_rad));
  } else {
    surface.insert("tilt_prior_sigma_deg", "free");
  }
  root.insert("surface", std::move(surface));
  root.insert("adjustment",
              toml::table{{"max_iterations", c.max_iterations},
                          {"gate_sigma", c.gate_sigma},
                          {"min_returns_per_segment", static_cast<std::int64_t>(c.min_returns_per_segment)},
                          {"shared_ins_weighting", c.shared_ins_weighting},
                          {"batch_means_min_segments", static_cast<std::int64_t>(c.batch_means_min_segments)}});
  root.insert("observability",
              toml::table{{"max_sigma_angle_deg", deg(c.observability.max_sigma_angle_rad)},
                          {"max_sigma_length_m", c.observability.max_sigma_length_m},
                          {"max_sigma_time_s", c.observability.max_sigma_time_s},
                          {"max_correlation", c.observability.max_correlation}});
  root.insert("window", toml::table{{"window_s", c.window_s},
                                    {"block_s", c.block_s},
                                    {"min_returns_per_block", static_cast<std::int64_t>(c.min_returns_per_block)},
                                    {"provisional_returns", static_cast<std::int64_t>(c.provisional_returns)},
                                    {"max_outlier_fraction", c.max_outlier_fraction},
                                    {"max_residual_scale", c.max_residual_scale},
                                    {"max_roughness_m", c.max_roughness_m},
                                    {"estimate_roughness", c.estimate_roughness},
                                    {"honest_covariance", c.honest_covariance},
                                    {"detect_changes", c.detect_changes},
                                    {"change_alpha", c.change_alpha}});
  root.insert("detection", toml::table{{"k_drift", c.detection.k_drift},
                                       {"k_warning", c.detection.k_warning},
                                       {"persistence", c.detection.persistence},
                                       {"clear_persistence", c.detection.clear_persistence},
                                       {"hysteresis", c.detection.hysteresis},
                                       {"chi2_alpha", c.detection.chi2_alpha},
                                       {"blind_after_s", c.detection.blind_after_s},
                                       {"observability_hysteresis", c.detection.observability_hysteresis}});
  root.insert("dds", toml::table{{"domain_id", static_cast<std::int64_t>(c.dds_domain_id)},
                                 {"topic_prefix", c.dds_topic_prefix},
                                 {"ins_id", c.dds_ins_id}});
  root.insert("daemon", toml::table{{"log_dir", c.log_dir},
                                    {"publish_rate_hz", c.publish_rate_hz},
                                    {"health_rate_hz", c.health_rate_hz},
                                    {"sortie_idle_s", c.sortie_idle_s},
                                    {"return_rate_hz", c.return_rate_hz},
                                    {"queue_returns", static_cast<std::int64_t>(c.queue_returns)},
                                    {"estimator_threads", static_cast<std::int64_t>(c.estimator_threads)},
                                    {"stream_silence_s", c.stream_silence_s}});
  root.insert("history", toml::table{{"database", c.history_database},
                                     {"series_interval_s", c.history_series_interval_s}});
  toml::table params;
  for (Param p : all_params()) {
    const std::string u(display_unit(p));
    params.insert(std::string(name(p)),
                  toml::table{{"estimate", c.estimate[static_cast<std::size_t>(index(p))]},
                              {"reference_" + u, tidy(to_display(p, c.reference[index(p)]))},
                              {"sigma_" + u, tidy(to_display(p, c.reference_sigma[index(p)]))},
                              {"tolerance_" + u, tidy(to_display(p, c.tolerance[index(p)]))}});
  }
  root.insert("parameters", std::move(params));
  std::ostringstream os;
  os << "# effective configuration (from " << c.source << ")\n" << root << '\n';
  return shortest_floats(os.str());
}

std::unique_ptr<SensorModel> make_sensor(const Config& c) {
  if (c.sensor_model == "multibeam_fan") return std::make_unique<MultibeamFan>();
  return std::make_unique<PalmerScanner>(c.nadir_angle_rad);
}

AdjustmentOptions adjustment_options(const Config& c) {
  AdjustmentOptions o;
  o.estimate = c.estimate;
  o.initial = c.reference;
  o.prior_sigma = c.reference_sigma;
  o.sigma_range_m = c.sigma_range_m;
  o.sigma_scan_angle_rad = c.sigma_scan_angle_rad;
  o.surface_roughness_m = c.roughness_m;
  o.tilt_prior_sigma_rad = c.tilt_prior_sigma_rad;
  o.max_iterations = c.max_iterations;
  o.gate_sigma = c.gate_sigma;
  o.min_returns_per_segment = c.min_returns_per_segment;
  o.observability = c.observability;
  // The noise model of the honest sigma: the INS errors' slow part and their correlation times.
  o.ins_correlated_attitude_sigma_rad = c.ins_correlated_attitude_rad;
  o.ins_correlated_position_sigma_m = c.ins_correlated_position_m;
  o.ins_attitude_correlation_s = c.ins_correlation_s;
  o.ins_position_correlation_s = c.ins_position_correlation_s;
  o.ins_shared_weighting = c.shared_ins_weighting;
  o.batch_means_min_segments = c.batch_means_min_segments;
  return o;
}

MonitorOptions monitor_options(const Config& c) {
  AdjustmentOptions a = adjustment_options(c);
  MonitorOptions m = calmon::monitor_options(a, c.reference_sigma, c.tolerance);
  m.aligner.max_lag_ns = static_cast<std::int64_t>(std::llround(c.ins_max_lag_s * 1e9));
  m.aligner.max_gap_ns = static_cast<std::int64_t>(std::llround(c.ins_max_gap_s * 1e9));
  m.aligner.block_ns = static_cast<std::int64_t>(std::llround(c.block_s * 1e9));
  m.aligner.return_rate_hz = c.return_rate_hz;
  m.aligner.surface_flag_required = c.require_surface_flag;
  m.window.block_ns = m.aligner.block_ns;
  m.window.window_ns = static_cast<std::int64_t>(std::llround(c.window_s * 1e9));
  m.window.min_returns_per_block = c.min_returns_per_block;
  m.window.provisional_returns = c.provisional_returns;
  m.window.max_outlier_fraction = c.max_outlier_fraction;
  m.window.max_residual_scale = c.max_residual_scale;
  m.window.max_roughness_m = c.max_roughness_m;
  m.window.estimate_roughness = c.estimate_roughness;
  m.window.honest_covariance = c.honest_covariance;
  m.window.detect_changes = c.detect_changes;
  m.window.change_alpha = c.change_alpha;
  m.window.ins_attitude_correlation_s = c.ins_correlation_s;
  m.drift = c.detection;
  m.threads = c.estimator_threads;
  return m;
}

InsErrorModel ins_error_model(const Config& c) {
  InsErrorModel m;
  for (int i = 0; i < 3; ++i) {
    m.slow_attitude_rad[i] = c.ins_correlated_attitude_rad[i];
    m.white_attitude_rad[i] = std::sqrt(std::max(0.0, c.ins_sigma_attitude_rad[i] * c.ins_sigma_attitude_rad[i] -
                                                          m.slow_attitude_rad[i] * m.slow_attitude_rad[i]));
    m.slow_position_m[i] = c.ins_correlated_position_m[i];
    m.white_position_m[i] = std::sqrt(std::max(0.0, c.ins_sigma_position_m[i] * c.ins_sigma_position_m[i] -
                                                        m.slow_position_m[i] * m.slow_position_m[i]));
  }
  m.attitude_correlation_s = c.ins_correlation_s;
  m.position_correlation_s = c.ins_position_correlation_s;
  return m;
}

AssessOptions assess_options(const Config& c) {
  AssessOptions o;
  o.pulse_rate_hz = c.return_rate_hz;
  o.sigma_range_m = c.sigma_range_m;
  o.sigma_scan_angle_rad = c.sigma_scan_angle_rad;
  o.roughness_m = c.roughness_m;
  o.ins = ins_error_model(c);
  return o;
}

PreparationOptions preparation_options(const Config& c) {
  PreparationOptions p;
  p.segment_ns = static_cast<std::int64_t>(std::llround(c.segment_s * 1e9));
  p.surface_flag_required = c.require_surface_flag;
  return p;
}

}  // namespace calmon
