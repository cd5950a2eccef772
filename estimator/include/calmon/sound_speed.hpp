// Refraction of an acoustic ray through a layered sound-velocity profile (multibeam sonar).
//
// The profile is piecewise linear in depth: within each layer the sound speed has a constant
// gradient, so a ray is an arc of a circle (radius 1 / (p |g|)) with Snell's parameter
// p = sin(theta) / c constant along it (theta from the vertical). Per layer, from depth z1 (speed
// c1, angle theta1) to z2 (c2, theta2), closed forms:
//   horizontal distance  dx = (cos theta1 - cos theta2) / (p g)
//   travel time          dt = ln[(c2 (1 + cos theta1)) / (c1 (1 + cos theta2))] / g
// and, for g = 0, the straight ray dx = dz tan theta, dt = dz / (c cos theta). Below the last
// depth of the profile the last speed holds; above the first, the first.
//
// Depths are metres below the water surface, positive down; angles in radians from the vertical.
#pragma once

#include "calmon/adjustment.hpp"
#include "calmon/sensor_model.hpp"
#include "calmon/trajectory.hpp"

#include <cstdint>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <vector>

namespace calmon {

struct SoundSpeedSample {
  double depth_m = 0.0;
  double speed_mps = 1500.0;
};

/// Where a ray is after some travel: horizontal distance from the start and depth.
struct RayPoint {
  double horizontal_m = 0.0;
  double depth_m = 0.0;
  double time_s = 0.0;   // one-way travel time from the start
  double angle_rad = 0.0;  // from the vertical, at this point
};

class SoundSpeedProfile {
 public:
  /// Depths strictly increasing, speeds in (1000, 2000) m/s; throws std::invalid_argument.
  explicit SoundSpeedProfile(std::vector<SoundSpeedSample> samples);
  /// A uniform water column.
  static SoundSpeedProfile uniform(double speed_mps);

  double speed_at(double depth_m) const;
  /// The ray launched downwards at start_depth_m with angle launch_rad (from the vertical, in
  /// [0, 90) degrees), followed until the one-way travel time time_s has passed. nullopt if it
  /// turns back upwards before (total refraction) or never moves down.
  std::optional<RayPoint> trace_for_time(double start_depth_m, double launch_rad, double time_s) const;
  /// The same ray followed down to depth end_depth_m (> start).
  std::optional<RayPoint> trace_to_depth(double start_depth_m, double launch_rad, double end_depth_m) const;
  const std::vector<SoundSpeedSample>& samples() const { return samples_; }

 private:
  // One layer between two depths with constant gradient; the ray from z1 to z2 within it.
  static bool layer(double z1, double c1, double z2, double c2, double p, RayPoint& at);
  std::vector<SoundSpeedSample> samples_;
};

/// Which of several casts a ping refracts through (CARIS HIPS's profile selection methods by
/// time): previous_in_time, the newest cast taken at or before the ping (HIPS's default; a ping
/// before every cast takes the first); nearest_in_time, the cast nearest in time before or after
/// (on a tie, the earlier).
enum class CastSelection { previous_in_time, nearest_in_time };
std::string_view to_string(CastSelection s);
std::optional<CastSelection> cast_selection_from(std::string_view text);  // "previous", "nearest"

/// One cast: its profile and when it was taken (ns of the sensor time base, GPS).
struct SoundSpeedCast {
  std::int64_t time_ns = 0;
  SoundSpeedProfile profile;
  std::string label;  // for people: where it came from (a CARIS file's Section line)
};

/// The profiles a run refracts through: one (a single cast, or svp.csv), or several taken at
/// different times, chosen per ping by time. A single profile converts to it.
class SoundSpeedCasts {
 public:
  SoundSpeedCasts(SoundSpeedProfile single);  // NOLINT(google-explicit-constructor): one cast for every ping
  /// Casts in any order (sorted here by time; two at the same time: std::invalid_argument).
  SoundSpeedCasts(std::vector<SoundSpeedCast> casts, CastSelection selection);

  /// The index of the cast a ping at t_ns refracts through.
  std::size_t index_at(std::int64_t t_ns) const;
  const SoundSpeedProfile& at(std::int64_t t_ns) const { return casts_[index_at(t_ns)].profile; }
  const std::vector<SoundSpeedCast>& casts() const { return casts_; }
  CastSelection selection() const { return selection_; }
  std::size_t size() const { return casts_.size(); }

 private:
  std::vector<SoundSpeedCast> casts_;  // by time
  CastSelection selection_ = CastSelection::previous_in_time;
};

/// A ray's end point as calmon's straight-beam geometry sees it: the straight line from the
/// transducer to where the ray is after the given one-way time. range_m is its length,
/// depression_change_rad the angle by which it is steeper (negative) or shallower than the
/// launch direction, in the vertical plane of the beam.
struct EquivalentBeam {
  double range_m = 0.0;
  double angle_change_rad = 0.0;  // equivalent angle from the vertical minus the launch angle
};
std::optional<EquivalentBeam> equivalent_beam(const SoundSpeedProfile& svp, double transducer_depth_m,
                                              double launch_rad, double one_way_time_s);

/// Two-way travel times to straight-beam returns: each beam is launched from the transducer at
/// draft_m below the water surface in the direction R_n_b R_b_s u_s(beam angle) of calibration x
/// (the INS interpolated at t + latency), refracted for half its two-way time through the cast
/// its ping's time chooses (svp.at(t): the one profile, when there is one), and
/// replaced by the straight beam in the fan's plane that reaches the same depth at the same
/// distance: range_m the equivalent range, scan_angle_rad the equivalent beam angle. The beam
/// angle is the steered one (steering uses the speed at the transducer, which the profile gives).
/// Beams that turn back, point upwards or lie outside the INS get range 0 (refused later as
/// invalid) and are counted in the return value.
/// steering_error_mps: how much faster than the profile's speed at the transducer the sound speed
/// was that the sonar steered its beams with (a wrong surface sound-speed probe). A beam steered to
/// beta with speed c + e leaves at asin(sin(beta) c / (c + e)) in the array's plane (Snell at the
/// array: the steering delays fix sin(beta) / c).
std::size_t refract_beams(const SensorModel& fan, const Trajectory& trajectory, const ParamVector& x,
                          const SoundSpeedCasts& svp, double draft_m, std::span<const double> twtt_s,
                          std::vector<ReturnSample>& beams, double steering_error_mps = 0.0);

/// The beam angle a beam actually left at when the sonar steered it to reported_rad with a sound
/// speed steering_error_mps faster than the true c_transducer_mps; NaN if no such angle exists.
double steered_beam_angle(double reported_rad, double c_transducer_mps, double steering_error_mps);

/// Two-way travel times through the batch adjustment: refract at options.initial, adjust, refract
/// again at the estimate and adjust from there, until the estimate moves by less than a hundredth
/// of its sigma (three rounds at most). Refraction depends on where each beam points, so the
/// rounds are needed once the misalignment is more than a few tenths of a degree.
AdjustmentResult calibrate_refracted(const SensorModel& fan, const Trajectory& trajectory,
                                     std::span<const ReturnSample> beams, std::span<const double> twtt_s,
                                     const SoundSpeedCasts& svp, double draft_m,
                                     const PreparationOptions& preparation, const AdjustmentOptions& options,
                                     double steering_error_mps = 0.0, PreparedData* prepared = nullptr);

/// The steering sound-speed error as an optional extra unknown (`calmon calibrate
/// --fit-sound-speed`). Not one of the thirteen calibration parameters of the conventions: it
/// belongs to the sonar's sound-speed probe, not to the mounting. Estimated by profiling: the
/// adjustment's weighted cost as a function of the error, every point with the calibration
/// parameters adjusted; a least-squares parabola through the points around the minimum gives the
/// error and its sigma (its curvature: Delta chi^2 = 1, scaled by max(1, sigma0^2)), and the slope
/// of the estimates with the error adds its share to their covariance,
///   Cov(x) = Cov(x | e) + (dx/de) (dx/de)^T sigma_e^2,
/// the marginal covariance of the joint linear problem (its Schur complement).
struct SteeringFit {
  bool observable = false;   // the profile has a minimum, sigma_mps <= max_sigma_mps
  double error_mps = 0.0;    // estimate (the start value when not observable)
  double sigma_mps = 0.0;    // its 1-sigma (0 when the profile has no minimum)
  int adjustments = 0;       // adjustments run
  AdjustmentResult result;   // at the estimate; sigma and covariance include the error's share
};
SteeringFit fit_steering_error(const SensorModel& fan, const Trajectory& trajectory,
                               std::span<const ReturnSample> beams, std::span<const double> twtt_s,
                               const SoundSpeedCasts& svp, double draft_m,
                               const PreparationOptions& preparation, const AdjustmentOptions& options,
                               double start_mps = 0.0, double max_sigma_mps = 1.0,
                               PreparedData* prepared = nullptr);

}  // namespace calmon
