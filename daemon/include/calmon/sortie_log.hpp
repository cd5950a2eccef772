// Calibration health per sortie: <log_dir>/<sensor id>/<sortie id>/ holds
//   health.jsonl   one JSON object per published estimate
//   alerts.jsonl   one JSON object per alert
//   summary.json   written atomically (temporary file, fsync, rename) when the sortie ends
// Each line goes out in one write(2) on an O_APPEND descriptor, so a line is whole or absent; a
// line cut short by a crash is removed when the sortie is continued. A daemon restarted within
// the idle gap continues the newest unfinished sortie (no summary.json) instead of starting one.
#pragma once

#include "calmon/drift.hpp"
#include "calmon/stream.hpp"
#include "calmon/window.hpp"

#include <nlohmann/json.hpp>

#include <filesystem>
#include <optional>
#include <string>

namespace calmon {

class SortieLog {
 public:
  /// Opens (or continues) a sortie. sortie_id empty: continue the newest unfinished sortie of
  /// the sensor if it was written within idle_s, else start one named by the UTC time.
  SortieLog(const std::filesystem::path& log_dir, const std::string& sensor_id, const std::string& sortie_id,
            double idle_s);
  ~SortieLog();
  SortieLog(const SortieLog&) = delete;
  SortieLog& operator=(const SortieLog&) = delete;

  const std::string& id() const { return id_; }
  const std::filesystem::path& dir() const { return dir_; }
  bool continued() const { return continued_; }

  void health(const nlohmann::json& line);
  void alert(const nlohmann::json& line);
  /// Writes summary.json atomically and flushes the logs to disk.
  void close(const nlohmann::json& summary);

 private:
  void append(int fd, const nlohmann::json& j);
  std::filesystem::path dir_;
  std::string id_;
  bool continued_ = false;
  bool closed_ = false;
  int health_fd_ = -1;
  int alerts_fd_ = -1;
};

/// What the daemon adds to an estimate in health.jsonl: the sortie's running counts.
struct HealthContext {
  std::array<std::size_t, kNumBlockStatus> blocks_by_status{};  // since the sortie started
  std::uint64_t decimated = 0;
  DataProblem data;
};

/// JSON of an estimate for health.jsonl (angles in degrees, with units; an undetermined sigma
/// is null).
nlohmann::json health_json(const WindowEstimate& e, const DriftDetector& d, const AlignerCounters& c,
                           const HealthContext& context);
/// Blocks by status as a JSON object of the excluded reasons.
nlohmann::json excluded_json(const std::array<std::size_t, kNumBlockStatus>& by_status);
/// Judged: nominal, warning or drift.
bool judged(ParamState s);
nlohmann::json alert_json(const Alert& a);

}  // namespace calmon
