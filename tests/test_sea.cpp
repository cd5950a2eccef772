// The simulator's sea: variance, dispersion, frozen and travelling seas, directional structure,
// and the vectorised elevation against its plain reference.
#include "calmon/sea.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <numbers>
#include <random>

namespace calmon::sim {
namespace {

constexpr double kDeg = std::numbers::pi / 180.0;

// Sample variance of the elevation over a large area at one time.
double spatial_rms(const SeaSurface& sea, double t, int samples = 20000, std::uint64_t seed = 3) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(-20000.0, 20000.0);
  double s2 = 0.0;
  for (int i = 0; i < samples; ++i) {
    const double h = sea.elevation_m(u(rng), u(rng), t);
    s2 += h * h;
  }
  return std::sqrt(s2 / samples);
}

TEST(Sea, ElevationVarianceIsTheSignificantHeightsQuarter) {
  for (double hs : {0.5, 1.0, 2.0, 3.0}) {
    const SeaSurface sea(SeaState::wind_sea(hs), 7);
    // The components' variances sum to (Hs/4)^2 exactly (equal energy per component).
    EXPECT_NEAR(sea.rms_m(), hs / 4.0, 1e-12 * hs);
    // Sampled over 40 km x 40 km: 20000 samples of a Gaussian-like field, 2 % on the RMS.
    EXPECT_NEAR(spatial_rms(sea, 0.0), hs / 4.0, 0.02 * hs / 4.0) << hs;
  }
}

TEST(Sea, VectorisedElevationEqualsTheReferenceSum) {
  SeaState st = SeaState::wind_sea(2.0);
  st.swell_height_m = 1.0;
  const SeaSurface sea(st, 11);
  std::mt19937_64 rng(5);
  std::uniform_real_distribution<double> u(-50000.0, 50000.0), ut(0.0, 20000.0);
  for (int i = 0; i < 2000; ++i) {
    const double n = u(rng), e = u(rng), t = ut(rng);
    // Phases up to a few 1e4 rad: the reduction keeps 1e-11 of relative accuracy, the sum of 240
    // unit-phase terms of 0.09 m each about 1e-9 m.
    EXPECT_NEAR(sea.elevation_m(n, e, t), sea.elevation_reference_m(n, e, t), 1e-8);
  }
}

TEST(Sea, ComponentsFollowDeepWaterDispersionAndThePeakPeriod) {
  const SeaState st = SeaState::wind_sea(2.0);
  const SeaSurface sea(st, 13);
  double energy_weighted_omega = 0.0;
  for (std::size_t i = 0; i < sea.components(); ++i) {
    const double w = sea.angular_frequency(i), k = sea.wavenumber(i);
    EXPECT_NEAR(w * w, 9.80665 * k, 1e-9 * w * w);  // omega^2 = g k
    energy_weighted_omega += w / static_cast<double>(sea.components());
  }
  // Pierson-Moskowitz: the mean frequency is 1.30 times the peak frequency (m1/m0 moment);
  // the cut-off tails and 192 stratified samples change it by under 3 %.
  const double wp = 2.0 * std::numbers::pi / st.peak_period();
  EXPECT_NEAR(energy_weighted_omega / wp, 1.30, 0.04);
  EXPECT_NEAR(st.peak_period(), 7.06, 0.01);  // 4.99 sqrt(2)
  EXPECT_NEAR(deep_water_wavelength_m(st.peak_period()), 77.8, 0.2);
}

TEST(Sea, AFrozenSeaStandsStillATravellingOneMoves) {
  SeaState st = SeaState::wind_sea(1.0);
  st.frozen = true;
  const SeaSurface frozen(st, 17);
  st.frozen = false;
  const SeaSurface travelling(st, 17);
  double d_frozen = 0.0, d_travel = 0.0;
  for (int i = 0; i < 100; ++i) {
    const double n = 37.0 * i, e = -11.0 * i;
    d_frozen = std::max(d_frozen, std::abs(frozen.elevation_m(n, e, 0.0) - frozen.elevation_m(n, e, 3.0)));
    d_travel += std::abs(travelling.elevation_m(n, e, 0.0) - travelling.elevation_m(n, e, 3.0)) / 100.0;
  }
  EXPECT_EQ(d_frozen, 0.0);
  // 3 s is over half of the 5 s peak period: the surface has changed by about its own size
  // (the mean absolute difference of two nearly independent samples is 2 rms / sqrt(pi) = 0.28 m).
  EXPECT_GT(d_travel, 0.15);
}

// Correlation of elevations at two points a distance apart along a direction.
double correlation(const SeaSurface& sea, double direction_rad, double distance_m) {
  std::mt19937_64 rng(23);
  std::uniform_real_distribution<double> u(-20000.0, 20000.0);
  double sab = 0.0, saa = 0.0, sbb = 0.0;
  for (int i = 0; i < 20000; ++i) {
    const double n = u(rng), e = u(rng);
    const double a = sea.elevation_m(n, e, 0.0);
    const double b = sea.elevation_m(n + distance_m * std::cos(direction_rad), e + distance_m * std::sin(direction_rad), 0.0);
    sab += a * b;
    saa += a * a;
    sbb += b * b;
  }
  return sab / std::sqrt(saa * sbb);
}

TEST(Sea, LongCrestedSeasAreCoherentAlongTheCrestsShortCrestedOnesAreNot) {
  SeaState lc = SeaState::long_crested(1.0, 40.0);
  lc.direction_rad = 0.0;  // travelling north: crests run east-west
  SeaState sc = SeaState::wind_sea(1.0);
  sc.direction_rad = 0.0;
  sc.spreading_s = 1.0;
  const SeaSurface long_crested(lc, 3), short_crested(sc, 3);
  // 60 m along the crests: a long-crested sea (directions within +-17 degrees) stays correlated,
  // a short-crested one (cos-2s, s = 1) has lost most of it. Sampling error of 20000 pairs: 0.01.
  EXPECT_GT(correlation(long_crested, 90.0 * kDeg, 60.0), 0.5);
  EXPECT_LT(std::abs(correlation(short_crested, 90.0 * kDeg, 60.0)), 0.3);
}

TEST(Sea, ACalmSeaIsFlat) {
  const SeaSurface sea(SeaState::calm(), 1);
  EXPECT_TRUE(sea.flat());
  EXPECT_EQ(sea.elevation_m(100.0, 200.0, 3.0), 0.0);
}

}  // namespace
}  // namespace calmon::sim
