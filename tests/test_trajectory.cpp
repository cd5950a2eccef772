#include "calmon/rotation.hpp"
#include "calmon/trajectory.hpp"

#include <gtest/gtest.h>

#include <numbers>

namespace calmon {
namespace {

constexpr double kDeg = std::numbers::pi / 180.0;
constexpr std::int64_t kMs = 1'000'000;

std::vector<InsSample> straight_line(int n, double heading0, double heading_rate) {
  const LocalTangentFrame f({0.3, -1.3, 0.0});
  std::vector<InsSample> s;
  for (int i = 0; i < n; ++i) {
    const double t = i * 0.005;
    InsSample x;
    x.time_ns = 1'000'000'000'000 + i * 5 * kMs;
    x.position = f.geodetic_of({60.0 * t, 0.0, -400.0});
    x.heading_rad = wrap_pi(heading0 + heading_rate * t);
    x.roll_rad = 2 * kDeg;
    s.push_back(x);
  }
  return s;
}

TEST(Trajectory, InterpolatesPositionAndVelocity) {
  const auto s = straight_line(400, 0.0, 0.0);
  const Trajectory traj(s, 20 * kMs);
  const auto p = traj.pose_at(s[100].time_ns + 2'500'000);
  ASSERT_TRUE(p.has_value());
  const LocalTangentFrame f({0.3, -1.3, 0.0});
  const Eigen::Vector3d ned = f.ned_of(p->position);
  // Linear in ECEF between solutions 0.3 m apart: chord error far below a millimetre.
  EXPECT_NEAR(ned.x(), 60.0 * 0.5025, 1e-4);
  EXPECT_NEAR(p->v_n_mps.x(), 60.0, 1e-3);
  EXPECT_NEAR(p->roll_rad, 2 * kDeg, 1e-12);
}

TEST(Trajectory, HeadingWrapsThroughNorthOnSO3) {
  // Heading 359.5 to 0.5 degrees over the samples: interpolation must pass through 0, not 180.
  const double rate = 10 * kDeg;  // per second
  const auto s = straight_line(400, -1.0 * kDeg, rate);
  const Trajectory traj(s, 20 * kMs);
  for (int i = 0; i < 399; ++i) {
    const auto p = traj.pose_at(s[static_cast<std::size_t>(i)].time_ns + 2'500'000);
    ASSERT_TRUE(p.has_value());
    const double expected = wrap_pi(-1.0 * kDeg + rate * (i * 0.005 + 0.0025));
    EXPECT_NEAR(wrap_pi(p->heading_rad - expected), 0.0, 1e-9) << i;
    EXPECT_NEAR(p->omega_b_radps.z(), rate * std::cos(2 * kDeg), 1e-6);
  }
}

TEST(Trajectory, NoExtrapolationAndNoBridgingOfGaps) {
  auto s = straight_line(400, 0.0, 0.0);
  s.erase(s.begin() + 200, s.begin() + 210);  // a 55 ms gap
  const Trajectory traj(s, 20 * kMs);
  InterpolatedPose p;
  EXPECT_EQ(traj.pose_at(s.front().time_ns - 1, p), PoseStatus::outside_coverage);
  EXPECT_EQ(traj.pose_at(s.back().time_ns + 1, p), PoseStatus::outside_coverage);
  EXPECT_EQ(traj.pose_at(s[199].time_ns + 10 * kMs, p), PoseStatus::in_gap);
  EXPECT_EQ(traj.pose_at(s[199].time_ns - 1 * kMs, p), PoseStatus::ok);
}

TEST(Trajectory, SortsAndDropsDuplicates) {
  auto s = straight_line(100, 0.0, 0.0);
  std::swap(s[10], s[11]);
  s.push_back(s[50]);
  const Trajectory traj(s, 20 * kMs);
  EXPECT_EQ(traj.size(), 100u);
  EXPECT_EQ(traj.duplicates_dropped(), 1u);
  for (std::size_t i = 1; i < traj.size(); ++i) {
    EXPECT_LT(traj.sample(i - 1).time_ns, traj.sample(i).time_ns);
  }
}

TEST(Trajectory, StreamingInsertMatchesBatchAndStaysBounded) {
  const auto s = straight_line(2000, 0.3, 0.05);
  const Trajectory batch(s, 20 * kMs);
  Trajectory stream(20 * kMs);
  // Arrive in pairs swapped (out of order within a lag), one duplicated.
  for (std::size_t i = 0; i + 1 < s.size(); i += 2) {
    EXPECT_EQ(stream.insert(s[i + 1]), InsertStatus::ok);
    EXPECT_EQ(stream.insert(s[i]), InsertStatus::ok);
    if (i == 100) {
      EXPECT_EQ(stream.insert(s[i]), InsertStatus::duplicate);
    }
  }
  EXPECT_EQ(stream.size(), batch.size());
  for (std::size_t i = 150; i < 1900; i += 37) {
    const auto a = batch.pose_at(s[i].time_ns + 1'000'000), b = stream.pose_at(s[i].time_ns + 1'000'000);
    ASSERT_TRUE(a && b);
    EXPECT_EQ(a->position.height_m, b->position.height_m);
    EXPECT_EQ(a->omega_b_radps, b->omega_b_radps);
  }
  // Forgetting the past keeps what later times need, and no more.
  stream.discard_before(s[1000].time_ns);
  EXPECT_TRUE(stream.pose_at(s[1000].time_ns).has_value());
  EXPECT_LT(stream.size(), 1030u);
  EXPECT_EQ(stream.insert(s[10]), InsertStatus::too_old);
}

}  // namespace
}  // namespace calmon
