// Analytic partials of the geolocation and of the surface condition against central differences,
// for every one of the 13 parameters and 8 observables, for both sensor models.
#include "calmon/observation.hpp"

#include <gtest/gtest.h>

#include <numbers>
#include <random>

namespace calmon {
namespace {

constexpr double kDeg = std::numbers::pi / 180.0;
// Step 1e-5 (rad, m or s): truncation ~h^2 |f'''| / 6 < 1e-7 for |f'''| ~ 500 m; rounding
// ~eps |f| / h = 1e-8 for |f| ~ 500 m. We allow 2e-6 relative to max(1, |partial|).
constexpr double kStep = 1e-5;
constexpr double kTolerance = 2e-6;

struct Case {
  ParamVector x;
  Observation obs;
  double roll, pitch, heading;
  SurfaceSegment surface;
};

Case random_case(std::mt19937_64& rng) {
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  Case c;
  for (Param p : all_params()) {
    const double scale = kind(p) == ParamKind::angle ? 5 * kDeg : kind(p) == ParamKind::length ? 1.5 : 0.01;
    c.x[index(p)] = scale * u(rng);
  }
  c.roll = 8 * kDeg * u(rng);
  c.pitch = 8 * kDeg * u(rng);
  c.heading = std::numbers::pi * u(rng);
  c.obs.range_m = 420.0 + 30.0 * u(rng);
  c.obs.scan_angle_rad = std::numbers::pi * u(rng);
  set_attitude(c.obs, c.roll, c.pitch, c.heading);
  c.obs.v_n_mps = {60.0 * u(rng), 60.0 * u(rng), 2.0 * u(rng)};
  c.obs.omega_b_radps = {0.05 * u(rng), 0.05 * u(rng), 0.05 * u(rng)};
  c.obs.height_m = 380.0;
  c.obs.north_m = 500.0 * u(rng);
  c.obs.east_m = 500.0 * u(rng);
  c.obs.radii = local_radii(0.4, 380.0);
  c.obs.latency_lin_s = c.x[index(Param::time_latency)] + 0.002 * u(rng);  // first-order term active
  c.surface = {-20.0, 2e-4 * u(rng), 2e-4 * u(rng)};
  return c;
}

// Perturbs observable k of a case by h (attitude through the angles, position of the INS point).
Observation perturbed(const Case& c, int k, double h) {
  Observation o = c.obs;
  switch (static_cast<Observable>(k)) {
    case Observable::range: o.range_m += h; break;
    case Observable::scan_angle: o.scan_angle_rad += h; break;
    case Observable::roll: set_attitude(o, c.roll + h, c.pitch, c.heading); break;
    case Observable::pitch: set_attitude(o, c.roll, c.pitch + h, c.heading); break;
    case Observable::heading: set_attitude(o, c.roll, c.pitch, c.heading + h); break;
    case Observable::north: o.north_m += h; break;
    case Observable::east: o.east_m += h; break;
    case Observable::down: o.height_m -= h; break;
  }
  return o;
}

// Absolute position of the return: INS point plus offset (down = -height).
Eigen::Vector3d absolute(const SensorModel& s, const ParamVector& x, const Observation& o) {
  return Eigen::Vector3d(o.north_m, o.east_m, -o.height_m) + geolocate(s, x, o);
}

void expect_close(double analytic, double numeric, const std::string& what) {
  EXPECT_NEAR(analytic, numeric, kTolerance * std::max(1.0, std::abs(analytic))) << what;
}

class Jacobians : public ::testing::TestWithParam<int> {};

TEST_P(Jacobians, GeolocationAndConditionMatchCentralDifferences) {
  const PalmerScanner palmer(20 * kDeg);
  const MultibeamFan fan;
  const SensorModel& sensor = GetParam() == 0 ? static_cast<const SensorModel&>(palmer) : fan;
  std::mt19937_64 rng(100 + static_cast<unsigned>(GetParam()));
  ParamMask all{};
  all.fill(true);
  for (int trial = 0; trial < 50; ++trial) {
    const Case c = random_case(rng);
    GeolocationJacobians jac;
    geolocate(sensor, c.x, c.obs, &jac);
    Condition cond;
    surface_condition(sensor, c.x, c.obs, c.surface, all, cond);
    auto g = [&](const ParamVector& x, const Observation& o, const SurfaceSegment& s) {
      Condition k;
      surface_condition(sensor, x, o, s, all, k, false);
      return k.misclosure_m;
    };
    for (Param p : all_params()) {
      ParamVector xp = c.x, xm = c.x;
      xp[index(p)] += kStep;
      xm[index(p)] -= kStep;
      const Eigen::Vector3d num =
          (absolute(sensor, xp, c.obs) - absolute(sensor, xm, c.obs)) / (2 * kStep);
      for (int r = 0; r < 3; ++r) {
        expect_close(jac.d_dparams(r, index(p)), num[r], std::string(name(p)) + " row " + std::to_string(r));
      }
      expect_close(cond.d_dparams[index(p)],
                   (g(xp, c.obs, c.surface) - g(xm, c.obs, c.surface)) / (2 * kStep),
                   std::string("condition ") + std::string(name(p)));
    }
    for (int k = 0; k < kNumObservables; ++k) {
      const Observation op = perturbed(c, k, kStep), om = perturbed(c, k, -kStep);
      const Eigen::Vector3d num = (absolute(sensor, c.x, op) - absolute(sensor, c.x, om)) / (2 * kStep);
      for (int r = 0; r < 3; ++r) {
        expect_close(jac.d_dobservables(r, k), num[r], "observable " + std::to_string(k));
      }
      expect_close(cond.d_dobservables[k], (g(c.x, op, c.surface) - g(c.x, om, c.surface)) / (2 * kStep),
                   "condition observable " + std::to_string(k));
    }
    for (int k = 0; k < 3; ++k) {
      SurfaceSegment sp = c.surface, sm = c.surface;
      double* fp = k == 0 ? &sp.height_m : k == 1 ? &sp.tilt_north_rad : &sp.tilt_east_rad;
      double* fm = k == 0 ? &sm.height_m : k == 1 ? &sm.tilt_north_rad : &sm.tilt_east_rad;
      *fp += kStep;
      *fm -= kStep;
      expect_close(cond.d_dsurface[k], (g(c.x, c.obs, sp) - g(c.x, c.obs, sm)) / (2 * kStep),
                   "surface " + std::to_string(k));
    }
  }
}

INSTANTIATE_TEST_SUITE_P(SensorModels, Jacobians, ::testing::Values(0, 1));

TEST(SensorModels, BeamsFollowTheConventions) {
  const double nu = 20 * kDeg, az = 0.7;
  const Beam b = PalmerScanner(nu).beam(az, 0.0, 0.0);
  EXPECT_TRUE(b.u_s.isApprox(Eigen::Vector3d(std::sin(nu) * std::cos(az), std::sin(nu) * std::sin(az),
                                             std::cos(nu)), 1e-15));
  // Azimuth 90 degrees looks to starboard.
  EXPECT_GT(PalmerScanner(nu).beam(std::numbers::pi / 2, 0.0, 0.0).u_s.y(), 0.0);
  const double beta = 0.3;
  const Beam f = MultibeamFan().beam(beta, 0.0, 0.0);
  EXPECT_TRUE(f.u_s.isApprox(Eigen::Vector3d(0.0, std::sin(beta), std::cos(beta)), 1e-15));
  EXPECT_FALSE(MultibeamFan().applicable()[static_cast<std::size_t>(index(Param::nadir_angle_offset))]);
}

TEST(Geolocation, LevelNadirGeometry) {
  // Level, heading north, zero calibration: a beam at azimuth 0 lands ahead and below.
  Observation o;
  o.range_m = 100.0;
  o.scan_angle_rad = 0.0;
  set_attitude(o, 0, 0, 0);
  const Eigen::Vector3d d = geolocate(PalmerScanner(20 * kDeg), ParamVector::Zero(), o);
  EXPECT_NEAR(d.x(), 100.0 * std::sin(20 * kDeg), 1e-12);
  EXPECT_NEAR(d.y(), 0.0, 1e-12);
  EXPECT_NEAR(d.z(), 100.0 * std::cos(20 * kDeg), 1e-12);
}


// The aligner fills the attitude from the interpolated rotation without trigonometry; it must
// equal the angles' version (rounding, 1e-15) over any attitude an aircraft can have.
TEST(Observation, AttitudeFromTheRotationEqualsTheAnglesVersion) {
  std::mt19937_64 rng(11);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  for (int k = 0; k < 1000; ++k) {
    const double roll = 3.1 * u(rng), pitch = 1.5 * u(rng), heading = 3.1 * u(rng);
    Observation a, b;
    set_attitude(a, roll, pitch, heading);
    set_attitude(b, a.R_n_b);
    EXPECT_LT((a.R_n_b - b.R_n_b).cwiseAbs().maxCoeff(), 1e-15);
    EXPECT_LT((a.E_n - b.E_n).cwiseAbs().maxCoeff(), 1e-14) << roll << " " << pitch << " " << heading;
  }
}
}  // namespace
}  // namespace calmon
