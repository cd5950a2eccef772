// Drift detection: the state machine on synthetic estimates, then a boresight step in a
// simulated production line through the whole Monitor.
#include "calmon/monitor.hpp"
#include "calmon/simulator.hpp"

#include <gtest/gtest.h>

#include <numbers>
#include <string>

namespace calmon {
namespace {

constexpr double kDeg = std::numbers::pi / 180.0;

TEST(Quantiles, MatchTables) {
  // Tables give 4-7 significant digits: agreement to half the last digit.
  EXPECT_NEAR(normal_quantile(0.975), 1.959964, 5e-7);
  EXPECT_NEAR(normal_quantile(0.999), 3.090232, 5e-7);
  EXPECT_NEAR(normal_quantile(0.001), -3.090232, 5e-7);
  EXPECT_NEAR(chi2_quantile(0.999, 1), 10.828, 5e-4);
  EXPECT_NEAR(chi2_quantile(0.999, 3), 16.266, 5e-4);
  EXPECT_NEAR(chi2_quantile(0.999, 13), 34.528, 5e-4);
  EXPECT_NEAR(chi2_quantile(0.95, 2), 5.991, 5e-4);
}

// A window estimate of boresight roll only, at the given deviation from a zero reference.
WindowEstimate roll_estimate(double value_deg, double sigma_deg, bool observable = true, std::int64_t t = 0) {
  WindowEstimate w;
  w.valid = true;
  w.calibrated = true;
  w.time_ns = t;
  w.newest_used_ns = t;
  w.estimated = {Param::boresight_roll};
  w.estimate[index(Param::boresight_roll)] = value_deg * kDeg;
  w.sigma[index(Param::boresight_roll)] = sigma_deg * kDeg;
  w.covariance = Eigen::MatrixXd::Constant(1, 1, sigma_deg * sigma_deg * kDeg * kDeg);
  if (!observable) w.unobservable.push_back({Param::boresight_roll, "test", 0.0, {}});
  return w;
}

// The state machine's thresholds as these tests state them (the defaults are 4 and 2.5).
DriftOptions test_options() {
  DriftOptions o;
  o.k_drift = 3.0;
  o.k_warning = 1.5;
  return o;
}

class Detector : public ::testing::Test {
 protected:
  // Reference 0 +/- 0 (so T = (|x| - 0.005) / sigma), tolerance 0.005 degree, sigma 0.001.
  DriftDetector det{ParamVector::Zero(), ParamVector::Zero(), ParamVector::Constant(0.005 * kDeg), test_options()};
  const ParamVector vertical = ParamVector::Constant(140.0);  // m per rad
  std::vector<Alert> at(double value_deg) { return det.update(roll_estimate(value_deg, 0.001), vertical); }
  ParamState state() const { return det.status(Param::boresight_roll).state; }
};

// What an operator reads in one glance: a warning or drift only for a value beyond its tolerance,
// saying by how many sigmas (positive); a return says "back to nominal ... within tolerance".
// Even with a hysteresis wider than the warning threshold (configurable), the state never stays
// raised for a value inside the tolerance, and no message shows a negative sigma count.
TEST(DetectorMessages, RaisedOnlyBeyondTheToleranceAndReturnsReadAsSuch) {
  DriftOptions o;
  o.k_drift = 3.0;
  o.k_warning = 1.0;
  o.hysteresis = 2.5;  // wider than k_warning
  o.persistence = 1;
  o.clear_persistence = 1;
  DriftDetector det{ParamVector::Zero(), ParamVector::Zero(), ParamVector::Constant(0.005 * kDeg), o};
  const ParamVector vertical = ParamVector::Constant(140.0);
  std::vector<Alert> all;
  std::vector<double> ramp;
  for (int peak : {14, 20}) {  // up to 0.007 deg (T = 2: a warning) and 0.010 (T = 5: a drift), and back
    for (int k = 0; k <= peak; ++k) ramp.push_back(0.0005 * k);
    for (int k = peak; k >= 0; --k) ramp.push_back(0.0005 * k);
  }
  for (std::size_t i = 0; i < ramp.size(); ++i) {
    for (auto& a : det.update(roll_estimate(ramp[i], 0.001, true, static_cast<std::int64_t>(i) * 1'000'000'000), vertical)) {
      all.push_back(a);
      const bool raised = a.level == ParamState::warning || a.level == ParamState::drift;
      if (raised) {
        EXPECT_GT(std::abs(a.estimate - a.reference), a.tolerance) << a.message;
        EXPECT_GT(a.statistic, 0.0) << a.message;
      }
      if (a.level == ParamState::nominal && (a.previous == ParamState::warning || a.previous == ParamState::drift)) {
        EXPECT_NE(a.message.find("back to nominal"), std::string::npos) << a.message;
        EXPECT_NE(a.message.find("within tolerance"), std::string::npos) << a.message;
      }
      EXPECT_EQ(a.message.find("(-"), std::string::npos) << a.message;
      EXPECT_EQ(a.message.find("by -"), std::string::npos) << a.message;
    }
    // Inside the tolerance the state is never raised, whatever the hysteresis.
    if (ramp[i] < 0.005) {
      const ParamState st = det.status(Param::boresight_roll).state;
      EXPECT_TRUE(st != ParamState::warning && st != ParamState::drift) << "at " << ramp[i] << " deg";
    }
  }
  ASSERT_GE(all.size(), 3u);  // raised on the way up, back to nominal on the way down
  EXPECT_EQ(all.back().level, ParamState::nominal);
}

TEST_F(Detector, OneBadWindowRaisesNothing) {
  for (int i = 0; i < 3; ++i) at(0.0);
  ASSERT_EQ(state(), ParamState::nominal);
  EXPECT_TRUE(at(0.02).empty());   // T = 15, once
  EXPECT_TRUE(at(0.02).empty());   // twice
  EXPECT_TRUE(at(0.0).empty());    // back
  EXPECT_EQ(state(), ParamState::nominal);
}

TEST_F(Detector, PersistentDeviationRaisesOneAlertWithItsFigures) {
  for (int i = 0; i < 3; ++i) at(0.0);
  at(0.02);
  at(0.02);
  const auto alerts = at(0.02);
  ASSERT_EQ(alerts.size(), 1u);
  const Alert& a = alerts[0];
  EXPECT_EQ(a.level, ParamState::drift);
  EXPECT_EQ(a.previous, ParamState::nominal);
  EXPECT_EQ(a.param, Param::boresight_roll);
  EXPECT_NEAR(a.statistic, 15.0, 1e-9);
  EXPECT_NEAR(a.bound, (0.005 + 3 * 0.001) * kDeg, 1e-15);
  EXPECT_NEAR(a.vertical_effect_m, 0.02 * kDeg * 140.0, 1e-12);
  EXPECT_NE(a.message.find("DRIFT"), std::string::npos);
  EXPECT_NE(a.message.find("boresight_roll"), std::string::npos);
  EXPECT_TRUE(at(0.02).empty());  // no repeat while it stays
}

TEST_F(Detector, HysteresisPreventsFlapping) {
  for (int i = 0; i < 3; ++i) at(0.0);
  for (int i = 0; i < 3; ++i) at(0.02);
  ASSERT_EQ(state(), ParamState::drift);
  // T alternating 2.5 and 3.5 around k_drift = 3: stays in drift (exit needs T < 2).
  for (int i = 0; i < 20; ++i) EXPECT_TRUE(at(i % 2 ? 0.0075 : 0.0085).empty()) << i;
  EXPECT_EQ(state(), ParamState::drift);
  // Clearly back (T = -5) for clear_persistence = 5 evaluations: one alert, nominal.
  for (int i = 0; i < 4; ++i) EXPECT_TRUE(at(0.0).empty());
  const auto alerts = at(0.0);
  ASSERT_EQ(alerts.size(), 1u);
  EXPECT_EQ(alerts[0].level, ParamState::nominal);
}

TEST_F(Detector, UnobservableIsAStateWithAdvice) {
  for (int i = 0; i < 3; ++i) at(0.0);
  std::vector<Alert> alerts;
  for (int i = 0; i < 3; ++i) alerts = det.update(roll_estimate(0.0, 0.001, false), vertical);
  ASSERT_EQ(alerts.size(), 1u);
  EXPECT_EQ(alerts[0].level, ParamState::unobservable);
  EXPECT_NE(alerts[0].message.find("bank"), std::string::npos);  // the manoeuvre that helps roll
}

TEST_F(Detector, JointChiSquareAgainstItsQuantile) {
  at(0.0);
  EXPECT_FALSE(det.joint().exceeded);
  at(0.01);  // 10 sigma: chi2 = 100 > 10.8
  EXPECT_TRUE(det.joint().exceeded);
  EXPECT_EQ(det.joint().dof, 1);
  EXPECT_NEAR(det.joint().chi2, 100.0, 1e-9);
}

TEST_F(Detector, AParameterUnjudgedTooLongGoesBlindWithTheReasonAndClears) {
  DriftOptions o = test_options();
  o.blind_after_s = 30.5;
  DriftDetector d(ParamVector::Zero(), ParamVector::Zero(), ParamVector::Constant(0.005 * kDeg), o);
  const std::int64_t s = 1'000'000'000;
  for (int i = 0; i < 5; ++i) d.update(roll_estimate(0.0, 0.001, true, i * s), vertical);
  ASSERT_EQ(d.status(Param::boresight_roll).state, ParamState::nominal);
  const DataProblem rough{"rough_sea", "rough sea: 30 of the last 30 blocks excluded", "fly where the sea is calmer"};
  std::vector<Alert> got;
  for (int i = 5; i < 60; ++i) {
    WindowEstimate w = roll_estimate(0.0, 0.001, true, i * s);
    w.valid = false;  // every block excluded
    for (auto& a : d.update(w, vertical, rough)) got.push_back(a);
  }
  // unobservable after `persistence` updates, blind once 30 s have passed without judgement.
  ASSERT_EQ(got.size(), 2u);
  EXPECT_EQ(got[0].level, ParamState::unobservable);
  EXPECT_EQ(got[1].level, ParamState::blind);
  EXPECT_EQ(got[1].time_ns, 35 * s);  // last judged at 4 s: more than 30 s later
  EXPECT_EQ(got[1].reason, rough.reason);
  EXPECT_NE(got[1].message.find("BLIND"), std::string::npos);
  EXPECT_NE(got[1].message.find("calmer"), std::string::npos);
  // Judged again: one alert back to nominal, marked as the end of the blindness.
  got.clear();
  for (int i = 60; i < 70; ++i) {
    for (auto& a : d.update(roll_estimate(0.0, 0.001, true, i * s), vertical)) got.push_back(a);
  }
  ASSERT_EQ(got.size(), 1u);
  EXPECT_EQ(got[0].level, ParamState::nominal);
  EXPECT_EQ(got[0].previous, ParamState::blind);
  EXPECT_NE(got[0].message.find("judged again"), std::string::npos);
}

TEST_F(Detector, NoBlindAlertWhileTheParameterIsJudged) {
  DriftOptions o = test_options();
  o.blind_after_s = 5.0;
  DriftDetector d(ParamVector::Zero(), ParamVector::Zero(), ParamVector::Constant(0.005 * kDeg), o);
  for (int i = 0; i < 100; ++i) {
    for (const auto& a : d.update(roll_estimate(0.0, 0.001, true, i * 1'000'000'000LL), vertical)) {
      EXPECT_NE(a.level, ParamState::blind);
    }
  }
}

TEST_F(Detector, AJudgedParameterJustBeyondItsBoundDoesNotFlap) {
  for (int i = 0; i < 3; ++i) at(0.0);
  ASSERT_EQ(state(), ParamState::nominal);
  // The window calls it unobservable only for a sigma 10 % beyond its bound: still judged.
  WindowEstimate w = roll_estimate(0.0, 0.001);
  w.unobservable.push_back({Param::boresight_roll, "sigma beyond the bound", 1.1, {}});
  for (int i = 0; i < 5; ++i) EXPECT_TRUE(det.update(w, vertical).empty());
  EXPECT_EQ(state(), ParamState::nominal);
  // 40 % beyond: no longer.
  w.unobservable.back().bound_ratio = 1.4;
  std::vector<Alert> got;
  for (int i = 0; i < 5; ++i) {
    for (auto& a : det.update(w, vertical)) got.push_back(a);
  }
  ASSERT_EQ(got.size(), 1u);
  EXPECT_EQ(got[0].level, ParamState::unobservable);
}

// Runs a simulated sortie through a Monitor and collects its alerts and updates.
struct SortieRun {
  std::vector<Alert> alerts;
  std::vector<MonitorUpdate> updates;
  bool pipelined = false;
};
template <class Filter>
SortieRun run_monitor(const sim::Scenario& sc, const MonitorOptions& mo, Filter&& drop_ins, double poll_s = 0.5) {
  Monitor m(std::make_shared<PalmerScanner>(sc.nadir_angle_rad), mo);
  sim::SortieSimulator simu(sc);
  SortieRun r;
  auto take = [&](std::vector<MonitorUpdate> ups) {
    for (auto& u : ups) {
      r.alerts.insert(r.alerts.end(), u.alerts.begin(), u.alerts.end());
      u.estimate.covariance.resize(0, 0);
      r.updates.push_back(std::move(u));
    }
  };
  simu.play(poll_s, [&](std::span<const InsSample> ins, std::span<const ReturnSample> ret, double) {
    for (const auto& x : ins) {
      if (!drop_ins(sim::sortie_time_s(sc, x.time_ns))) m.push_ins(x);
    }
    for (const auto& x : ret) m.push_return(x);
    take(m.poll());
    return true;
  });
  take(m.finish());
  r.pipelined = m.pipelined();
  return r;
}

// One production line over a 5 cm sea with a POS AV-class INS.
sim::Scenario production_sortie(double pulse_rate_hz, double duration_s) {
  sim::Scenario sc;
  sc.pulse_rate_hz = pulse_rate_hz;
  sc.ins = sim::InsErrors::pos_av_class();
  sc.surface_white_noise_m = 0.05;
  sc.lines = {sim::production_line(0.0, duration_s, 0.3)};
  return sc;
}

MonitorOptions options_for(const sim::Scenario& sc, double roughness_m) {
  AdjustmentOptions a;
  a.estimate = mask_of({Param::boresight_roll, Param::boresight_pitch, Param::boresight_yaw});
  a.surface_roughness_m = roughness_m;
  a.ins_correlated_attitude_sigma_rad = sc.ins.markov_attitude_rad;
  a.ins_correlated_position_sigma_m = sc.ins.markov_position_m;
  MonitorOptions mo = monitor_options(a, by_kind(0.001 * kDeg, 0.01, 0.0005), default_tolerance());
  mo.aligner.return_rate_hz = sc.pulse_rate_hz;
  return mo;
}

// The INS stops for 150 s in mid-sortie: the returns keep coming, none can be georeferenced.
// The monitor must go blind with the INS named as the reason, and clear when the INS is back.
TEST(MonitorScenario, AnInsOutageMakesTheMonitorBlindAndItRecovers) {
  sim::Scenario sc = production_sortie(500.0, 420.0);
  MonitorOptions mo = options_for(sc, 0.05);
  mo.window.min_returns_per_block = 100;
  mo.window.provisional_returns = 100;
  const SortieRun r = run_monitor(sc, mo, [](double t) { return t > 100.0 && t < 250.0; });
  std::vector<const Alert*> blind, back;
  for (const auto& a : r.alerts) {
    if (a.level == ParamState::blind) blind.push_back(&a);
    if (a.previous == ParamState::blind && a.level == ParamState::nominal) back.push_back(&a);
  }
  ASSERT_EQ(blind.size(), 3u);  // roll, pitch, yaw
  for (const Alert* a : blind) {
    const double t = sim::sortie_time_s(sc, a->time_ns);
    EXPECT_GT(t, 100.0 + 120.0 - 2.0) << a->message;
    EXPECT_LT(t, 250.0) << a->message;
    EXPECT_NE(a->reason.find("INS"), std::string::npos) << a->message;
  }
  EXPECT_EQ(back.size(), 3u);  // judged again after the outage
  for (const Alert* a : back) EXPECT_GT(sim::sortie_time_s(sc, a->time_ns), 250.0);
  // Updates kept coming through the outage (one per block of sensor time, not per data).
  std::size_t during = 0;
  for (const auto& u : r.updates) {
    const double t = sim::sortie_time_s(sc, u.estimate.time_ns);
    during += t > 110.0 && t < 240.0;
  }
  EXPECT_GT(during, 100u);
}

// A short-crested travelling sea of Hs 1.5 m that the estimator was not tuned on (frozen for a
// deterministic test: the same surface whatever the timing), a 0.05 degree roll step: drift
// within a minute, nothing elevated before it, and the other angles never in drift.
TEST(MonitorScenario, DetectsAStepUnderAShortCrestedSea) {
  sim::Scenario sc;
  sc.pulse_rate_hz = 2000.0;
  sc.ins = sim::InsErrors::pos_av_class();
  sc.sea = sim::SeaState::wind_sea(1.5);
  sc.sea.spreading_s = 1.0;
  sc.sea.frozen = true;
  sc.seed = 21;
  sim::FlightLine l = sim::production_line(0.0, 300.0, 1.1);
  l.altitude_m = 430.0;
  l.speed_mps = 63.0;
  sc.lines = {l};
  sc.changes = {{Param::boresight_roll, 150.0, 0.05 * kDeg, 0.0}};
  // The daemon's default start: a roughness of 0.05 m, seven times too small for this sea.
  const SortieRun r = run_monitor(sc, options_for(sc, 0.05), [](double) { return false; });
  double drift_s = -1.0;
  for (const auto& a : r.alerts) {
    const double t = sim::sortie_time_s(sc, a.time_ns);
    if (a.level == ParamState::warning || a.level == ParamState::drift || a.level == ParamState::blind) {
      EXPECT_FALSE(t < 150.0) << a.message;
      EXPECT_EQ(a.param, Param::boresight_roll) << a.message;
    }
    if (a.param == Param::boresight_roll && a.level == ParamState::drift && drift_s < 0) drift_s = t - 150.0;
  }
  ASSERT_GT(drift_s, 0.0);
  EXPECT_LT(drift_s, 60.0);
  // The sea was measured, not excluded: roughness within 15 % of Hs/4 once the window is full.
  const WindowEstimate& last = r.updates.back().estimate;
  EXPECT_NEAR(last.roughness_m, 1.5 / 4.0, 0.15 * 1.5 / 4.0);
  std::size_t rough = 0, judged_roll = 0;
  for (const auto& u : r.updates) {
    rough += u.block.status == BlockStatus::rough_surface;
    judged_roll += u.estimate.calibrated && u.estimate.observable(Param::boresight_roll);
  }
  EXPECT_LE(rough, 3u);
  EXPECT_GT(static_cast<double>(judged_roll) / static_cast<double>(r.updates.size()), 0.85);
}

// A large step (0.1 degree in roll): the change is detected and the window restarts, so pitch
// and yaw are not dragged into drift by a window that mixes two calibrations.
TEST(MonitorScenario, ALargeStepRestartsTheWindowWithoutCrossTalk) {
  sim::Scenario sc = production_sortie(1000.0, 300.0);
  sc.changes = {{Param::boresight_roll, 150.0, 0.1 * kDeg, 0.0}};
  MonitorOptions mo = options_for(sc, 0.05);
  mo.window.provisional_returns = 250;
  const SortieRun r = run_monitor(sc, mo, [](double) { return false; });
  std::size_t restarts = 0;
  for (const auto& u : r.updates) {
    if (!u.estimate.change_at_ns) continue;
    ++restarts;
    const double t = sim::sortie_time_s(sc, *u.estimate.change_at_ns);
    EXPECT_NEAR(t, 150.0, 2.0);  // the restart is at the change, within the +-2 block tolerance
  }
  EXPECT_EQ(restarts, 1u);
  for (const auto& a : r.alerts) {
    if (a.param != Param::boresight_roll) {
      EXPECT_TRUE(a.level != ParamState::drift && a.level != ParamState::warning) << a.message;
    }
  }
}

// A 0.05 degree roll step in a production line with POS AV-class INS: nothing before it, drift
// within a minute after it.
TEST(MonitorScenario, DetectsABoresightStepAndNothingBefore) {
  sim::Scenario sc = production_sortie(1000.0, 240.0);
  sc.changes = {{Param::boresight_roll, 120.0, 0.05 * kDeg, 0.0}};
  AdjustmentOptions a;
  a.estimate = mask_of({Param::boresight_roll, Param::boresight_pitch, Param::boresight_yaw});
  a.surface_roughness_m = 0.05;
  a.ins_correlated_attitude_sigma_rad = sc.ins.markov_attitude_rad;
  a.ins_correlated_position_sigma_m = sc.ins.markov_position_m;
  MonitorOptions mo = monitor_options(a, by_kind(0.001 * kDeg, 0.01, 0.0005), default_tolerance());
  mo.aligner.return_rate_hz = sc.pulse_rate_hz;
  mo.window.provisional_returns = 250;
  Monitor m(std::make_shared<PalmerScanner>(sc.nadir_angle_rad), mo);
  sim::SortieSimulator simu(sc);
  double first_roll_drift_s = -1.0;
  std::vector<Alert> early;
  std::size_t updates = 0;
  auto take = [&](const std::vector<MonitorUpdate>& ups) {
    for (const auto& u : ups) {
      ++updates;
      for (const auto& al : u.alerts) {
        const double t = sim::sortie_time_s(sc, al.time_ns);
        if (t < 120.0 && (al.level == ParamState::warning || al.level == ParamState::drift)) early.push_back(al);
        if (al.param == Param::boresight_roll && al.level == ParamState::drift && first_roll_drift_s < 0) {
          first_roll_drift_s = t;
        }
      }
    }
  };
  simu.play(0.5, [&](std::span<const InsSample> ins, std::span<const ReturnSample> ret, double) {
    for (const auto& x : ins) m.push_ins(x);
    for (const auto& r : ret) m.push_return(r);
    take(m.poll());
    return true;
  });
  take(m.finish());
  EXPECT_GT(updates, 230u);
  EXPECT_TRUE(early.empty()) << early.front().message;
  ASSERT_GT(first_roll_drift_s, 120.0);
  EXPECT_LT(first_roll_drift_s - 120.0, 60.0);
  EXPECT_EQ(m.detector().status(Param::boresight_roll).state, ParamState::drift);
  EXPECT_EQ(m.counters().dropped(), 0u);
}


// A conical scan determines boresight yaw and the scan azimuth offset only as their sum. With
// both estimated and a 4 ms latency left unestimated (its errors follow the aircraft's motion),
// the change test took that sum's least-squares covariance (a scaling of 1 for parameters not
// determined on their own), and restarted the window 9-11 times on a 240 s line without any
// change; with the sum's own sandwich scaling, none. Roll stays determined.
TEST(MonitorScenario, AParameterDeterminedOnlyInASumRaisesNoFalseChange) {
  sim::Scenario sc = production_sortie(2000.0, 240.0);
  sc.truth[index(Param::time_latency)] = 0.004;
  MonitorOptions mo = options_for(sc, 0.05);
  mo.window.adjustment.estimate[static_cast<std::size_t>(index(Param::scan_azimuth_offset))] = true;
  const SortieRun r = run_monitor(sc, mo, [](double) { return false; });
  ASSERT_GT(r.updates.size(), 200u);
  const WindowEstimate& last = r.updates.back().estimate;
  ASSERT_TRUE(last.valid);
  EXPECT_EQ(last.changes_detected, 0u);
  // Not determined alone, as the test's premise says; roll is.
  EXPECT_FALSE(last.determined[static_cast<std::size_t>(index(Param::scan_azimuth_offset))]);
  EXPECT_FALSE(last.determined[static_cast<std::size_t>(index(Param::boresight_yaw))]);
  EXPECT_TRUE(last.determined[static_cast<std::size_t>(index(Param::boresight_roll))]);
  for (const Alert& a : r.alerts) EXPECT_NE(a.level, ParamState::drift) << a.message;
}

// The two-thread monitor (window on a worker thread) against the one-thread one on the same
// sortie, polled the same way: every update and alert the same, to the bit. With the latency
// estimated too: a block's returns are interpolated at the latency the window held after the
// block before began, whichever thread the window is on.
TEST(MonitorScenario, TwoThreadsGiveTheOneThreadUpdates) {
  sim::Scenario sc = production_sortie(1000.0, 180.0);
  sc.changes = {{Param::boresight_roll, 90.0, 0.05 * kDeg, 0.0}};
  sc.truth[index(Param::time_latency)] = 0.004;
  // Also polled every 20 ms (20 returns, as calmond polls after every DDS sample), with an INS
  // outage from 40 to 70 s: many polls' releases, and the empty stretch's advances, go to the
  // window's thread in one batch (Monitor::kHandOverReturns).
  for (const double poll_s : {0.5, 0.02, 1.2}) {
    const bool gap = poll_s < 0.1;
    const auto drop_ins = [gap](double t) { return gap && t > 40.0 && t < 70.0; };
    for (bool latency : {false, true}) {
      SCOPED_TRACE(std::string(latency ? "latency estimated" : "boresight only") + ", polled every " + std::to_string(poll_s) + " s");
      MonitorOptions mo = options_for(sc, 0.05);
      if (latency) mo.window.adjustment.estimate[static_cast<std::size_t>(index(Param::time_latency))] = true;
      const SortieRun one = run_monitor(sc, mo, drop_ins, poll_s);
      mo.threads = 2;
      const SortieRun two = run_monitor(sc, mo, drop_ins, poll_s);
      EXPECT_FALSE(one.pipelined);
      EXPECT_TRUE(two.pipelined);
      ASSERT_EQ(one.updates.size(), two.updates.size());
      ASSERT_GT(one.updates.size(), 150u);
      for (std::size_t i = 0; i < one.updates.size(); ++i) {
        const MonitorUpdate &a = one.updates[i], &b = two.updates[i];
        ASSERT_EQ(a.block.block, b.block.block) << i;
        EXPECT_EQ(a.block.status, b.block.status) << i;
        EXPECT_EQ(a.data.kind, b.data.kind) << i;
        EXPECT_EQ(a.data.reason, b.data.reason) << i;
        ASSERT_EQ(a.estimate.valid, b.estimate.valid) << i;
        for (Param p : a.estimate.estimated) {
          EXPECT_EQ(a.estimate.estimate[index(p)], b.estimate.estimate[index(p)]) << i << " " << name(p);
          EXPECT_EQ(a.estimate.sigma[index(p)], b.estimate.sigma[index(p)]) << i << " " << name(p);
          EXPECT_EQ(a.status[static_cast<std::size_t>(index(p))].state, b.status[static_cast<std::size_t>(index(p))].state);
        }
      }
      ASSERT_EQ(one.alerts.size(), two.alerts.size());
      for (std::size_t i = 0; i < one.alerts.size(); ++i) {
        EXPECT_EQ(one.alerts[i].param, two.alerts[i].param);
        EXPECT_EQ(one.alerts[i].level, two.alerts[i].level);
        EXPECT_EQ(one.alerts[i].time_ns, two.alerts[i].time_ns);
        EXPECT_EQ(one.alerts[i].message, two.alerts[i].message);
      }
      // The step is found by both.
      EXPECT_TRUE(std::any_of(two.alerts.begin(), two.alerts.end(), [](const Alert& a) {
        return a.param == Param::boresight_roll && a.level == ParamState::drift;
      }));
      if (gap) {
        // The outage's blocks are reported, without returns, by both (equal block by block above).
        const auto empty = std::count_if(two.updates.begin(), two.updates.end(),
                                         [](const MonitorUpdate& u) { return u.block.status == BlockStatus::no_returns; });
        EXPECT_GT(empty, 0);
      }
    }
  }
}

}  // namespace
}  // namespace calmon
