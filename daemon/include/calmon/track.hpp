// The flight track of a sortie as GeoJSON (RFC 7946), for QGIS and Google Earth: read from the
// sortie's health.jsonl (the window's mean position per estimate) and alerts.jsonl.
//
// One LineString feature per stretch of consecutive estimates in the same overall state (the worst
// of the monitored parameters': drift, warning, blind, unobservable, nominal; "no estimate" before
// the first one), with the state, the stretch's times and each parameter's state at its end; one
// Point feature per alert (warning, drift, blind) at the position of the estimate it came with,
// carrying its message. Coordinates are [longitude, latitude, ellipsoidal height] in degrees and
// metres (WGS84, as GeoJSON asks). Lines that cannot be read (a cut last line) are skipped and
// counted.
#pragma once

#include <nlohmann/json.hpp>

#include <cstddef>
#include <filesystem>
#include <vector>

namespace calmon {

struct TrackSummary {
  std::size_t positions = 0;      // health lines with a position
  std::size_t stretches = 0;      // LineString features
  std::size_t alerts = 0;         // Point features
  std::size_t unreadable_lines = 0;
};

/// The JSON objects of a .jsonl file, one per line; lines that are not one (a cut last line) are
/// counted in `unreadable` and skipped. A missing file gives none.
std::vector<nlohmann::json> read_json_lines(const std::filesystem::path& file, std::size_t& unreadable);

/// A sortie's logs, read once for the track and the report.
struct SortieLogs {
  std::vector<nlohmann::json> health, alerts;
  std::size_t unreadable_lines = 0;
};
/// health.jsonl and alerts.jsonl (which may be missing); throws std::runtime_error when
/// health.jsonl is missing.
SortieLogs read_sortie_logs(const std::filesystem::path& sortie_dir);

/// The track of the sortie in sortie_dir; throws std::runtime_error when health.jsonl is missing.
nlohmann::json sortie_track(const std::filesystem::path& sortie_dir, TrackSummary* summary = nullptr);
nlohmann::json sortie_track(const SortieLogs& logs, TrackSummary* summary = nullptr);

/// Writes sortie_track() to file atomically (a temporary file renamed); returns its summary.
TrackSummary write_sortie_track(const std::filesystem::path& sortie_dir, const std::filesystem::path& file);
TrackSummary write_sortie_track(const SortieLogs& logs, const std::filesystem::path& file);

}  // namespace calmon
