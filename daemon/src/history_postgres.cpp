// The history store on a PostgreSQL server (libpq): the fleet's database. Parameters go as text
// (doubles with 17 significant digits, so they come back bit for bit: PostgreSQL 12+ prints
// float8 shortest-exact), statements one at a time with PQexecParams.
#include "calmon/history.hpp"

#include <libpq-fe.h>

#include <cstdio>
#include <regex>

namespace calmon::history {

namespace {

// The URL as it may be shown: a password in it is replaced by ***.
std::string redacted(const std::string& url) {
  static const std::regex user_password(R"(^(postgres(?:ql)?://[^:/@]*:)[^@]*@)");
  static const std::regex password_param(R"(([?&]password=)[^&]*)");
  return std::regex_replace(std::regex_replace(url, user_password, "$1***@"), password_param, "$1***");
}

// `?` placeholders (outside quotes) as $1, $2, ...
std::string numbered(const std::string& sql) {
  std::string out;
  out.reserve(sql.size() + 16);
  int n = 0;
  char quote = 0;
  for (const char c : sql) {
    if (quote) {
      if (c == quote) quote = 0;
      out += c;
    } else if (c == '\'' || c == '"') {
      quote = c;
      out += c;
    } else if (c == '?') {
      out += '$' + std::to_string(++n);
    } else {
      out += c;
    }
  }
  return out;
}

class PostgresStore final : public Store {
 public:
  explicit PostgresStore(const std::string& url) : Store(redacted(url)) {
    // A server that does not answer, or a link that dies mid-statement, must not hold calmond for
    // long: a connect timeout, TCP keepalives and a TCP user timeout (unacknowledged data), unless
    // the URL sets its own; and a statement timeout below.
    std::string conninfo = url;
    for (const char* p : {"connect_timeout=10", "keepalives=1", "keepalives_idle=10", "keepalives_interval=5",
                          "keepalives_count=3", "tcp_user_timeout=30000"}) {
      const std::string key = std::string(p).substr(0, std::string(p).find('=') + 1);
      if (url.find(key) != std::string::npos) continue;
      conninfo += conninfo.find('?') == std::string::npos ? '?' : '&';
      conninfo += p;
    }
    conn_ = PQconnectdb(conninfo.c_str());
    if (!conn_ || PQstatus(conn_) != CONNECTION_OK) {
      std::string why = conn_ ? PQerrorMessage(conn_) : "out of memory";
      while (!why.empty() && (why.back() == '\n' || why.back() == ' ')) why.pop_back();
      PQfinish(conn_);
      conn_ = nullptr;
      throw HistoryError(name() + ": cannot connect to the history database: " + why);
    }
    PQsetNoticeProcessor(conn_, [](void*, const char*) {}, nullptr);
    try {
      exec("SET statement_timeout = '60s'", {});
    } catch (...) {
      PQfinish(conn_);  // the destructor does not run for a constructor that throws
      conn_ = nullptr;
      throw;
    }
  }
  ~PostgresStore() override { PQfinish(conn_); }
  PostgresStore(const PostgresStore&) = delete;
  PostgresStore& operator=(const PostgresStore&) = delete;

  const char* backend() const override { return "postgresql"; }

  void exec(const std::string& sql, const std::vector<Value>& params) override { run(sql, params, nullptr); }
  Rows query(const std::string& sql, const std::vector<Value>& params) override {
    Rows rows;
    run(sql, params, &rows);
    return rows;
  }
  void begin() override { exec("BEGIN", {}); }

 private:
  void run(const std::string& sql, const std::vector<Value>& params, Rows* rows) {
    std::vector<std::string> text(params.size());
    std::vector<const char*> values(params.size(), nullptr);
    for (std::size_t i = 0; i < params.size(); ++i) {
      const Value& v = params[i];
      switch (v.kind) {
        case Value::Kind::null: continue;
        case Value::Kind::integer: text[i] = std::to_string(v.i); break;
        case Value::Kind::real: {
          char buf[32];
          std::snprintf(buf, sizeof buf, "%.17g", v.d);
          text[i] = buf;
          break;
        }
        case Value::Kind::text: text[i] = v.s; break;
      }
      values[i] = text[i].c_str();
    }
    const std::string q = numbered(sql);
    PGresult* res = PQexecParams(conn_, q.c_str(), static_cast<int>(params.size()), nullptr, values.data(), nullptr,
                                 nullptr, 0);
    struct Clear {
      PGresult* r;
      ~Clear() { PQclear(r); }
    } clear{res};
    const ExecStatusType st = res ? PQresultStatus(res) : PGRES_FATAL_ERROR;
    if (st != PGRES_COMMAND_OK && st != PGRES_TUPLES_OK) {
      std::string why = PQerrorMessage(conn_);
      while (!why.empty() && (why.back() == '\n' || why.back() == ' ')) why.pop_back();
      throw HistoryError(name() + ": \"" + sql.substr(0, 60) + "\" failed: " + why);
    }
    if (!rows || st != PGRES_TUPLES_OK) return;
    const int n = PQntuples(res), m = PQnfields(res);
    rows->cells.resize(static_cast<std::size_t>(n));
    for (int r = 0; r < n; ++r) {
      auto& row = rows->cells[static_cast<std::size_t>(r)];
      row.resize(static_cast<std::size_t>(m));
      for (int c = 0; c < m; ++c) {
        if (PQgetisnull(res, r, c)) continue;
        Rows::Cell& cell = row[static_cast<std::size_t>(c)];
        cell.null = false;
        cell.text.assign(PQgetvalue(res, r, c), static_cast<std::size_t>(PQgetlength(res, r, c)));
      }
    }
  }

  PGconn* conn_ = nullptr;
};

}  // namespace

std::unique_ptr<Store> open_postgresql(const std::string& url) { return std::make_unique<PostgresStore>(url); }

}  // namespace calmon::history
