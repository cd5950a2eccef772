// The simulator against the estimator's geometry: with every error switched off, each return
// georeferenced with the true calibration lies on the sea surface. The simulator intersects the
// beam with the ellipsoid exactly (GeographicLib), the estimator uses its height expansion and
// interpolated INS, so this checks both against each other.
#include "calmon/adjustment.hpp"
#include "calmon/simulator.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <numbers>

namespace calmon::sim {
namespace {

constexpr double kDeg = std::numbers::pi / 180.0;

Scenario noiseless(const Scenario& base) {
  Scenario sc = base;
  sc.ins = InsErrors{};
  sc.sigma_range_m = 0.0;
  sc.sigma_scan_angle_rad = 0.0;
  sc.surface_white_noise_m = 0.0;
  sc.sea = sim::SeaState::calm();
  sc.outlier_fraction = 0.0;
  return sc;
}

TEST(Simulator, NoiselessReturnsLieOnTheSurfaceWithTrueCalibration) {
  Scenario sc = noiseless(seed_four_lines(2000.0));
  sc.lines[0].turn_rate_radps = 3 * kDeg;  // a turning line too
  const SimulatedSortie s = simulate(sc);
  const Trajectory traj(s.ins, 20'000'000);
  PreparationOptions prep;
  prep.latency_s = sc.truth[index(Param::time_latency)];
  const PreparedData d = prepare_observations(traj, s.returns, prep);
  ASSERT_EQ(d.dropped(), 0u);
  ASSERT_GT(d.observations.size(), 100'000u);
  const PalmerScanner palmer(sc.nadir_angle_rad);
  ParamMask none{};
  double worst = 0.0;
  for (const auto& o : d.observations) {
    Condition c;
    surface_condition(palmer, sc.truth, o, {sc.sea_height_m, 0.0, 0.0}, none, c, false);
    worst = std::max(worst, std::abs(c.misclosure_m));
  }
  // Linear interpolation of 200 Hz INS through +-5 degree, 9 s oscillations and 3 m heave
  // leaves sub-millimetre errors at 600 m range; 5 mm is far below the 2 cm range noise.
  EXPECT_LT(worst, 5e-3);
}

TEST(Simulator, CalibrationChangesStepAndRamp) {
  Scenario sc = seed_two_opposite_lines(50.0);
  sc.truth.setZero();
  sc.changes = {{Param::boresight_roll, 10.0, 0.05 * kDeg, 0.0},
                {Param::boresight_pitch, 20.0, 0.10 * kDeg, 10.0}};
  const SortieSimulator sim(sc);
  EXPECT_EQ(sim.truth_at(9.9)[index(Param::boresight_roll)], 0.0);
  EXPECT_DOUBLE_EQ(sim.truth_at(10.0)[index(Param::boresight_roll)], 0.05 * kDeg);
  EXPECT_DOUBLE_EQ(sim.truth_at(25.0)[index(Param::boresight_pitch)], 0.05 * kDeg);
  EXPECT_DOUBLE_EQ(sim.truth_at(40.0)[index(Param::boresight_pitch)], 0.10 * kDeg);
}

TEST(Simulator, StreamsInTimeOrderAndMatchesTheWholeSortie) {
  const Scenario sc = seed_two_opposite_lines(500.0);
  const SimulatedSortie whole = simulate(sc);
  SortieSimulator sim(sc);
  std::vector<InsSample> ins;
  std::vector<ReturnSample> ret;
  for (double t = 0.0; sim.advance(t, ins, ret); t += 0.37) {
  }
  ASSERT_EQ(ins.size(), whole.ins.size());
  ASSERT_EQ(ret.size(), whole.returns.size());
  for (std::size_t i = 1; i < ret.size(); ++i) ASSERT_LT(ret[i - 1].time_ns, ret[i].time_ns);
  for (std::size_t i = 0; i < ret.size(); i += 97) EXPECT_EQ(ret[i].range_m, whole.returns[i].range_m);
}

TEST(Simulator, ErrorModelsHaveTheirConfiguredSpread) {
  Scenario sc = seed_one_dynamic_line(10.0, 3000.0);
  sc.ins = InsErrors::pos_av_class();
  sc.ins.markov_attitude_tau_s = 5.0;  // short, so 3000 s holds many correlation times
  const SimulatedSortie s = simulate(sc);
  // Roll error: difference between measured and true roll, true roll from a noiseless twin.
  Scenario clean = noiseless(sc);
  const SimulatedSortie t = simulate(clean);
  ASSERT_EQ(s.ins.size(), t.ins.size());
  double sum2 = 0.0;
  for (std::size_t i = 0; i < s.ins.size(); ++i) {
    const double e = s.ins[i].roll_rad - t.ins[i].roll_rad;
    sum2 += e * e;
  }
  const double rms = std::sqrt(sum2 / static_cast<double>(s.ins.size()));
  // 3000 s / 5 s = 600 correlation times: the RMS is within about 6 % (2 sigma) of its value.
  EXPECT_NEAR(rms, sc.ins.total_attitude_rad()[0], 0.08 * sc.ins.total_attitude_rad()[0]);
}

TEST(Simulator, OutliersAtTheConfiguredFraction) {
  Scenario sc = seed_one_dynamic_line(1000.0, 20.0);
  sc.outlier_fraction = 0.05;
  const SimulatedSortie s = simulate(sc);
  const double n = static_cast<double>(s.outlier.size());
  const double k = static_cast<double>(std::count(s.outlier.begin(), s.outlier.end(), true));
  // Binomial: sigma = sqrt(n p (1-p)) = 31 of 20000; 4 sigma is 125.
  EXPECT_NEAR(k, 0.05 * n, 4.0 * std::sqrt(n * 0.05 * 0.95));
}

}  // namespace
}  // namespace calmon::sim
