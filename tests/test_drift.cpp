// Drift detection: the state machine on synthetic estimates, then a boresight step in a
// simulated production line through the whole Monitor.
#include "calmon/monitor.hpp"
#include "calmon/simulator.hpp"

#include <gtest/gtest.h>

#include <numbers>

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
  w.estimated = {Param::boresight_roll};
  w.estimate[index(Param::boresight_roll)] = value_deg * kDeg;
  w.sigma[index(Param::boresight_roll)] = sigma_deg * kDeg;
  w.covariance = Eigen::MatrixXd::Constant(1, 1, sigma_deg * sigma_deg * kDeg * kDeg);
  if (!observable) w.unobservable.push_back({Param::boresight_roll, "test"});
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

// A 0.05 degree roll step in a production line with POS AV-class INS: nothing before it, drift
// within a minute after it.
TEST(MonitorScenario, DetectsABoresightStepAndNothingBefore) {
  sim::Scenario sc;
  sc.pulse_rate_hz = 1000.0;
  sc.ins = sim::InsErrors::pos_av_class();
  sc.surface_white_noise_m = 0.05;
  sc.lines = {sim::production_line(0.0, 240.0, 0.3)};
  sc.changes = {{Param::boresight_roll, 120.0, 0.05 * kDeg, 0.0}};
  AdjustmentOptions a;
  a.estimate = mask_of({Param::boresight_roll, Param::boresight_pitch, Param::boresight_yaw});
  a.surface_roughness_m = 0.05;
  a.ins_correlated_attitude_sigma_rad = sc.ins.markov_attitude_rad;
  a.ins_correlated_position_sigma_m = sc.ins.markov_position_m;
  MonitorOptions mo = monitor_options(a, by_kind(0.001 * kDeg, 0.01, 0.0005), by_kind(0.005 * kDeg, 0.05, 0.001));
  mo.aligner.return_rate_hz = sc.pulse_rate_hz;
  mo.window.provisional_returns = 250;
  Monitor m(std::make_shared<PalmerScanner>(sc.nadir_angle_rad), mo);
  sim::SortieSimulator simu(sc);
  std::vector<InsSample> ins;
  std::vector<ReturnSample> ret;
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
  for (double t = 0.5;; t += 0.5) {
    ins.clear();
    ret.clear();
    const bool more = simu.advance(t, ins, ret);
    for (const auto& x : ins) m.push_ins(x);
    for (const auto& r : ret) m.push_return(r);
    take(m.poll());
    if (!more) break;
  }
  take(m.finish());
  EXPECT_GT(updates, 230u);
  EXPECT_TRUE(early.empty()) << early.front().message;
  ASSERT_GT(first_roll_drift_s, 120.0);
  EXPECT_LT(first_roll_drift_s - 120.0, 60.0);
  EXPECT_EQ(m.detector().status(Param::boresight_roll).state, ParamState::drift);
  EXPECT_EQ(m.counters().dropped(), 0u);
}

}  // namespace
}  // namespace calmon
