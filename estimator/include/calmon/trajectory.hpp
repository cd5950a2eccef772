// INS trajectory: solutions in time order, interpolated for any laser time. Filled at once (a
// replay) or as a stream (insert / discard_before), with bounded memory.
//
// Position is interpolated linearly in ECEF, attitude on SO(3) (geodesic between the bracketing
// solutions, so heading wrap-around needs no special case). A time outside the solutions, or
// between two solutions further apart than max_gap_ns, has no pose: nothing is extrapolated.
//
// Velocity and angular rate (needed only for the latency partials and its first-order
// correction) are central differences over rate_baseline_ns, never across a gap: differences of
// consecutive 200 Hz solutions would carry metres per second of noise from the position error.
#pragma once

#include "calmon/geodesy.hpp"

#include <Eigen/Core>

#include <cstdint>
#include <deque>
#include <limits>
#include <optional>
#include <vector>

namespace calmon {

struct InsSample {
  std::int64_t time_ns = 0;
  GeodeticPoint position;           // INS reference point
  double roll_rad = 0.0;
  double pitch_rad = 0.0;
  double heading_rad = 0.0;
  Eigen::Vector3d sigma_attitude_rad = Eigen::Vector3d::Zero();  // roll, pitch, heading
  Eigen::Vector3d sigma_position_m = Eigen::Vector3d::Zero();    // north, east, down
};

struct InterpolatedPose {
  GeodeticPoint position;
  Eigen::Matrix3d R_n_b;
  double roll_rad = 0.0, pitch_rad = 0.0, heading_rad = 0.0;
  Eigen::Vector3d v_n_mps;        // velocity, NED (smoothed over the rate baseline)
  Eigen::Vector3d omega_b_radps;  // angular rate in frame b (smoothed over the rate baseline)
  Eigen::Vector3d sigma_attitude_rad;
  Eigen::Vector3d sigma_position_m;
  LocalRadii radii;  // at the interpolated point: the interval's radii of curvature plus its height
  // The two INS solutions interpolated between, and the weight of the later one: the pose's
  // INS errors are (1 - fraction) of the first's plus fraction of the second's.
  std::int64_t interval_start_ns = 0, interval_end_ns = 0;
  double fraction = 0.0;
};

/// Sensor times beyond +-4e18 ns (126 years either side of the GPS epoch: 1853 to 2106) are
/// refused wherever times enter calmon, so that the difference of any two accepted times, plus
/// lags and latencies, can never overflow int64 (found by fuzz/fuzz_samples.cpp).
inline constexpr std::int64_t kMaxAbsTimeNs = 4'000'000'000'000'000'000;

/// What is physically impossible about an INS solution, or nullptr: the one check that replay
/// files and DDS samples share. Latitude within +-90 degrees, longitude within +-360, height
/// within -10 km to +100 km, roll within +-180, pitch within +-90, heading within +-720,
/// sigmas finite, non-negative and below 10 rad / 10 km, time within kMaxAbsTimeNs.
const char* ins_sample_problem(const InsSample& s);

enum class PoseStatus : std::uint8_t { ok, outside_coverage, in_gap };
enum class InsertStatus : std::uint8_t { ok, duplicate, too_old };

class Trajectory {
 public:
  Trajectory(std::int64_t max_gap_ns, std::int64_t rate_baseline_ns = 200'000'000);
  /// All at once: samples are sorted by time; exact duplicate times keep the first.
  Trajectory(std::vector<InsSample> samples, std::int64_t max_gap_ns,
             std::int64_t rate_baseline_ns = 200'000'000);

  /// Adds one solution in time order, or out of order but not before what was discarded.
  InsertStatus insert(const InsSample& sample);
  /// Forgets solutions that no time at or after t_ns needs (keeps the rate baseline before t).
  void discard_before(std::int64_t t_ns);

  /// with_angles false: roll_rad, pitch_rad and heading_rad are left at zero (the observation
  /// path takes the attitude from R_n_b and need not pay three atan2 per return).
  PoseStatus pose_at(std::int64_t time_ns, InterpolatedPose& out, bool with_angles = true) const;
  std::optional<InterpolatedPose> pose_at(std::int64_t time_ns) const;

  std::size_t size() const { return nodes_.size(); }
  bool empty() const { return nodes_.empty(); }
  std::int64_t start_ns() const { return nodes_.front().sample.time_ns; }
  std::int64_t end_ns() const { return nodes_.back().sample.time_ns; }
  const InsSample& sample(std::size_t i) const { return nodes_[i].sample; }
  std::size_t duplicates_dropped() const { return duplicates_dropped_; }
  std::int64_t max_gap_ns() const { return max_gap_ns_; }
  std::int64_t rate_half_baseline_ns() const { return rate_baseline_ns_ / 2; }

 private:
  struct Node {
    InsSample sample;
    Eigen::Vector3d ecef;
    Eigen::Matrix3d R_n_b;
  };
  static Node make_node(const InsSample& s);
  // What every time inside one INS interval shares: computed once per interval, not per return.
  // Position is interpolated in geodetic coordinates there (for 5 ms intervals this differs from
  // ECEF-linear interpolation by under a micrometre). Not thread-safe: one Trajectory per thread.
  struct Interval {
    std::int64_t t_a = 0, t_b = -1;
    std::uint64_t generation = 0;
    GeodeticPoint a, b;
    double dlon = 0.0;
    double meridian_m = 0.0, prime_vertical_m = 0.0;  // radii of curvature at a (without height)
    Eigen::Matrix3d R_a;
    Eigen::Vector3d phi_b;
    Eigen::Vector3d v_n, omega_b;
    Eigen::Vector3d sig_att_a, sig_att_b, sig_pos_a, sig_pos_b;
  };
  bool fill_interval(std::int64_t t, Interval& iv, PoseStatus& status) const;
  mutable Interval cache_;
  std::uint64_t generation_ = 1;  // bumped when an insertion changes existing intervals
  std::deque<Node> nodes_;
  std::int64_t max_gap_ns_;
  std::int64_t rate_baseline_ns_;
  std::int64_t horizon_ns_ = std::numeric_limits<std::int64_t>::min();  // older was discarded
  std::size_t duplicates_dropped_ = 0;
};

}  // namespace calmon
