// Calibration health across sorties: a database of every sortie's record, written by calmond at
// sortie close and read by `calmon history` and the sortie report.
//
// The store is SQLite by default (one file, WAL journal) or a PostgreSQL server (a fleet server
// that aircraft sync to) when it is given as a postgresql:// (or postgres://) connection URL. Both
// hold one schema, written once in portable SQL and brought up to date by numbered migrations
// (table calmon_schema). A database newer than this calmon is refused, never written.
//
// The sortie files (summary.json, health.jsonl, alerts.jsonl) stay the source of truth: a sortie is
// built from them (sortie_from_logs), and a sortie the database missed (it was down, the disk
// was full, the daemon crashed between the summary and the database) is imported from them later
// (import_log_dir; calmond does it at start). Storing is idempotent: a sortie is keyed by sensor id
// and sortie id, and a stored sortie is replaced only by a more complete record of itself (one
// that was closed since, or whose logs grew).
//
// Values are in the units of summary.json (degrees, metres, seconds), times in seconds of the
// sensor time scale (GPS, as CONVENTIONS.md).
#pragma once

#include "calmon/config.hpp"
#include "calmon/sortie_report.hpp"
#include "calmon/track.hpp"
#include "calmon/trend.hpp"

#include <cstdint>
#include <filesystem>
#include <memory>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

namespace calmon::history {

class HistoryError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

struct Parameter {
  std::string name, unit;
  // The sortie's last estimate (summary.json's final_estimate).
  double final_value = 0, final_sigma = 0;
  std::string final_state;
  double reference = 0, tolerance = 0;  // in force at the sortie's end
  // The sortie's own estimate: its judged window estimates, taken estimate_spacing_s apart
  // (ReadOptions), combined (combine_window_estimates). Absent when the parameter was never judged.
  std::optional<double> sortie_value, sortie_sigma;
  std::int64_t windows_combined = 0;
  double judged_share = 0;                   // of the sortie's estimates
  std::optional<double> worst_statistic;     // the largest |deviation statistic| of the sortie
};

struct Alert {
  double time_s = 0;
  std::string parameter, level, previous, message;
  std::optional<double> estimate, sigma;
};

struct SeriesPoint {
  std::string parameter;
  double time_s = 0, value = 0, sigma = 0;
  std::string state;
};

struct Sortie {
  std::string sensor_id, sortie_id;
  double start_time_s = 0, end_time_s = 0;
  bool closed = false;  // summary.json was written
  std::int64_t blocks_used = 0, blocks_excluded = 0, returns_released = 0, estimates = 0;
  std::int64_t alerts_warning = 0, alerts_drift = 0, alerts_blind = 0, daemon_restarts = 0;
  std::vector<std::pair<std::string, std::int64_t>> excluded_by_reason;
  std::vector<Parameter> parameters;
  std::vector<Alert> alerts;
  std::vector<SeriesPoint> series;  // thinned: one point per series_interval_s per parameter
  std::string summary_json;         // the document, "" for a sortie never closed
  std::string origin;               // where it was read from (host:directory)
};

struct ReadOptions {
  double series_interval_s = 10.0;
  // How far apart the window estimates combined into the sortie's estimate are taken, when
  // summary.json does not say (its estimate_spacing_s): a window length and twice the INS's
  // attitude correlation time, so that neither their data nor their slow INS error is shared
  // (60 s + 2 x 60 s by default).
  double estimate_spacing_s = 180.0;
};

/// A sortie's record from its files; throws HistoryError when health.jsonl is missing or holds
/// no estimate.
Sortie sortie_from_logs(const std::filesystem::path& sortie_dir, const SortieLogs& logs, const ReadOptions& options = {});
Sortie sortie_from_dir(const std::filesystem::path& sortie_dir, const ReadOptions& options = {});

/// One row of a parameter's history: the sortie and its Parameter.
struct ParameterHistory {
  std::string sensor_id, sortie_id;
  double start_time_s = 0, end_time_s = 0;
  bool closed = false;
  std::int64_t alerts_drift = 0, alerts_warning = 0;
  Parameter parameter;
};

struct Filter {
  std::string sensor_id;                 // "" = all
  std::optional<double> since_time_s;    // sorties starting at or after
  std::optional<double> until_time_s;    // sorties starting at or before
};

/// A value bound to or read from SQL.
struct SqlValue {
  enum class Kind { null, integer, real, text } kind = Kind::null;
  std::int64_t i = 0;
  double d = 0;
  std::string s;
  SqlValue() = default;
  SqlValue(std::int64_t v) : kind(Kind::integer), i(v) {}
  SqlValue(int v) : kind(Kind::integer), i(v) {}
  SqlValue(bool v) : kind(Kind::integer), i(v ? 1 : 0) {}
  SqlValue(double v);  // NaN and infinities are stored as NULL
  SqlValue(std::string v) : kind(Kind::text), s(std::move(v)) {}
  SqlValue(const char* v) : kind(Kind::text), s(v) {}
  SqlValue(const std::optional<double>& v);
};

/// Rows of a query, values by column index; a PostgreSQL text value is converted on access.
class SqlRows {
 public:
  struct Cell {
    bool null = true;
    std::string text;  // PostgreSQL, or SQLite text
    bool typed = false;
    std::int64_t i = 0;
    double d = 0;
  };
  std::vector<std::vector<Cell>> cells;
  std::size_t size() const { return cells.size(); }
  bool null(std::size_t row, std::size_t col) const { return cells[row][col].null; }
  std::string text(std::size_t row, std::size_t col) const;
  std::int64_t integer(std::size_t row, std::size_t col) const;
  double real(std::size_t row, std::size_t col) const;
  std::optional<double> optional_real(std::size_t row, std::size_t col) const;
};

enum class PutResult { stored, replaced, already_stored };
const char* to_string(PutResult r);

class Store {
 public:
  /// Opens (migrating as needed) the store `spec` names: a postgresql:// URL, or a path of an
  /// SQLite file. With `create`, a missing SQLite file (and its directory) is created; without,
  /// it is an error (reading commands). Throws HistoryError naming the store.
  enum class Mode { create, existing };
  static std::unique_ptr<Store> open(const std::string& spec, Mode mode = Mode::create);
  virtual ~Store() = default;

  /// The schema version this calmon writes, and the database's.
  static int latest_schema_version();
  int schema_version();
  const std::string& name() const { return name_; }
  /// "sqlite" or "postgresql".
  virtual const char* backend() const = 0;

  /// Stores a sortie in one transaction (see the header's rule on replacing).
  PutResult put(const Sortie& s);
  /// The stored sorties (without series, alerts or summary), oldest first.
  std::vector<Sortie> list(const Filter& filter = {});
  /// One sortie in full; nullopt when it is not stored.
  std::optional<Sortie> get(const std::string& sensor_id, const std::string& sortie_id);
  /// Whether a sortie is stored, and closed.
  struct Presence {
    bool stored = false, closed = false;
    std::int64_t estimates = 0;
  };
  Presence presence(const std::string& sensor_id, const std::string& sortie_id);
  /// One parameter over the sorties, oldest first.
  std::vector<ParameterHistory> parameter_history(const std::string& parameter, const Filter& filter = {});

  // The SQL layer the backends provide.
  using Value = SqlValue;
  using Rows = SqlRows;
  virtual void exec(const std::string& sql, const std::vector<Value>& params = {}) = 0;
  virtual Rows query(const std::string& sql, const std::vector<Value>& params = {}) = 0;
  virtual void begin() = 0;  // a write transaction

 protected:
  explicit Store(std::string name) : name_(std::move(name)) {}
  void migrate();

 private:
  std::string name_;
};

/// Imports the sorties under log_dir (<sensor id>/<sortie id>/ with health.jsonl), of one sensor
/// or of all (sensor_id ""); `skip` names a sortie id not to import (the one calmond continues).
/// Sortie directories that cannot be read are counted and named, never stop the import.
struct ImportResult {
  std::size_t stored = 0, replaced = 0, already_stored = 0, unreadable = 0;
  std::vector<std::string> problems;  // "<dir>: <why>"
};
ImportResult import_log_dir(Store& store, const std::filesystem::path& log_dir, const std::string& sensor_id = "",
                            const std::string& skip = "", const ReadOptions& options = {});

/// Copies every sortie of `from` into `to` (idempotent as put()).
struct SyncResult {
  std::size_t stored = 0, replaced = 0, already_stored = 0;
};
SyncResult sync(Store& from, Store& to, const Filter& filter = {});

/// The trend of a parameter over its history: the per-sortie estimates (sortie_value, sigma) at
/// the sorties' mid times in days.
struct ParameterTrend {
  std::vector<ParameterHistory> rows;  // those with a sortie estimate
  std::vector<TrendPoint> points;      // t in days since the first row's start
  double t_origin_s = 0;               // the first row's start
  std::optional<Trend> trend;
  double mean_spacing_days = 0;
  // The sortie (counted on from the last, at the mean spacing) at which the trend line leaves
  // the latest reference +- tolerance, and that time; absent without a trend.
  std::optional<double> crossing_sortie, crossing_time_s;
  double reference = 0, tolerance = 0;  // the latest row's
  // The creep per sortie the test detects (TrendOptions power) within 10 and 30 sorties, at the
  // median sortie sigma of the history.
  double detectable_per_sortie_10 = 0, detectable_per_sortie_30 = 0;
};
ParameterTrend parameter_trend(const std::vector<ParameterHistory>& history, const TrendOptions& options = {});

/// The report's "Across sorties" section for the sortie in sortie_dir: each parameter of its
/// logs over this sensor's sorties up to this one (later ones are not shown, so that a report
/// written again later is the same), with the trend. A store that cannot be read gives a view
/// with the problem said, never an exception.
HistoryView history_for_report(const std::string& store_spec, const std::filesystem::path& sortie_dir,
                               const SortieLogs& logs, const TrendOptions& options = {});
/// The same for a sortie already read from its files (calmond has it from recording the sortie).
HistoryView history_for_report(const std::string& store_spec, const Sortie& sortie, const TrendOptions& options = {});

/// window_s + 2 ins.correlation_s of a configuration (see ReadOptions).
double estimate_spacing_s(const Config& config);

/// The database calmond uses when the configuration names none: history.sqlite in the log
/// directory.
std::string default_store(const std::filesystem::path& log_dir);
/// Whether a spec names a PostgreSQL server.
bool is_postgresql(const std::string& spec);

}  // namespace calmon::history
