// The daemon's logic without DDS: the ingest queue's bounds and the sortie record that survives
// a restart (even kill -9), so that summary.json covers the whole sortie.
#include "calmon/ingest_queue.hpp"
#include "calmon/monitor.hpp"
#include "calmon/simulator.hpp"
#include "calmon/sortie_log.hpp"
#include "calmon/sortie_record.hpp"

#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <numbers>
#include <fstream>

namespace calmon {
namespace {

namespace fs = std::filesystem;
constexpr double kDeg = std::numbers::pi / 180.0;

std::vector<ReturnSample> batch(std::size_t n, std::int64_t t0) {
  std::vector<ReturnSample> b(n);
  for (std::size_t k = 0; k < n; ++k) b[k] = {t0 + static_cast<std::int64_t>(k), 400.0, 0.1, kFlagWaterSurface};
  return b;
}

TEST(IngestQueue, BoundedInReturnsNotItemsAndNothingIsLostWhenFull) {
  IngestQueue q({1000, 1u << 30});
  // Small batches fill it by their returns: 10 of 100 fit, the 11th is told to wait.
  for (int k = 0; k < 10; ++k) {
    auto b = batch(100, k * 100);
    EXPECT_EQ(q.push_returns(std::move(b)), k == 0 ? IngestQueue::Push::queued_first : IngestQueue::Push::queued) << k;
  }
  auto held = batch(100, 1000);
  EXPECT_EQ(q.push_returns(std::move(held)), IngestQueue::Push::full);
  EXPECT_EQ(held.size(), 100u);  // the caller keeps it: nothing was taken
  // INS always goes in (each is needed for the returns around it).
  InsSample s;
  s.time_ns = 5;
  EXPECT_FALSE(q.push_ins(s));  // not empty: no wake-up needed
  EXPECT_EQ(q.queued_returns(), 1000u);
  EXPECT_EQ(q.queued_items(), 11u);
  // A batch that could never fit is refused and counted, not held forever.
  auto huge = batch(1001, 0);
  EXPECT_EQ(q.push_returns(std::move(huge)), IngestQueue::Push::refused);
  const auto items = q.take_all();
  ASSERT_EQ(items.size(), 11u);
  EXPECT_EQ(items.front().returns.front().time_ns, 0);  // arrival order
  EXPECT_TRUE(items.back().is_ins);
  EXPECT_EQ(q.queued_returns(), 0u);
  EXPECT_EQ(q.push_returns(std::move(held)), IngestQueue::Push::queued_first);  // room again
  const auto c = q.counters();
  EXPECT_EQ(c.returns, 1100u);
  EXPECT_EQ(c.refused_returns, 1001u);
  EXPECT_EQ(c.deferred, 1u);
  EXPECT_EQ(c.peak_returns, 1000u);
}

TEST(IngestQueue, BoundedInBytes) {
  // 48 bytes or more a return: a 10 kB bound holds fewer than 209 of them, however many batches.
  IngestQueue q({1'000'000, 10'000});
  std::size_t queued = 0;
  for (int k = 0; k < 100; ++k) {
    auto b = batch(10, k * 10);
    if (q.push_returns(std::move(b)) == IngestQueue::Push::full) break;
    queued += 10;
  }
  EXPECT_GT(queued, 0u);
  EXPECT_LE(queued * sizeof(ReturnSample), 10'000u);
  EXPECT_LE(q.counters().peak_bytes, 10'000u);
}

// A sortie monitored by a daemon that is killed (no summary, a cut line) and restarted: the
// restarted daemon's summary must count the blocks and alerts of the whole sortie, as a daemon
// that ran throughout does.
TEST(SortieRecord, ASortieContinuedAfterKill9IsSummarisedWhole) {
  sim::Scenario sc;
  sc.pulse_rate_hz = 500.0;
  sc.ins = sim::InsErrors::pos_av_class();
  sc.surface_white_noise_m = 0.05;
  sc.lines = {sim::production_line(0.0, 200.0, 0.3)};
  sc.changes = {{Param::boresight_roll, 40.0, 0.1 * kDeg, 0.0}};
  AdjustmentOptions a;
  a.estimate = mask_of({Param::boresight_roll, Param::boresight_pitch, Param::boresight_yaw});
  a.surface_roughness_m = 0.05;
  a.ins_correlated_attitude_sigma_rad = sc.ins.markov_attitude_rad;
  a.ins_correlated_position_sigma_m = sc.ins.markov_position_m;
  MonitorOptions mo = monitor_options(a, by_kind(0.001 * kDeg, 0.01, 0.0005), default_tolerance());
  mo.aligner.return_rate_hz = sc.pulse_rate_hz;
  mo.window.min_returns_per_block = 100;
  mo.window.provisional_returns = 100;
  const sim::SimulatedSortie s = sim::simulate(sc);
  const auto sensor = std::make_shared<PalmerScanner>(sc.nadir_angle_rad);

  const fs::path dir = fs::temp_directory_path() / ("calmon_test_record_" + std::to_string(::getpid()));
  fs::remove_all(dir);
  const std::int64_t kill_ns = s.ins.front().time_ns + 120'000'000'000;

  SortieRecord whole("lidar0", "s1");
  SortieRecord before("lidar0", "s1");
  std::unique_ptr<SortieRecord> after;
  auto log = std::make_unique<SortieLog>(dir, "lidar0", "s1", 60.0);
  Monitor m(sensor, mo);
  std::size_t ri = 0;
  auto feed = [&](const std::vector<MonitorUpdate>& ups) {
    for (const auto& u : ups) {
      whole.add(u, m, {});
      SortieRecord& r = after ? *after : before;
      const UpdateReport& rep = r.add(u, m, {});
      for (const auto& al : u.alerts) log->alert(alert_json(al));
      log->health(health_json(rep));
    }
  };
  for (const auto& x : s.ins) {
    if (!after && x.time_ns > kill_ns) {
      // kill -9: the log goes without a summary, the last health line cut in half.
      log.reset();
      std::ofstream(dir / "lidar0" / "s1" / "health.jsonl", std::ios::app) << "{\"time_s\": 12";
      log = std::make_unique<SortieLog>(dir, "lidar0", "", 60.0);  // no id: the unfinished sortie
      ASSERT_TRUE(log->continued());
      ASSERT_EQ(log->id(), "s1");
      after = std::make_unique<SortieRecord>("lidar0", "s1");
      after->restore(log->previous().first_health, log->previous().last_health, log->previous().alerts);
    }
    m.push_ins(x);
    whole.note_data(x.time_ns);
    (after ? *after : before).note_data(x.time_ns);
    while (ri < s.returns.size() && s.returns[ri].time_ns <= x.time_ns) m.push_return(s.returns[ri++]);
    feed(m.poll());
  }
  feed(m.finish());
  ASSERT_TRUE(after);
  ASSERT_GT(before.alert_count(), 0u);  // the step's drift was alerted before the kill

  const nlohmann::json w = whole.summary({}), r = after->summary({});
  EXPECT_EQ(r["coverage"]["blocks_used"], w["coverage"]["blocks_used"]);
  EXPECT_EQ(r["coverage"]["blocks_excluded"], w["coverage"]["blocks_excluded"]);
  EXPECT_EQ(r["alerts"]["count"], w["alerts"]["count"]);
  EXPECT_EQ(r["alerts"]["drift"], w["alerts"]["drift"]);
  EXPECT_EQ(r["alerts"]["list"], w["alerts"]["list"]);
  EXPECT_EQ(r["daemon_restarts"], 1);
  // The restored start is the first health line's time: the end of the first block, within
  // one block (1 s) plus the aligner's lag (1 s) of the first INS solution.
  const double w0 = w["start_time_s"], r0 = r["start_time_s"];
  EXPECT_GE(r0, w0);
  EXPECT_LE(r0 - w0, 2.0);
  EXPECT_DOUBLE_EQ(r["end_time_s"].get<double>(), w["end_time_s"].get<double>());
  log.reset();
  fs::remove_all(dir);
}

// health.jsonl says where the window's data were taken: the mean INS position of its blocks.
// On a straight line flown at constant speed that is the INS position at the middle of the
// window's span horizontally (within half a block's travel, 30 m: a block's position is its first
// return's), and its height lies within the heights flown over the span.
TEST(SortieRecord, HealthLinesCarryTheWindowsMeanPosition) {
  sim::Scenario sc;
  sc.pulse_rate_hz = 500.0;
  sc.surface_white_noise_m = 0.05;
  sc.lines = {sim::production_line(0.0, 150.0, 0.3)};
  AdjustmentOptions a;
  a.estimate = mask_of({Param::boresight_roll, Param::boresight_pitch, Param::boresight_yaw});
  a.surface_roughness_m = 0.05;
  MonitorOptions mo = monitor_options(a, by_kind(0.001 * kDeg, 0.01, 0.0005), default_tolerance());
  mo.aligner.return_rate_hz = sc.pulse_rate_hz;
  mo.window.min_returns_per_block = 100;
  mo.window.provisional_returns = 100;
  const sim::SimulatedSortie s = sim::simulate(sc);
  Monitor m(std::make_shared<PalmerScanner>(sc.nadir_angle_rad), mo);
  SortieRecord rec("lidar0", "s1");
  const Trajectory truth(s.ins, 1'000'000'000);
  std::size_t ri = 0, checked = 0;
  for (const auto& x : s.ins) {
    m.push_ins(x);
    while (ri < s.returns.size() && s.returns[ri].time_ns <= x.time_ns) m.push_return(s.returns[ri++]);
    for (const auto& u : m.poll()) {
      const nlohmann::json j = health_json(rec.add(u, m, {}));
      if (!u.estimate.valid) continue;
      ASSERT_TRUE(j.contains("position")) << j.dump();
      const double span_ns = std::min(static_cast<double>(mo.window.window_ns), u.estimate.span_s * 1e9);
      InterpolatedPose mid;
      ASSERT_EQ(truth.pose_at(u.estimate.newest_used_ns - static_cast<std::int64_t>(0.5 * span_ns), mid, false),
                PoseStatus::ok);
      const double dn = (j["position"]["latitude_deg"].get<double>() * kDeg - mid.position.latitude_rad) * 6.37e6;
      const double de = (j["position"]["longitude_deg"].get<double>() * kDeg - mid.position.longitude_rad) * 6.37e6 *
                        std::cos(mid.position.latitude_rad);
      EXPECT_LT(std::hypot(dn, de), 45.0) << j["position"].dump();  // half a block (30 m) and margin
      // The mean height lies between the lowest and highest INS height of the window's span.
      double lo = 1e9, hi = -1e9;
      for (const auto& y : s.ins) {
        if (y.time_ns < u.estimate.newest_used_ns - static_cast<std::int64_t>(span_ns) || y.time_ns > u.estimate.newest_used_ns) continue;
        lo = std::min(lo, y.position.height_m);
        hi = std::max(hi, y.position.height_m);
      }
      EXPECT_GE(j["position"]["height_m"].get<double>(), lo - 0.01);
      EXPECT_LE(j["position"]["height_m"].get<double>(), hi + 0.01);
      ++checked;
    }
  }
  EXPECT_GT(checked, 60u);
}

TEST(SortieRecord, ADamagedPreviousRecordIsRestoredAsFarAsItCanBeRead) {
  SortieRecord r("lidar0", "s1");
  const auto bad = nlohmann::json::parse(R"({"time_s": "yesterday", "sortie_blocks": {"used": -3, "excluded_by_reason": 7}})");
  const auto good_last = nlohmann::json::parse(R"({"time_s": 1000.5, "sortie_blocks": {"used": 12}})");
  std::vector<nlohmann::json> alerts = {nlohmann::json::parse(R"({"level": "drift", "time_s": 999})"), nlohmann::json(42),
                                        nlohmann::json::parse(R"({"level": 3})")};
  EXPECT_NO_THROW(r.restore(bad, good_last, alerts));
  EXPECT_NO_THROW(r.restore(nlohmann::json("text"), bad, {}));
  const auto s = r.summary({});
  EXPECT_EQ(s["coverage"]["blocks_used"], 12);
  EXPECT_EQ(s["alerts"]["count"], 1);
  EXPECT_DOUBLE_EQ(s["start_time_s"].get<double>(), 1000.5);
}

}  // namespace
}  // namespace calmon
