// The history store's portable part: the schema and its migrations, reading a sortie from its
// files, storing and querying, import, sync and trends. The backends (history_sqlite.cpp,
// history_postgres.cpp) only run SQL.
#include "calmon/history.hpp"

#include <unistd.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <ctime>
#include <fstream>
#include <limits>
#include <map>
#include <sstream>

namespace calmon::history {

namespace fs = std::filesystem;
using nlohmann::json;
using Value = Store::Value;

std::unique_ptr<Store> open_sqlite(const std::string& path);
std::unique_ptr<Store> open_postgresql(const std::string& url);

namespace {

// ---------------------------------------------------------------------------------------------
// The schema. Portable SQL (SQLite 3.24+ and PostgreSQL 10+): no auto-increment keys (sorties are
// keyed by sensor and sortie id), DOUBLE PRECISION, BIGINT, TEXT, booleans as 0/1. Each migration
// runs in its own transaction with its row in calmon_schema; never edit a released one, add one.
struct Migration {
  int version;
  const char* description;
  std::vector<const char*> statements;
};

const std::vector<Migration>& migrations() {
  static const std::vector<Migration> m = {
      {1,
       "sorties, their parameters, exclusions and alerts",
       {R"(CREATE TABLE sortie (
             sensor_id TEXT NOT NULL,
             sortie_id TEXT NOT NULL,
             start_time_s DOUBLE PRECISION NOT NULL,
             end_time_s DOUBLE PRECISION NOT NULL,
             closed INTEGER NOT NULL,
             blocks_used BIGINT NOT NULL,
             blocks_excluded BIGINT NOT NULL,
             returns_released BIGINT NOT NULL,
             estimates BIGINT NOT NULL,
             alerts_warning BIGINT NOT NULL,
             alerts_drift BIGINT NOT NULL,
             alerts_blind BIGINT NOT NULL,
             daemon_restarts BIGINT NOT NULL,
             summary_json TEXT,
             origin TEXT NOT NULL,
             recorded_at TEXT NOT NULL,
             PRIMARY KEY (sensor_id, sortie_id)))",
        R"(CREATE TABLE sortie_parameter (
             sensor_id TEXT NOT NULL,
             sortie_id TEXT NOT NULL,
             parameter TEXT NOT NULL,
             unit TEXT NOT NULL,
             final_value DOUBLE PRECISION,
             final_sigma DOUBLE PRECISION,
             final_state TEXT NOT NULL,
             reference DOUBLE PRECISION,
             tolerance DOUBLE PRECISION,
             sortie_value DOUBLE PRECISION,
             sortie_sigma DOUBLE PRECISION,
             windows_combined BIGINT NOT NULL,
             judged_share DOUBLE PRECISION NOT NULL,
             worst_statistic DOUBLE PRECISION,
             PRIMARY KEY (sensor_id, sortie_id, parameter),
             FOREIGN KEY (sensor_id, sortie_id) REFERENCES sortie (sensor_id, sortie_id) ON DELETE CASCADE))",
        R"(CREATE TABLE sortie_exclusion (
             sensor_id TEXT NOT NULL,
             sortie_id TEXT NOT NULL,
             reason TEXT NOT NULL,
             blocks BIGINT NOT NULL,
             PRIMARY KEY (sensor_id, sortie_id, reason),
             FOREIGN KEY (sensor_id, sortie_id) REFERENCES sortie (sensor_id, sortie_id) ON DELETE CASCADE))",
        R"(CREATE TABLE sortie_alert (
             sensor_id TEXT NOT NULL,
             sortie_id TEXT NOT NULL,
             seq BIGINT NOT NULL,
             time_s DOUBLE PRECISION NOT NULL,
             parameter TEXT NOT NULL,
             level TEXT NOT NULL,
             previous TEXT NOT NULL,
             estimate DOUBLE PRECISION,
             sigma DOUBLE PRECISION,
             message TEXT NOT NULL,
             PRIMARY KEY (sensor_id, sortie_id, seq),
             FOREIGN KEY (sensor_id, sortie_id) REFERENCES sortie (sensor_id, sortie_id) ON DELETE CASCADE))",
        "CREATE INDEX sortie_by_start ON sortie (start_time_s)"}},
      {2,
       "the thinned estimate series of each sortie, for the reports",
       {R"(CREATE TABLE estimate_series (
             sensor_id TEXT NOT NULL,
             sortie_id TEXT NOT NULL,
             parameter TEXT NOT NULL,
             time_s DOUBLE PRECISION NOT NULL,
             value DOUBLE PRECISION,
             sigma DOUBLE PRECISION,
             state TEXT NOT NULL,
             PRIMARY KEY (sensor_id, sortie_id, parameter, time_s),
             FOREIGN KEY (sensor_id, sortie_id) REFERENCES sortie (sensor_id, sortie_id) ON DELETE CASCADE))",
        "CREATE INDEX sortie_parameter_by_name ON sortie_parameter (parameter, sensor_id)"}},
  };
  return m;
}

std::string utc_now_text() {
  const std::time_t t = std::time(nullptr);
  std::tm tm{};
  gmtime_r(&t, &tm);
  char buf[32];
  std::strftime(buf, sizeof buf, "%Y-%m-%dT%H:%M:%SZ", &tm);
  return buf;
}

std::string host_name() {
  std::array<char, 256> buf{};
  if (gethostname(buf.data(), buf.size() - 1) != 0) return "unknown-host";
  return buf.data();
}

double num(const json& j, const char* key, double fallback = 0.0) {
  if (!j.is_object()) return fallback;
  const auto it = j.find(key);
  return it != j.end() && it->is_number() ? it->get<double>() : fallback;
}
// A count from a file that may be damaged or hostile: an integer, or a float that is one within
// int64's range; anything else is 0 (a float beyond int64 must never be converted).
std::int64_t integer_of(const json& v) {
  if (v.is_number_unsigned()) {
    const auto u = v.get<std::uint64_t>();
    return u > static_cast<std::uint64_t>(std::numeric_limits<std::int64_t>::max()) ? 0 : static_cast<std::int64_t>(u);
  }
  if (v.is_number_integer()) return v.get<std::int64_t>();
  if (v.is_number_float()) {
    const double d = v.get<double>();
    return std::isfinite(d) && std::abs(d) < 9.0e18 ? static_cast<std::int64_t>(d) : 0;
  }
  return 0;
}
std::int64_t count(const json& j, const char* key) {
  if (!j.is_object()) return 0;
  const auto it = j.find(key);
  return it != j.end() ? integer_of(*it) : 0;
}
std::string str(const json& j, const char* key) {
  if (!j.is_object()) return "";
  const auto it = j.find(key);
  return it != j.end() && it->is_string() ? it->get<std::string>() : "";
}
const json& member(const json& j, const char* key) {
  static const json empty = json::object();
  if (!j.is_object()) return empty;
  const auto it = j.find(key);
  return it != j.end() ? *it : empty;
}

bool judged_state(const std::string& s) { return s == "nominal" || s == "warning" || s == "drift"; }

// Inserts rows of ncols values, many per statement (one round trip per 100 rows to a server).
void insert_rows(Store& store, const std::string& table, std::size_t ncols, const std::vector<Value>& values) {
  constexpr std::size_t kRowsPerStatement = 100;
  const std::size_t rows = values.size() / ncols;
  std::string tuple = "(";
  for (std::size_t c = 0; c < ncols; ++c) tuple += c ? ",?" : "?";
  tuple += ")";
  for (std::size_t r0 = 0; r0 < rows; r0 += kRowsPerStatement) {
    const std::size_t r1 = std::min(rows, r0 + kRowsPerStatement);
    std::string sql = "INSERT INTO " + table + " VALUES ";
    for (std::size_t r = r0; r < r1; ++r) {
      if (r > r0) sql += ",";
      sql += tuple;
    }
    const auto first = values.begin() + static_cast<std::ptrdiff_t>(r0 * ncols);
    store.exec(sql, std::vector<Value>(first, first + static_cast<std::ptrdiff_t>((r1 - r0) * ncols)));
  }
}

std::string where_of(const Filter& f, std::vector<Value>& params, const std::string& prefix) {
  std::string w;
  const auto add = [&](const std::string& cond) { w += (w.empty() ? " WHERE " : " AND ") + cond; };
  if (!f.sensor_id.empty()) add(prefix + "sensor_id = ?"), params.emplace_back(f.sensor_id);
  if (f.since_time_s) add(prefix + "start_time_s >= ?"), params.emplace_back(*f.since_time_s);
  if (f.until_time_s) add(prefix + "start_time_s <= ?"), params.emplace_back(*f.until_time_s);
  return w;
}

constexpr const char* kSortieColumns =
    "sensor_id, sortie_id, start_time_s, end_time_s, closed, blocks_used, blocks_excluded, returns_released, "
    "estimates, alerts_warning, alerts_drift, alerts_blind, daemon_restarts, origin";

constexpr std::size_t kSortieColumnCount = 14;

// "a, b" with a prefix: "s.a, s.b" (the columns of a join).
std::string prefixed(const char* columns, const std::string& prefix) {
  std::string out, name;
  std::istringstream in(columns);
  while (std::getline(in, name, ',')) {
    const auto b = name.find_first_not_of(' ');
    if (!out.empty()) out += ", ";
    out += prefix + name.substr(b);
  }
  return out;
}

Sortie sortie_of_row(const Store::Rows& r, std::size_t i) {
  Sortie s;
  s.sensor_id = r.text(i, 0);
  s.sortie_id = r.text(i, 1);
  s.start_time_s = r.real(i, 2);
  s.end_time_s = r.real(i, 3);
  s.closed = r.integer(i, 4) != 0;
  s.blocks_used = r.integer(i, 5);
  s.blocks_excluded = r.integer(i, 6);
  s.returns_released = r.integer(i, 7);
  s.estimates = r.integer(i, 8);
  s.alerts_warning = r.integer(i, 9);
  s.alerts_drift = r.integer(i, 10);
  s.alerts_blind = r.integer(i, 11);
  s.daemon_restarts = r.integer(i, 12);
  s.origin = r.text(i, 13);
  return s;
}

constexpr const char* kParameterColumns =
    "parameter, unit, final_value, final_sigma, final_state, reference, tolerance, sortie_value, sortie_sigma, "
    "windows_combined, judged_share, worst_statistic";

Parameter parameter_of_row(const Store::Rows& r, std::size_t i, std::size_t c) {
  Parameter p;
  p.name = r.text(i, c + 0);
  p.unit = r.text(i, c + 1);
  p.final_value = r.optional_real(i, c + 2).value_or(NAN);
  p.final_sigma = r.optional_real(i, c + 3).value_or(NAN);
  p.final_state = r.text(i, c + 4);
  p.reference = r.optional_real(i, c + 5).value_or(NAN);
  p.tolerance = r.optional_real(i, c + 6).value_or(NAN);
  p.sortie_value = r.optional_real(i, c + 7);
  p.sortie_sigma = r.optional_real(i, c + 8);
  p.windows_combined = r.integer(i, c + 9);
  p.judged_share = r.real(i, c + 10);
  p.worst_statistic = r.optional_real(i, c + 11);
  return p;
}

}  // namespace

const char* to_string(PutResult r) {
  switch (r) {
    case PutResult::stored: return "stored";
    case PutResult::replaced: return "replaced";
    case PutResult::already_stored: return "already stored";
  }
  return "?";
}

bool is_postgresql(const std::string& spec) {
  return spec.rfind("postgresql://", 0) == 0 || spec.rfind("postgres://", 0) == 0;
}

double estimate_spacing_s(const Config& c) { return c.window_s + 2.0 * c.ins_correlation_s; }

std::string default_store(const fs::path& log_dir) { return (log_dir / "history.sqlite").string(); }

// ---------------------------------------------------------------------------------------------
// Values and rows.

SqlValue::SqlValue(double v) {
  if (std::isfinite(v)) kind = Kind::real, d = v;
}
SqlValue::SqlValue(const std::optional<double>& v) {
  if (v && std::isfinite(*v)) kind = Kind::real, d = *v;
}

std::string SqlRows::text(std::size_t row, std::size_t col) const {
  const Cell& c = cells[row][col];
  return c.null ? std::string() : c.text;
}
std::int64_t SqlRows::integer(std::size_t row, std::size_t col) const {
  const Cell& c = cells[row][col];
  if (c.null) return 0;
  if (c.typed) return c.i;
  return std::stoll(c.text);
}
double SqlRows::real(std::size_t row, std::size_t col) const {
  const Cell& c = cells[row][col];
  if (c.null) return 0.0;
  if (c.typed) return c.d;
  return std::strtod(c.text.c_str(), nullptr);
}
std::optional<double> SqlRows::optional_real(std::size_t row, std::size_t col) const {
  if (cells[row][col].null) return std::nullopt;
  return real(row, col);
}

// ---------------------------------------------------------------------------------------------
// The store.

std::unique_ptr<Store> Store::open(const std::string& spec, Mode mode) {
  if (spec.empty()) throw HistoryError("history: no database given");
  std::error_code ec;
  if (mode == Mode::existing && !is_postgresql(spec) && spec != ":memory:" && !fs::exists(spec, ec)) {
    throw HistoryError(spec + ": no history database there (calmond creates it when its first sortie closes; "
                       "`calmon history import LOG_DIR --db " + spec + "` builds it from sortie files)");
  }
  std::unique_ptr<Store> s = is_postgresql(spec) ? open_postgresql(spec) : open_sqlite(spec);
  s->migrate();
  return s;
}

int Store::latest_schema_version() { return migrations().back().version; }

int Store::schema_version() {
  const Rows r = query("SELECT MAX(version) FROM calmon_schema");
  return r.size() && !r.null(0, 0) ? static_cast<int>(r.integer(0, 0)) : 0;
}

void Store::migrate() {
  exec(R"(CREATE TABLE IF NOT EXISTS calmon_schema (
            version INTEGER PRIMARY KEY,
            description TEXT NOT NULL,
            applied_at TEXT NOT NULL))");
  const int have = schema_version();
  if (have > latest_schema_version()) {
    throw HistoryError(name_ + ": database schema version " + std::to_string(have) + " is newer than this calmon's (" +
                       std::to_string(latest_schema_version()) + "); upgrade calmon to write to it");
  }
  for (const Migration& m : migrations()) {
    if (m.version <= have) continue;
    begin();
    try {
      // Another process may have migrated meanwhile (the fleet server).
      const Rows done = query("SELECT version FROM calmon_schema WHERE version = ?", {m.version});
      if (done.size()) {
        exec("ROLLBACK");
        continue;
      }
      for (const char* sql : m.statements) exec(sql);
      exec("INSERT INTO calmon_schema (version, description, applied_at) VALUES (?, ?, ?)",
           {m.version, m.description, utc_now_text()});
      exec("COMMIT");
    } catch (const std::exception& e) {
      try {
        exec("ROLLBACK");
      } catch (...) {
      }
      throw HistoryError(name_ + ": migration to schema version " + std::to_string(m.version) + " failed: " + e.what());
    }
  }
}

Store::Presence Store::presence(const std::string& sensor_id, const std::string& sortie_id) {
  const Rows r = query("SELECT closed, estimates FROM sortie WHERE sensor_id = ? AND sortie_id = ?", {sensor_id, sortie_id});
  Presence p;
  if (!r.size()) return p;
  p.stored = true;
  p.closed = r.integer(0, 0) != 0;
  p.estimates = r.integer(0, 1);
  return p;
}

PutResult Store::put(const Sortie& s) {
  begin();
  try {
    const Presence have = presence(s.sensor_id, s.sortie_id);
    if (have.stored && (have.closed || (!s.closed && s.estimates <= have.estimates))) {
      exec("ROLLBACK");
      return PutResult::already_stored;
    }
    const std::vector<Value> key = {s.sensor_id, s.sortie_id};
    if (have.stored) {
      for (const char* t : {"estimate_series", "sortie_alert", "sortie_exclusion", "sortie_parameter", "sortie"}) {
        exec(std::string("DELETE FROM ") + t + " WHERE sensor_id = ? AND sortie_id = ?", key);
      }
    }
    exec(std::string("INSERT INTO sortie (") + kSortieColumns +
             ", summary_json, recorded_at) VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?)",
         {s.sensor_id, s.sortie_id, s.start_time_s, s.end_time_s, s.closed, s.blocks_used, s.blocks_excluded,
          s.returns_released, s.estimates, s.alerts_warning, s.alerts_drift, s.alerts_blind, s.daemon_restarts,
          s.origin, s.summary_json.empty() ? Value() : Value(s.summary_json), utc_now_text()});
    std::vector<Value> v;
    for (const Parameter& p : s.parameters) {
      v.insert(v.end(), {s.sensor_id, s.sortie_id, p.name, p.unit, p.final_value, p.final_sigma, p.final_state,
                         p.reference, p.tolerance, p.sortie_value, p.sortie_sigma, p.windows_combined, p.judged_share,
                         p.worst_statistic});
    }
    insert_rows(*this, "sortie_parameter (sensor_id, sortie_id, " + std::string(kParameterColumns) + ")", 14, v);
    v.clear();
    for (const auto& [reason, blocks] : s.excluded_by_reason) v.insert(v.end(), {s.sensor_id, s.sortie_id, reason, blocks});
    insert_rows(*this, "sortie_exclusion (sensor_id, sortie_id, reason, blocks)", 4, v);
    v.clear();
    std::int64_t seq = 0;
    for (const Alert& a : s.alerts) {
      v.insert(v.end(), {s.sensor_id, s.sortie_id, seq++, a.time_s, a.parameter, a.level, a.previous, a.estimate,
                         a.sigma, a.message});
    }
    insert_rows(*this,
                "sortie_alert (sensor_id, sortie_id, seq, time_s, parameter, level, previous, estimate, sigma, message)",
                10, v);
    v.clear();
    for (const SeriesPoint& p : s.series) {
      v.insert(v.end(), {s.sensor_id, s.sortie_id, p.parameter, p.time_s, p.value, p.sigma, p.state});
    }
    insert_rows(*this, "estimate_series (sensor_id, sortie_id, parameter, time_s, value, sigma, state)", 7, v);
    exec("COMMIT");
    return have.stored ? PutResult::replaced : PutResult::stored;
  } catch (const std::exception& e) {
    try {
      exec("ROLLBACK");
    } catch (...) {
    }
    throw HistoryError(name_ + ": sortie " + s.sensor_id + "/" + s.sortie_id + " not stored: " + e.what());
  }
}

std::vector<Sortie> Store::list(const Filter& filter) {
  std::vector<Value> params;
  const std::string w = where_of(filter, params, "");
  const Rows r = query(std::string("SELECT ") + kSortieColumns + " FROM sortie" + w +
                           " ORDER BY start_time_s, sensor_id, sortie_id",
                       params);
  std::vector<Sortie> out;
  out.reserve(r.size());
  for (std::size_t i = 0; i < r.size(); ++i) out.push_back(sortie_of_row(r, i));
  // The parameters and exclusions, one query each.
  std::vector<Value> p2;
  const std::string w2 = where_of(filter, p2, "s.");
  const Rows pr = query("SELECT p.sensor_id, p.sortie_id, " + prefixed(kParameterColumns, "p.") +
                            " FROM sortie_parameter p JOIN sortie s ON s.sensor_id = p.sensor_id AND "
                            "s.sortie_id = p.sortie_id" +
                            w2 + " ORDER BY p.sensor_id, p.sortie_id, p.parameter",
                        p2);
  const Rows er = query("SELECT e.sensor_id, e.sortie_id, e.reason, e.blocks FROM sortie_exclusion e JOIN sortie s ON "
                        "s.sensor_id = e.sensor_id AND s.sortie_id = e.sortie_id" +
                            w2 + " ORDER BY e.sensor_id, e.sortie_id, e.reason",
                        p2);
  std::map<std::pair<std::string, std::string>, Sortie*> by_key;
  for (Sortie& s : out) by_key[{s.sensor_id, s.sortie_id}] = &s;
  for (std::size_t i = 0; i < pr.size(); ++i) {
    const auto it = by_key.find({pr.text(i, 0), pr.text(i, 1)});
    if (it != by_key.end()) it->second->parameters.push_back(parameter_of_row(pr, i, 2));
  }
  for (std::size_t i = 0; i < er.size(); ++i) {
    const auto it = by_key.find({er.text(i, 0), er.text(i, 1)});
    if (it != by_key.end()) it->second->excluded_by_reason.emplace_back(er.text(i, 2), er.integer(i, 3));
  }
  return out;
}

std::optional<Sortie> Store::get(const std::string& sensor_id, const std::string& sortie_id) {
  const std::vector<Value> key = {sensor_id, sortie_id};
  const Rows r = query(std::string("SELECT ") + kSortieColumns + ", summary_json FROM sortie WHERE sensor_id = ? AND sortie_id = ?", key);
  if (!r.size()) return std::nullopt;
  Sortie s = sortie_of_row(r, 0);
  s.summary_json = r.text(0, 14);
  const Rows pr = query(std::string("SELECT ") + kParameterColumns +
                            " FROM sortie_parameter WHERE sensor_id = ? AND sortie_id = ? ORDER BY parameter",
                        key);
  for (std::size_t i = 0; i < pr.size(); ++i) s.parameters.push_back(parameter_of_row(pr, i, 0));
  const Rows er = query("SELECT reason, blocks FROM sortie_exclusion WHERE sensor_id = ? AND sortie_id = ? ORDER BY reason", key);
  for (std::size_t i = 0; i < er.size(); ++i) s.excluded_by_reason.emplace_back(er.text(i, 0), er.integer(i, 1));
  const Rows ar = query("SELECT time_s, parameter, level, previous, estimate, sigma, message FROM sortie_alert "
                        "WHERE sensor_id = ? AND sortie_id = ? ORDER BY seq",
                        key);
  for (std::size_t i = 0; i < ar.size(); ++i) {
    s.alerts.push_back({ar.real(i, 0), ar.text(i, 1), ar.text(i, 2), ar.text(i, 3), ar.text(i, 6),
                        ar.optional_real(i, 4), ar.optional_real(i, 5)});
  }
  const Rows sr = query("SELECT parameter, time_s, value, sigma, state FROM estimate_series "
                        "WHERE sensor_id = ? AND sortie_id = ? ORDER BY parameter, time_s",
                        key);
  for (std::size_t i = 0; i < sr.size(); ++i) {
    s.series.push_back({sr.text(i, 0), sr.real(i, 1), sr.optional_real(i, 2).value_or(NAN),
                        sr.optional_real(i, 3).value_or(NAN), sr.text(i, 4)});
  }
  return s;
}

std::vector<ParameterHistory> Store::parameter_history(const std::string& parameter, const Filter& filter) {
  std::vector<Value> params = {parameter};
  std::string w = where_of(filter, params, "s.");
  w = w.empty() ? " WHERE p.parameter = ?" : " WHERE p.parameter = ? AND" + w.substr(6);
  const Rows r = query("SELECT " + prefixed(kSortieColumns, "s.") + ", " + prefixed(kParameterColumns, "p.") +
                           " FROM sortie_parameter p JOIN sortie s ON s.sensor_id = p.sensor_id AND s.sortie_id = "
                           "p.sortie_id" +
                           w + " ORDER BY s.start_time_s, s.sensor_id, s.sortie_id",
                       params);
  std::vector<ParameterHistory> out;
  for (std::size_t i = 0; i < r.size(); ++i) {
    const Sortie s = sortie_of_row(r, i);
    out.push_back({s.sensor_id, s.sortie_id, s.start_time_s, s.end_time_s, s.closed, s.alerts_drift, s.alerts_warning,
                   parameter_of_row(r, i, kSortieColumnCount)});
  }
  return out;
}

// ---------------------------------------------------------------------------------------------
// A sortie from its files.

Sortie sortie_from_logs(const fs::path& dir_given, const SortieLogs& logs, const ReadOptions& options) {
  // "logs/lidar0/s1/" and "logs/lidar0/s1" alike: the ids are the last two names.
  fs::path dir = dir_given.lexically_normal();
  if (dir.filename().empty()) dir = dir.parent_path();
  if (logs.health.empty()) throw HistoryError((dir / "health.jsonl").string() + ": no estimate in the sortie's log");
  Sortie s;
  json summary;
  const fs::path summary_file = dir / "summary.json";
  if (fs::exists(summary_file)) {
    std::ifstream in(summary_file);
    std::stringstream buf;
    buf << in.rdbuf();
    summary = json::parse(buf.str(), nullptr, false);
    if (summary.is_discarded() || !summary.is_object()) {
      throw HistoryError(summary_file.string() + ": not a JSON object (a damaged summary; the logs are intact)");
    }
    s.closed = true;
    s.summary_json = summary.dump();
  }
  const json& first = logs.health.front();
  const json& last = logs.health.back();
  s.sortie_id = dir.filename().string();
  s.sensor_id = dir.parent_path().filename().string();
  if (s.closed) {
    s.sensor_id = str(summary, "sensor_id").empty() ? s.sensor_id : str(summary, "sensor_id");
    s.sortie_id = str(summary, "sortie_id").empty() ? s.sortie_id : str(summary, "sortie_id");
    s.start_time_s = num(summary, "start_time_s", num(first, "time_s"));
    s.end_time_s = num(summary, "end_time_s", num(last, "time_s"));
    const json& cov = member(summary, "coverage");
    s.blocks_used = count(cov, "blocks_used");
    s.blocks_excluded = count(cov, "blocks_excluded");
    s.returns_released = count(cov, "returns_released");
    for (const auto& [reason, n] : member(cov, "excluded_by_reason").items()) {
      if (n.is_number()) s.excluded_by_reason.emplace_back(reason, integer_of(n));
    }
    const json& al = member(summary, "alerts");
    s.alerts_warning = count(al, "warning");
    s.alerts_drift = count(al, "drift");
    s.alerts_blind = count(al, "blind");
    s.daemon_restarts = count(summary, "daemon_restarts");
  } else {
    s.start_time_s = num(first, "time_s");
    s.end_time_s = num(last, "time_s");
    const json& sb = member(last, "sortie_blocks");
    s.blocks_used = count(sb, "used");
    s.blocks_excluded = count(sb, "excluded");
    for (const auto& [reason, n] : member(sb, "excluded_by_reason").items()) {
      if (n.is_number()) s.excluded_by_reason.emplace_back(reason, integer_of(n));
    }
    for (const json& a : logs.alerts) {
      const std::string level = str(a, "level");
      s.alerts_warning += level == "warning";
      s.alerts_drift += level == "drift";
      s.alerts_blind += level == "blind";
    }
  }
  // Times the schema requires: from the summary, else the logs, else 0 (never NaN or infinite).
  const auto finite_or = [](double v, double fallback) { return std::isfinite(v) ? v : fallback; };
  s.start_time_s = finite_or(s.start_time_s, finite_or(num(first, "time_s"), 0.0));
  s.end_time_s = finite_or(s.end_time_s, finite_or(num(last, "time_s"), s.start_time_s));
  s.estimates = static_cast<std::int64_t>(logs.health.size());
  for (const json& a : logs.alerts) {
    Alert x;
    x.time_s = num(a, "time_s");
    if (!std::isfinite(x.time_s)) x.time_s = 0.0;
    x.parameter = str(a, "parameter");
    x.level = str(a, "level");
    x.previous = str(a, "previous");
    x.message = str(a, "message");
    if (a.contains("estimate") && a["estimate"].is_number()) x.estimate = a["estimate"].get<double>();
    if (a.contains("sigma") && a["sigma"].is_number()) x.sigma = a["sigma"].get<double>();
    s.alerts.push_back(std::move(x));
  }
  const double spacing_s = num(summary, "estimate_spacing_s", options.estimate_spacing_s);

  // Per parameter of the last estimate: final values, the judged windows, the thinned series.
  const json& final_estimate = member(summary, "final_estimate");
  for (const auto& [name, lastp] : member(last, "parameters").items()) {
    Parameter p;
    p.name = name;
    p.unit = str(lastp, "unit");
    p.reference = num(lastp, "reference", NAN);
    p.tolerance = num(lastp, "tolerance", NAN);
    const json& fe = member(final_estimate, name.c_str());
    const json& fin = fe.empty() ? lastp : fe;
    p.final_value = num(fin, "value", NAN);
    p.final_sigma = num(fin, "sigma", NAN);
    p.final_state = str(fin, "state");
    std::vector<TrendPoint> windows;
    std::size_t judged_lines = 0;
    double next_series_t = -INFINITY, last_series_t = -INFINITY, worst = 0;
    bool any_worst = false;
    for (std::size_t i = 0; i < logs.health.size(); ++i) {
      const json& h = logs.health[i];
      const json& hp = member(member(h, "parameters"), name.c_str());
      if (hp.empty()) continue;
      const double t = num(h, "time_s", NAN);
      const std::string state = str(hp, "state");
      const double value = num(hp, "value", NAN), sigma = num(hp, "sigma", NAN);
      if (judged_state(state)) {
        ++judged_lines;
        windows.push_back({t, value, sigma});
        const double stat = num(hp, "statistic", 0.0);
        if (!any_worst || std::abs(stat) > std::abs(worst)) worst = stat, any_worst = true;
      }
      // Times strictly increasing (a damaged or concatenated log may repeat or reverse them).
      if (std::isfinite(t) && t > last_series_t && (t >= next_series_t || i + 1 == logs.health.size())) {
        s.series.push_back({name, t, value, sigma, state});
        next_series_t = t + options.series_interval_s;
        last_series_t = t;
      }
    }
    p.judged_share = static_cast<double>(judged_lines) / static_cast<double>(logs.health.size());
    if (any_worst) p.worst_statistic = worst;
    std::size_t used = 0;
    if (const auto c = combine_window_estimates(windows, spacing_s, &used)) p.sortie_value = c->value, p.sortie_sigma = c->sigma;
    p.windows_combined = static_cast<std::int64_t>(used);
    s.parameters.push_back(std::move(p));
  }
  std::error_code ec;
  s.origin = host_name() + ":" + fs::absolute(dir, ec).string();
  return s;
}

Sortie sortie_from_dir(const fs::path& dir, const ReadOptions& options) {
  SortieLogs logs;
  try {
    logs = read_sortie_logs(dir);
  } catch (const std::exception& e) {
    throw HistoryError(e.what());
  }
  return sortie_from_logs(dir, logs, options);
}

// ---------------------------------------------------------------------------------------------
// Import and sync.

ImportResult import_log_dir(Store& store, const fs::path& log_dir, const std::string& sensor_id, const std::string& skip,
                            const ReadOptions& options) {
  ImportResult r;
  std::error_code ec;
  if (!fs::is_directory(log_dir, ec)) throw HistoryError(log_dir.string() + ": not a directory");
  std::vector<fs::path> dirs;
  for (const auto& sensor : fs::directory_iterator(log_dir, ec)) {
    if (!sensor.is_directory()) continue;
    if (!sensor_id.empty() && sensor.path().filename() != sensor_id) continue;
    for (const auto& sortie : fs::directory_iterator(sensor.path(), ec)) {
      if (sortie.is_directory() && fs::exists(sortie.path() / "health.jsonl")) dirs.push_back(sortie.path());
    }
  }
  std::sort(dirs.begin(), dirs.end());
  for (const fs::path& d : dirs) {
    if (!skip.empty() && d.filename() == skip) continue;
    // A closed sortie already stored as closed is not read again.
    const Store::Presence have = store.presence(d.parent_path().filename().string(), d.filename().string());
    if (have.stored && have.closed) {
      ++r.already_stored;
      continue;
    }
    std::optional<Sortie> s;
    try {
      s = sortie_from_dir(d, options);
    } catch (const std::exception& e) {
      // A sortie that cannot be read is named and skipped.
      ++r.unreadable;
      r.problems.push_back(d.string() + ": " + e.what());
      continue;
    }
    try {
      switch (store.put(*s)) {
        case PutResult::stored: ++r.stored; break;
        case PutResult::replaced: ++r.replaced; break;
        case PutResult::already_stored: ++r.already_stored; break;
      }
    } catch (const HistoryError& e) {
      // Named and skipped: one sortie the database refuses never stops the others.
      ++r.unreadable;
      r.problems.push_back(d.string() + ": " + e.what());
    }
  }
  return r;
}

SyncResult sync(Store& from, Store& to, const Filter& filter) {
  SyncResult r;
  for (const Sortie& head : from.list(filter)) {
    const Store::Presence have = to.presence(head.sensor_id, head.sortie_id);
    if (have.stored && (have.closed || (!head.closed && head.estimates <= have.estimates))) {
      ++r.already_stored;
      continue;
    }
    const std::optional<Sortie> full = from.get(head.sensor_id, head.sortie_id);
    if (!full) continue;  // removed meanwhile
    switch (to.put(*full)) {
      case PutResult::stored: ++r.stored; break;
      case PutResult::replaced: ++r.replaced; break;
      case PutResult::already_stored: ++r.already_stored; break;
    }
  }
  return r;
}

// ---------------------------------------------------------------------------------------------
// Trends.

ParameterTrend parameter_trend(const std::vector<ParameterHistory>& history, const TrendOptions& options) {
  ParameterTrend pt;
  for (const ParameterHistory& h : history) {
    if (h.parameter.sortie_value && h.parameter.sortie_sigma && *h.parameter.sortie_sigma > 0) pt.rows.push_back(h);
  }
  if (pt.rows.empty()) return pt;
  pt.t_origin_s = pt.rows.front().start_time_s;
  std::vector<double> sigmas;
  for (const ParameterHistory& h : pt.rows) {
    const double mid = 0.5 * (h.start_time_s + h.end_time_s);
    pt.points.push_back({(mid - pt.t_origin_s) / 86400.0, *h.parameter.sortie_value, *h.parameter.sortie_sigma});
    sigmas.push_back(*h.parameter.sortie_sigma);
  }
  pt.reference = pt.rows.back().parameter.reference;
  pt.tolerance = pt.rows.back().parameter.tolerance;
  std::nth_element(sigmas.begin(), sigmas.begin() + static_cast<std::ptrdiff_t>(sigmas.size() / 2), sigmas.end());
  const double median_sigma = sigmas[sigmas.size() / 2];
  pt.detectable_per_sortie_10 = detectable_slope(10, median_sigma, 1.0, options);
  pt.detectable_per_sortie_30 = detectable_slope(30, median_sigma, 1.0, options);
  pt.trend = fit_trend(pt.points, options);
  if (pt.points.size() > 1) {
    pt.mean_spacing_days = (pt.points.back().t - pt.points.front().t) / static_cast<double>(pt.points.size() - 1);
  }
  if (pt.trend && std::isfinite(pt.reference) && std::isfinite(pt.tolerance) && pt.mean_spacing_days > 0) {
    const double t_last = pt.points.back().t;
    if (const auto tc = tolerance_crossing(*pt.trend, pt.reference, pt.tolerance, t_last)) {
      pt.crossing_time_s = pt.t_origin_s + *tc * 86400.0;
      pt.crossing_sortie = static_cast<double>(pt.points.size()) + (*tc - t_last) / pt.mean_spacing_days;
    }
  }
  return pt;
}

HistoryView history_for_report(const std::string& store_spec, const fs::path& sortie_dir, const SortieLogs& logs,
                               const TrendOptions& options) {
  try {
    return history_for_report(store_spec, sortie_from_logs(sortie_dir, logs), options);
  } catch (const std::exception& e) {
    HistoryView v;
    v.problem = e.what();
    return v;
  }
}

HistoryView history_for_report(const std::string& store_spec, const Sortie& me, const TrendOptions& options) {
  HistoryView v;
  try {
    const auto store = Store::open(store_spec, Store::Mode::existing);
    v.store = store->name();
    Filter f;
    f.sensor_id = me.sensor_id;
    f.until_time_s = me.start_time_s;
    for (const Parameter& p : me.parameters) {
      const ParameterTrend pt = parameter_trend(store->parameter_history(p.name, f), options);
      HistoryView::Parameter hp;
      hp.name = p.name;
      hp.unit = p.unit;
      hp.reference = pt.rows.empty() ? p.reference : pt.reference;
      hp.tolerance = pt.rows.empty() ? p.tolerance : pt.tolerance;
      for (std::size_t i = 0; i < pt.rows.size(); ++i) {
        const ParameterHistory& r = pt.rows[i];
        hp.sorties.push_back({r.sortie_id, 0.5 * (r.start_time_s + r.end_time_s), *r.parameter.sortie_value,
                              *r.parameter.sortie_sigma, r.sortie_id == me.sortie_id});
      }
      if (pt.trend) {
        const Trend& t = *pt.trend;
        hp.has_trend = true;
        hp.trend_t0_s = pt.t_origin_s + t.t0 * 86400.0;
        hp.trend_intercept = t.intercept;
        hp.trend_slope_per_day = t.slope;
        hp.trend_sigma_slope_per_day = t.sigma_slope;
        hp.trend_statistic = t.statistic;
        hp.trend_critical = t.critical;
        hp.creep = t.creep;
      }
      v.parameters.push_back(std::move(hp));
    }
  } catch (const std::exception& e) {
    v.problem = e.what();
  }
  return v;
}

}  // namespace calmon::history
