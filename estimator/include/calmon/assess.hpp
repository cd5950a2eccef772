// Before a survey: can these lines decide the calibration? (The seed's future work: "trajectory
// files of past survey flights will be processed to determine if they are dynamic enough".)
//
// From a trajectory alone, the sensor model and the noise model, predict what the monitor would
// see: the laser's returns are made along the trajectory (pulse times and scan angles of the
// scanner, each beam's range to the level sea surface by inverse georeferencing with the installed
// calibration, the model's range, scan-angle and sea-roughness noise), and fed through the very
// Monitor calmond runs (aligner, window, honest covariance, observability and drift judgement). Its
// per-window sigma and judgement are the prediction; no sensor data enter. The INS errors of the
// noise model are drawn and put between the trajectory and the returns, and the sea is a wave
// field the caller gives (errors shared by many returns): a white-noise world predicted the
// monitor's yaw sigma 40 % too small (measured, tests/test_assess.cpp).
#pragma once

#include "calmon/adjustment.hpp"
#include "calmon/geodesy.hpp"
#include "calmon/monitor.hpp"
#include "calmon/observation.hpp"
#include "calmon/trajectory.hpp"

#include <array>
#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <vector>

namespace calmon {

/// The range along the beam of `scan_angle_rad` (reported) from the pose to the level surface of
/// ellipsoidal height `surface_height_m`, with the geolocator's calibration: Newton on the
/// estimator's own surface condition (so that the return geolocates on the surface to 1e-6 m).
/// `pose` is the INS pose at the laser time plus `latency_s` (the calibration's latency, so that
/// the geolocator's own latency correction is zero). nullopt when the beam points less than 3
/// degrees below the horizon or no range within (1 m, 1e5 m) reaches it.
std::optional<double> range_to_level_surface(const Geolocator& geolocator, const InterpolatedPose& pose,
                                             double scan_angle_rad, double surface_height_m, double latency_s = 0.0);

/// Range and reported scan angle of the return that geolocates at `target` (a point from another
/// tool's georeferenced file), with the geolocator's calibration: Gauss-Newton on the geolocated
/// offset from the INS reference point. `miss_m` is the distance left: a point the scanner's
/// geometry cannot reach with that calibration (a Palmer cone's fixed nadir angle) misses it.
struct InverseGeoreference {
  double range_m = 0.0;
  double scan_angle_rad = 0.0;
  double miss_m = 0.0;
  int iterations = 0;
};
std::optional<InverseGeoreference> invert_georeference(const Geolocator& geolocator, const InterpolatedPose& pose,
                                                       const GeodeticPoint& target, double scan_angle_guess_rad,
                                                       double latency_s = 0.0);

/// The INS's errors as a noise model: a white part per solution and a slow first-order
/// Gauss-Markov part (the configuration's ins.sigma_* are their total, ins.correlated_sigma_* the
/// slow part). Order roll, pitch, heading and north, east, down.
struct InsErrorModel {
  Eigen::Vector3d white_attitude_rad = Eigen::Vector3d::Zero();
  Eigen::Vector3d slow_attitude_rad = Eigen::Vector3d::Zero();
  double attitude_correlation_s = 60.0;
  Eigen::Vector3d white_position_m = Eigen::Vector3d::Zero();
  Eigen::Vector3d slow_position_m = Eigen::Vector3d::Zero();
  double position_correlation_s = 300.0;
};

struct AssessOptions {
  double pulse_rate_hz = 10'000.0;
  double scan_rate_hz = 20.0;            // Palmer scanner revolutions per second
  double surface_height_m = 0.0;         // ellipsoidal height of the sea surface
  double sigma_range_m = 0.02;
  double sigma_scan_angle_rad = 1.745329251994e-5;
  double roughness_m = 0.05;             // white surface noise per return, 1 sigma
  // The sea's elevation above its mean (metres) at north/east metres from the trajectory's first
  // position and at seconds from its start: a wave field whose errors many returns share, as
  // a real sea's do (empty: a flat sea with white roughness only). The caller supplies it (the
  // simulator's directional wind sea in calmon assess), so that the estimator stays free of it.
  std::function<double(double north_m, double east_m, double t_s)> sea_elevation;
  // The returns are made along the trajectory plus these errors (the "true" path), while the
  // monitor is given the trajectory itself, as a real INS gives its solution: the errors that
  // the returns between two solutions share, and the slow ones that many windows share.
  InsErrorModel ins;
  std::int64_t from_ns = std::numeric_limits<std::int64_t>::min();
  std::int64_t to_ns = std::numeric_limits<std::int64_t>::max();
  std::uint64_t seed = 1;
};

/// The trajectory over one block: what makes it informative.
struct BlockMotion {
  double roll_span_deg = 0.0;     // max - min over the block
  double pitch_span_deg = 0.0;
  double heading_change_deg = 0.0;  // net, over the block
  double speed_mps = 0.0;
  double height_m = 0.0;
};

struct AssessRow {
  std::int64_t time_ns = 0;       // end of the block (the monitor's update time)
  bool valid = false;
  ParamVector sigma = ParamVector::Constant(std::numeric_limits<double>::infinity());  // honest, SI
  ParamMask judged{};             // the monitor would judge it at this update
  std::optional<GeodeticPoint> position;  // the window's mean position
  BlockMotion motion;             // of the block that closed
  std::size_t returns_used = 0;
  std::string data_problem;       // why the data could not decide, when they could not
};

struct AssessResult {
  std::vector<Param> monitored;   // the parameters the monitor estimates
  std::vector<AssessRow> rows;    // one per block, as the monitor's updates
  std::size_t pulses = 0;         // made
  std::size_t missed = 0;         // beams that did not reach the surface (above the horizon)
  std::size_t outside_trajectory = 0;  // pulse times the trajectory does not cover (gaps)
  ParamVector bound = ParamVector::Zero();  // the observability bound per parameter, SI
  // The trajectory assessed (its first and last solution within from/to); zero when none.
  std::int64_t start_ns = 0, end_ns = 0;
};

/// Runs the prediction; `progress(fraction)` is called now and then (may be empty).
AssessResult assess_trajectory(const Trajectory& trajectory, std::shared_ptr<const SensorModel> sensor,
                               const MonitorOptions& monitor, const AssessOptions& options,
                               const std::function<void(double)>& progress = {});

/// One prediction from several (realizations of the sea and of the INS errors): per update the
/// median sigma of the realizations and judged where at least half judge it. The sea a planner
/// forecasts is a height and perhaps a direction, never the waves: one realization's sigma is
/// that of one sea (measured: yaw's differs by 2x between realizations of one forecast).
AssessResult combine_realizations(const std::vector<AssessResult>& runs);

/// The kind of a block's motion, for a person: "turn" (heading changing by more than 1.5 deg/s),
/// "dynamic" (roll or pitch spanning more than 2 degrees), "calm" otherwise.
const char* motion_kind(const BlockMotion& m, double block_s);

}  // namespace calmon
