// INS trajectory: solutions in time order, interpolated for any laser time.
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
#include <optional>
#include <span>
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
};

enum class PoseStatus : std::uint8_t { ok, outside_coverage, in_gap };

class Trajectory {
 public:
  /// Samples are sorted by time; exact duplicate times keep the first.
  Trajectory(std::vector<InsSample> samples, std::int64_t max_gap_ns,
             std::int64_t rate_baseline_ns = 200'000'000);

  PoseStatus pose_at(std::int64_t time_ns, InterpolatedPose& out) const;
  std::optional<InterpolatedPose> pose_at(std::int64_t time_ns) const;

  std::span<const InsSample> samples() const { return samples_; }
  bool empty() const { return samples_.empty(); }
  std::int64_t start_ns() const { return samples_.front().time_ns; }
  std::int64_t end_ns() const { return samples_.back().time_ns; }
  std::size_t duplicates_dropped() const { return duplicates_dropped_; }

 private:
  std::vector<InsSample> samples_;
  std::vector<Eigen::Vector3d> ecef_;
  std::vector<Eigen::Matrix3d> R_n_b_;
  std::vector<std::size_t> run_first_, run_last_;  // contiguous run (no gap) of each sample
  std::int64_t max_gap_ns_;
  std::size_t rate_half_width_ = 1;  // samples each side for the rate differences
  std::size_t duplicates_dropped_ = 0;
};

}  // namespace calmon
