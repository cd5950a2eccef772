// The batch adjustment against simulated truth: the seed's scenarios, robustness, observability,
// and the honesty of its sigma over many seeds.
#include "calmon/adjustment.hpp"
#include "calmon/memory.hpp"
#include "calmon/normal_equations.hpp"
#include "calmon/simulator.hpp"
#include "calmon/sound_speed.hpp"

#include <Eigen/Cholesky>
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <string>
#include <numbers>
#include <random>
#include <mutex>
#include <thread>

namespace calmon {
namespace {

constexpr double kDeg = std::numbers::pi / 180.0;

AdjustmentOptions options_for(const sim::Scenario& sc, ParamMask estimate) {
  AdjustmentOptions o;
  o.estimate = estimate;
  o.sigma_range_m = sc.sigma_range_m;
  o.sigma_scan_angle_rad = sc.sigma_scan_angle_rad;
  o.surface_roughness_m = std::max(sc.surface_white_noise_m, sc.sea.significant_height_m / 4.0);
  return o;
}

const ParamMask kBoresight =
    mask_of({Param::boresight_roll, Param::boresight_pitch, Param::boresight_yaw});

struct SimRun {
  AdjustmentResult result;
  PreparedData data;
};

SimRun run(const sim::Scenario& sc, const AdjustmentOptions& o, double segment_s = 10.0) {
  const sim::SimulatedSortie s = sim::simulate(sc);
  const Trajectory traj(s.ins, 20'000'000);
  PreparationOptions prep;
  prep.segment_ns = static_cast<std::int64_t>(segment_s * 1e9);
  SimRun r;
  r.result = calibrate_batch(PalmerScanner(sc.nadir_angle_rad), traj, s.returns, prep, o, &r.data);
  return r;
}

// 3 sigma: the estimate is Gaussian about the truth with the reported sigma when the noise model
// is right; 3 sigma fails with probability 0.27 % per parameter for an honest sigma.
void expect_within_3_sigma(const AdjustmentResult& r, const ParamVector& truth) {
  for (Param p : r.estimated) {
    const double err = r.estimate[index(p)] - truth[index(p)];
    EXPECT_LT(std::abs(err), 3.0 * r.sigma[index(p)])
        << name(p) << " error " << to_display(p, err) << " sigma " << to_display(p, r.sigma[index(p)]);
  }
}

// Boresight, lever arm, range bias, nadir angle offset and latency estimated from zero; the
// parameters left out keep their true values (the survey's figures are right for those).
AdjustmentOptions nine_parameter_options(const sim::Scenario& sc) {
  const ParamMask nine = mask_of({Param::boresight_roll, Param::boresight_pitch, Param::boresight_yaw,
                                  Param::lever_arm_x, Param::lever_arm_y, Param::lever_arm_z,
                                  Param::range_bias, Param::nadir_angle_offset, Param::time_latency});
  AdjustmentOptions o = options_for(sc, nine);
  o.initial = sc.truth;
  for (Param p : all_params()) {
    if (nine[static_cast<std::size_t>(index(p))]) o.initial[index(p)] = 0.0;
  }
  return o;
}

TEST(Adjustment, SeedTwoOppositeLinesConvergeFromLargeMisalignment) {
  const sim::Scenario sc = sim::seed_two_opposite_lines(50.0);
  const SimRun r = run(sc, options_for(sc, kBoresight));
  ASSERT_EQ(r.result.status, AdjustmentStatus::ok) << to_string(r.result.status);
  EXPECT_GT(r.result.returns_used, 1800u);
  expect_within_3_sigma(r.result, sc.truth);
  EXPECT_TRUE(r.result.unobservable.empty()) << r.result.unobservable.front().reason;
  // The seed reports 0.0022/0.0023/0.0118 degrees; same order with POS AV-class noise.
  EXPECT_LT(to_display(Param::boresight_yaw, r.result.sigma[index(Param::boresight_yaw)]), 0.05);
  EXPECT_NEAR(r.result.sigma0_squared, 1.0, 0.15);
}

TEST(Adjustment, SeedOneDynamicLineAtLowAndHighRate) {
  for (double rate : {50.0, 2000.0}) {
    const sim::Scenario sc = sim::seed_one_dynamic_line(rate, rate < 100 ? 38.0 : 18.8);
    const SimRun r = run(sc, options_for(sc, kBoresight));
    ASSERT_EQ(r.result.status, AdjustmentStatus::ok) << rate;
    expect_within_3_sigma(r.result, sc.truth);
    EXPECT_TRUE(r.result.unobservable.empty()) << rate;
  }
}

// One return per INS solution, so that the white INS errors of the simulation are independent
// between returns, as the adjustment's weights assume. (At higher rates returns share INS errors
// and the white-noise sigma is optimistic: bench/ measures it, the windowed estimator corrects it.)
TEST(Adjustment, SmallMisalignmentsWithLeverArmRangeBiasAndLatency) {
  sim::Scenario sc = sim::seed_four_lines(200.0);
  const AdjustmentOptions o = nine_parameter_options(sc);
  const SimRun r = run(sc, o);
  ASSERT_EQ(r.result.status, AdjustmentStatus::ok);
  expect_within_3_sigma(r.result, sc.truth);
  EXPECT_NEAR(r.result.estimate[index(Param::time_latency)], 0.004, 3.0 * r.result.sigma[index(Param::time_latency)]);
}

TEST(Adjustment, OutliersAreRejectedAndCounted) {
  sim::Scenario sc = sim::seed_one_dynamic_line(1000.0, 20.0);
  sc.outlier_fraction = 0.05;
  const sim::SimulatedSortie s = sim::simulate(sc);
  const Trajectory traj(s.ins, 20'000'000);
  PreparedData d;
  const AdjustmentResult r = calibrate_batch(PalmerScanner(sc.nadir_angle_rad), traj, s.returns,
                                             PreparationOptions{}, options_for(sc, kBoresight), &d);
  ASSERT_EQ(r.status, AdjustmentStatus::ok);
  expect_within_3_sigma(r, sc.truth);
  // Injected outliers flagged as surface that reached the adjustment, against those it rejected.
  std::size_t flagged_outliers = 0;
  for (std::size_t i = 0; i < s.returns.size(); ++i) {
    if (s.outlier[i] && (s.returns[i].flags & kFlagWaterSurface)) ++flagged_outliers;
  }
  ASSERT_GT(flagged_outliers, 500u);
  EXPECT_EQ(d.dropped_not_surface + d.observations.size(), s.returns.size());
  // The outliers above the surface are metres away (tens of sigma); those just below (0.5 m or
  // more) are 4+ sigma at 0.05 m roughness; a 4-sigma gate rejects nearly all and only 6e-5 of
  // good returns: rejected within [0.9, 1.05] of the injected count.
  EXPECT_GT(static_cast<double>(r.returns_rejected), 0.9 * static_cast<double>(flagged_outliers));
  EXPECT_LT(static_cast<double>(r.returns_rejected), 1.05 * static_cast<double>(flagged_outliers));
  // sigma0^2 is not checked here: at 1 kHz the simulator's white 200 Hz INS errors, interpolated,
  // have 2/3 of the variance the INS reports (real INS errors are smooth and do not shrink so).
}

// Degenerate geometry, with the small misalignments of a real installation, whose surveyed
// boresight is known to a degree (the prior), over a runway: one plane for the whole calibration
// (one segment) with a free tilt, as in the seed.
constexpr double kOnePlane_s = 1e4;
AdjustmentOptions runway_options(const sim::Scenario& sc) {
  AdjustmentOptions o = options_for(sc, kBoresight);
  o.tilt_prior_sigma_rad = kNoPrior;
  for (Param p : {Param::boresight_roll, Param::boresight_pitch, Param::boresight_yaw}) {
    o.prior_sigma[index(p)] = 1.0 * kDeg;
  }
  return o;
}

sim::Scenario small_misalignment(sim::Scenario sc) {
  sc.truth[index(Param::boresight_roll)] = 0.3 * kDeg;
  sc.truth[index(Param::boresight_pitch)] = -0.2 * kDeg;
  sc.truth[index(Param::boresight_yaw)] = 0.5 * kDeg;
  return sc;
}

TEST(Adjustment, OppositeLinesWithOppositePitchDecideAllThreeOnARunway) {
  const sim::Scenario sc = small_misalignment(sim::seed_two_opposite_lines(50.0));
  const SimRun r = run(sc, runway_options(sc), kOnePlane_s);
  ASSERT_EQ(r.result.status, AdjustmentStatus::ok);
  EXPECT_TRUE(r.result.unobservable.empty());
  expect_within_3_sigma(r.result, sc.truth);
}

TEST(Adjustment, OppositeLinesWithTheSamePitchCannotDecideYaw) {
  sim::Scenario sc = small_misalignment(sim::seed_two_opposite_lines(50.0));
  sc.lines[1].pitch_rad = sc.lines[0].pitch_rad;  // both nose-up 10 degrees
  const SimRun r = run(sc, runway_options(sc), kOnePlane_s);
  EXPECT_FALSE(r.result.observable(Param::boresight_yaw));
  EXPECT_TRUE(r.result.observable(Param::boresight_pitch));
}

TEST(Adjustment, LevelStraightLineWithFreeTiltCannotDecideYawOrRoll) {
  sim::Scenario sc = small_misalignment(sim::seed_one_dynamic_line(50.0, 38.0));
  sc.lines[0].roll.clear();
  sc.lines[0].yaw.clear();
  const SimRun r = run(sc, runway_options(sc), kOnePlane_s);
  EXPECT_FALSE(r.result.observable(Param::boresight_yaw));
  EXPECT_FALSE(r.result.observable(Param::boresight_roll));
  // Pitch shows as the helix of the seed's FIG. 8 and stays observable.
  EXPECT_TRUE(r.result.observable(Param::boresight_pitch));
  const auto it = std::find_if(r.result.unobservable.begin(), r.result.unobservable.end(),
                               [](const UnobservableParam& u) { return u.param == Param::boresight_yaw; });
  ASSERT_NE(it, r.result.unobservable.end());
  EXPECT_FALSE(it->reason.empty());
  // Its sigma is the prior's, not a confident figure, and its value stays at the start value.
  EXPECT_NEAR(r.result.sigma[index(Param::boresight_yaw)], 1.0 * kDeg, 0.01 * kDeg);
  // (The frozen direction turns slightly between iterations: 1e-5 rad is 1/87 of the 0.05 deg bound.)
  EXPECT_NEAR(r.result.estimate[index(Param::boresight_yaw)], 0.0, 1e-5);
}

TEST(Adjustment, LevelLineOverTheSeaDecidesRollFromTheLevelSurface) {
  // Over the sea the surface is level (tight tilt prior), so one level line shows roll as tilt.
  sim::Scenario sc = small_misalignment(sim::seed_one_dynamic_line(50.0, 38.0));
  sc.lines[0].roll.clear();
  sc.lines[0].yaw.clear();
  const SimRun r = run(sc, options_for(sc, kBoresight));
  EXPECT_TRUE(r.result.observable(Param::boresight_roll));
  EXPECT_FALSE(r.result.observable(Param::boresight_yaw));
}

TEST(Adjustment, TooFewReturnsIsAStatusNotACrash) {
  const sim::Scenario sc = sim::seed_two_opposite_lines(50.0);
  const sim::SimulatedSortie s = sim::simulate(sc);
  const Trajectory traj(s.ins, 20'000'000);
  const std::vector<ReturnSample> few(s.returns.begin(), s.returns.begin() + 5);
  const AdjustmentResult r = calibrate_batch(PalmerScanner(sc.nadir_angle_rad), traj, few,
                                             PreparationOptions{}, options_for(sc, kBoresight));
  EXPECT_EQ(r.status, AdjustmentStatus::not_enough_returns);
  const AdjustmentResult none = calibrate_batch(PalmerScanner(sc.nadir_angle_rad), traj, s.returns,
                                                PreparationOptions{}, options_for(sc, ParamMask{}));
  EXPECT_EQ(none.status, AdjustmentStatus::nothing_to_estimate);
}

// Sigma honesty: with white noise whose sigma the adjustment is told, the spread of estimates over
// many seeds equals the reported sigma. 200 seeds estimate a standard deviation to about 5 %
// (1/sqrt(2N)), so the required ratio window [0.8, 1.25] is a 4-sigma test.
TEST(Adjustment, MonteCarloSpreadMatchesReportedSigma) {
  constexpr int kSeeds = 200;
  std::vector<Eigen::Vector3d> err;
  Eigen::Vector3d mean_sigma = Eigen::Vector3d::Zero();
  for (int seed = 1; seed <= kSeeds; ++seed) {
    sim::Scenario sc = sim::seed_two_opposite_lines(50.0);
    sc.seed = static_cast<std::uint64_t>(seed);
    const SimRun r = run(sc, options_for(sc, kBoresight));
    ASSERT_EQ(r.result.status, AdjustmentStatus::ok);
    Eigen::Vector3d e, s;
    for (int k = 0; k < 3; ++k) {
      e[k] = r.result.estimate[k] - sc.truth[k];
      s[k] = r.result.sigma[k];
    }
    err.push_back(e);
    mean_sigma += s / kSeeds;
  }
  Eigen::Vector3d mean = Eigen::Vector3d::Zero(), var = Eigen::Vector3d::Zero();
  for (const auto& e : err) mean += e / kSeeds;
  for (const auto& e : err) var += (e - mean).cwiseAbs2() / (kSeeds - 1);
  for (int k = 0; k < 3; ++k) {
    const double ratio = std::sqrt(var[k]) / mean_sigma[k];
    EXPECT_GT(ratio, 0.8) << name(param_at(k));
    EXPECT_LT(ratio, 1.25) << name(param_at(k));
    // And no bias: the mean error is within 4 standard errors of zero.
    EXPECT_LT(std::abs(mean[k]), 4.0 * mean_sigma[k] / std::sqrt(kSeeds)) << name(param_at(k));
  }
}

// When every return has its own INS errors and none are slow, the honest covariance (the
// sandwich of the noise model) must be the formal one exactly: the estimator is then the best
// linear one and P Cov(score) P = P. Two opposite lines at 50 Hz under a 200 Hz INS: no two
// returns share an INS solution. With every pass apart (fuse_passes off) the sums are made with
// the solution's own surface gains, and the tolerance is rounding in sums of 1,900 returns. By
// default they are made in the pass that linearises the solution, with the gains of the point a
// step before, and the reported bound on that (covariance_gain_error, 1.6e-4 here) must hold:
// the sigmas measured 4e-8 to 1e-6 of themselves from the formal ones.
TEST(Adjustment, HonestSigmaIsTheFormalOneWhenEveryReturnHasItsOwnErrors) {
  const sim::Scenario sc = sim::seed_two_opposite_lines(50.0);
  AdjustmentOptions o = options_for(sc, kBoresight);
  o.fuse_passes = false;
  const SimRun apart = run(sc, o);
  ASSERT_EQ(apart.result.status, AdjustmentStatus::ok);
  EXPECT_EQ(apart.result.covariance_gain_error, 0.0);
  for (Param p : apart.result.estimated) {
    EXPECT_NEAR(apart.result.sigma[index(p)], apart.result.sigma_formal[index(p)],
                1e-9 * apart.result.sigma_formal[index(p)]) << name(p);
    EXPECT_EQ(apart.result.sigma_ins_slow[index(p)], 0.0) << name(p);
  }
  ASSERT_EQ(apart.result.floor_factor.size(), 3u);
  const SimRun fused = run(sc, options_for(sc, kBoresight));
  ASSERT_EQ(fused.result.status, AdjustmentStatus::ok);
  // Two passes fewer: the first linearisation's (made with the start surfaces) and the sums'.
  EXPECT_EQ(fused.result.passes + 2, apart.result.passes);
  const double bound = fused.result.covariance_gain_error;
  EXPECT_GT(bound, 0.0);
  EXPECT_LE(bound, 5e-3);
  for (Param p : fused.result.estimated) {
    EXPECT_NEAR(fused.result.sigma[index(p)], fused.result.sigma_formal[index(p)],
                (1e-9 + bound) * fused.result.sigma_formal[index(p)]) << name(p);
  }
}

// A 30 s production line at 1 kHz (5 returns per 200 Hz INS solution) over a 5 cm sea with a
// small misalignment and POS AV-class INS errors, most of them slow (Gauss-Markov, 60 s
// attitude, 300 s position).
sim::Scenario slow_ins_production_line(std::uint64_t seed) {
  sim::Scenario sc;
  sc.pulse_rate_hz = 1000.0;
  sc.lines = {sim::production_line(0.0, 30.0, 0.3)};
  sc.truth[index(Param::boresight_roll)] = 0.02 * kDeg;
  sc.truth[index(Param::boresight_pitch)] = -0.01 * kDeg;
  sc.truth[index(Param::boresight_yaw)] = 0.03 * kDeg;
  sc.surface_white_noise_m = 0.05;
  sc.ins = sim::InsErrors::pos_av_class();
  sc.seed = seed;
  return sc;
}

// The slow part of the scenario's INS errors given to calmon, as a configuration would.
void give_slow_ins_errors(const sim::Scenario& sc, AdjustmentOptions& o) {
  o.ins_correlated_attitude_sigma_rad = sc.ins.markov_attitude_rad;
  o.ins_correlated_position_sigma_m = sc.ins.markov_position_m;
  o.ins_attitude_correlation_s = sc.ins.markov_attitude_tau_s;
  o.ins_position_correlation_s = sc.ins.markov_position_tau_s;
}

// Honest sigma where it matters: a production line (1 kHz returns, 5 per 200 Hz INS solution),
// POS AV-class INS errors, most of them slow (Gauss-Markov, 60 s attitude, 300 s position), the
// slow part given to calmon as a configuration would. Over 40 seeds the RMS error about the truth
// divided by the mean reported sigma must lie in [0.7, 1.4] for roll, pitch and yaw (measured
// 0.81, 1.05 and 0.95; yaw's share of the slow error, which the aircraft's attitude changes carry,
// was the window's blind spot, WindowedEstimator.ConsiderCovarianceIsTheSlowInsErrorsEffect): 40
// seeds estimate an RMS to about 11 % (1/sqrt(2N)), so the window is about 3 standard errors wide
// either side.
// The formal sigma (what calmon reported before the honest one) fails the same check by far:
// its ratio must exceed 3 (measured 10-20 at 50 seeds in bench_seed_table), so this test tells
// an honest sigma from least squares' own.
TEST(Adjustment, HonestSigmaMatchesTheSpreadUnderSharedAndSlowInsErrors) {
  constexpr int kSeeds = 40;
  double sum2[3] = {0, 0, 0}, sigma[3] = {0, 0, 0}, formal[3] = {0, 0, 0};
  for (int seed = 1; seed <= kSeeds; ++seed) {
    const sim::Scenario sc = slow_ins_production_line(static_cast<std::uint64_t>(500 + seed));
    AdjustmentOptions o = options_for(sc, kBoresight);
    give_slow_ins_errors(sc, o);
    const SimRun r = run(sc, o, 5.0);
    ASSERT_EQ(r.result.status, AdjustmentStatus::ok) << seed;
    for (int k = 0; k < 3; ++k) {
      const double e = r.result.estimate[k] - sc.truth[k];
      sum2[k] += e * e;
      sigma[k] += r.result.sigma[k] / kSeeds;
      formal[k] += r.result.sigma_formal[k] / kSeeds;
      // The slow INS part is a part of the honest sigma, never more.
      EXPECT_LE(r.result.sigma_ins_slow[k], r.result.sigma[k] * (1.0 + 1e-12));
    }
  }
  for (int k = 0; k < 3; ++k) {
    const double rms = std::sqrt(sum2[k] / kSeeds);
    std::printf("%s: RMS / honest sigma %.2f, RMS / formal sigma %.2f\n", std::string(name(param_at(k))).c_str(),
                rms / sigma[k], rms / formal[k]);
    EXPECT_GT(rms / sigma[k], 0.7) << name(param_at(k)) << " sigma " << sigma[k] / kDeg << " deg, rms " << rms / kDeg;
    EXPECT_LT(rms / sigma[k], 1.4) << name(param_at(k)) << " sigma " << sigma[k] / kDeg << " deg, rms " << rms / kDeg;
    // Yaw's error is not mostly the slow INS error (formal 2.4 times too small), so only roll's
    // and pitch's formal sigma is far off.
    if (k < 2) {
      EXPECT_GT(rms / formal[k], 3.0) << name(param_at(k));
    }
  }
}


// The last step taken without the pass at its point (AdjustmentOptions::fuse_passes): a
// calibration near its reference (the start at the truth, a first step of a few formal sigmas)
// makes the honest covariance's sums in its second pass, with the first linearisation's gains,
// and ends there when the step from that point is below 0.1 sigma. Against passes of their own
// (fuse_passes off: the first linearisation, each trial point and the sums in passes of their
// own, ending where a step is below 1e-4 sigma; five passes, three iterations here): two passes
// and two iterations, the same estimate to rounding (both end at the second point; 1e-9 of a
// formal sigma, measured 1e-14), the formal sigma to 1e-5 of itself (the covariance of a point
// less than 0.1 sigma away; measured 1e-6) and the honest sigma to 3e-3 of itself (its gains one
// step old; measured 2e-6 to 1.5e-3, a hundredth of the sigma's own uncertainty over 40 seeds).
TEST(Adjustment, LastStepIsTakenWithoutItsPass) {
  for (const std::uint64_t seed : {79u, 80u, 81u}) {
    const sim::Scenario sc = slow_ins_production_line(seed);
    AdjustmentOptions o = options_for(sc, kBoresight);
    give_slow_ins_errors(sc, o);
    o.initial = sc.truth;
    const SimRun fused = run(sc, o, 5.0);
    o.fuse_passes = false;
    const SimRun separate = run(sc, o, 5.0);
    ASSERT_EQ(fused.result.status, AdjustmentStatus::ok) << seed;
    ASSERT_EQ(separate.result.status, AdjustmentStatus::ok) << seed;
    EXPECT_EQ(fused.result.passes, 2) << seed;
    EXPECT_EQ(fused.result.iterations, 2) << seed;
    EXPECT_EQ(fused.result.iterations + 1, separate.result.iterations) << seed;
    EXPECT_EQ(fused.result.returns_used, separate.result.returns_used) << seed;
    for (Param p : fused.result.estimated) {
      const double formal = separate.result.sigma_formal[index(p)];
      EXPECT_NEAR(fused.result.estimate[index(p)], separate.result.estimate[index(p)], 1e-9 * formal)
          << seed << " " << name(p);
      EXPECT_NEAR(fused.result.sigma_formal[index(p)], formal, 1e-5 * formal) << seed << " " << name(p);
      EXPECT_NEAR(fused.result.sigma[index(p)], separate.result.sigma[index(p)], 3e-3 * separate.result.sigma[index(p)])
          << seed << " " << name(p);
    }
  }
}

// Passes made together against the same work in passes of their own (AdjustmentOptions::
// fuse_passes). (1) The first linearisation in the pass that finds the start surfaces: the same
// rows, added to the segments' sums in another order where a return's z was near the gate, so
// the same to rounding: estimates within 1e-6 sigma (measured 1e-14 of the value on the sortie
// simulations). (2) The honest covariance's sums in the pass that linearises the solution, with
// the gains of the linearisation one step before: the covariance may differ by what that step
// (less than 0.1 sigma) and the returns it moved across the gate change in the surface
// elimination gains: 1e-9 to 2e-6 of a sigma on the sortie simulations of bench/batch_scale.sh;
// 1e-4 here, far below the sigma's own uncertainty (10 % over 40 seeds above). With gains two
// steps old it fails. Both INS weightings, slow INS errors, 3 and 9 parameters.
TEST(Adjustment, FusedPassesAgreeWithSeparatePasses) {
  const sim::Scenario sc = slow_ins_production_line(77);
  for (const bool nine : {false, true}) {
    for (const bool shared : {false, true}) {
      AdjustmentOptions o = nine ? nine_parameter_options(sc) : options_for(sc, kBoresight);
      give_slow_ins_errors(sc, o);
      o.ins_shared_weighting = shared;
      const SimRun fused = run(sc, o, 5.0);
      o.fuse_passes = false;
      const SimRun separate = run(sc, o, 5.0);
      const std::string what = std::string(nine ? "9 parameters" : "boresight") + (shared ? ", shared INS" : "");
      ASSERT_EQ(fused.result.status, AdjustmentStatus::ok) << what;
      ASSERT_EQ(separate.result.status, AdjustmentStatus::ok) << what;
      // One pass fewer for each part made together. (1) needs every return weighted on its own.
      // (2): with 9 parameters weighted as independent the last step tried (0.0009 sigma) is
      // refused, its cost higher by the gate's rounding, so the solution is the point before,
      // whose sums are made in a pass of their own again.
      const int fewer = (shared ? 0 : 1) + (nine && !shared ? 0 : 1);
      EXPECT_EQ(fused.result.passes + fewer, separate.result.passes) << what;
      EXPECT_EQ(fused.result.iterations, separate.result.iterations) << what;
      EXPECT_EQ(fused.result.returns_used, separate.result.returns_used) << what;
      EXPECT_NEAR(fused.result.sigma0_squared, separate.result.sigma0_squared, 1e-9 * separate.result.sigma0_squared)
          << what;
      for (Param p : all_params()) {
        const double sigma = separate.result.sigma[index(p)];
        EXPECT_NEAR(fused.result.estimate[index(p)], separate.result.estimate[index(p)], 1e-6 * sigma)
            << what << " " << name(p);
        EXPECT_NEAR(fused.result.sigma_formal[index(p)], separate.result.sigma_formal[index(p)],
                    1e-6 * separate.result.sigma_formal[index(p)])
            << what << " " << name(p);
        EXPECT_NEAR(fused.result.sigma[index(p)], sigma, 1e-4 * sigma) << what << " " << name(p);
        EXPECT_NEAR(fused.result.sigma_ins_slow[index(p)], separate.result.sigma_ins_slow[index(p)], 1e-4 * sigma)
            << what << " " << name(p);
      }
      // The first step alone, from the first linearisation: (1) is the same to rounding (the step
      // is about 70 sigma; measured 3e-15 sigma with 3 parameters, 3e-9 with the 9, whose normal
      // matrix is far worse conditioned; 1e-7).
      AdjustmentOptions one = o;
      one.max_iterations = 1;
      const SimRun first_separate = run(sc, one, 5.0);
      one.fuse_passes = true;
      const SimRun first_fused = run(sc, one, 5.0);
      for (Param p : all_params()) {
        const double sigma = separate.result.sigma[index(p)];
        EXPECT_NEAR(first_fused.result.estimate[index(p)], first_separate.result.estimate[index(p)], 1e-7 * sigma)
            << what << " " << name(p);
      }
      const MatN& a = fused.result.covariance;
      const MatN& b = separate.result.covariance;
      ASSERT_EQ(a.rows(), b.rows()) << what;
      for (int i = 0; i < a.rows(); ++i) {
        for (int j = 0; j < a.cols(); ++j) {
          EXPECT_NEAR(a(i, j), b(i, j), 1e-4 * std::sqrt(b(i, i) * b(j, j))) << what << " " << i << "," << j;
        }
      }
    }
  }
}

}  // namespace
}  // namespace calmon

namespace calmon {
namespace {

// A slow-INS production line in 5 s segments, prepared: its options (boresight, slow INS
// errors), observations (over 1000) and segment count (4 or more).
struct PreparedSlowInsLine {
  sim::Scenario sc;
  AdjustmentOptions o;
  std::vector<Observation> obs;
  int segments = 0;
};

void prepare_slow_ins_line(std::uint64_t seed, PreparedSlowInsLine& l) {
  l.sc = slow_ins_production_line(seed);
  l.o = options_for(l.sc, kBoresight);
  give_slow_ins_errors(l.sc, l.o);
  l.obs = run(l.sc, l.o, 5.0).data.observations;
  for (const Observation& ob : l.obs) l.segments = std::max(l.segments, ob.segment + 1);
  ASSERT_GT(l.obs.size(), 1000u);
  ASSERT_GE(l.segments, 4);
}

// The first linearisation cannot be made in the start surfaces' pass when the sea calms: the
// returns added there as well inside 0.75 of the gate by the robust scale so far (a rough first
// quarter: range noise of 0.3 m) would not all pass the gate of the whole pass's scale. The
// adjustment must then make it in a pass of its own, exactly as with fuse_passes off: estimates
// equal to the bit, fewer passes only for the honest covariance's sums and the last step's.
TEST(Adjustment, FirstLinearisationIsMadeApartWhenTheSeaCalms) {
  PreparedSlowInsLine line;
  ASSERT_NO_FATAL_FAILURE(prepare_slow_ins_line(78, line));
  auto& [sc, o, obs, segments] = line;
  const PalmerScanner palmer(sc.nadir_angle_rad);
  // The same sea throughout: both parts are made together (two passes fewer).
  const AdjustmentResult steady = adjust(palmer, obs, segments, o);
  o.fuse_passes = false;
  const AdjustmentResult steady_apart = adjust(palmer, obs, segments, o);
  EXPECT_EQ(steady.passes + 2, steady_apart.passes);
  std::mt19937_64 rng(5);
  std::normal_distribution<double> rough(0.0, 0.3);
  for (Observation& ob : obs) {
    if (ob.segment < segments / 4) ob.range_m += rough(rng);
  }
  const AdjustmentResult separate = adjust(palmer, obs, segments, o);
  o.fuse_passes = true;
  const AdjustmentResult fused = adjust(palmer, obs, segments, o);
  ASSERT_EQ(fused.status, AdjustmentStatus::ok);
  ASSERT_EQ(separate.status, AdjustmentStatus::ok);
  // Two passes fewer: the honest covariance's sums, and the pass at the last step's point (taken
  // without it, LastStepIsTakenWithoutItsPass), which also ends one iteration sooner; the
  // covariance is then the point's before, less than 0.1 sigma away.
  EXPECT_EQ(fused.passes + 2, separate.passes);
  EXPECT_EQ(fused.iterations + 1, separate.iterations);
  EXPECT_EQ(fused.returns_used, separate.returns_used);
  EXPECT_EQ(fused.returns_rejected, separate.returns_rejected);
  for (Param p : all_params()) {
    EXPECT_EQ(fused.estimate[index(p)], separate.estimate[index(p)]) << name(p);
    EXPECT_NEAR(fused.sigma_formal[index(p)], separate.sigma_formal[index(p)], 1e-5 * separate.sigma_formal[index(p)])
        << name(p);
    // The honest sigma's gains are then one step older (as LastStepIsTakenWithoutItsPass):
    // 3e-3 of itself, measured 1.9e-3 for yaw.
    EXPECT_NEAR(fused.sigma[index(p)], separate.sigma[index(p)], 3e-3 * separate.sigma[index(p)]) << name(p);
  }
}

// adjust() on observations in memory scans them once to learn two things: whether they are in
// time order (if not, it adjusts a sorted copy) and whether every segment's observations follow
// one another (only then is the first linearisation made in the start surfaces' pass). Out of
// time order: the sorted observations' result to the bit. Segments interleaved: no first pass
// fused (one pass fewer than with fusing off, where contiguous segments give two), and the
// estimates those of fusing off to 1e-6 sigma (as FusedPassesAgreeWithSeparatePasses).
TEST(Adjustment, ObservationsOutOfTimeOrderOrWithInterleavedSegments) {
  PreparedSlowInsLine line;
  ASSERT_NO_FATAL_FAILURE(prepare_slow_ins_line(78, line));
  auto& [sc, o, obs, segments] = line;
  const PalmerScanner palmer(sc.nadir_angle_rad);
  const AdjustmentResult sorted = adjust(palmer, obs, segments, o);
  ASSERT_EQ(sorted.status, AdjustmentStatus::ok);
  ASSERT_TRUE(std::adjacent_find(obs.begin(), obs.end(), [](const Observation& a, const Observation& b) {
                return a.time_ns >= b.time_ns;
              }) == obs.end());  // distinct times: sorting the rotated copy restores this order
  std::vector<Observation> rotated = obs;
  std::rotate(rotated.begin(), rotated.begin() + static_cast<std::ptrdiff_t>(rotated.size() / 3), rotated.end());
  const AdjustmentResult resorted = adjust(palmer, rotated, segments, o);
  EXPECT_EQ(resorted.passes, sorted.passes);
  for (Param p : all_params()) {
    EXPECT_EQ(resorted.estimate[index(p)], sorted.estimate[index(p)]) << name(p);
    EXPECT_EQ(resorted.sigma[index(p)], sorted.sigma[index(p)]) << name(p);
  }
  // Two surfaces in each segment's stretch, every other return on each: segments 2k and 2k + 1
  // interleave.
  std::vector<Observation> interleaved = obs;
  for (std::size_t i = 0; i < interleaved.size(); ++i) interleaved[i].segment = 2 * obs[i].segment + static_cast<int>(i % 2);
  const AdjustmentResult fused = adjust(palmer, interleaved, 2 * segments, o);
  o.fuse_passes = false;
  const AdjustmentResult apart = adjust(palmer, interleaved, 2 * segments, o);
  ASSERT_EQ(fused.status, AdjustmentStatus::ok);
  ASSERT_EQ(apart.status, AdjustmentStatus::ok);
  EXPECT_EQ(fused.passes + 1, apart.passes);
  EXPECT_EQ(fused.returns_used, apart.returns_used);
  for (Param p : all_params()) {
    EXPECT_NEAR(fused.estimate[index(p)], apart.estimate[index(p)], 1e-6 * apart.sigma[index(p)]) << name(p);
  }
}

// The slow INS share of a group of one return in one rank-2 update (slow_share_single, the
// default weighting's honest covariance) against the general form, one slow_share_lower per
// INS component with u_c = d_c h. Random influences, partials and recursions of realistic scale
// (h up to 1e3, d up to 400 m, F the sum of many earlier returns), one component without a slow
// error; 20 steps of the recursion. Tolerance 1e-12 of the largest entry: the two sum the same
// products in another order.
TEST(Adjustment, SlowShareOfOneReturnEqualsTheSixComponentForm) {
  std::mt19937_64 rng(11);
  std::normal_distribution<double> n01;
  for (const int n : {3, 9, 13}) {
    std::vector<double> A(static_cast<std::size_t>(n * n), 0.0), B = A;
    std::vector<double> F(static_cast<std::size_t>(n * 6)), G;
    for (double& f : F) f = 1e4 * n01(rng);
    G = F;
    const double sigma[6] = {1e-5, 2e-5, 0.0, 0.05, 0.05, 0.1};
    const double rho_att = 0.999, rho_pos = 0.9999;
    for (int step = 0; step < 20; ++step) {
      std::vector<double> h(static_cast<std::size_t>(n));
      for (double& x : h) x = 1e3 * n01(rng);
      double d[6];
      for (int c = 0; c < 6; ++c) d[c] = (c < 3 ? 400.0 : 1.0) * n01(rng);
      slow_share_single(A.data(), F.data(), h.data(), d, sigma, rho_att, rho_pos, n);
      for (int c = 0; c < 6; ++c) {
        std::vector<double> u(static_cast<std::size_t>(n));
        for (int i = 0; i < n; ++i) u[static_cast<std::size_t>(i)] = d[c] * h[static_cast<std::size_t>(i)];
        double* g = G.data() + c * n;
        for (int i = 0; i < n; ++i) g[i] = (c < 3 ? rho_att : rho_pos) * g[i] + u[static_cast<std::size_t>(i)];
        if (sigma[c] == 0.0) continue;
        slow_share_lower(B.data(), u.data(), g, sigma[c] * sigma[c], n);
      }
    }
    double largest = 0.0, f_largest = 0.0;
    for (int j = 0; j < n; ++j) {
      for (int i = j; i < n; ++i) largest = std::max(largest, std::abs(B[static_cast<std::size_t>(j * n + i)]));
    }
    for (double g : G) f_largest = std::max(f_largest, std::abs(g));
    ASSERT_GT(largest, 0.0);
    for (int j = 0; j < n; ++j) {
      for (int i = j; i < n; ++i) {
        EXPECT_NEAR(A[static_cast<std::size_t>(j * n + i)], B[static_cast<std::size_t>(j * n + i)], 1e-12 * largest)
            << "n " << n << " (" << i << ", " << j << ")";
      }
    }
    for (std::size_t k = 0; k < F.size(); ++k) EXPECT_NEAR(F[k], G[k], 1e-12 * f_largest) << "n " << n << " F " << k;
  }
}

// The white INS columns and the score of an interval's returns summed by white_share_single
// (the fixed kernel for three parameters, the loop for the others) against the outer products
// written out with Eigen: Ta = sum (1 - f) h d^T, Tb = sum f h d^T, score = sum g h. Fifty
// returns of realistic scale, as an interval at 10 kHz and 200 Hz has. Tolerance 1e-13 of the
// largest entry: the same products, summed in the same order but for the Eigen expression's.
TEST(Adjustment, WhiteShareOfReturnsEqualsTheirOuterProducts) {
  std::mt19937_64 rng(12);
  std::normal_distribution<double> n01;
  std::uniform_real_distribution<double> u01(0.0, 1.0);
  for (const int n : {3, 9, 13}) {
    using MatN6 = Eigen::Matrix<double, Eigen::Dynamic, 6>;
    MatN6 Ta = MatN6::Zero(n, 6), Tb = MatN6::Zero(n, 6), Ra = Ta, Rb = Tb;
    Eigen::VectorXd score = Eigen::VectorXd::Zero(n), rscore = score;
    for (int r = 0; r < 50; ++r) {
      Eigen::VectorXd h(n);
      for (int i = 0; i < n; ++i) h[i] = 1e3 * n01(rng);
      Eigen::Matrix<double, 6, 1> d;
      for (int c = 0; c < 6; ++c) d[c] = (c < 3 ? 400.0 : 1.0) * n01(rng);
      const double f = u01(rng), g = 0.2 * n01(rng);
      white_share_single(Ta.data(), Tb.data(), score.data(), h.data(), d.data(), f, g, n);
      Ra += (1.0 - f) * h * d.transpose();
      Rb += f * h * d.transpose();
      rscore += g * h;
    }
    const double largest = std::max(Ra.cwiseAbs().maxCoeff(), Rb.cwiseAbs().maxCoeff());
    ASSERT_GT(largest, 0.0);
    EXPECT_LE((Ta - Ra).cwiseAbs().maxCoeff(), 1e-13 * largest) << "n " << n;
    EXPECT_LE((Tb - Rb).cwiseAbs().maxCoeff(), 1e-13 * largest) << "n " << n;
    EXPECT_LE((score - rscore).cwiseAbs().maxCoeff(), 1e-13 * rscore.cwiseAbs().maxCoeff()) << "n " << n;
  }
}

// The honest covariance's white INS columns summed per INS interval (the default) against the
// same columns added to the solutions' records return by return (sum_ins_intervals off, the
// plain form), on production lines at 1 kHz under a 200 Hz INS (five returns an interval) with
// slow INS errors modelled, boresight alone and with the lever arm and range bias (the fixed
// kernel and the loop). With three parameters the summed form is also the fixed 4-lane kernel
// (honest_sums3_add), the plain one the per-parameter-count kernels (rank1_lower,
// white_share_single, slow_share_single). The estimate does not depend on the sums: equal to
// the bit. The sigmas, and their slow INS part, to 1e-11 of themselves: the same products
// summed in another order and with fused multiply-adds (measured up to 1.4e-13 in the release
// build; 1.7e-12 in the sanitizers' build, without the AVX2 clone, for seed 92's weakly
// determined yaw, whose sigma of 0.38 rad is mostly the prior's and amplifies the sums'
// rounding).
// A lost interval (the last one at the end of the pass, say) moves them by its share: by 1.2e-7
// of roll's sigma here, tried.
TEST(Adjustment, IntervalSumsEqualTheReturnByReturnSums) {
  ParamMask seven = kBoresight;
  for (const Param p : {Param::lever_arm_x, Param::lever_arm_y, Param::range_bias, Param::scan_azimuth_offset}) {
    seven[static_cast<std::size_t>(index(p))] = true;
  }
  for (const ParamMask& mask : {kBoresight, seven}) {
    for (const std::uint64_t seed : {91u, 92u}) {
      const sim::Scenario sc = slow_ins_production_line(seed);
      AdjustmentOptions o = options_for(sc, mask);
      give_slow_ins_errors(sc, o);
      const SimRun summed = run(sc, o, 5.0);
      o.sum_ins_intervals = false;
      const SimRun plain = run(sc, o, 5.0);
      ASSERT_EQ(summed.result.status, AdjustmentStatus::ok) << seed;
      ASSERT_EQ(plain.result.status, AdjustmentStatus::ok) << seed;
      ASSERT_GE(summed.result.estimated.size(), 3u);
      for (Param p : summed.result.estimated) {
        EXPECT_EQ(summed.result.estimate[index(p)], plain.result.estimate[index(p)]) << seed << " " << name(p);
        EXPECT_NEAR(summed.result.sigma[index(p)], plain.result.sigma[index(p)], 1e-11 * plain.result.sigma[index(p)])
            << seed << " " << name(p);
        EXPECT_NEAR(summed.result.sigma_ins_slow[index(p)], plain.result.sigma_ins_slow[index(p)],
                    1e-11 * plain.result.sigma_ins_slow[index(p)]) << seed << " " << name(p);
      }
    }
  }
}

// The Woodbury reduction of one INS group equals the dense generalised least squares of the
// same rows: V^T (W^-1 + U S U^T)^-1 V with W the sensor weights, U the rows [(1 - f) d, f d] and
// S the two solutions' white covariance. Random rows of realistic scale (partials of order 1 to
// 400 m, sigmas of 1e-5 rad and 0.1 m); tolerance 1e-9 of the largest entry (double rounding of
// a 12x12 solve and sums of 30 terms).
TEST(InsShare, WoodburyReductionEqualsTheDenseWeightedNormalMatrix) {
  std::mt19937_64 rng(7);
  std::normal_distribution<double> n01;
  std::uniform_real_distribution<double> u01(0.0, 1.0);
  constexpr int kParams = 5, kRows = 30;
  const int m = kParams + 3 + 1;
  std::vector<SegmentNormals> seg(1);
  seg[0].reset(kParams);
  InsShare share;
  Eigen::MatrixXd V(kRows, m), U(kRows, 12);
  Eigen::VectorXd w(kRows);
  Eigen::Matrix<double, 6, 1> sigma;
  sigma << 4e-5, 4e-5, 8e-5, 0.05, 0.05, 0.1;
  for (int i = 0; i < kRows; ++i) {
    Observation o;
    o.ins_start_ns = 1000;
    o.ins_end_ns = 2000;
    o.ins_fraction = u01(rng);
    LinearisedReturn lr;
    lr.a.resize(kParams);
    for (int j = 0; j < kParams; ++j) lr.a[j] = 100.0 * n01(rng);
    lr.d_dsurface << 1.0, 50.0 * n01(rng), 50.0 * n01(rng);
    lr.misclosure_m = 0.05 * n01(rng);
    for (int j = 0; j < 3; ++j) lr.d_ins[j] = 400.0 * n01(rng);
    for (int j = 3; j < 6; ++j) lr.d_ins[j] = n01(rng);
    lr.sigma_ins = sigma;
    lr.weight_sensor = 1.0 / (0.05 * 0.05 * (1.0 + u01(rng)));
    lr.weight = lr.weight_sensor;
    ASSERT_TRUE(i == 0 || share.holds(keys_of(o)));
    seg[0].add(lr);
    share.add(keys_of(o), seg[0].augmented(lr), lr);
    V.row(i) = seg[0].v.transpose();
    U.row(i) = InsShare::columns(keys_of(o), lr).transpose();
    w[i] = lr.weight_sensor;
  }
  share.flush(seg);
  const Eigen::MatrixXd M = seg[0].M.selfadjointView<Eigen::Lower>();
  Eigen::VectorXd s12(12);
  s12 << sigma, sigma;
  const Eigen::MatrixXd C = Eigen::MatrixXd(w.cwiseInverse().asDiagonal()) + U * s12.cwiseAbs2().asDiagonal() * U.transpose();
  const Eigen::MatrixXd dense = V.transpose() * C.ldlt().solve(V);
  EXPECT_LT((M - dense).cwiseAbs().maxCoeff(), 1e-9 * dense.cwiseAbs().maxCoeff());
}

// The seed's multibeam proof of concept (section IV.A): a fan of 101 beams at 1 Hz over a flat
// seafloor, +-5 deg roll and +-10 deg pitch, boresight 5/10/15 deg. All beams of a ping share one
// INS solution, so its errors move a whole ping together: the honest sigma must carry that. Over
// 100 seeds the RMS error about the truth / mean reported sigma must lie in [0.8, 1.35] for all
// three angles (100 seeds estimate an RMS to about 7 %; 200 seeds measured 1.13-1.15), while
// least squares' own pitch sigma is too small by far (measured 6x): the ratio against it must
// exceed 3.
TEST(Adjustment, MultibeamSeedRecoversTheMisalignmentWithAnHonestSigma) {
  constexpr int kSeeds = 100;
  double sum2[3] = {0, 0, 0}, sigma[3] = {0, 0, 0}, formal[3] = {0, 0, 0};
  for (int seed = 1; seed <= kSeeds; ++seed) {
    sim::Scenario sc = sim::seed_multibeam();
    sc.seed = static_cast<std::uint64_t>(300 + seed);
    const sim::SimulatedSortie s = sim::simulate(sc);
    AdjustmentOptions o = options_for(sc, kBoresight);
    o.surface_roughness_m = sc.surface_white_noise_m;
    const AdjustmentResult r =
        calibrate_batch(MultibeamFan(), Trajectory(s.ins, 50'000'000), s.returns, PreparationOptions{}, o);
    ASSERT_EQ(r.status, AdjustmentStatus::ok) << seed;
    EXPECT_GT(r.returns_used, 6000u);
    for (int k = 0; k < 3; ++k) {
      const double e = r.estimate[k] - sc.truth[k];
      sum2[k] += e * e;
      sigma[k] += r.sigma[k] / kSeeds;
      formal[k] += r.sigma_formal[k] / kSeeds;
    }
  }
  for (int k = 0; k < 3; ++k) {
    const double rms = std::sqrt(sum2[k] / kSeeds);
    std::printf("%s: RMS %.4f deg, RMS / honest sigma %.2f, RMS / formal sigma %.2f\n",
                std::string(name(param_at(k))).c_str(), rms / kDeg, rms / sigma[k], rms / formal[k]);
    EXPECT_GT(rms / sigma[k], 0.8) << name(param_at(k));
    EXPECT_LT(rms / sigma[k], 1.35) << name(param_at(k));
  }
  EXPECT_GT(std::sqrt(sum2[1] / kSeeds) / formal[1], 3.0);
}

// Refraction end to end: the seed's multibeam case in a layered summer column (1520 m/s at the
// surface, 1486 m/s below a thermocline), two-way travel times refracted by calmon's ray tracing
// (two rounds: at the start values, then at the estimate) recover roll and yaw within 4 honest
// sigmas; treating the same times as a uniform 1500 m/s column misses roll by more than ten.
// A simulated multibeam sortie with two-way travel times, its trajectory, and the boresight
// adjustment's options for it (the surface roughness its floor was simulated with).
struct TravelTimes {
  explicit TravelTimes(const sim::Scenario& sc)
      : s(sim::simulate(sc)), traj(s.ins, 50'000'000), o(options_for(sc, kBoresight)) {
    o.surface_roughness_m = sc.surface_white_noise_m;
  }
  sim::SimulatedSortie s;
  Trajectory traj;
  AdjustmentOptions o;
};

TEST(Adjustment, MultibeamTravelTimesRefractedThroughTheProfileRecoverTheMisalignment) {
  const sim::Scenario sc = sim::multibeam_svp();
  const TravelTimes tt(sc);
  const sim::SimulatedSortie& s = tt.s;  // named, not bound: clang 14 cannot capture a structured binding
  const Trajectory& traj = tt.traj;
  const AdjustmentOptions& o = tt.o;
  ASSERT_EQ(s.twtt_s.size(), s.returns.size());
  const MultibeamFan fan;
  auto run_with = [&](const SoundSpeedProfile& svp) {
    ParamVector at = o.initial;
    AdjustmentResult r;
    for (int round = 0; round < 2; ++round) {
      std::vector<ReturnSample> beams = s.returns;
      const std::size_t refused = refract_beams(fan, traj, at, svp, sc.sonar.draft_m, s.twtt_s, beams);
      EXPECT_LT(refused, beams.size() / 50);
      r = calibrate_batch(fan, traj, beams, PreparationOptions{}, o);
      at = r.estimate;
    }
    return r;
  };
  const AdjustmentResult r = run_with(SoundSpeedProfile(sc.sonar.svp));
  ASSERT_EQ(r.status, AdjustmentStatus::ok);
  for (Param p : {Param::boresight_roll, Param::boresight_yaw}) {
    EXPECT_LT(std::abs(r.estimate[index(p)] - sc.truth[index(p)]), 4.0 * r.sigma[index(p)]) << name(p);
  }
  const AdjustmentResult u = run_with(SoundSpeedProfile::uniform(1500.0));
  const Param roll = Param::boresight_roll;
  EXPECT_GT(std::abs(u.estimate[index(roll)] - sc.truth[index(roll)]), 10.0 * r.sigma[index(roll)]);
}

// The water changes half-way through the line (a blow mixes the summer column down to 35 m: 1505
// m/s above a thermocline at 35-45 m, where it was 1520 above one at 8-20 m), and a second cast
// records it. Each ping refracted through the cast of its time (previous in time, CARIS HIPS's
// default) recovers roll and yaw within 4 honest sigmas, with a misfit the noise explains
// (sigma0^2 0.97; below 1.3 allowed, for the straight-beam equivalent's approximations). Through
// the first cast alone, the second half's travel times are bent through the wrong water: its
// misfit is 4.5 times that (more than 3 asked). refract_beams over the two casts gives each beam,
// to the bit, what refracting it through its own cast alone gives.
TEST(Adjustment, EachPingRefractedThroughTheCastOfItsTime) {
  sim::Scenario sc = sim::multibeam_svp();
  const std::vector<SoundSpeedSample> front = {{0.0, 1505.0}, {35.0, 1503.0}, {45.0, 1486.0}, {120.0, 1484.5}};
  sc.sonar.later_svp = {{30.0, front}};
  const TravelTimes tt(sc);
  const auto& [s, traj, o] = tt;
  ASSERT_EQ(s.twtt_s.size(), s.returns.size());
  const MultibeamFan fan;
  const std::int64_t change_ns = sc.start_time_ns + 30'000'000'000;
  // The first cast taken ten minutes before the line, the second as the water changed.
  const SoundSpeedCasts casts({{change_ns, SoundSpeedProfile(front), "front"},
                               {sc.start_time_ns - 600'000'000'000, SoundSpeedProfile(sc.sonar.svp), "summer"}},
                              CastSelection::previous_in_time);
  ASSERT_EQ(casts.casts().front().label, "summer");  // sorted by time
  const AdjustmentResult r =
      calibrate_refracted(fan, traj, s.returns, s.twtt_s, casts, sc.sonar.draft_m, PreparationOptions{}, o);
  ASSERT_EQ(r.status, AdjustmentStatus::ok);
  for (Param p : {Param::boresight_roll, Param::boresight_yaw}) {
    EXPECT_LT(std::abs(r.estimate[index(p)] - sc.truth[index(p)]), 4.0 * r.sigma[index(p)]) << name(p);
  }
  const AdjustmentResult one = calibrate_refracted(fan, traj, s.returns, s.twtt_s, SoundSpeedProfile(sc.sonar.svp),
                                                   sc.sonar.draft_m, PreparationOptions{}, o);
  EXPECT_LT(r.sigma0_squared, 1.3);
  EXPECT_GT(one.sigma0_squared, 3.0 * r.sigma0_squared);
  // Beam by beam: the cast's own refraction, to the bit.
  std::vector<ReturnSample> both = s.returns, summer = s.returns, later = s.returns;
  refract_beams(fan, traj, sc.truth, casts, sc.sonar.draft_m, s.twtt_s, both);
  refract_beams(fan, traj, sc.truth, SoundSpeedProfile(sc.sonar.svp), sc.sonar.draft_m, s.twtt_s, summer);
  refract_beams(fan, traj, sc.truth, SoundSpeedProfile(front), sc.sonar.draft_m, s.twtt_s, later);
  std::size_t after = 0;
  for (std::size_t i = 0; i < both.size(); ++i) {
    const ReturnSample& want = s.returns[i].time_ns >= change_ns ? later[i] : summer[i];
    after += s.returns[i].time_ns >= change_ns;
    ASSERT_EQ(both[i].range_m, want.range_m) << i;
    ASSERT_EQ(both[i].scan_angle_rad, want.scan_angle_rad) << i;
  }
  EXPECT_GT(after, both.size() / 3);
  EXPECT_LT(after, 2 * both.size() / 3);
}

// A sonar that steered its beams with a surface sound speed 2 m/s too fast (a drifting probe):
// the beams left at asin(sin(beta) c / (c + 2)), so the outer beams point steeper than reported
// and the seafloor "smiles". Processed as reported, roll is biased by several sigmas (the roll
// manoeuvres turn the symmetric smile into an asymmetric misclosure); told the steering error,
// refract_beams undoes it and roll is back within 4 sigmas. steered_beam_angle inverts the
// steering exactly (1e-15 rad: asin of a product, rounding only).
TEST(Adjustment, MultibeamSteeringSoundSpeedErrorBiasesRollAndIsUndoneWhenKnown) {
  const sim::Scenario sc = sim::multibeam_svp();
  sim::SimulatedSortie s = sim::simulate(sc);
  const SoundSpeedProfile svp(sc.sonar.svp);
  const double c = svp.speed_at(sc.sonar.draft_m);
  constexpr double kError = 2.0;
  for (auto& b : s.returns) {
    const double reported = std::asin(std::sin(b.scan_angle_rad) * (c + kError) / c);
    EXPECT_NEAR(steered_beam_angle(reported, c, kError), b.scan_angle_rad, 1e-15);
    b.scan_angle_rad = reported;
  }
  const Trajectory traj(s.ins, 50'000'000);
  AdjustmentOptions o = options_for(sc, kBoresight);
  o.surface_roughness_m = sc.surface_white_noise_m;
  const MultibeamFan fan;
  const AdjustmentResult as_reported =
      calibrate_refracted(fan, traj, s.returns, s.twtt_s, svp, sc.sonar.draft_m, PreparationOptions{}, o);
  const AdjustmentResult corrected =
      calibrate_refracted(fan, traj, s.returns, s.twtt_s, svp, sc.sonar.draft_m, PreparationOptions{}, o, kError);
  ASSERT_EQ(as_reported.status, AdjustmentStatus::ok);
  ASSERT_EQ(corrected.status, AdjustmentStatus::ok);
  const int roll = index(Param::boresight_roll);
  EXPECT_GT(std::abs(as_reported.estimate[roll] - sc.truth[roll]), 5.0 * as_reported.sigma[roll]);
  EXPECT_LT(std::abs(corrected.estimate[roll] - sc.truth[roll]), 4.0 * corrected.sigma[roll]);
  EXPECT_TRUE(std::isnan(steered_beam_angle(80.0 * kDeg, 1500.0, -100.0)));  // no such beam

  // Not told: --fit-sound-speed estimates the steering error from the smile (the outer beams'
  // misclosure, even in the beam angle, which no mounting angle makes) and recovers 2 m/s within
  // 3 of its sigma, with roll back within 4 (the Monte Carlo of bench_multibeam checks the
  // spread: 1.06 sigma over 8 seeds).
  const SteeringFit fit =
      fit_steering_error(fan, traj, s.returns, s.twtt_s, svp, sc.sonar.draft_m, PreparationOptions{}, o);
  ASSERT_TRUE(fit.observable);
  EXPECT_GT(fit.sigma_mps, 0.0);
  EXPECT_LT(fit.sigma_mps, 0.2);
  EXPECT_LT(std::abs(fit.error_mps - kError), 3.0 * fit.sigma_mps) << fit.error_mps << " +- " << fit.sigma_mps;
  EXPECT_LT(std::abs(fit.result.estimate[roll] - sc.truth[roll]), 4.0 * fit.result.sigma[roll]);
  EXPECT_GE(fit.result.sigma[roll], corrected.sigma[roll]);  // the error's share is added, never removed

  // A narrow fan (+-15 degrees) hardly smiles: the fit says it cannot decide and leaves the
  // steering at its start value.
  std::vector<ReturnSample> narrow;
  std::vector<double> narrow_twtt;
  for (std::size_t i = 0; i < s.returns.size(); ++i) {
    if (std::abs(s.returns[i].scan_angle_rad) > 15.0 * kDeg) continue;
    narrow.push_back(s.returns[i]);
    narrow_twtt.push_back(s.twtt_s[i]);
  }
  const SteeringFit blind =
      fit_steering_error(fan, traj, narrow, narrow_twtt, svp, sc.sonar.draft_m, PreparationOptions{}, o, 0.0, 0.5);
  EXPECT_FALSE(blind.observable) << blind.error_mps << " +- " << blind.sigma_mps;
  EXPECT_EQ(blind.error_mps, 0.0);
}

// The equivalent straight beam of every refracted beam leaves at the refracted angle from the
// vertical that equivalent_beam gives (1e-9 rad), on the same side of the vertical as the launch,
// and within 5 degrees of it; where no beam of the (pitched) fan is that close to the vertical,
// the most vertical one, ending at the ray's depth. The former secant search diverged or found the mirror beam for
// beams near the vertical (0.9 % of the seed's beams came out with angles of up to 1e10 degrees
// and were silently gated as outliers).
TEST(Adjustment, RefractedBeamsLeaveAtTheRefractedAngleOnTheLaunchSide) {
  const sim::Scenario sc = sim::multibeam_svp();
  const sim::SimulatedSortie s = sim::simulate(sc);
  const SoundSpeedProfile svp(sc.sonar.svp);
  const Trajectory traj(s.ins, 50'000'000);
  const MultibeamFan fan;
  std::vector<ReturnSample> beams = s.returns;
  const ParamVector x = sc.truth;
  ASSERT_EQ(refract_beams(fan, traj, x, svp, sc.sonar.draft_m, s.twtt_s, beams), 0u);
  const Eigen::Matrix3d R_b_s = euler_zyx(x[0], x[1], x[2]);
  const BeamTerms terms = fan.terms(x[index(Param::scan_azimuth_offset)], 0.0);
  InterpolatedPose pose;
  std::size_t checked = 0, unreachable = 0;
  for (std::size_t i = 0; i < beams.size(); ++i) {
    ASSERT_EQ(traj.pose_at(s.returns[i].time_ns, pose, false), PoseStatus::ok);
    const Eigen::Matrix3d R = pose.R_n_b * R_b_s;
    const Eigen::Vector3d d0 = R * fan.beam(s.returns[i].scan_angle_rad, terms).u_s;
    const Eigen::Vector3d d1 = R * fan.beam(beams[i].scan_angle_rad, terms).u_s;
    const double launch = std::acos(d0.z());
    const auto eq = equivalent_beam(svp, sc.sonar.draft_m, launch, 0.5 * s.twtt_s[i]);
    ASSERT_TRUE(eq.has_value());
    const double target = launch + eq->angle_change_rad;
    const double most_vertical = std::acos(std::hypot(R(2, 1), R(2, 2)));  // the fan's closest beam
    if (target >= most_vertical) {
      EXPECT_NEAR(std::acos(d1.z()), target, 1e-9) << "beam " << i;
      EXPECT_NEAR(beams[i].range_m, eq->range_m, 1e-9);
      // The same side of the fan's most vertical beam (the mirror beam has the same angle).
      const double phi = std::atan2(R(2, 1), R(2, 2));
      const double b0 = s.returns[i].scan_angle_rad + terms.angle_offset_rad - phi;
      const double b1 = beams[i].scan_angle_rad + terms.angle_offset_rad - phi;
      if (std::abs(b0) > 1e-6) {
        EXPECT_GT(b0 * b1, 0.0) << "beam " << i;
      }
    } else {
      // Bent closer to the vertical than any beam of the pitched fan: the most vertical beam,
      // ending at the ray's depth.
      EXPECT_NEAR(std::acos(d1.z()), most_vertical, 1e-9) << "beam " << i;
      EXPECT_NEAR(beams[i].range_m * d1.z(), eq->range_m * std::cos(target), 1e-9) << "beam " << i;
      ++unreachable;
    }
    EXPECT_LT(std::abs(beams[i].scan_angle_rad - s.returns[i].scan_angle_rad), 5.0 * kDeg) << "beam " << i;
    ++checked;
  }
  EXPECT_EQ(checked, beams.size());
  EXPECT_LT(unreachable, beams.size() / 20);  // near the most vertical beam only (3 % here)
}

// The seafloor as the reference surface: level per segment with the tilt prior, or free (a
// sloping shelf). A free tilt on the seed's single multibeam line leaves boresight roll to the
// floor's across-track slope: the observability analysis must say roll is unobservable then,
// while with the level prior it is determined to a few thousandths of a degree.
TEST(Adjustment, MultibeamFreeSeafloorTiltMakesRollUnobservableOnOneLine) {
  const sim::Scenario sc = sim::seed_multibeam();
  const sim::SimulatedSortie s = sim::simulate(sc);
  const Trajectory traj(s.ins, 50'000'000);
  AdjustmentOptions o = options_for(sc, kBoresight);
  o.surface_roughness_m = sc.surface_white_noise_m;
  const AdjustmentResult level = calibrate_batch(MultibeamFan(), traj, s.returns, PreparationOptions{}, o);
  ASSERT_EQ(level.status, AdjustmentStatus::ok);
  EXPECT_TRUE(level.observable(Param::boresight_roll));
  EXPECT_LT(level.sigma[index(Param::boresight_roll)], 0.005 * kDeg);
  o.tilt_prior_sigma_rad = kNoPrior;
  const AdjustmentResult free = calibrate_batch(MultibeamFan(), traj, s.returns, PreparationOptions{}, o);
  EXPECT_FALSE(free.observable(Param::boresight_roll));
  EXPECT_GT(free.sigma[index(Param::boresight_roll)], 10.0 * level.sigma[index(Param::boresight_roll)]);
}


// ---- The streaming batch: the same adjustment from streams read again on every pass ----

// Returns and INS held in memory, handed out in small chunks: chunks split INS intervals,
// segments and the prefetch boundaries of the real readers.
class VectorReturns final : public ReturnStream {
 public:
  VectorReturns(const std::vector<ReturnSample>& v, std::size_t chunk) : v_(v), chunk_(chunk) {}
  void rewind() override {
    next_ = 0;
    ++rewinds;
  }
  std::size_t read(std::span<ReturnSample> out) override {
    const std::size_t n = std::min({out.size(), chunk_, v_.size() - next_});
    std::copy_n(v_.begin() + static_cast<std::ptrdiff_t>(next_), n, out.begin());
    next_ += n;
    return n;
  }
  int rewinds = 0;

 private:
  const std::vector<ReturnSample>& v_;
  std::size_t chunk_, next_ = 0;
};
class VectorIns final : public InsStream {
 public:
  VectorIns(const std::vector<InsSample>& v, std::size_t chunk) : v_(v), chunk_(chunk) {}
  void rewind() override { next_ = 0; }
  std::size_t read(std::span<InsSample> out) override {
    const std::size_t n = std::min({out.size(), chunk_, v_.size() - next_});
    std::copy_n(v_.begin() + static_cast<std::ptrdiff_t>(next_), n, out.begin());
    next_ += n;
    return n;
  }

 private:
  const std::vector<InsSample>& v_;
  std::size_t chunk_, next_ = 0;
};

void expect_identical(const AdjustmentResult& a, const AdjustmentResult& b) {
  EXPECT_EQ(a.status, b.status);
  EXPECT_EQ(a.iterations, b.iterations);
  EXPECT_EQ(a.passes, b.passes);
  EXPECT_EQ(a.returns_used, b.returns_used);
  EXPECT_EQ(a.returns_rejected, b.returns_rejected);
  EXPECT_EQ(a.segments_used, b.segments_used);
  EXPECT_EQ(a.sigma0_squared, b.sigma0_squared);
  for (Param p : all_params()) {
    EXPECT_EQ(a.estimate[index(p)], b.estimate[index(p)]) << name(p);
    EXPECT_EQ(a.sigma[index(p)], b.sigma[index(p)]) << name(p);
    EXPECT_EQ(a.sigma_formal[index(p)], b.sigma_formal[index(p)]) << name(p);
  }
  ASSERT_EQ(a.covariance.rows(), b.covariance.rows());
  EXPECT_EQ(a.covariance, b.covariance);
  EXPECT_EQ(a.unobservable.size(), b.unobservable.size());
}

// Bit for bit, not within a tolerance: the streaming path makes the same observations (the
// trajectory built by insertion equals the one built at once) and sums them in the same order.
// Nine parameters with the latency, so that the latency rounds re-prepare the observations; 5 %
// outliers, so that the gate and the robust scale decide returns; unknown INS sigmas at the
// start of the INS and returns outside it, so that every drop count is exercised.
TEST(StreamingBatch, EqualsTheInMemoryAdjustmentBitForBit) {
  sim::Scenario sc = sim::seed_four_lines(400.0);
  sc.outlier_fraction = 0.05;
  const AdjustmentOptions o = nine_parameter_options(sc);
  sim::SimulatedSortie s = sim::simulate(sc);
  // Returns before the INS begins and in a gap of it.
  const std::int64_t gap_at = s.returns[s.returns.size() / 3].time_ns;
  std::erase_if(s.ins, [&](const InsSample& x) { return std::abs(x.time_ns - gap_at) < 50'000'000; });
  const std::int64_t ins_from = s.returns.front().time_ns + 1'000'000'000;
  std::erase_if(s.ins, [&](const InsSample& x) { return x.time_ns < ins_from; });
  const std::int64_t max_gap_ns = 20'000'000;
  PreparationOptions prep;
  const Trajectory traj(s.ins, max_gap_ns);
  PreparedData d;
  const AdjustmentResult memory = calibrate_batch(PalmerScanner(sc.nadir_angle_rad), traj, s.returns, prep, o, &d);
  ASSERT_EQ(memory.status, AdjustmentStatus::ok);
  ASSERT_GT(d.dropped_outside_ins, 0u);
  ASSERT_GT(d.dropped_ins_gap, 0u);
  ASSERT_GT(memory.returns_rejected, 100u);

  for (const auto& [chunk, threads] : {std::pair<std::size_t, int>{997, 1}, {65'536, 1}, {997, 2}}) {
    VectorReturns returns(s.returns, chunk);
    VectorIns ins(s.ins, 61);
    PreparationCounts c;
    const AdjustmentResult streamed =
        calibrate_batch(PalmerScanner(sc.nadir_angle_rad), returns, ins, max_gap_ns, prep, o, &c, threads);
    SCOPED_TRACE(std::to_string(chunk) + " returns a chunk, " + std::to_string(threads) + " threads");
    expect_identical(memory, streamed);
    EXPECT_EQ(c.kept, d.observations.size());
    EXPECT_EQ(c.num_segments, d.num_segments);
    EXPECT_EQ(c.dropped_outside_ins, d.dropped_outside_ins);
    EXPECT_EQ(c.dropped_ins_gap, d.dropped_ins_gap);
    EXPECT_EQ(c.dropped_not_surface, d.dropped_not_surface);
    EXPECT_EQ(c.dropped_invalid, d.dropped_invalid);
    // Every pass read the returns again: as many as the adjustments' passes.
    EXPECT_EQ(returns.rewinds, streamed.passes);
    // And each timed: latency rounds' passes one after another.
    EXPECT_EQ(streamed.pass_seconds.size(), static_cast<std::size_t>(streamed.passes));
  }
}

// The prepared observations themselves, one by one, against prepare_observations.
TEST(StreamingBatch, PreparesTheSameObservations) {
  const sim::Scenario sc = sim::seed_one_dynamic_line(1000.0, 20.0);
  const sim::SimulatedSortie s = sim::simulate(sc);
  PreparationOptions prep;
  prep.latency_s = 0.0123;
  prep.segment_ns = 3'000'000'000;
  const PreparedData d = prepare_observations(Trajectory(s.ins, 20'000'000), s.returns, prep);
  VectorReturns returns(s.returns, 333);
  VectorIns ins(s.ins, 7);
  StreamingPreparation src(returns, ins, 20'000'000, prep, 500);
  StreamingPreparation src2(returns, ins, 20'000'000, prep, 500, 2);  // prepared on a second thread
  for (int pass = 0; pass < 4; ++pass) {
    StreamingPreparation& source = pass < 2 ? src : src2;
    std::size_t i = 0, mismatched = 0;
    source.for_each([&](std::span<const Observation> chunk) {
      for (const Observation& o : chunk) {
        ASSERT_LT(i, d.observations.size());
        const Observation& e = d.observations[i++];
        const bool same = o.time_ns == e.time_ns && o.range_m == e.range_m && o.R_n_b == e.R_n_b && o.heading_cos == e.heading_cos && o.heading_sin == e.heading_sin &&
                          o.v_n_mps == e.v_n_mps && o.omega_b_radps == e.omega_b_radps && o.height_m == e.height_m &&
                          o.north_m == e.north_m && o.east_m == e.east_m && o.segment == e.segment &&
                          o.sigma_attitude_rad == e.sigma_attitude_rad && o.ins_start_ns == e.ins_start_ns &&
                          o.ins_fraction == e.ins_fraction && o.radii.meridian_plus_h_m == e.radii.meridian_plus_h_m;
        if (!same) ++mismatched;
      }
    });
    EXPECT_EQ(i, d.observations.size()) << "pass " << pass;
    EXPECT_EQ(mismatched, 0u) << "pass " << pass;
  }
  EXPECT_EQ(src.num_segments(), d.num_segments);
  EXPECT_EQ(src2.num_segments(), d.num_segments);
  EXPECT_GT(d.num_segments, 5);
}

// A mapped pass (the batch's linearising passes on two threads) gives every observation once, in
// time order: as the records its map made of it on the preparing thread, or as itself. Its first
// mapped pass maps half the runs (level 8 of 16), so both kinds occur; which runs were mapped
// must not matter, so each record is checked against the observation prepare_observations made.
// An error in the map on the preparing thread ends the pass and is rethrown on the caller's.
TEST(StreamingBatch, MappedPassesGiveEveryObservationOnceInOrder) {
  const sim::Scenario sc = sim::seed_one_dynamic_line(1000.0, 20.0);
  const sim::SimulatedSortie s = sim::simulate(sc);
  PreparationOptions prep;
  prep.segment_ns = 3'000'000'000;
  const PreparedData d = prepare_observations(Trajectory(s.ins, 20'000'000), s.returns, prep);
  VectorReturns returns(s.returns, 333);
  VectorIns ins(s.ins, 7);
  StreamingPreparation src(returns, ins, 20'000'000, prep, 1000, 2);
  src.for_each([](std::span<const Observation>) {});  // the first pass assigns the segments
  constexpr std::size_t kStride = 4;
  auto map = [](std::span<const Observation> run, double* r) {
    for (const Observation& o : run) {
      r[0] = static_cast<double>(o.time_ns);  // exact: sensor times below 2^53 ns here
      r[1] = o.range_m;
      r[2] = static_cast<double>(o.segment);
      r[3] = o.R_n_b.sum() + o.north_m;
      r += kStride;
    }
  };
  for (int pass = 0; pass < 3; ++pass) {
    std::size_t i = 0, mismatched = 0, as_records = 0;
    src.for_each_mapped(kStride, map, [&](std::span<const double> records, std::span<const Observation> obs) {
      ASSERT_TRUE(records.empty() || obs.empty());
      ASSERT_EQ(records.size() % kStride, 0u);
      for (std::size_t at = 0; at < records.size(); at += kStride, ++i, ++as_records) {
        ASSERT_LT(i, d.observations.size());
        const Observation& e = d.observations[i];
        if (records[at] != static_cast<double>(e.time_ns) || records[at + 1] != e.range_m ||
            records[at + 2] != static_cast<double>(e.segment) || records[at + 3] != e.R_n_b.sum() + e.north_m) {
          ++mismatched;
        }
      }
      for (const Observation& o : obs) {
        ASSERT_LT(i, d.observations.size());
        const Observation& e = d.observations[i++];
        if (o.time_ns != e.time_ns || o.range_m != e.range_m || o.segment != e.segment || o.R_n_b != e.R_n_b) ++mismatched;
      }
    });
    EXPECT_EQ(i, d.observations.size()) << "pass " << pass;
    EXPECT_EQ(mismatched, 0u) << "pass " << pass;
    if (pass == 0) {
      EXPECT_GT(as_records, 0u);
      EXPECT_LT(as_records, d.observations.size());
    }
  }
  EXPECT_GT(src.mapped_runs(), 0u);
  EXPECT_LT(src.mapped_runs(), src.runs());

  // A fresh source: its first mapped pass maps from its first chunk on.
  StreamingPreparation fresh(returns, ins, 20'000'000, prep, 1000, 2);
  fresh.for_each([](std::span<const Observation>) {});
  auto failing = [](std::span<const Observation>, double*) { throw std::runtime_error("map failed"); };
  try {
    fresh.for_each_mapped(kStride, failing, [](std::span<const double>, std::span<const Observation>) {});
    FAIL() << "no error";
  } catch (const std::runtime_error& e) {
    EXPECT_STREQ(e.what(), "map failed");
  }
}

// North and east of every prepared return are interpolated between GeographicLib's at the INS
// interval's two solutions: held to GeographicLib's at the return's own pose, in the tangent
// frame of its segment's first return, to 1 um (the curvature of the frame over a 5 ms interval
// makes nanometres; a fraction 0.1 % short moves returns by 0.5 mm, the wrong solution or
// segment's frame by centimetres to kilometres). Over the seed's dynamic line (5 degree roll and
// heading swings), flown east from 7 degrees and from 535 m short of 180 degrees, so that the
// second crosses the antimeridian, where longitude wraps.
TEST(StreamingBatch, PreparationNorthEastAreTheTangentFrames) {
  for (double lon_deg : {7.0, 179.995}) {
    sim::Scenario sc = sim::seed_one_dynamic_line(1000.0, 20.0);
    sc.origin.longitude_rad = lon_deg * std::numbers::pi / 180.0;
    sc.lines[0].course_rad = 0.5 * std::numbers::pi;  // east, 1.2 km: over 180 degrees from 179.995
    const sim::SimulatedSortie s = sim::simulate(sc);
    PreparationOptions prep;
    prep.latency_s = 0.0123;
    prep.segment_ns = 3'000'000'000;
    const Trajectory traj(s.ins, 20'000'000);
    const PreparedData d = prepare_observations(traj, s.returns, prep);
    ASSERT_GT(d.num_segments, 5);
    std::vector<LocalTangentFrame> frames;
    double worst = 0.0, nearest_neighbour = 1e300;
    bool crossed = false;
    InterpolatedPose pose;
    for (std::size_t i = 0; i < d.observations.size(); ++i) {
      const Observation& o = d.observations[i];
      ASSERT_EQ(traj.pose_at(o.time_ns + 12'300'000, pose, false), PoseStatus::ok);
      if (static_cast<std::size_t>(o.segment) == frames.size()) frames.emplace_back(pose.position);
      ASSERT_LT(static_cast<std::size_t>(o.segment), frames.size());
      const Eigen::Vector3d ned = frames[static_cast<std::size_t>(o.segment)].ned_of(pose.position);
      worst = std::max({worst, std::abs(o.north_m - ned.x()), std::abs(o.east_m - ned.y())});
      if (i > 0 && d.observations[i - 1].segment == o.segment) {
        // The check's power: the previous return's pose is at least a centimetre away.
        const Observation& p = d.observations[i - 1];
        nearest_neighbour = std::min(nearest_neighbour, std::hypot(p.north_m - ned.x(), p.east_m - ned.y()));
      }
      crossed = crossed || pose.position.longitude_rad < 0.0;
    }
    EXPECT_LT(worst, 1e-6) << "longitude " << lon_deg;
    EXPECT_GT(nearest_neighbour, 1e-3);
    if (lon_deg > 179.0) {
      EXPECT_TRUE(crossed);
    }
  }
}

TEST(StreamingBatch, RefusesReturnsOutOfTimeOrder) {
  const sim::Scenario sc = sim::seed_one_dynamic_line(100.0, 20.0);
  sim::SimulatedSortie s = sim::simulate(sc);
  std::swap(s.returns[700], s.returns[1500]);
  for (int threads : {1, 2}) {  // the error comes from the preparing thread too
    VectorReturns returns(s.returns, 256);
    VectorIns ins(s.ins, 4096);
    try {
      calibrate_batch(PalmerScanner(sc.nadir_angle_rad), returns, ins, 20'000'000, PreparationOptions{},
                      options_for(sc, kBoresight), nullptr, threads);
      FAIL() << "no error";
    } catch (const std::runtime_error& e) {
      EXPECT_NE(std::string(e.what()).find("return 702 is earlier"), std::string::npos) << e.what();
    }
  }
}

}  // namespace
}  // namespace calmon

// The batch's chunks ask for transparent huge pages (memory.hpp). reserve_huge must behave as
// reserve (room for n, the values kept), and, where the kernel takes advice, the advice must
// reach it: the mapping holding the new room is then marked eligible for huge pages
// (/proc/self/smaps "THPeligible: 1"). Where huge pages are off ("[never]") only the first part
// can be checked.
namespace {

bool huge_pages_never() {
  std::FILE* f = std::fopen("/sys/kernel/mm/transparent_hugepage/enabled", "r");
  if (f == nullptr) return true;
  char line[128] = {};
  const bool read = std::fgets(line, sizeof line, f) != nullptr;
  std::fclose(f);
  return !read || std::string(line).find("[never]") != std::string::npos;
}

// The THPeligible field of the /proc/self/smaps entry whose range holds p (-1 if none found).
int thp_eligible(const void* p) {
  std::FILE* f = std::fopen("/proc/self/smaps", "r");
  if (f == nullptr) return -1;
  const auto a = reinterpret_cast<std::uintptr_t>(p);
  char line[512];
  bool inside = false;
  int eligible = -1;
  while (std::fgets(line, sizeof line, f) != nullptr) {
    unsigned long lo = 0, hi = 0;
    if (std::sscanf(line, "%lx-%lx ", &lo, &hi) == 2 && std::strchr(line, '-') < std::strchr(line, ' ')) {
      inside = a >= lo && a < hi;
      continue;
    }
    int v = 0;
    if (inside && std::sscanf(line, "THPeligible: %d", &v) == 1) {
      eligible = v;
      break;
    }
  }
  std::fclose(f);
  return eligible;
}

}  // namespace

TEST(HugePages, ReserveHugeIsReserveAndTheAdviceReachesTheKernel) {
  std::vector<double> empty;
  constexpr std::size_t n = std::size_t{6} << 20;  // 48 MB: many 2 MiB pages
  calmon::reserve_huge(empty, n);
  ASSERT_GE(empty.capacity(), n);
  EXPECT_TRUE(empty.empty());

  std::vector<int> kept{1, 2, 3};
  calmon::reserve_huge(kept, n);
  ASSERT_GE(kept.capacity(), n);
  EXPECT_EQ(kept, (std::vector<int>{1, 2, 3}));
  const int* before = kept.data();
  calmon::reserve_huge(kept, 10);  // already room: nothing moves
  EXPECT_EQ(kept.data(), before);

  if (huge_pages_never()) GTEST_SKIP() << "transparent huge pages are off on this kernel";
  // An address 4 MiB in is inside the advised, 2 MiB-aligned interior of the new room.
  EXPECT_EQ(thp_eligible(reinterpret_cast<const char*>(empty.data()) + (std::size_t{4} << 20)), 1);
}

// The two-thread monitor's batches (memory.hpp): observations written with non-temporal stores
// read back as written, value for value, across the array's growth, its reuse after clear(), a
// move, and on another thread after stream_fence() and a lock (as Monitor::hand_over does).
TEST(StreamedArray, HoldsWhatWasPushedOnAnotherThreadToo) {
  auto make = [](int i) {
    calmon::Observation o;
    o.time_ns = 1'000'000'000LL * i + 17;
    o.range_m = 400.0 + 1e-3 * i;
    calmon::set_scan_angle(o, 0.001 * i);
    o.R_n_b(0, 1) = 1e-4 * i;
    o.R_n_b(2, 1) = -1e-4 * i;
    o.v_n_mps = Eigen::Vector3d(60.0, -0.5 * i, 1e-3 * i);
    o.sigma_position_m = Eigen::Vector3d::Constant(0.01 * i);
    o.segment = i;
    return o;
  };
  // Every field the test set and some it did not, compared exactly (padding is not compared).
  auto same_bytes = [](const calmon::Observation& a, const calmon::Observation& b) {
    return a.time_ns == b.time_ns && a.range_m == b.range_m && a.scan_angle_rad == b.scan_angle_rad &&
           a.scan_cos == b.scan_cos && a.scan_sin == b.scan_sin && a.scan_trig_of_rad == b.scan_trig_of_rad &&
           a.R_n_b == b.R_n_b && a.v_n_mps == b.v_n_mps && a.omega_b_radps == b.omega_b_radps &&
           a.sigma_position_m == b.sigma_position_m && a.segment == b.segment && a.height_m == b.height_m &&
           a.latency_lin_s == b.latency_lin_s;
  };
  calmon::StreamedArray<calmon::Observation> a;
  for (int round = 0; round < 2; ++round) {  // the second after clear(): the room reused
    a.clear();
    for (int i = 0; i < 1000; ++i) a.push_back(make(i + 7 * round));  // 64 -> 1024: four growths
    ASSERT_EQ(a.size(), 1000u);
    EXPECT_GE(a.capacity(), 1000u);
    EXPECT_EQ(reinterpret_cast<std::uintptr_t>(&a[0]) % 64, 0u);
    for (int i = 0; i < 1000; ++i) ASSERT_TRUE(same_bytes(a[static_cast<std::size_t>(i)], make(i + 7 * round))) << i;
  }
  const std::size_t capacity = a.capacity();
  a.clear();
  for (int i = 0; i < 500; ++i) a.push_back(make(-i));
  EXPECT_EQ(a.capacity(), capacity);  // no new room for fewer than it has
  calmon::StreamedArray<calmon::Observation> b = std::move(a);
  EXPECT_EQ(a.size(), 0u);
  ASSERT_EQ(b.size(), 500u);
  calmon::stream_fence();
  std::mutex m;
  std::size_t wrong = 0;
  std::thread reader([&] {
    std::lock_guard lock(m);
    for (int i = 0; i < 500; ++i) wrong += !same_bytes(b[static_cast<std::size_t>(i)], make(-i));
  });
  reader.join();
  EXPECT_EQ(wrong, 0u);
}
