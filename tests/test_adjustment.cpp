// The batch adjustment against simulated truth: the seed's scenarios, robustness, observability,
// and the honesty of its sigma over many seeds.
#include "calmon/adjustment.hpp"
#include "calmon/simulator.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <numbers>

namespace calmon {
namespace {

constexpr double kDeg = std::numbers::pi / 180.0;

AdjustmentOptions options_for(const sim::Scenario& sc, ParamMask estimate) {
  AdjustmentOptions o;
  o.estimate = estimate;
  o.sigma_range_m = sc.sigma_range_m;
  o.sigma_scan_angle_rad = sc.sigma_scan_angle_rad;
  o.surface_roughness_m = std::max(sc.surface_white_noise_m, sc.wave_height_m / 4.0);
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

}  // namespace
}  // namespace calmon
