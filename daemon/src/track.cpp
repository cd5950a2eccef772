#include "calmon/track.hpp"

#include "calmon/atomic_file.hpp"

#include <algorithm>
#include <array>
#include <cmath>
#include <fstream>
#include <iterator>
#include <map>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

namespace calmon {
namespace {

namespace fs = std::filesystem;

// Worst first: what an operator must see on the map.
int rank(const std::string& state) {
  static const std::map<std::string, int> r = {{"drift", 5}, {"warning", 4}, {"blind", 3},
                                               {"unobservable", 2}, {"nominal", 1}};
  const auto it = r.find(state);
  return it == r.end() ? 0 : it->second;
}

std::optional<std::array<double, 3>> position_of(const nlohmann::json& h) {
  if (!h.contains("position") || !h["position"].is_object()) return std::nullopt;
  const auto& p = h["position"];
  for (const char* k : {"latitude_deg", "longitude_deg", "height_m"}) {
    if (!p.contains(k) || !p[k].is_number() || !std::isfinite(p[k].get<double>())) return std::nullopt;
  }
  return std::array<double, 3>{p["longitude_deg"].get<double>(), p["latitude_deg"].get<double>(),
                               p["height_m"].get<double>()};
}

}  // namespace

std::vector<nlohmann::json> read_json_lines(const std::filesystem::path& file, std::size_t& unreadable) {
  std::vector<nlohmann::json> out;
  std::ifstream in(file);
  std::string line;
  while (std::getline(in, line)) {
    if (line.empty()) continue;
    auto j = nlohmann::json::parse(line, nullptr, false);
    if (j.is_discarded() || !j.is_object()) {
      ++unreadable;
      continue;
    }
    out.push_back(std::move(j));
  }
  return out;
}

SortieLogs read_sortie_logs(const fs::path& dir) {
  if (!fs::exists(dir / "health.jsonl")) throw std::runtime_error((dir / "health.jsonl").string() + ": no such file");
  SortieLogs logs;
  logs.health = read_json_lines(dir / "health.jsonl", logs.unreadable_lines);
  if (fs::exists(dir / "alerts.jsonl")) logs.alerts = read_json_lines(dir / "alerts.jsonl", logs.unreadable_lines);
  return logs;
}

nlohmann::json sortie_track(const fs::path& dir, TrackSummary* summary) { return sortie_track(read_sortie_logs(dir), summary); }

nlohmann::json sortie_track(const SortieLogs& logs, TrackSummary* summary) {
  TrackSummary s;
  s.unreadable_lines = logs.unreadable_lines;
  const auto& health = logs.health;
  const auto& alerts = logs.alerts;
  nlohmann::json features = nlohmann::json::array();
  // Positions by time, for the alerts.
  std::vector<std::pair<double, std::array<double, 3>>> where;
  std::string current;
  nlohmann::json coords = nlohmann::json::array();
  nlohmann::json last_params;
  double from_s = 0.0, to_s = 0.0;
  auto close_stretch = [&] {
    if (coords.size() >= 2 || (coords.size() == 1 && features.empty())) {
      nlohmann::json geometry = coords.size() >= 2 ? nlohmann::json{{"type", "LineString"}, {"coordinates", coords}}
                                                   : nlohmann::json{{"type", "Point"}, {"coordinates", coords[0]}};
      features.push_back({{"type", "Feature"},
                          {"geometry", geometry},
                          {"properties", {{"kind", "track"}, {"state", current}, {"from_time_s", from_s},
                                          {"to_time_s", to_s}, {"parameters", last_params}}}});
      ++s.stretches;
    }
  };
  for (const auto& h : health) {
    const auto pos = position_of(h);
    if (!pos || !h.contains("time_s") || !h["time_s"].is_number()) continue;
    ++s.positions;
    const double t = h["time_s"].get<double>();
    where.emplace_back(t, *pos);
    std::string state = "no estimate";
    nlohmann::json params = nlohmann::json::object();
    if (h.contains("parameters") && h["parameters"].is_object()) {
      for (const auto& [name, p] : h["parameters"].items()) {
        if (!p.is_object() || !p.contains("state") || !p["state"].is_string()) continue;
        const std::string st = p["state"].get<std::string>();
        params[name] = st;
        if (rank(st) > rank(state)) state = st;
      }
    }
    const nlohmann::json point = {(*pos)[0], (*pos)[1], (*pos)[2]};
    if (state != current) {
      // The new stretch starts where the old one ended, so the line has no gap.
      const nlohmann::json joint = coords.empty() ? nlohmann::json() : coords.back();
      close_stretch();
      coords = nlohmann::json::array();
      if (!joint.is_null()) coords.push_back(joint);
      current = state;
      from_s = t;
    }
    coords.push_back(point);
    to_s = t;
    last_params = params;
  }
  if (!current.empty()) close_stretch();
  for (const auto& a : alerts) {
    const std::string level = a.value("level", "");
    if (level != "warning" && level != "drift" && level != "blind") continue;
    if (!a.contains("time_s") || !a["time_s"].is_number() || where.empty()) continue;
    const double t = a["time_s"].get<double>();
    // The position of the estimate at or just before the alert (the first one if none).
    auto it = std::upper_bound(where.begin(), where.end(), t, [](double x, const auto& w) { return x < w.first; });
    const auto& p = (it == where.begin() ? *it : *std::prev(it)).second;
    features.push_back({{"type", "Feature"},
                        {"geometry", {{"type", "Point"}, {"coordinates", {p[0], p[1], p[2]}}}},
                        {"properties", {{"kind", "alert"}, {"level", level}, {"parameter", a.value("parameter", "")},
                                        {"time_s", t}, {"message", a.value("message", "")}}}});
    ++s.alerts;
  }
  if (summary != nullptr) *summary = s;
  return {{"type", "FeatureCollection"}, {"features", features}};
}

TrackSummary write_sortie_track(const fs::path& dir, const fs::path& file) {
  return write_sortie_track(read_sortie_logs(dir), file);
}

TrackSummary write_sortie_track(const SortieLogs& logs, const fs::path& file) {
  TrackSummary s;
  const nlohmann::json track = sortie_track(logs, &s);
  write_file_atomically(file, track.dump(1, ' ', false, nlohmann::json::error_handler_t::replace) + '\n');
  return s;
}

}  // namespace calmon
