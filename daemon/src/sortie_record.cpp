#include "calmon/sortie_record.hpp"

#include <algorithm>
#include <cmath>
#include <numbers>
#include <optional>

namespace calmon {
namespace {

nlohmann::json finite_or_null(double v) { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(); }
double seconds(std::int64_t ns) { return static_cast<double>(ns) * 1e-9; }

}  // namespace

bool judged(ParamState s) { return s == ParamState::nominal || s == ParamState::warning || s == ParamState::drift; }

nlohmann::json excluded_json(const std::array<std::size_t, kNumBlockStatus>& by_status) {
  nlohmann::json j = nlohmann::json::object();
  for (std::size_t k = 1; k < by_status.size(); ++k) j[std::string(to_string(static_cast<BlockStatus>(k)))] = by_status[k];
  return j;
}

SortieRecord::SortieRecord(std::string sensor_id, std::string sortie_id)
    : sensor_id_(std::move(sensor_id)), sortie_id_(std::move(sortie_id)) {
  worst_stat_.fill(-1e300);
}

std::size_t SortieRecord::blocks_excluded() const {
  std::size_t n = 0;
  for (std::size_t k = 1; k < blocks_.size(); ++k) n += blocks_[k];
  return n;
}

void SortieRecord::note_data(std::int64_t t) {
  if (!have_time_) {
    first_ns_ = last_ns_ = t;
    have_time_ = true;
  }
  first_ns_ = std::min(first_ns_, t);
  last_ns_ = std::max(last_ns_, t);
}

const UpdateReport& SortieRecord::add(const MonitorUpdate& u, const Monitor& monitor, const DaemonCounts& daemon) {
  ++blocks_[static_cast<std::size_t>(u.block.status)];
  // The detector as this update left it (the monitor's own may have moved on: Monitor threads).
  UpdateReport& r = latest_;
  r.sensor_id = sensor_id_;
  r.sortie_id = sortie_id_;
  r.estimate = u.estimate;
  r.parameters.clear();
  for (Param p : u.estimate.estimated) {
    const ParamStatus& st = u.status[static_cast<std::size_t>(index(p))];
    r.parameters.push_back({p, u.estimate.estimate[index(p)], u.estimate.sigma[index(p)], u.reference[index(p)],
                            u.reference_sigma[index(p)], u.tolerance[index(p)], st.statistic, st.state,
                            u.estimate.determined[static_cast<std::size_t>(index(p))]});
    const auto i = static_cast<std::size_t>(index(p));
    if (judged(st.state) && st.statistic > worst_stat_[i]) {
      worst_stat_[i] = st.statistic;
      worst_time_[i] = u.estimate.time_ns;
    }
  }
  r.joint = u.joint;
  r.aligner = monitor.counters();
  r.sortie_blocks = blocks_;
  r.data = u.data;
  r.daemon = daemon;
  r.position = u.window_position;
  for (const auto& a : u.alerts) alerts_.push_back(alert_json(a));
  has_report_ = true;
  return r;
}

void SortieRecord::restore(const nlohmann::json& first, const nlohmann::json& last, const std::vector<nlohmann::json>& alerts) {
  // The files are the daemon's own, but a restore must not fail on a damaged one: what cannot
  // be read is left out, the rest restored.
  auto time_of = [](const nlohmann::json& j) -> std::optional<std::int64_t> {
    if (!j.is_object() || !j.contains("time_s") || !j["time_s"].is_number()) return std::nullopt;
    const double t = j["time_s"].get<double>();
    if (!std::isfinite(t) || std::abs(t) > 9e9) return std::nullopt;
    return static_cast<std::int64_t>(std::llround(t * 1e9));
  };
  auto count = [](const nlohmann::json& j, const std::string& key) -> std::size_t {
    if (!j.is_object() || !j.contains(key) || !j[key].is_number_unsigned()) return 0;
    return j[key].get<std::size_t>();
  };
  if (const auto t = time_of(first)) note_data(*t);
  if (const auto t = time_of(last)) note_data(*t);
  if (last.is_object() && last.contains("sortie_blocks") && last["sortie_blocks"].is_object()) {
    const auto& sb = last["sortie_blocks"];
    blocks_[0] += count(sb, "used");
    if (sb.contains("excluded_by_reason")) {
      for (std::size_t k = 1; k < blocks_.size(); ++k) {
        blocks_[k] += count(sb["excluded_by_reason"], std::string(to_string(static_cast<BlockStatus>(k))));
      }
    }
  }
  std::vector<nlohmann::json> old;
  for (const auto& a : alerts) {
    if (a.is_object() && a.contains("level") && a["level"].is_string()) old.push_back(a);
  }
  alerts_.insert(alerts_.begin(), old.begin(), old.end());
  ++restarts_;
}

nlohmann::json health_json(const UpdateReport& r) {
  const WindowEstimate& e = r.estimate;
  nlohmann::json j;
  j["time_s"] = seconds(e.time_ns);
  j["valid"] = e.valid;
  j["calibrated"] = e.calibrated;
  nlohmann::json params = nlohmann::json::object();
  for (const auto& p : r.parameters) {
    params[std::string(name(p.param))] = {
        {"value", to_display(p.param, p.value)},
        {"sigma", finite_or_null(to_display(p.param, p.sigma))},
        {"reference", to_display(p.param, p.reference)},
        {"tolerance", to_display(p.param, p.tolerance)},
        {"statistic", p.statistic},
        {"state", std::string(to_string(p.state))},
        {"observable", judged(p.state)},
        {"determined", p.determined},
        {"unit", std::string(display_unit(p.param))},
    };
  }
  j["parameters"] = params;
  j["returns_used"] = e.returns_used;
  j["returns_rejected"] = e.returns_rejected;
  const AlignerCounters& c = r.aligner;
  j["returns_dropped"] = {{"not_surface", c.dropped_not_surface}, {"invalid", c.dropped_invalid},
                          {"outside_ins", c.dropped_outside_ins}, {"ins_gap", c.dropped_ins_gap},
                          {"late", c.dropped_late},               {"duplicate", c.dropped_duplicate},
                          {"overflow", c.dropped_overflow},       {"refused", r.daemon.refused_returns}};
  j["blocks_used"] = e.blocks_used;
  j["blocks_excluded"] = e.blocks_excluded;
  j["window_excluded_by_reason"] = excluded_json(e.excluded_by_reason);
  std::size_t excluded = 0;
  for (std::size_t k = 1; k < r.sortie_blocks.size(); ++k) excluded += r.sortie_blocks[k];
  j["sortie_blocks"] = {{"used", r.sortie_blocks[0]}, {"excluded", excluded}, {"excluded_by_reason", excluded_json(r.sortie_blocks)}};
  j["roughness_m"] = e.roughness_m;
  j["changes_detected"] = e.changes_detected;
  if (e.change_at_ns) j["window_restarted_at_s"] = seconds(*e.change_at_ns);
  if (!r.data.reason.empty()) j["data_problem"] = {{"reason", r.data.reason}, {"advice", r.data.advice}};
  nlohmann::json un = nlohmann::json::array();
  for (const auto& u : e.unobservable) {
    un.push_back({{"parameter", std::string(name(u.param))}, {"reason", u.reason}, {"advice", u.advice.empty() ? std::string(manoeuvre_advice(u.param)) : u.advice}});
  }
  j["unobservable"] = un;
  if (r.position) {
    j["position"] = {{"latitude_deg", r.position->latitude_rad * 180.0 / std::numbers::pi},
                     {"longitude_deg", r.position->longitude_rad * 180.0 / std::numbers::pi},
                     {"height_m", r.position->height_m}};
  }
  j["tpu_horizontal_m"] = e.tpu_horizontal_m;
  j["tpu_vertical_m"] = e.tpu_vertical_m;
  j["sigma0_squared"] = e.sigma0_squared;
  j["joint_chi2"] = r.joint.chi2;
  j["joint_dof"] = r.joint.dof;
  j["joint_threshold"] = r.joint.threshold;
  if (r.daemon.log_lines_lost > 0) j["log_lines_lost"] = r.daemon.log_lines_lost;
  return j;
}

transport::EstimateMessage estimate_message(const UpdateReport& r) {
  const WindowEstimate& e = r.estimate;
  transport::EstimateMessage m;
  m.sensor_id = r.sensor_id;
  m.time_ns = e.time_ns;
  m.window_s = e.span_s;
  m.blocks_used = static_cast<std::uint32_t>(e.blocks_used);
  m.blocks_excluded = static_cast<std::uint32_t>(e.blocks_excluded);
  m.returns_used = e.returns_used;
  m.returns_rejected = e.returns_rejected;
  m.sigma0_squared = e.sigma0_squared;
  m.tpu_horizontal_m = e.tpu_horizontal_m;
  m.tpu_vertical_m = e.tpu_vertical_m;
  m.joint_chi2 = r.joint.chi2;
  m.joint_dof = static_cast<std::uint32_t>(r.joint.dof);
  m.joint_threshold = r.joint.threshold;
  for (const auto& p : r.parameters) {
    auto& q = m.parameters[static_cast<std::size_t>(index(p.param))];
    q.estimated = true;
    q.observable = judged(p.state);
    q.value = p.value;
    q.sigma = p.sigma;
    q.reference = p.reference;
    q.reference_sigma = p.reference_sigma;
    q.tolerance = p.tolerance;
    q.statistic = p.statistic;
    q.state = p.state;
  }
  for (const auto& u : e.unobservable) {
    if (!m.advice.empty()) m.advice += "; ";
    m.advice += std::string(name(u.param)) + ": " + (u.advice.empty() ? std::string(manoeuvre_advice(u.param)) : u.advice);
  }
  m.valid = e.valid;
  m.calibrated = e.calibrated;
  m.roughness_m = e.roughness_m;
  for (std::size_t k = 1; k < r.sortie_blocks.size(); ++k) {
    m.blocks_excluded_by_reason[k - 1] = static_cast<std::uint32_t>(r.sortie_blocks[k]);
  }
  m.changes_detected = static_cast<std::uint32_t>(e.changes_detected);
  m.data_problem = r.data.reason;
  m.data_advice = r.data.advice;
  return m;
}

nlohmann::json alert_json(const Alert& a) {
  const Param p = a.param;
  return {{"time_s", seconds(a.time_ns)},
          {"parameter", std::string(name(p))},
          {"level", std::string(to_string(a.level))},
          {"previous", std::string(to_string(a.previous))},
          {"estimate", to_display(p, a.estimate)},
          {"sigma", finite_or_null(to_display(p, a.sigma))},
          {"reference", to_display(p, a.reference)},
          {"tolerance", to_display(p, a.tolerance)},
          {"bound", finite_or_null(to_display(p, a.bound))},
          {"statistic", a.statistic},
          {"vertical_effect_m", a.vertical_effect_m},
          {"unit", std::string(display_unit(p))},
          {"message", a.message},
          {"reason", a.reason},
          {"advice", a.advice}};
}

nlohmann::json SortieRecord::summary(const nlohmann::json& transport) const {
  nlohmann::json s;
  s["sortie_id"] = sortie_id_;
  s["sensor_id"] = sensor_id_;
  s["start_time_s"] = seconds(first_ns_);
  s["end_time_s"] = seconds(last_ns_);
  s["duration_s"] = seconds(last_ns_ - first_ns_);
  const AlignerCounters& c = latest_.aligner;
  s["coverage"] = {{"blocks_used", blocks_[0]},
                   {"blocks_excluded", blocks_excluded()},
                   {"excluded_by_reason", excluded_json(blocks_)},
                   {"returns_released", c.returns_released},
                   {"returns_dropped", c.dropped()},
                   {"returns_refused", latest_.daemon.refused_returns}};
  s["transport"] = transport;
  nlohmann::json fin = nlohmann::json::object(), worst = nlohmann::json::object();
  if (has_report_) {
    for (const auto& p : latest_.parameters) {
      const auto i = static_cast<std::size_t>(index(p.param));
      fin[std::string(name(p.param))] = {{"value", to_display(p.param, p.value)},
                                         {"sigma", finite_or_null(to_display(p.param, p.sigma))},
                                         {"unit", std::string(display_unit(p.param))},
                                         {"state", std::string(to_string(p.state))},
                                         {"observable", judged(p.state)}};
      if (worst_stat_[i] > -1e299) {
        worst[std::string(name(p.param))] = {{"statistic", worst_stat_[i]}, {"time_s", seconds(worst_time_[i])}};
      }
    }
  }
  s["final_estimate"] = fin;
  s["worst_deviation"] = worst;
  int drift = 0, warning = 0, blind = 0;
  for (const auto& a : alerts_) {
    const std::string lvl = a.value("level", "");
    drift += lvl == "drift";
    warning += lvl == "warning";
    blind += lvl == "blind";
  }
  s["alerts"] = {{"count", alerts_.size()}, {"drift", drift}, {"warning", warning}, {"blind", blind}, {"list", alerts_}};
  s["changes_detected"] = has_report_ ? latest_.estimate.changes_detected : 0;
  if (k_drift_ > 0.0) s["thresholds"] = {{"k_warning", k_warning_}, {"k_drift", k_drift_}};
  if (window_s_ > 0.0) s["window_s"] = window_s_;
  if (spacing_s_ > 0.0) s["estimate_spacing_s"] = spacing_s_;
  s["daemon_restarts"] = restarts_;  // times the sortie was continued after the daemon restarted
  if (latest_.daemon.log_lines_lost > 0) s["log_lines_lost"] = latest_.daemon.log_lines_lost;
  return s;
}

}  // namespace calmon
