// The history store on SQLite (libsqlite3): one file, WAL journal, foreign keys on, a busy
// timeout so that `calmon history` reading while calmond writes waits instead of failing.
#include "calmon/history.hpp"

#include <sqlite3.h>

#include <cmath>

namespace calmon::history {

namespace {

// The file's absolute, normal path: the same name however it was reached.
std::string display_name(const std::string& path) {
  if (path == ":memory:") return path;  // an in-memory database (tests, fuzzing)
  std::error_code ec;
  const std::filesystem::path p = std::filesystem::weakly_canonical(std::filesystem::absolute(path, ec), ec);
  return ec || p.empty() ? path : p.string();
}

class SqliteStore final : public Store {
 public:
  explicit SqliteStore(const std::string& path) : Store(display_name(path)) {
    std::error_code ec;
    const std::filesystem::path parent = std::filesystem::path(path).parent_path();
    if (!parent.empty()) std::filesystem::create_directories(parent, ec);
    if (sqlite3_open_v2(path.c_str(), &db_, SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE | SQLITE_OPEN_FULLMUTEX,
                        nullptr) != SQLITE_OK) {
      const std::string why = db_ ? sqlite3_errmsg(db_) : "out of memory";
      sqlite3_close(db_);
      db_ = nullptr;
      throw HistoryError(path + ": cannot open the history database: " + why);
    }
    sqlite3_busy_timeout(db_, 10'000);
    try {
      exec("PRAGMA journal_mode = WAL", {});
      exec("PRAGMA synchronous = FULL", {});
      exec("PRAGMA foreign_keys = ON", {});
    } catch (...) {
      sqlite3_close(db_);
      db_ = nullptr;
      throw;
    }
  }
  ~SqliteStore() override { sqlite3_close(db_); }
  SqliteStore(const SqliteStore&) = delete;
  SqliteStore& operator=(const SqliteStore&) = delete;

  const char* backend() const override { return "sqlite"; }

  void exec(const std::string& sql, const std::vector<Value>& params) override { run(sql, params, nullptr); }
  Rows query(const std::string& sql, const std::vector<Value>& params) override {
    Rows rows;
    run(sql, params, &rows);
    return rows;
  }
  void begin() override { exec("BEGIN IMMEDIATE", {}); }

 private:
  [[noreturn]] void fail(const std::string& what) const {
    throw HistoryError(name() + ": " + what + ": " + sqlite3_errmsg(db_));
  }

  // The statement's start, quoted, for a message (built by appending: g++ 12 warns falsely on
  // "literal" + std::string).
  static std::string quoted(const std::string& sql, const char* what) {
    std::string m(1, '"');
    m += sql.substr(0, 60);
    m += "\" ";
    m += what;
    return m;
  }

  void run(const std::string& sql, const std::vector<Value>& params, Rows* rows) {
    sqlite3_stmt* st = nullptr;
    if (sqlite3_prepare_v2(db_, sql.c_str(), static_cast<int>(sql.size()), &st, nullptr) != SQLITE_OK) {
      fail(quoted(sql, "cannot be prepared"));
    }
    struct Finalize {
      sqlite3_stmt* s;
      ~Finalize() { sqlite3_finalize(s); }
    } finalize{st};
    for (std::size_t i = 0; i < params.size(); ++i) {
      const int k = static_cast<int>(i + 1);
      const Value& v = params[i];
      int rc = SQLITE_OK;
      switch (v.kind) {
        case Value::Kind::null: rc = sqlite3_bind_null(st, k); break;
        case Value::Kind::integer: rc = sqlite3_bind_int64(st, k, v.i); break;
        case Value::Kind::real: rc = sqlite3_bind_double(st, k, v.d); break;
        case Value::Kind::text:
          rc = sqlite3_bind_text(st, k, v.s.data(), static_cast<int>(v.s.size()), SQLITE_TRANSIENT);
          break;
      }
      if (rc != SQLITE_OK) fail("cannot bind parameter " + std::to_string(k));
    }
    for (;;) {
      const int rc = sqlite3_step(st);
      if (rc == SQLITE_DONE) break;
      if (rc != SQLITE_ROW) fail(quoted(sql, "failed"));
      if (!rows) continue;
      const int n = sqlite3_column_count(st);
      auto& row = rows->cells.emplace_back(static_cast<std::size_t>(n));
      for (int c = 0; c < n; ++c) {
        Rows::Cell& cell = row[static_cast<std::size_t>(c)];
        switch (sqlite3_column_type(st, c)) {
          case SQLITE_NULL: break;
          case SQLITE_INTEGER:
            cell.null = false, cell.typed = true;
            cell.i = sqlite3_column_int64(st, c);
            cell.d = static_cast<double>(cell.i);
            cell.text = std::to_string(cell.i);
            break;
          case SQLITE_FLOAT:
            cell.null = false, cell.typed = true;
            cell.d = sqlite3_column_double(st, c);
            // Only a float within int64 is converted (1e308 in a damaged file is not).
            cell.i = std::isfinite(cell.d) && std::abs(cell.d) < 9.0e18 ? static_cast<std::int64_t>(cell.d) : 0;
            break;
          default: {
            cell.null = false;
            const auto* p = reinterpret_cast<const char*>(sqlite3_column_text(st, c));
            cell.text.assign(p ? p : "", static_cast<std::size_t>(sqlite3_column_bytes(st, c)));
          }
        }
      }
    }
  }

  sqlite3* db_ = nullptr;
};

}  // namespace

std::unique_ptr<Store> open_sqlite(const std::string& path) { return std::make_unique<SqliteStore>(path); }

}  // namespace calmon::history
