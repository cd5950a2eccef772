// Calibration health per sortie: <log_dir>/<sensor id>/<sortie id>/ holds
//   health.jsonl   one JSON object per published estimate
//   alerts.jsonl   one JSON object per alert
//   summary.json   written atomically (temporary file, fsync, rename) when the sortie ends
// Each line goes out in one write(2) on an O_APPEND descriptor, so a line is whole or absent; a
// line cut short by a crash is removed when the sortie is continued. A daemon restarted within
// the idle gap continues the newest unfinished sortie (no summary.json) instead of starting one,
// and gets that sortie's first and last health lines and its alerts back, to restore its record.
//
// Once open the log never throws: a line that cannot be written (disk full, I/O error) is
// counted as lost and any part of it that was written is cut off again, so the files hold whole
// lines only; writing resumes by itself when it can.
#pragma once

#include <nlohmann/json.hpp>

#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

namespace calmon {

/// A sortie id from the UTC time now: "20261215T034119Z".
std::string utc_sortie_id();

class SortieLog {
 public:
  /// Opens (or continues) a sortie; throws std::runtime_error (naming the path and the system
  /// error) when its directory or files cannot be created. sortie_id empty: continue the newest
  /// unfinished sortie of the sensor if it was written within idle_s, else start one named by
  /// the UTC time.
  SortieLog(const std::filesystem::path& log_dir, const std::string& sensor_id, const std::string& sortie_id,
            double idle_s);
  ~SortieLog();
  SortieLog(const SortieLog&) = delete;
  SortieLog& operator=(const SortieLog&) = delete;

  const std::string& id() const { return id_; }
  const std::filesystem::path& dir() const { return dir_; }
  bool continued() const { return continued_; }

  /// What a continued sortie had written (empty objects and no alerts for a new one).
  struct Previous {
    nlohmann::json first_health = nlohmann::json::object();
    nlohmann::json last_health = nlohmann::json::object();
    std::vector<nlohmann::json> alerts;
  };
  const Previous& previous() const { return previous_; }

  /// Appends one line; false when it could not be written (counted in lines_lost()).
  bool health(const nlohmann::json& line);
  bool alert(const nlohmann::json& line);
  /// Writes summary.json atomically and flushes the logs to disk; false when it could not.
  bool close(const nlohmann::json& summary);

  std::uint64_t lines_lost() const { return lost_; }
  /// The system error of the last failed write ("" after a write that succeeded).
  const std::string& last_error() const { return last_error_; }

 private:
  struct File {
    int fd = -1;
    std::uint64_t good_size = 0;  // bytes in whole lines
    bool dirty = false;           // a partial line may follow good_size
  };
  bool append(File& f, const nlohmann::json& j);
  std::filesystem::path dir_;
  std::string id_;
  bool continued_ = false;
  bool closed_ = false;
  File health_, alerts_;
  Previous previous_;
  std::uint64_t lost_ = 0;
  std::string last_error_;
};

}  // namespace calmon
