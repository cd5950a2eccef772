#include "calmon/geodesy.hpp"
#include "calmon/rotation.hpp"

#include <Eigen/LU>
#include <gtest/gtest.h>

#include <numbers>
#include <random>

namespace calmon {
namespace {

constexpr double kDeg = std::numbers::pi / 180.0;

TEST(Geodesy, EcefRoundTrip) {
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<double> lat(-89.0, 89.0), lon(-180.0, 180.0), h(-100.0, 5000.0);
  for (int i = 0; i < 2000; ++i) {
    const GeodeticPoint p{lat(rng) * kDeg, lon(rng) * kDeg, h(rng)};
    const GeodeticPoint q = from_ecef(to_ecef(p));
    // GeographicLib's inverse is exact to ~1e-9 m; 1e-6 m and 1e-12 rad (6 micrometre) margins.
    EXPECT_NEAR(q.latitude_rad, p.latitude_rad, 1e-12);
    EXPECT_NEAR(wrap_pi(q.longitude_rad - p.longitude_rad), 0.0, 1e-12);
    EXPECT_NEAR(q.height_m, p.height_m, 1e-6);
  }
}

TEST(Geodesy, NedFrameIsOrthonormalAndPointsTheRightWay) {
  const double lat = 30 * kDeg, lon = -80 * kDeg;
  const Eigen::Matrix3d R = R_e_n(lat, lon);
  EXPECT_TRUE((R.transpose() * R).isIdentity(1e-14));
  EXPECT_NEAR(R.determinant(), 1.0, 1e-14);
  // One metre north raises latitude; one metre down lowers height by one metre.
  const GeodeticPoint p{lat, lon, 100.0};
  const GeodeticPoint north = from_ecef(to_ecef(p) + R.col(0));
  const GeodeticPoint down = from_ecef(to_ecef(p) + R.col(2));
  EXPECT_GT(north.latitude_rad, lat);
  EXPECT_NEAR(down.height_m, 99.0, 1e-6);
}

// The height expansion against GeographicLib's exact inverse: the neglected terms are of order
// |d|^3 / R^2, 0.2 micrometre at 200 m; over a swath-sized offset we allow 1 mm, over 1 km 5 mm.
TEST(Geodesy, HeightExpansionMatchesExactInverse) {
  std::mt19937_64 rng(11);
  std::uniform_real_distribution<double> lat(-80.0, 80.0), lon(-180.0, 180.0), u(-1.0, 1.0);
  for (int i = 0; i < 2000; ++i) {
    const GeodeticPoint p{lat(rng) * kDeg, lon(rng) * kDeg, 400.0 + 200.0 * u(rng)};
    const LocalRadii r = local_radii(p.latitude_rad, p.height_m);
    for (double scale : {200.0, 1000.0}) {
      const Eigen::Vector3d d(scale * u(rng), scale * u(rng), 400.0 + 50.0 * u(rng));
      const double exact =
          from_ecef(to_ecef(p) + R_e_n(p.latitude_rad, p.longitude_rad) * d).height_m;
      EXPECT_NEAR(height_at_offset(p.height_m, d, r), exact, scale < 500 ? 1e-3 : 5e-3);
    }
  }
}

TEST(Geodesy, HeightGradientMatchesCentralDifference) {
  const LocalRadii r = local_radii(0.5, 300.0);
  const Eigen::Vector3d d(120.0, -80.0, 410.0);
  const Eigen::Vector3d g = height_gradient(d, r);
  for (int k = 0; k < 3; ++k) {
    Eigen::Vector3d e = Eigen::Vector3d::Zero();
    e[k] = 1e-3;
    const double num = (height_at_offset(0, d + e, r) - height_at_offset(0, d - e, r)) / 2e-3;
    EXPECT_NEAR(g[k], num, 1e-9);  // quadratic in d: central difference is exact up to rounding
  }
}

TEST(Geodesy, LocalTangentFrameRoundTrip) {
  const LocalTangentFrame f({0.3, -1.2, 10.0});
  const Eigen::Vector3d ned(1500.0, -2200.0, -400.0);
  const Eigen::Vector3d back = f.ned_of(f.geodetic_of(ned));
  EXPECT_LT((back - ned).norm(), 1e-6);
  EXPECT_LT(f.ned_of(f.origin()).norm(), 1e-9);
}

TEST(Geodesy, RadiiOfCurvature) {
  // WGS84: M = 6335439 m and N = 6378137 m at the equator; N = M at the poles.
  const LocalRadii eq = local_radii(0.0, 0.0);
  EXPECT_NEAR(eq.meridian_plus_h_m, 6335439.327, 1e-2);
  EXPECT_NEAR(eq.prime_vertical_plus_h_m, 6378137.0, 1e-6);
  const LocalRadii pole = local_radii(std::numbers::pi / 2, 0.0);
  EXPECT_NEAR(pole.meridian_plus_h_m, pole.prime_vertical_plus_h_m, 1e-3);
}

}  // namespace
}  // namespace calmon
