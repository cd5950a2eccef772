#include "calmon/rotation.hpp"

#include <Eigen/Geometry>
#include <gtest/gtest.h>

#include <cmath>
#include <numbers>
#include <random>

namespace calmon {
namespace {

constexpr double kDeg = std::numbers::pi / 180.0;
// Double-precision products of a few 3x3 rotations agree to ~1e-15; 1e-12 leaves margin.
constexpr double kExact = 1e-12;
// Central differences with step 1e-6 rad have truncation error ~h^2 = 1e-12 and rounding
// ~eps/h = 2e-10; 1e-8 is a safe bound.
constexpr double kNumeric = 1e-8;

TEST(Rotation, ConventionOrderAndSigns) {
  // Roll positive starboard-down: the body y axis (starboard) gains a down component.
  const Eigen::Matrix3d R_roll = euler_zyx(10 * kDeg, 0, 0);
  EXPECT_GT((R_roll * Eigen::Vector3d::UnitY()).z(), 0.0);
  // Pitch positive nose-up: the body x axis (forward) gains an up (negative down) component.
  const Eigen::Matrix3d R_pitch = euler_zyx(0, 10 * kDeg, 0);
  EXPECT_LT((R_pitch * Eigen::Vector3d::UnitX()).z(), 0.0);
  // Heading 90 degrees: forward points east.
  const Eigen::Matrix3d R_head = euler_zyx(0, 0, 90 * kDeg);
  EXPECT_NEAR((R_head * Eigen::Vector3d::UnitX()).y(), 1.0, kExact);
  // Order: Rz * Ry * Rx.
  const Eigen::Matrix3d R = euler_zyx(0.1, 0.2, 0.3);
  EXPECT_TRUE(R.isApprox(rot_z(0.3) * rot_y(0.2) * rot_x(0.1), kExact));
}

TEST(Rotation, AnglesRoundTrip) {
  std::mt19937_64 rng(7);
  std::uniform_real_distribution<double> u(-3.1, 3.1), up(-1.5, 1.5);
  for (int i = 0; i < 1000; ++i) {
    const Eigen::Vector3d a(u(rng), up(rng), u(rng));
    const Eigen::Vector3d b = euler_zyx_angles(euler_zyx(a.x(), a.y(), a.z()));
    EXPECT_NEAR(wrap_pi(b.x() - a.x()), 0.0, 1e-9);
    EXPECT_NEAR(b.y(), a.y(), 1e-9);
    EXPECT_NEAR(wrap_pi(b.z() - a.z()), 0.0, 1e-9);
  }
}

TEST(Rotation, DerivativesMatchCentralDifferences) {
  const double r = 0.3, p = -0.2, y = 2.5, h = 1e-6;
  const EulerWithDerivatives d = euler_zyx_with_derivatives(r, p, y);
  EXPECT_TRUE(d.R.isApprox(euler_zyx(r, p, y), kExact));
  const Eigen::Matrix3d nr = (euler_zyx(r + h, p, y) - euler_zyx(r - h, p, y)) / (2 * h);
  const Eigen::Matrix3d np = (euler_zyx(r, p + h, y) - euler_zyx(r, p - h, y)) / (2 * h);
  const Eigen::Matrix3d ny = (euler_zyx(r, p, y + h) - euler_zyx(r, p, y - h)) / (2 * h);
  EXPECT_LT((d.dR_droll - nr).cwiseAbs().maxCoeff(), kNumeric);
  EXPECT_LT((d.dR_dpitch - np).cwiseAbs().maxCoeff(), kNumeric);
  EXPECT_LT((d.dR_dyaw - ny).cwiseAbs().maxCoeff(), kNumeric);
}

TEST(Rotation, LogOfRotation) {
  const Eigen::Vector3d w(0.1, -0.4, 0.25);
  const Eigen::Matrix3d R = Eigen::AngleAxisd(w.norm(), w.normalized()).toRotationMatrix();
  EXPECT_LT((so3_log(R) - w).norm(), kExact);
  EXPECT_LT(so3_log(Eigen::Matrix3d::Identity()).norm(), kExact);
}

TEST(Rotation, WrapPi) {
  EXPECT_NEAR(wrap_pi(3 * std::numbers::pi), std::numbers::pi, kExact);
  EXPECT_NEAR(wrap_pi(-3 * std::numbers::pi), std::numbers::pi, kExact);
  EXPECT_NEAR(wrap_pi(0.5 + 4 * std::numbers::pi), 0.5, kExact);
}


// The INS interpolation's exp: against Eigen's AngleAxis over the series' range and beyond, to
// 1e-15 (rounding: the entries are of order one).
TEST(Rotation, ExpMatchesAngleAxis) {
  std::mt19937_64 rng(7);
  std::normal_distribution<double> n(0.0, 1.0);
  for (double scale : {1e-9, 1e-5, 1e-3, 9e-3, 1.1e-2, 0.3, 2.0}) {
    for (int k = 0; k < 200; ++k) {
      const Eigen::Vector3d phi = scale * Eigen::Vector3d(n(rng), n(rng), n(rng)).normalized();
      const Eigen::Matrix3d ref = Eigen::AngleAxisd(phi.norm(), phi.normalized()).toRotationMatrix();
      EXPECT_LT((so3_exp(phi) - ref).cwiseAbs().maxCoeff(), 1e-15) << scale;
    }
  }
  EXPECT_EQ(so3_exp(Eigen::Vector3d::Zero()), Eigen::Matrix3d::Identity());
}

TEST(Rotation, WrapPiFastPathAgreesWithRemainder) {
  for (double a : {0.0, 1.0, -1.0, std::numbers::pi, -std::numbers::pi, 3.2, -3.2, 7.0, -7.0, 1e6}) {
    double ref = std::remainder(a, 2.0 * std::numbers::pi);
    if (ref <= -std::numbers::pi) ref += 2.0 * std::numbers::pi;
    EXPECT_DOUBLE_EQ(wrap_pi(a), ref) << a;
  }
}
}  // namespace
}  // namespace calmon
