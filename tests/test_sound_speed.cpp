// Ray tracing through a layered sound-velocity profile against physics computed independently:
// a fine numerical integration of the ray equations, Snell's law at every depth, the straight
// ray of a uniform column, and the consistency of tracing by time and by depth.
#include "calmon/sound_speed.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <numbers>
#include <sstream>
#include <string>

namespace calmon {
namespace {

constexpr double kDeg = std::numbers::pi / 180.0;

// A summer profile: warm surface layer, thermocline, cold water below.
SoundSpeedProfile summer() {
  return SoundSpeedProfile({{0.0, 1520.0}, {8.0, 1519.0}, {20.0, 1495.0}, {45.0, 1486.0}, {120.0, 1484.5}});
}

// x(z) and t(z) by Simpson integration of dx/dz = tan(theta), dt/dz = 1 / (c cos(theta)) with
// sin(theta) = p c(z): no closed form involved. `steps` even.
template <class Speed>
RayPoint integrate_ray(const Speed& speed, double z0, double launch, double z1, int steps) {
  const double p = std::sin(launch) / speed(z0);
  auto fx = [&](double z) {
    const double s = p * speed(z);
    return s / std::sqrt(1.0 - s * s);
  };
  auto ft = [&](double z) {
    const double c = speed(z), s = p * c;
    return 1.0 / (c * std::sqrt(1.0 - s * s));
  };
  const double h = (z1 - z0) / steps;
  double x = fx(z0) + fx(z1), t = ft(z0) + ft(z1);
  for (int i = 1; i < steps; ++i) {
    const double w = (i % 2 == 1) ? 4.0 : 2.0;
    x += w * fx(z0 + i * h);
    t += w * ft(z0 + i * h);
  }
  return {x * h / 3.0, z1, t * h / 3.0, std::asin(p * speed(z1))};
}

// The same through a profile's own speeds, with 2e5 steps (the profile's kinks fall on 1e-4 m
// steps or near them).
RayPoint integrate(const SoundSpeedProfile& svp, double z0, double launch, double z1) {
  return integrate_ray([&](double z) { return svp.speed_at(z); }, z0, launch, z1, 200'000);
}

TEST(SoundSpeed, UniformColumnIsAStraightRay) {
  const SoundSpeedProfile svp = SoundSpeedProfile::uniform(1500.0);
  for (double angle : {0.0, 30.0, 60.0, 75.0}) {
    const auto at = svp.trace_for_time(3.0, angle * kDeg, 0.05);
    ASSERT_TRUE(at) << angle;
    // 75 m of travel: to 1e-6 m (the bisection stops at 1e-7 m of depth).
    EXPECT_NEAR(at->horizontal_m, 75.0 * std::sin(angle * kDeg), 1e-6) << angle;
    EXPECT_NEAR(at->depth_m, 3.0 + 75.0 * std::cos(angle * kDeg), 1e-6) << angle;
    const auto eq = equivalent_beam(svp, 3.0, angle * kDeg, 0.05);
    ASSERT_TRUE(eq);
    EXPECT_NEAR(eq->range_m, 75.0, 1e-6);
    EXPECT_NEAR(eq->angle_change_rad, 0.0, 1e-8);
  }
}

// The closed-form arcs against a numerical integration of the ray equations: 1 mm in 60-250 m of
// horizontal travel and 1e-8 s are Simpson's error with 2e5 steps across the profile's kinks.
TEST(SoundSpeed, ConstantGradientArcsMatchTheIntegratedRay) {
  const SoundSpeedProfile svp = summer();
  for (double angle : {0.0, 20.0, 45.0, 65.0}) {
    const auto at = svp.trace_to_depth(4.0, angle * kDeg, 110.0);
    ASSERT_TRUE(at) << angle;
    const RayPoint ref = integrate(svp, 4.0, angle * kDeg, 110.0);
    EXPECT_NEAR(at->horizontal_m, ref.horizontal_m, 1e-3) << angle;
    EXPECT_NEAR(at->time_s, ref.time_s, 1e-8) << angle;
  }
}

// Snell's law: sin(theta) / c is the same at every depth the ray reaches; and the ray bends
// towards the vertical where the water is slower.
TEST(SoundSpeed, SnellsParameterIsInvariant) {
  const SoundSpeedProfile svp = summer();
  const double launch = 55.0 * kDeg;
  const double p = std::sin(launch) / svp.speed_at(2.0);
  double previous = launch;
  for (double z : {8.0, 15.0, 20.0, 33.0, 45.0, 100.0, 150.0}) {
    const auto at = svp.trace_to_depth(2.0, launch, z);
    ASSERT_TRUE(at) << z;
    EXPECT_NEAR(std::sin(at->angle_rad) / svp.speed_at(z), p, 1e-15) << z;
    EXPECT_LE(at->angle_rad, previous + 1e-15) << z;  // the speed only falls with depth here
    previous = at->angle_rad;
  }
}

// Tracing for a time and tracing to the depth reached agree; the refracted ray is shorter in
// straight-line terms and steeper than launched in water that slows with depth.
TEST(SoundSpeed, TimeAndDepthTracesAgreeAndTheEquivalentBeamIsSteeper) {
  const SoundSpeedProfile svp = summer();
  const auto at = svp.trace_for_time(4.0, 60.0 * kDeg, 0.08);
  ASSERT_TRUE(at);
  EXPECT_NEAR(at->time_s, 0.08, 1e-9);
  const auto again = svp.trace_to_depth(4.0, 60.0 * kDeg, at->depth_m);
  ASSERT_TRUE(again);
  EXPECT_NEAR(again->horizontal_m, at->horizontal_m, 1e-9);
  const auto eq = equivalent_beam(svp, 4.0, 60.0 * kDeg, 0.08);
  ASSERT_TRUE(eq);
  EXPECT_LT(eq->angle_change_rad, 0.0);
  EXPECT_LT(eq->range_m, 0.08 * svp.speed_at(4.0));
}

TEST(SoundSpeed, TurningRaysAndBadProfilesAreRefused) {
  // Speed rising fast with depth: a ray at 80 degrees turns back within the profile.
  const SoundSpeedProfile rising({{0.0, 1480.0}, {50.0, 1560.0}});
  EXPECT_FALSE(rising.trace_to_depth(1.0, 80.0 * kDeg, 49.0));
  EXPECT_THROW(SoundSpeedProfile({{0.0, 1500.0}, {0.0, 1501.0}}), std::invalid_argument);
  EXPECT_THROW(SoundSpeedProfile({{0.0, 150.0}}), std::invalid_argument);
  EXPECT_THROW(SoundSpeedProfile(std::vector<SoundSpeedSample>{}), std::invalid_argument);
}

// --- A real cast (tests/data/real/cidco-SVP-0.svp) ---------------------------------------------

// The CARIS SVP file's samples, read here on their own (calmon's reader, read_caris_svp, is held
// to the file in test_replay): after the version, name and "Section" lines, "depth speed" pairs.
std::vector<SoundSpeedSample> cast_samples(const std::string& file) {
  std::ifstream in(file);
  std::string line;
  std::vector<SoundSpeedSample> out;
  while (std::getline(in, line)) {
    if (line.empty() || line[0] == '[' || line.rfind("Section", 0) == 0 || line.find(".svp") != std::string::npos) continue;
    std::istringstream f(line);
    SoundSpeedSample s;
    if (f >> s.depth_m >> s.speed_mps) out.push_back(s);
  }
  return out;
}

// A cast of 2018 (CIDCO's test data): 96 samples over 10.4 m, 1 to 22 cm apart, the speed
// jumping up and down by up to 2.85 m/s between neighbours (gradients of -18 to +41 per second,
// five layers of zero). Each layer's arc against Simpson's integration of the ray equations, with its own
// linear interpolation of the samples (calmon's speed_at not used): x to 1e-9 m and t to 1e-13 s
// over 10 m of depth (measured: 2e-11 m and 9e-15 s, Simpson's error with 4e5 steps of 2.5e-5 m,
// most kinks between them); launch angles up to 80 degrees, where the ray runs 5.7 times further
// than it sinks.
TEST(SoundSpeed, ARealCastsManyLayersMatchTheIntegratedRay) {
  const std::vector<SoundSpeedSample> cast = cast_samples(CALMON_REAL_DATA_DIR "/cidco-SVP-0.svp");
  ASSERT_EQ(cast.size(), 96u);
  EXPECT_DOUBLE_EQ(cast.front().depth_m, 0.03);
  EXPECT_DOUBLE_EQ(cast.back().speed_mps, 1455.48);
  const SoundSpeedProfile svp(cast);
  auto speed = [&](double z) {
    if (z <= cast.front().depth_m) return cast.front().speed_mps;
    if (z >= cast.back().depth_m) return cast.back().speed_mps;
    std::size_t k = 1;
    while (cast[k].depth_m < z) ++k;
    const SoundSpeedSample &a = cast[k - 1], &b = cast[k];
    return a.speed_mps + (b.speed_mps - a.speed_mps) * (z - a.depth_m) / (b.depth_m - a.depth_m);
  };
  const double z0 = 0.3, z1 = 10.3;
  for (double angle : {0.0, 20.0, 45.0, 65.0, 80.0}) {
    const double p = std::sin(angle * kDeg) / speed(z0);
    const RayPoint ref = integrate_ray(speed, z0, angle * kDeg, z1, 400'000);
    const double x = ref.horizontal_m, t = ref.time_s;
    const auto at = svp.trace_to_depth(z0, angle * kDeg, z1);
    ASSERT_TRUE(at) << angle;
    EXPECT_NEAR(at->horizontal_m, x, 1e-9) << angle;
    EXPECT_NEAR(at->time_s, t, 1e-13) << angle;
    EXPECT_NEAR(std::sin(at->angle_rad), p * speed(z1), 1e-14) << angle;  // Snell
    // Traced for that time instead: the same place (the bisection stops at 1e-7 m of depth, 5.7
    // times that across at 80 degrees; measured 1.2e-7 m).
    const auto back = svp.trace_for_time(z0, angle * kDeg, t);
    ASSERT_TRUE(back) << angle;
    EXPECT_NEAR(back->depth_m, z1, 1e-6) << angle;
    EXPECT_NEAR(back->horizontal_m, x, 1e-6) << angle;
  }
}

// Which cast a ping takes, by time: previous in time (the newest at or before it; before all,
// the first), nearest in time (a tie to the earlier); casts given in any order; one profile for
// every ping; two casts at one time refused.
TEST(SoundSpeedCasts, EachPingTakesItsCastByTime) {
  auto profile = [](double c) { return SoundSpeedProfile({{0.0, c}, {50.0, c - 10.0}}); };
  const std::int64_t s = 1'000'000'000;
  std::vector<SoundSpeedCast> given = {{200 * s, profile(1510), "b"}, {100 * s, profile(1500), "a"}, {400 * s, profile(1520), "c"}};
  const SoundSpeedCasts previous(given, CastSelection::previous_in_time), nearest(given, CastSelection::nearest_in_time);
  ASSERT_EQ(previous.size(), 3u);
  EXPECT_EQ(previous.casts()[0].label, "a");
  EXPECT_EQ(previous.casts()[2].label, "c");
  struct Case {
    std::int64_t t;
    std::size_t previous, nearest;
  };
  for (const Case& c : {Case{0, 0, 0}, Case{100 * s - 1, 0, 0}, Case{100 * s, 0, 0}, Case{149 * s, 0, 0},
                        Case{150 * s, 0, 0} /* a tie: the earlier */, Case{150 * s + 1, 0, 1}, Case{200 * s, 1, 1},
                        Case{399 * s, 1, 2}, Case{400 * s, 2, 2}, Case{10'000 * s, 2, 2}}) {
    EXPECT_EQ(previous.index_at(c.t), c.previous) << c.t;
    EXPECT_EQ(nearest.index_at(c.t), c.nearest) << c.t;
  }
  EXPECT_EQ(previous.at(250 * s).speed_at(0.0), 1510.0);
  EXPECT_EQ(nearest.at(350 * s).speed_at(0.0), 1520.0);
  const SoundSpeedCasts one(profile(1490));
  EXPECT_EQ(one.index_at(-5 * s), 0u);
  EXPECT_EQ(one.at(5'000 * s).speed_at(0.0), 1490.0);
  given.push_back({200 * s, profile(1530), "d"});
  EXPECT_THROW(SoundSpeedCasts(given, CastSelection::nearest_in_time), std::invalid_argument);
  EXPECT_EQ(cast_selection_from("previous"), CastSelection::previous_in_time);
  EXPECT_EQ(cast_selection_from("nearest"), CastSelection::nearest_in_time);
  EXPECT_FALSE(cast_selection_from("closest"));
}

}  // namespace
}  // namespace calmon
