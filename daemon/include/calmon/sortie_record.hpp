// One sortie's running record, without I/O: each monitor update becomes one report, and the DDS
// estimate, the health.jsonl line and summary.json are all rendered from reports and the record,
// so that a new field is added once. A sortie continued after a restart (even after kill -9)
// restores the record from its own files, so its summary covers the whole sortie.
#pragma once

#include "calmon/monitor.hpp"
#include "calmon/transport/messages.hpp"

#include <nlohmann/json.hpp>

#include <array>
#include <string>
#include <vector>

namespace calmon {

/// Judged: the state is nominal, warning or drift.
bool judged(ParamState s);

struct ParameterReport {
  Param param = Param::boresight_roll;
  double value = 0, sigma = 0, reference = 0, reference_sigma = 0, tolerance = 0, statistic = 0;
  ParamState state = ParamState::unobservable;
  bool determined = false;
};

/// What the daemon knows besides the monitor, for each report.
struct DaemonCounts {
  std::uint64_t refused_returns = 0;   // batches the ingest queue could never hold
  std::uint64_t log_lines_lost = 0;    // sortie log lines that could not be written
};

struct UpdateReport {
  std::string sensor_id, sortie_id;
  WindowEstimate estimate;
  std::vector<ParameterReport> parameters;  // the estimated ones
  JointTest joint;
  AlignerCounters aligner;
  std::array<std::size_t, kNumBlockStatus> sortie_blocks{};  // since the sortie began
  DataProblem data;
  DaemonCounts daemon;
  std::optional<GeodeticPoint> position;  // the window's mean INS position (MonitorUpdate)
};

class SortieRecord {
 public:
  SortieRecord(std::string sensor_id, std::string sortie_id);
  /// Adds one update of the monitor and returns its report.
  const UpdateReport& add(const MonitorUpdate& u, const Monitor& monitor, const DaemonCounts& daemon);
  /// A sensor sample's time (for the sortie's start and end).
  void note_data(std::int64_t time_ns);
  /// Restores the counts, the start and the alerts of a sortie continued after a restart, from
  /// the first and last lines of its health.jsonl and all of its alerts.jsonl. Never throws:
  /// fields that cannot be read (a damaged file) are left out. The start is that of the first
  /// health line (the end of the sortie's first block).
  void restore(const nlohmann::json& first_health, const nlohmann::json& last_health,
               const std::vector<nlohmann::json>& alerts);
  /// The detection thresholds in force (summary.json's `thresholds`, for the report's bands).
  void set_thresholds(double k_warning, double k_drift) { k_warning_ = k_warning, k_drift_ = k_drift; }
  /// The window length and how far apart the history takes window estimates to combine them
  /// into the sortie's (summary.json's `window_s` and `estimate_spacing_s`).
  void set_window_s(double window_s, double estimate_spacing_s) { window_s_ = window_s, spacing_s_ = estimate_spacing_s; }
  bool has_report() const { return has_report_; }
  const UpdateReport& latest() const { return latest_; }
  std::size_t alert_count() const { return alerts_.size(); }
  std::size_t blocks_used() const { return blocks_[0]; }
  std::size_t blocks_excluded() const;
  /// summary.json; `transport` is the subscriber's counters as JSON.
  nlohmann::json summary(const nlohmann::json& transport) const;

 private:
  std::string sensor_id_, sortie_id_;
  bool has_report_ = false;
  UpdateReport latest_;
  std::array<std::size_t, kNumBlockStatus> blocks_{};
  std::vector<nlohmann::json> alerts_;  // rendered, so that restored ones join them as they are
  std::array<double, kNumParams> worst_stat_{};
  std::array<std::int64_t, kNumParams> worst_time_{};
  std::int64_t first_ns_ = 0, last_ns_ = 0;
  bool have_time_ = false;
  int restarts_ = 0;
  double k_warning_ = 0.0, k_drift_ = 0.0, window_s_ = 0.0, spacing_s_ = 0.0;
};

/// The renderings of a report.
nlohmann::json health_json(const UpdateReport& r);
transport::EstimateMessage estimate_message(const UpdateReport& r);
nlohmann::json alert_json(const Alert& a);
/// Blocks by status as a JSON object of the excluded reasons.
nlohmann::json excluded_json(const std::array<std::size_t, kNumBlockStatus>& by_status);

}  // namespace calmon
