// The history store across sorties (SQLite; the HistoryStore tests run again against a real
// PostgreSQL server as test_history_postgresql: tests/with_postgresql.sh starts one and sets
// CALMON_TEST_POSTGRESQL_URL), the trend and its creep test, and a campaign of sorties through
// the real monitor.
#include "calmon/history.hpp"
#include "calmon/sortie_log.hpp"
#include "calmon/statistics.hpp"
#include "calmon/trend.hpp"

#include "calmon/config.hpp"
#include "calmon/monitor.hpp"
#include "calmon/simulator.hpp"
#include "calmon/sortie_record.hpp"

#include <Eigen/Dense>
#include <gtest/gtest.h>
#include <unistd.h>

#include <libpq-fe.h>

#include <cmath>
#include <cstdlib>
#include <fstream>
#include <random>

namespace calmon {
namespace {

namespace fs = std::filesystem;
using namespace history;
using nlohmann::json;

struct TempDir {
  fs::path path;
  explicit TempDir(const std::string& tag)
      : path(fs::temp_directory_path() / ("calmon_test_history_" + tag + "_" + std::to_string(::getpid()))) {
    fs::remove_all(path);
    fs::create_directories(path);
  }
  ~TempDir() { fs::remove_all(path); }
};

// A store for one test: the test server's database emptied when CALMON_TEST_POSTGRESQL_URL names
// one, else a new SQLite file.
std::string fresh_store_spec(const TempDir& d) {
  const char* url = std::getenv("CALMON_TEST_POSTGRESQL_URL");
  if (url == nullptr || *url == '\0') return (d.path / "history.sqlite").string();
  PGconn* c = PQconnectdb(url);
  if (PQstatus(c) != CONNECTION_OK) throw std::runtime_error(std::string("test server: ") + PQerrorMessage(c));
  PQclear(PQexec(c, "SET client_min_messages = warning"));
  PGresult* r = PQexec(c, "DROP SCHEMA public CASCADE; CREATE SCHEMA public");
  const bool ok = PQresultStatus(r) == PGRES_COMMAND_OK;
  PQclear(r);
  PQfinish(c);
  if (!ok) throw std::runtime_error("test server: cannot empty the database");
  return url;
}

json parameter_json(double value, double sigma, const std::string& state, double tolerance = 0.005) {
  return {{"value", value}, {"sigma", sigma}, {"state", state},  {"unit", "deg"},
          {"reference", 0.0}, {"tolerance", tolerance}, {"statistic", (std::abs(value) - tolerance) / sigma}};
}

// A sortie's files as calmond writes them (SortieLog): one health line per second, roll judged
// from the 10th on, yaw never; summary.json when closed.
struct FakeSortie {
  std::string sensor = "lidar0", id;
  double start_s = 1.4e9;
  int seconds = 300;
  double roll = 0.001, roll_sigma = 0.002;
  bool closed = true;
};

fs::path write_sortie(const fs::path& log_dir, const FakeSortie& f) {
  SortieLog log(log_dir, f.sensor, f.id, 120.0);
  std::mt19937_64 rng(std::hash<std::string>{}(f.id));
  std::normal_distribution<double> g(0.0, 1.0);
  for (int i = 0; i < f.seconds; ++i) {
    const double t = f.start_s + i + 1;
    const std::string st = i < 10 ? "unobservable" : "nominal";
    EXPECT_TRUE(log.health({{"time_s", t},
                            {"sortie_blocks", {{"used", i + 1}, {"excluded", 0}, {"excluded_by_reason", {{"rough_surface", 0}}}}},
                            {"parameters",
                             {{"boresight_roll", parameter_json(f.roll + f.roll_sigma * g(rng), f.roll_sigma, st)},
                              {"boresight_yaw", parameter_json(-2.0, 0.5, "unobservable", 0.05)}}}}));
  }
  json alert = {{"time_s", f.start_s + 11}, {"parameter", "boresight_roll"}, {"level", "nominal"},
                {"previous", "unobservable"}, {"estimate", f.roll}, {"sigma", f.roll_sigma},
                {"message", "boresight_roll nominal: it's \"quoted\"; DROP TABLE sortie; --"}};
  EXPECT_TRUE(log.alert(alert));
  if (f.closed) {
    json s = {{"sensor_id", f.sensor},
              {"sortie_id", f.id},
              {"start_time_s", f.start_s},
              {"end_time_s", f.start_s + f.seconds},
              {"window_s", 60.0},
              {"estimate_spacing_s", 60.0},
              {"coverage", {{"blocks_used", f.seconds - 3}, {"blocks_excluded", 3},
                            {"excluded_by_reason", {{"rough_surface", 2}, {"too_few_returns", 1}}},
                            {"returns_released", 1234567}}},
              {"alerts", {{"count", 1}, {"drift", 0}, {"warning", 0}, {"blind", 0}, {"list", {alert}}}},
              {"final_estimate",
               {{"boresight_roll", {{"value", f.roll}, {"sigma", f.roll_sigma}, {"unit", "deg"}, {"state", "nominal"}}},
                {"boresight_yaw", {{"value", -2.0}, {"sigma", 0.5}, {"unit", "deg"}, {"state", "unobservable"}}}}},
              {"daemon_restarts", 1}};
    EXPECT_TRUE(log.close(s));
  }
  return log.dir();
}

void expect_same(const Sortie& a, const Sortie& b) {
  EXPECT_EQ(a.sensor_id, b.sensor_id);
  EXPECT_EQ(a.sortie_id, b.sortie_id);
  // Doubles come back bit for bit (SQLite REAL; PostgreSQL float8 through 17-digit text).
  EXPECT_EQ(a.start_time_s, b.start_time_s);
  EXPECT_EQ(a.end_time_s, b.end_time_s);
  EXPECT_EQ(a.closed, b.closed);
  EXPECT_EQ(a.blocks_used, b.blocks_used);
  EXPECT_EQ(a.blocks_excluded, b.blocks_excluded);
  EXPECT_EQ(a.returns_released, b.returns_released);
  EXPECT_EQ(a.estimates, b.estimates);
  EXPECT_EQ(a.alerts_drift, b.alerts_drift);
  EXPECT_EQ(a.daemon_restarts, b.daemon_restarts);
  EXPECT_EQ(a.origin, b.origin);
  EXPECT_EQ(a.summary_json, b.summary_json);
  auto ex_a = a.excluded_by_reason, ex_b = b.excluded_by_reason;
  std::sort(ex_a.begin(), ex_a.end());
  std::sort(ex_b.begin(), ex_b.end());
  EXPECT_EQ(ex_a, ex_b);
  ASSERT_EQ(a.parameters.size(), b.parameters.size());
  for (std::size_t i = 0; i < a.parameters.size(); ++i) {
    const Parameter &p = a.parameters[i], &q = b.parameters[i];
    EXPECT_EQ(p.name, q.name);
    EXPECT_EQ(p.unit, q.unit);
    EXPECT_EQ(p.final_value, q.final_value);
    EXPECT_EQ(p.final_sigma, q.final_sigma);
    EXPECT_EQ(p.final_state, q.final_state);
    EXPECT_EQ(p.reference, q.reference);
    EXPECT_EQ(p.tolerance, q.tolerance);
    EXPECT_EQ(p.sortie_value, q.sortie_value);
    EXPECT_EQ(p.sortie_sigma, q.sortie_sigma);
    EXPECT_EQ(p.windows_combined, q.windows_combined);
    EXPECT_EQ(p.judged_share, q.judged_share);
    EXPECT_EQ(p.worst_statistic, q.worst_statistic);
  }
  ASSERT_EQ(a.alerts.size(), b.alerts.size());
  for (std::size_t i = 0; i < a.alerts.size(); ++i) {
    EXPECT_EQ(a.alerts[i].time_s, b.alerts[i].time_s);
    EXPECT_EQ(a.alerts[i].message, b.alerts[i].message);
    EXPECT_EQ(a.alerts[i].estimate, b.alerts[i].estimate);
  }
  ASSERT_EQ(a.series.size(), b.series.size());
  // get() orders the series by parameter and time; sortie_from_logs writes them so too.
  for (std::size_t i = 0; i < a.series.size(); ++i) {
    EXPECT_EQ(a.series[i].parameter, b.series[i].parameter);
    EXPECT_EQ(a.series[i].time_s, b.series[i].time_s);
    EXPECT_EQ(a.series[i].value, b.series[i].value);
    EXPECT_EQ(a.series[i].state, b.series[i].state);
  }
}

std::int64_t count_rows(Store& s, const std::string& table) {
  const Store::Rows r = s.query("SELECT COUNT(*) FROM " + table);
  return r.integer(0, 0);
}

TEST(HistoryStore, ASortieRoundTripsThroughTheDatabaseExactly) {
  TempDir d("roundtrip");
  const fs::path dir = write_sortie(d.path / "logs", {.id = "s1"});
  const Sortie s = sortie_from_dir(dir);
  EXPECT_TRUE(s.closed);
  EXPECT_EQ(s.estimates, 300);
  EXPECT_EQ(s.blocks_excluded, 3);
  ASSERT_EQ(s.parameters.size(), 2u);
  // Roll judged in 290 of 300 lines; its sortie estimate combines windows 60 s apart: 5 of them.
  const Parameter& roll = s.parameters[0];
  EXPECT_EQ(roll.name, "boresight_roll");
  EXPECT_DOUBLE_EQ(roll.judged_share, 290.0 / 300.0);
  EXPECT_EQ(roll.windows_combined, 5);
  ASSERT_TRUE(roll.sortie_sigma);
  // Five independent windows of sigma 0.002: 0.002 / sqrt(5), widened only by excess scatter.
  EXPECT_GE(*roll.sortie_sigma, 0.002 / std::sqrt(5.0) * (1 - 1e-12));
  EXPECT_LT(*roll.sortie_sigma, 0.002 / std::sqrt(5.0) * 3.0);
  EXPECT_FALSE(s.parameters[1].sortie_value) << "yaw was never judged";
  // Series thinned to 10 s: t = 1, 11, ..., 291 and the last line (300): 31 points per parameter.
  EXPECT_EQ(std::count_if(s.series.begin(), s.series.end(), [](const SeriesPoint& p) { return p.parameter == "boresight_roll"; }), 31);

  const std::string spec = fresh_store_spec(d);
  {
    const auto store = Store::open(spec);
    EXPECT_EQ(store->schema_version(), Store::latest_schema_version());
    EXPECT_EQ(store->put(s), PutResult::stored);
  }
  const auto store = Store::open(spec);  // reopened: nothing migrated twice
  EXPECT_EQ(store->schema_version(), Store::latest_schema_version());
  EXPECT_EQ(count_rows(*store, "calmon_schema"), Store::latest_schema_version());
  const auto back = store->get("lidar0", "s1");
  ASSERT_TRUE(back);
  expect_same(s, *back);
  EXPECT_NE(back->alerts[0].message.find("DROP TABLE"), std::string::npos) << "text is bound, never spliced into SQL";
  const auto listed = store->list();
  ASSERT_EQ(listed.size(), 1u);
  EXPECT_EQ(listed[0].parameters.size(), 2u);
  EXPECT_EQ(listed[0].excluded_by_reason.size(), 2u);
  EXPECT_FALSE(store->get("lidar0", "nope"));
  const char* server = std::getenv("CALMON_TEST_POSTGRESQL_URL");
  EXPECT_STREQ(store->backend(), server && *server ? "postgresql" : "sqlite") << "the store the test meant";
  if (std::string(store->backend()) == "sqlite") {
    EXPECT_EQ(store->query("PRAGMA journal_mode").text(0, 0), "wal");
  }
}

TEST(HistoryStore, ImportIsIdempotentAndAnUnclosedSortieIsReplacedOnceClosed) {
  TempDir d("import");
  const fs::path logs = d.path / "logs";
  write_sortie(logs, {.id = "a", .start_s = 1.4e9});
  write_sortie(logs, {.id = "b", .start_s = 1.4e9 + 86400});
  write_sortie(logs, {.id = "c", .start_s = 1.4e9 + 2 * 86400, .closed = false});
  fs::create_directories(logs / "lidar0" / "empty");
  std::ofstream(logs / "lidar0" / "empty" / "health.jsonl") << "{\"time_s\": 1";  // a cut line only
  const auto store = Store::open(fresh_store_spec(d));
  const ImportResult r1 = import_log_dir(*store, logs);
  EXPECT_EQ(r1.stored, 3u);
  EXPECT_EQ(r1.unreadable, 1u);
  ASSERT_EQ(r1.problems.size(), 1u);
  EXPECT_NE(r1.problems[0].find("empty"), std::string::npos) << r1.problems[0];
  const std::int64_t series = count_rows(*store, "estimate_series"), alerts = count_rows(*store, "sortie_alert");
  const ImportResult r2 = import_log_dir(*store, logs);
  EXPECT_EQ(r2.stored, 0u);
  EXPECT_EQ(r2.replaced, 0u);
  EXPECT_EQ(r2.already_stored, 3u);
  EXPECT_EQ(count_rows(*store, "sortie"), 3);
  EXPECT_EQ(count_rows(*store, "estimate_series"), series);
  EXPECT_EQ(count_rows(*store, "sortie_alert"), alerts);
  EXPECT_FALSE(store->presence("lidar0", "c").closed);
  // The daemon continues "c" and closes it: the complete record replaces the partial one.
  write_sortie(logs, {.id = "c", .start_s = 1.4e9 + 2 * 86400, .seconds = 400});
  const ImportResult r3 = import_log_dir(*store, logs);
  EXPECT_EQ(r3.replaced, 1u);
  EXPECT_EQ(r3.already_stored, 2u);
  const auto c = store->get("lidar0", "c");
  ASSERT_TRUE(c);
  EXPECT_TRUE(c->closed);
  EXPECT_EQ(c->estimates, 700);  // 300 before the restart and 400 after, in one health.jsonl
  EXPECT_EQ(count_rows(*store, "sortie"), 3);
  // Filters.
  Filter since;
  since.sensor_id = "lidar0";
  since.since_time_s = 1.4e9 + 3600;
  EXPECT_EQ(store->list(since).size(), 2u);
  Filter other;
  other.sensor_id = "other";
  EXPECT_EQ(store->list(other).size(), 0u);
  Filter until;
  until.until_time_s = 1.4e9 + 86400;
  EXPECT_EQ(store->parameter_history("boresight_roll", until).size(), 2u);
}

TEST(HistoryStore, ASortieClosedButNeverRecordedIsImportedAtTheNextStart) {
  // calmond writes summary.json, then the database; a crash (or a database that is down) in
  // between leaves the sortie in its files only. The next start imports it (import_log_dir over
  // the sensor's directory, as calmond does), and the record equals the one the close would
  // have written.
  TempDir d("crash");
  const fs::path logs = d.path / "logs";
  const std::string spec = fresh_store_spec(d);
  const fs::path first = write_sortie(logs, {.id = "recorded"});
  Store::open(spec)->put(sortie_from_dir(first));
  const fs::path lost = write_sortie(logs, {.id = "crashed", .start_s = 1.4e9 + 86400});
  const Sortie expected = sortie_from_dir(lost);
  {
    const auto store = Store::open(spec);  // "restart"
    const ImportResult r = import_log_dir(*store, logs, "lidar0");
    EXPECT_EQ(r.stored, 1u);
    EXPECT_EQ(r.already_stored, 1u);
  }
  const auto back = Store::open(spec)->get("lidar0", "crashed");
  ASSERT_TRUE(back);
  expect_same(expected, *back);
}

TEST(HistoryStore, MigratesAnOlderDatabaseAndRefusesANewerOne) {
  TempDir d("migrate");
  const std::string spec = fresh_store_spec(d);
  const fs::path dir = write_sortie(d.path / "logs", {.id = "old"});
  {
    // A version 1 database with a sortie in it: what calmon wrote before the series table.
    const auto store = Store::open(spec);
    Sortie s = sortie_from_dir(dir);
    s.series.clear();
    store->put(s);
    store->exec("DROP TABLE estimate_series");
    store->exec("DROP INDEX sortie_parameter_by_name");
    store->exec("DELETE FROM calmon_schema WHERE version = 2");
    EXPECT_EQ(store->schema_version(), 1);
  }
  {
    const auto store = Store::open(spec);
    EXPECT_EQ(store->schema_version(), 2);
    const auto old = store->get("lidar0", "old");
    ASSERT_TRUE(old) << "the sortie of version 1 is kept";
    EXPECT_TRUE(old->series.empty());
    EXPECT_EQ(old->parameters.size(), 2u);
    write_sortie(d.path / "logs", {.id = "new", .start_s = 1.5e9});
    EXPECT_EQ(store->put(sortie_from_dir(d.path / "logs" / "lidar0" / "new")), PutResult::stored);
    EXPECT_GT(count_rows(*store, "estimate_series"), 0);
    store->exec("INSERT INTO calmon_schema (version, description, applied_at) VALUES (99, 'future', 'x')");
  }
  try {
    Store::open(spec);
    ADD_FAILURE() << "a database of a newer calmon was opened";
  } catch (const HistoryError& e) {
    EXPECT_NE(std::string(e.what()).find("schema version 99 is newer"), std::string::npos) << e.what();
  }
}

TEST(HistoryStore, SyncCopiesEverySortieOnceAndAFailingStoreIsNamed) {
  TempDir d("sync");
  const fs::path logs = d.path / "logs";
  const auto id_of = [](int i) {
    std::string id(1, 's');
    id += std::to_string(i);
    return id;
  };
  for (int i = 0; i < 4; ++i) write_sortie(logs, {.id = id_of(i), .start_s = 1.4e9 + i * 86400.0});
  // The laptop's SQLite, synced to the test's store (the fleet server under PostgreSQL).
  const auto laptop = Store::open((d.path / "laptop.sqlite").string());
  import_log_dir(*laptop, logs);
  const auto fleet = Store::open(fresh_store_spec(d));
  const SyncResult r1 = sync(*laptop, *fleet);
  EXPECT_EQ(r1.stored, 4u);
  const SyncResult r2 = sync(*laptop, *fleet);
  EXPECT_EQ(r2.stored, 0u);
  EXPECT_EQ(r2.already_stored, 4u);
  for (int i = 0; i < 4; ++i) {
    const std::string id = id_of(i);
    expect_same(*laptop->get("lidar0", id), *fleet->get("lidar0", id));
  }
  try {
    Store::open("/proc/calmon-no-such-dir/history.sqlite");
    ADD_FAILURE() << "opened a database that cannot exist";
  } catch (const HistoryError& e) {
    EXPECT_NE(std::string(e.what()).find("/proc/calmon-no-such-dir/history.sqlite"), std::string::npos) << e.what();
  }
  try {
    Store::open("postgresql://calmon:secret@127.0.0.1:1/none?connect_timeout=2");
    ADD_FAILURE() << "connected to a server that is not there";
  } catch (const HistoryError& e) {
    const std::string w = e.what();
    EXPECT_NE(w.find("cannot connect"), std::string::npos) << w;
    EXPECT_EQ(w.find("secret"), std::string::npos) << "the password is never shown: " << w;
  }
}

// ---------------------------------------------------------------------------------------------
// The trend and the creep test.

TEST(Trend, MatchesAWeightedLeastSquaresSolve) {
  std::mt19937_64 rng(3);
  std::normal_distribution<double> g;
  std::uniform_real_distribution<double> u(0.5, 2.0);
  std::vector<TrendPoint> pts;
  for (int i = 0; i < 12; ++i) pts.push_back({i * 7.0 + u(rng), 0.01 + 0.0004 * i + 0.001 * g(rng), 0.001 * u(rng)});
  const auto tr = fit_trend(pts);
  ASSERT_TRUE(tr);
  // The same line from Eigen's QR of the whitened design matrix, in the same centred time.
  Eigen::MatrixXd A(12, 2);
  Eigen::VectorXd b(12);
  for (int i = 0; i < 12; ++i) {
    const auto& p = pts[static_cast<std::size_t>(i)];
    A(i, 0) = 1 / p.sigma, A(i, 1) = (p.t - tr->t0) / p.sigma, b(i) = p.value / p.sigma;
  }
  const Eigen::Vector2d x = A.colPivHouseholderQr().solve(b);
  const Eigen::Matrix2d cov = (A.transpose() * A).inverse();
  const double chi2 = (A * x - b).squaredNorm();
  // Tolerances: a few hundred ulps of the values (two different factorizations).
  EXPECT_NEAR(tr->intercept, x(0), 1e-12);
  EXPECT_NEAR(tr->slope, x(1), 1e-14);
  EXPECT_NEAR(tr->chi2, chi2, 1e-9 * chi2);
  const double scale = std::sqrt(std::max(1.0, chi2 / 10.0));
  EXPECT_NEAR(tr->sigma_slope, scale * std::sqrt(cov(1, 1)), 1e-9 * tr->sigma_slope);
  EXPECT_NEAR(tr->sigma_intercept, scale * std::sqrt(cov(0, 0)), 1e-9 * tr->sigma_intercept);
  EXPECT_NEAR(cov(0, 1), 0.0, 1e-9 * cov(1, 1)) << "the intercept at the weighted mean time is uncorrelated";
  EXPECT_FALSE(fit_trend(std::vector<TrendPoint>(pts.begin(), pts.begin() + 2))) << "two points make no trend";
  std::vector<TrendPoint> same_time = {{1, 0, 1}, {1, 1, 1}, {1, 2, 1}};
  EXPECT_FALSE(fit_trend(same_time));
  // Tolerance crossing: the line a + b t leaves 0 +- 0.02 where a + b t = 0.02.
  const auto tc = tolerance_crossing(*tr, 0.0, 0.02, pts.back().t);
  ASSERT_TRUE(tc);
  EXPECT_NEAR(tr->value_at(*tc), 0.02, 1e-12);
  EXPECT_GE(*tc, pts.back().t);
}

// The false-alarm rate at the stated level, and the power at the detectable creep, by Monte Carlo
// over campaigns of honest per-sortie sigmas (of unequal size: sorties of different length).
TEST(Trend, FalseAlarmRateIsAtMostAlphaAndTheDetectableCreepIsDetected) {
  const TrendOptions opt;  // alpha 0.01, power 0.9
  for (const std::size_t n : {10u, 30u}) {
    std::mt19937_64 rng(1000 + n);
    std::normal_distribution<double> g;
    std::uniform_real_distribution<double> u(0.7, 1.4);
    const int campaigns = 20000;
    const double detectable = detectable_slope(n, 1.0, 1.0, opt);
    // The normal test's value bounds it from below; the widening costs little power.
    const double nn = static_cast<double>(n);
    const double normal_test = (normal_quantile(1 - opt.alpha / 2) + normal_quantile(opt.power)) /
                               std::sqrt(nn * (nn * nn - 1) / 12);
    EXPECT_GE(detectable, normal_test * 0.97) << n;
    EXPECT_LT(detectable, normal_test * (n == 10 ? 1.4 : 1.1)) << n;
    int false_alarms = 0, detected = 0;
    std::vector<TrendPoint> h0(n), h1(n);
    for (int c = 0; c < campaigns; ++c) {
      for (std::size_t i = 0; i < n; ++i) {
        const double sigma = u(rng), t = static_cast<double>(i);
        h0[i] = {t, sigma * g(rng), sigma};
        h1[i] = {t, detectable * t + g(rng), 1.0};
      }
      false_alarms += fit_trend(h0, opt)->creep;
      detected += fit_trend(h1, opt)->creep;
    }
    const double fa = false_alarms / double(campaigns), pw = detected / double(campaigns);
    // Binomial sigma of the false-alarm rate at 0.01 over 20,000 campaigns: 0.0007; of the power
    // at 0.9: 0.0021. Bounds at 4 sigma.
    EXPECT_LE(fa, opt.alpha + 4 * 0.0007) << "n " << n;
    EXPECT_GE(fa, 0.3 * opt.alpha) << "n " << n << ": the test should not be absurdly conservative";
    EXPECT_NEAR(pw, opt.power, 4 * 0.0021) << "n " << n;
    // The power function is exact: at zero slope it is the false-alarm rate.
    EXPECT_NEAR(creep_test_power(n, 0.0, opt), fa, 4 * 0.0007) << "n " << n;
    std::printf("n %zu: false alarms %.4f (alpha %.2f; exact %.4f), power %.3f at the detectable creep %.4f sigma per "
                "sortie (normal test %.4f)\n", n, fa, opt.alpha, creep_test_power(n, 0.0, opt), pw, detectable, normal_test);
  }
}

// Sorties that differ more than their sigmas say (a per-sortie error shared by all its windows:
// the sea, the INS): the widened test keeps its false-alarm rate near alpha where a test that
// trusted the sigmas would alarm far more often.
TEST(Trend, ExcessScatterBetweenSortiesWidensTheTestInsteadOfAlarming) {
  const TrendOptions opt;
  std::mt19937_64 rng(77);
  std::normal_distribution<double> g;
  const std::size_t n = 20;
  int widened_alarms = 0, naive_alarms = 0;
  const int campaigns = 20000;
  std::vector<TrendPoint> pts(n);
  for (int c = 0; c < campaigns; ++c) {
    for (std::size_t i = 0; i < n; ++i) pts[i] = {static_cast<double>(i), 2.0 * g(rng), 1.0};  // true scatter 2 sigma
    const auto tr = fit_trend(pts, opt);
    widened_alarms += tr->creep;
    naive_alarms += std::abs(tr->slope / (tr->sigma_slope / tr->scale)) > normal_quantile(1 - opt.alpha / 2);
  }
  const double widened = widened_alarms / double(campaigns), naive = naive_alarms / double(campaigns);
  EXPECT_LE(widened, 0.02) << "widened";
  EXPECT_GE(naive, 0.15) << "the naive test, for contrast";
  std::printf("sigmas half the true scatter, 20 sorties: false alarms %.4f widened, %.4f trusting the sigmas\n", widened,
              naive);
}

TEST(Trend, CombinesWindowsOneWindowApart) {
  std::vector<TrendPoint> w;
  for (int i = 0; i < 181; ++i) w.push_back({static_cast<double>(i), i < 90 ? 1.0 : 3.0, 0.5});
  std::size_t used = 0;
  const auto c = combine_window_estimates(w, 60.0, &used);
  ASSERT_TRUE(c);
  EXPECT_EQ(used, 4u);  // t = 0, 60, 120, 180
  EXPECT_DOUBLE_EQ(c->value, 2.0);
  // Formal 0.5 / 2 = 0.25; the windows scatter by 1 about their mean (chi2 16 on 3 dof).
  EXPECT_NEAR(c->sigma, 0.25 * std::sqrt(16.0 / 3.0), 1e-12);
  w = {{0, 1.0, 0.1}, {10, 1.01, 0.1}, {70, 0.99, 0.1}};
  EXPECT_NEAR(combine_window_estimates(w, 60.0, &used)->sigma, 0.1 / std::sqrt(2.0), 1e-15) << "no excess: formal";
  EXPECT_EQ(used, 2u);
  w = {{0, 1.0, 0.0}, {10, 1.0, NAN}};
  EXPECT_FALSE(combine_window_estimates(w, 60.0));
}

// ---------------------------------------------------------------------------------------------
// A campaign through the real monitor and the daemon's sortie files: a boresight that creeps a
// little every sortie, too little for any sortie to alert, is flagged by the trend across them;
// the same campaign without creep is not, and its per-sortie sigmas are honest.

struct CampaignResult {
  ParameterTrend trend;
  std::vector<double> truth;
  std::vector<std::size_t> roll_alerts;  // per sortie: warning or drift
};

// Sorties a week apart, each one 480 s production line at 500 Hz over its own short-crested
// travelling wind sea (Hs 1 m, its direction turning from sortie to sortie) with the simulator's
// POS AV-class INS errors, through calmond's default monitor, SortieRecord and SortieLog into
// sortie files, imported into a history database.
CampaignResult run_campaign(const TempDir& d, std::size_t sorties, double creep_deg_per_sortie) {
  Config cfg;
  cfg.return_rate_hz = 500.0;
  const MonitorOptions mo = monitor_options(cfg);
  const fs::path logs = d.path / "logs";
  CampaignResult out;
  for (std::size_t k = 0; k < sorties; ++k) {
    sim::Scenario sc;
    sc.pulse_rate_hz = cfg.return_rate_hz;
    sc.ins = sim::InsErrors::pos_av_class();
    sc.sea = sim::SeaState::wind_sea(1.0);
    sc.sea.direction_rad = 0.7 * static_cast<double>(k);
    sc.seed = 100 + k;
    sc.lines = {sim::production_line(0.0, 480.0, 0.3)};
    sc.start_time_ns = 1'400'000'000'000'000'000 + static_cast<std::int64_t>(k) * 7 * 86'400'000'000'000;
    const double truth_deg = creep_deg_per_sortie * static_cast<double>(k);
    sc.truth[index(Param::boresight_roll)] = truth_deg * kRadPerDeg;
    out.truth.push_back(truth_deg);
    out.roll_alerts.push_back(0);
    Monitor m(std::make_shared<PalmerScanner>(sc.nadir_angle_rad), mo);
    std::string id(1, 's');
    id += std::to_string(k);
    SortieRecord rec(cfg.sensor_id, id);
    rec.set_window_s(cfg.window_s, estimate_spacing_s(cfg));
    SortieLog log(logs, cfg.sensor_id, id, cfg.sortie_idle_s);
    const auto take = [&](const std::vector<MonitorUpdate>& ups) {
      for (const auto& u : ups) {
        log.health(health_json(rec.add(u, m, {})));
        for (const auto& a : u.alerts) {
          log.alert(alert_json(a));
          out.roll_alerts.back() +=
              (a.level == ParamState::warning || a.level == ParamState::drift) && a.param == Param::boresight_roll;
        }
      }
    };
    sim::SortieSimulator simu(sc);
    simu.play(1.0, [&](std::span<const InsSample> ins, std::span<const ReturnSample> ret, double) {
      for (const auto& x : ins) {
        rec.note_data(x.time_ns);
        m.push_ins(x);
      }
      for (const auto& x : ret) m.push_return(x);
      take(m.poll());
      return true;
    });
    take(m.finish());
    EXPECT_TRUE(log.close(rec.summary(json::object())));
  }
  const auto store = Store::open((d.path / "history.sqlite").string());
  const ImportResult r = import_log_dir(*store, logs);
  EXPECT_EQ(r.stored, sorties);
  out.trend = parameter_trend(store->parameter_history("boresight_roll"));
  return out;
}

// A boresight roll that creeps by 0.0005 deg a sortie, a week apart. Fitted after every sortie as
// an operator would, the trend flags it before any sortie alerts on roll (a sortie warns at about
// 0.012 deg: the 0.005 deg tolerance plus 3 window sigmas); at the end it is significant, with
// the creep within its sigma. The same sorties' errors (estimate minus truth: a campaign without
// creep) make no trend, and the per-sortie sigmas are honest about them.
TEST(HistoryCampaign, ACreepIsFlaggedBeforeAnySortieAlertsAndTheErrorsAloneShowNone) {
  TempDir d("campaign");
  const std::size_t n = 16;
  const double creep = 0.0005;
  const CampaignResult c = run_campaign(d, n, creep);
  ASSERT_EQ(c.trend.rows.size(), n) << "every sortie judged roll";
  ASSERT_TRUE(c.trend.trend);
  const Trend& t = *c.trend.trend;
  EXPECT_TRUE(t.creep) << "statistic " << t.statistic << " critical " << t.critical;
  // The slope per sortie within 3 of its sigmas of the creep.
  const double per_sortie = t.slope * c.trend.mean_spacing_days, sigma = t.sigma_slope * c.trend.mean_spacing_days;
  EXPECT_NEAR(per_sortie, creep, 3 * sigma);
  // The first sortie after which the trend so far is significant, and no roll alert up to it.
  std::size_t first_flag = 0;
  for (std::size_t m = 3; m <= n && !first_flag; ++m) {
    const auto tm = fit_trend(std::span<const TrendPoint>(c.trend.points.data(), m));
    if (tm && tm->creep) first_flag = m;
  }
  ASSERT_GT(first_flag, 0u);
  std::size_t alerts_before = 0, alerts_all = 0;
  for (std::size_t k = 0; k < n; ++k) (k < first_flag ? alerts_before : alerts_all) += c.roll_alerts[k];
  alerts_all += alerts_before;
  EXPECT_EQ(alerts_before, 0u) << "a sortie alerted before the trend flagged the creep at sortie " << first_flag;
  // Honest per-sortie sigmas: chi2 of the estimates about the truth on n dof, between the 0.1 %
  // and 99.9 % quantiles of chi2(16) (5.92 and 39.25); sigmas half the errors would give 64.
  double chi2 = 0;
  std::vector<double> sig;
  std::vector<TrendPoint> errors;
  for (std::size_t i = 0; i < n; ++i) {
    const TrendPoint& p = c.trend.points[i];
    chi2 += std::pow((p.value - c.truth[i]) / p.sigma, 2);
    sig.push_back(p.sigma);
    errors.push_back({p.t, p.value - c.truth[i], p.sigma});
  }
  std::sort(sig.begin(), sig.end());
  EXPECT_GT(chi2, 5.92);
  EXPECT_LT(chi2, 39.25);
  const auto null = fit_trend(errors);
  ASSERT_TRUE(null);
  EXPECT_FALSE(null->creep) << "the errors alone: statistic " << null->statistic;
  // The creep is not an easy one: at most 1.6 times what the test detects 90 % of the time.
  const double detectable = detectable_slope(n, sig[n / 2], 1.0);
  EXPECT_LT(creep, 1.6 * detectable);
  std::printf("campaign of %zu sorties of 480 s: per-sortie roll sigma median %.5f deg, chi2 about the truth %.1f on %zu; "
              "creep %.5f deg per sortie (detectable %.5f): flagged after sortie %zu (truth then %.4f deg), roll alerts "
              "%zu before and %zu in all; final trend %.5f +/- %.5f per sortie, statistic %.1f (critical %.2f); the "
              "errors alone: statistic %.2f; the line leaves the tolerance at sortie %.1f\n",
              n, sig[n / 2], chi2, n, creep, detectable, first_flag, c.truth[first_flag - 1], alerts_before, alerts_all,
              per_sortie, sigma, t.statistic, t.critical, null->statistic, c.trend.crossing_sortie.value_or(NAN));
}

}  // namespace
}  // namespace calmon
