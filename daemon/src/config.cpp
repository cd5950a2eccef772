#include "calmon/config.hpp"

#include <toml++/toml.h>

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

  void positive(std::string_view key, double& out, double scale = 1.0) {
    number(key, out, scale, 0.0);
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

  void string(std::string_view key, std::string& out, std::initializer_list<std::string_view> allowed = {}) {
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
    if (v->empty()) fail(n, key, "must not be empty");
    out = *v;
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
    pr.number("reference_" + unit, c.reference[index(*p)], scale);
    pr.positive("sigma_" + unit, c.reference_sigma[index(*p)], scale);
    pr.positive("tolerance_" + unit, c.tolerance[index(*p)], scale);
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
    r.string("id", c.sensor_id);
    r.string("model", c.sensor_model, {"palmer", "multibeam_fan"});
    r.number("nadir_angle_deg", c.nadir_angle_rad, kDeg, 0.0, 80.0);
    r.positive("sigma_range_m", c.sigma_range_m);
    r.positive("sigma_scan_angle_deg", c.sigma_scan_angle_rad, kDeg);
    r.reject_unknown();
  }
  if (const toml::table* t = top.subtable("ins")) {
    TableReader r(*t, "ins", source);
    r.positive("sigma_roll_deg", c.ins_sigma_attitude_rad[0], kDeg);
    r.positive("sigma_pitch_deg", c.ins_sigma_attitude_rad[1], kDeg);
    r.positive("sigma_heading_deg", c.ins_sigma_attitude_rad[2], kDeg);
    r.positive("sigma_north_m", c.ins_sigma_position_m[0]);
    r.positive("sigma_east_m", c.ins_sigma_position_m[1]);
    r.positive("sigma_down_m", c.ins_sigma_position_m[2]);
    r.positive("max_gap_s", c.ins_max_gap_s);
    r.number("sbet_time_offset_s", c.sbet_time_offset_s);
    r.reject_unknown();
  }
  if (const toml::table* t = top.subtable("surface")) {
    TableReader r(*t, "surface", source);
    r.positive("segment_s", c.segment_s);
    r.positive("roughness_m", c.roughness_m);
    if (const toml::node* n = t->get("tilt_prior_sigma_deg"); n && n->is_string()) {
      r.find("tilt_prior_sigma_deg");
      if (n->value_exact<std::string>() != "free") {
        r.fail(n, "tilt_prior_sigma_deg", "expected a number of degrees or \"free\"");
      }
      c.tilt_prior_sigma_rad = kNoPrior;
    } else {
      r.positive("tilt_prior_sigma_deg", c.tilt_prior_sigma_rad, kDeg);
    }
    r.boolean("require_surface_flag", c.require_surface_flag);
    r.reject_unknown();
  }
  if (const toml::table* t = top.subtable("adjustment")) {
    TableReader r(*t, "adjustment", source);
    std::int64_t it = c.max_iterations, mr = static_cast<std::int64_t>(c.min_returns_per_segment);
    r.integer("max_iterations", it, 1, 1000);
    r.positive("gate_sigma", c.gate_sigma);
    r.integer("min_returns_per_segment", mr, 4, 100'000'000);
    c.max_iterations = static_cast<int>(it);
    c.min_returns_per_segment = static_cast<std::size_t>(mr);
    r.reject_unknown();
  }
  if (const toml::table* t = top.subtable("observability")) {
    TableReader r(*t, "observability", source);
    r.positive("max_sigma_angle_deg", c.observability.max_sigma_angle_rad, kDeg);
    r.positive("max_sigma_length_m", c.observability.max_sigma_length_m);
    r.positive("max_sigma_time_s", c.observability.max_sigma_time_s);
    r.number("max_correlation", c.observability.max_correlation, 1.0, 0.5, 1.0);
    r.reject_unknown();
  }
  if (const toml::table* t = top.subtable("parameters")) read_parameters(*t, source, c);
  top.reject_unknown();
  return c;
}

}  // namespace

ParamVector Config::default_tolerance() { return by_kind(0.005 * kDeg, 0.05, 0.001); }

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
  std::ifstream in(file, std::ios::binary);
  if (!in) throw ConfigError(file.string() + ": cannot open the configuration file");
  std::ostringstream text;
  text << in.rdbuf();
  return parse_config(text.str(), file.string());
}

namespace {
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
                                    {"sigma_scan_angle_deg", deg(c.sigma_scan_angle_rad)}});
  root.insert("ins", toml::table{{"sigma_roll_deg", deg(c.ins_sigma_attitude_rad[0])},
                                 {"sigma_pitch_deg", deg(c.ins_sigma_attitude_rad[1])},
                                 {"sigma_heading_deg", deg(c.ins_sigma_attitude_rad[2])},
                                 {"sigma_north_m", c.ins_sigma_position_m[0]},
                                 {"sigma_east_m", c.ins_sigma_position_m[1]},
                                 {"sigma_down_m", c.ins_sigma_position_m[2]},
                                 {"max_gap_s", c.ins_max_gap_s},
                                 {"sbet_time_offset_s", c.sbet_time_offset_s}});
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
                          {"min_returns_per_segment", static_cast<std::int64_t>(c.min_returns_per_segment)}});
  root.insert("observability",
              toml::table{{"max_sigma_angle_deg", deg(c.observability.max_sigma_angle_rad)},
                          {"max_sigma_length_m", c.observability.max_sigma_length_m},
                          {"max_sigma_time_s", c.observability.max_sigma_time_s},
                          {"max_correlation", c.observability.max_correlation}});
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
  return os.str();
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
  return o;
}

PreparationOptions preparation_options(const Config& c) {
  PreparationOptions p;
  p.segment_ns = static_cast<std::int64_t>(std::llround(c.segment_s * 1e9));
  p.surface_flag_required = c.require_surface_flag;
  return p;
}

}  // namespace calmon
