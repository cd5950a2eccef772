// One laser return with the INS solution it was georeferenced with, and the geometry of the
// conventions:
//   p_n = P_n + R_n_b * (R_b_v * a_v + R_b_s * (range + range_bias) * u_s(az + az_offset, nu + nu_offset))
// with the INS interpolated at t + time_latency.
//
// The INS was interpolated at t + latency_lin_s. A latency estimate tau that differs from it is
// applied to first order: P_n moves by v_n (tau - latency_lin_s) and R_n_b by
// Exp(omega_b (tau - latency_lin_s)). Callers re-interpolate when tau has moved by more than a
// millisecond (calibrate_batch does).
//
// The surface condition of a return is g = h(p) - h_surface(p) = 0, with h the ellipsoidal height
// and h_surface = height_m + tilt_north * north + tilt_east * east of its segment (north, east in
// metres in the segment's tangent frame, tilts in radians of slope).
#pragma once

#include <algorithm>

#include "calmon/geodesy.hpp"
#include "calmon/params.hpp"
#include "calmon/rotation.hpp"
#include "calmon/sensor_model.hpp"

#include <Eigen/Core>

#include <cmath>
#include <cstdint>
#include <limits>
#include <span>

namespace calmon {

/// Observables whose errors enter a return's condition, in the order of the D row.
enum class Observable : std::uint8_t { range, scan_angle, roll, pitch, heading, north, east, down };
inline constexpr int kNumObservables = 8;

struct Observation {
  std::int64_t time_ns = 0;        // laser time, sensor time base (GPS), before latency
  double range_m = 0.0;            // reported range
  double scan_angle_rad = 0.0;     // scan azimuth (Palmer) or beam angle (fan), reported
  // Its cosine and sine, valid while scan_trig_of_rad == scan_angle_rad (set_scan_angle): the
  // geolocator then forms the beam without trigonometry. A scan angle changed in place is seen
  // by that comparison, never by a stale cosine. Left out (NaN), the geolocator takes them
  // itself, the same functions of the same angle: the same beam to the bit (the two-thread
  // monitor leaves them to the window's thread when the aligner's is the slower, Monitor).
  double scan_cos = 1.0, scan_sin = 0.0;
  double scan_trig_of_rad = std::numeric_limits<double>::quiet_NaN();
  Eigen::Matrix3d R_n_b = Eigen::Matrix3d::Identity();  // INS attitude at t + latency_lin_s
  // The INS heading's cosine and sine. With them the attitude's axes E_n (attitude_axes_n) are
  // the roll axis R_n_b e_x, the pitch axis Rz(heading) e_y = (-sin, cos, 0) and the heading
  // axis e_z; two numbers where the matrix took nine (the observation is 328 bytes, not 384).
  double heading_cos = 1.0, heading_sin = 0.0;
  Eigen::Vector3d v_n_mps = Eigen::Vector3d::Zero();        // INS velocity, NED
  Eigen::Vector3d omega_b_radps = Eigen::Vector3d::Zero();  // INS angular rate in b
  double height_m = 0.0;           // INS reference point, ellipsoidal
  double north_m = 0.0;            // INS reference point in the segment's tangent frame
  double east_m = 0.0;
  LocalRadii radii;                // at the INS reference point
  double latency_lin_s = 0.0;      // latency used when the INS was interpolated
  Eigen::Vector3d sigma_attitude_rad = Eigen::Vector3d::Zero();  // roll, pitch, heading
  Eigen::Vector3d sigma_position_m = Eigen::Vector3d::Zero();    // north, east, down
  std::int32_t segment = 0;        // surface segment index
  // The INS solutions interpolated between (their times) and the later one's weight: returns of
  // one interval share those solutions' errors (adjustment.hpp). Zero times: unknown, the
  // return is its own group.
  std::int64_t ins_start_ns = 0, ins_end_ns = 0;
  double ins_fraction = 0.0;
};

/// A scan angle's cosine and sine, as set_scan_angle caches them and as the geolocator takes them
/// when they are not cached: one function, so that both form the same beam to the bit.
struct ScanTrig {
  double cos, sin;
};
inline ScanTrig scan_trig(double angle_rad) { return {std::cos(angle_rad), std::sin(angle_rad)}; }

/// Sets the scan angle with its cosine and sine.
inline void set_scan_angle(Observation& obs, double angle_rad) {
  obs.scan_angle_rad = angle_rad;
  const ScanTrig t = scan_trig(angle_rad);
  obs.scan_cos = t.cos;
  obs.scan_sin = t.sin;
  obs.scan_trig_of_rad = angle_rad;
}

/// Fills R_n_b and the heading's cosine and sine from INS angles (R_n_b = Rz(heading) Ry(pitch)
/// Rx(roll)).
void set_attitude(Observation& obs, double roll_rad, double pitch_rad, double heading_rad);
/// The same from the rotation itself, without trigonometry (the aligner's path; tested against
/// the angles' version): (cos h, sin h) is the horizontal direction of R_n_b e_x.
void set_attitude(Observation& obs, const Eigen::Matrix3d& R_n_b);

/// The attitude's axes in n: columns that map small changes of (roll, pitch, heading) to a
/// rotation vector, d R_n_b = [E_n d(roll, pitch, heading)]x R_n_b. They are Rz Ry e_x (which is
/// R_n_b e_x, Rx leaving e_x alone), Rz e_y and e_z.
inline Eigen::Matrix3d attitude_axes_n(const Observation& obs) {
  Eigen::Matrix3d E_n;
  E_n.col(0) = obs.R_n_b.col(0);
  E_n.col(1) = Eigen::Vector3d(-obs.heading_sin, obs.heading_cos, 0.0);
  E_n.col(2) = Eigen::Vector3d::UnitZ();
  return E_n;
}

/// Surface of one segment: level in ellipsoidal height up to a small tilt.
struct SurfaceSegment {
  double height_m = 0.0;
  double tilt_north_rad = 0.0;
  double tilt_east_rad = 0.0;
};

/// Jacobians of the geolocated offset d_n (from the INS reference point, NED).
struct GeolocationJacobians {
  Eigen::Matrix<double, 3, kNumParams> d_dparams;
  Eigen::Matrix<double, 3, kNumObservables> d_dobservables;  // position columns: identity
};

/// The linearised condition of one return.
struct Condition {
  double misclosure_m = 0.0;                              // g
  Eigen::Matrix<double, 1, kNumParams> d_dparams;         // A row
  Eigen::Matrix<double, 1, kNumObservables> d_dobservables;  // D row
  Eigen::Vector3d d_dsurface;                             // d g / d(height, tilt_n, tilt_e)
  // d g / d vec(R_s), R_s = R_b_s * offset_rotation(scan_azimuth_offset), column-major: g is
  // affine in R_s, so these nine partials describe the return exactly at any boresight.
  Eigen::Matrix<double, 9, 1> d_drotation;
  double point_height_m = 0.0;                            // h(p)
  double horizontal_offset_m = 0.0;                       // |d_n| in the horizontal, from the INS point
  double along_track_offset_m = 0.0;                      // its part along the INS velocity (all of it when still)
};

/// What the sliding window needs of a return besides its accumulation row (Geolocator::window_row).
struct WindowRowExtras {
  double point_height_m = 0.0;
  double along_track_offset_sq_m2 = 0.0;  // Condition::along_track_offset_m squared
  double dg_drange = 0.0;                 // the D row's range and scan-angle entries
  double dg_dangle = 0.0;
};

/// Four returns' window rows and extras (Geolocator::window_rows4), by lanes: entry k of return
/// l's row at row[4 k + l] (n + 7 entries a row, n the linear parameters), its extras at [l].
/// Left uninitialised: the kernel writes what it is read for.
struct WindowRows4 {
  alignas(32) double row[4 * (kNumParams + 7)];
  alignas(32) double point_height_m[4];
  alignas(32) double along_track_offset_sq_m2[4];
  alignas(32) double dg_drange[4];
  alignas(32) double dg_dangle[4];
};

/// Geolocation at one parameter vector. The mounting rotations and their derivatives are
/// computed once here, not per return.
class Geolocator {
 public:
  Geolocator(const SensorModel& sensor, const ParamVector& x);

  /// Offset of the return from the INS reference point, NED metres.
  Eigen::Vector3d offset(const Observation& obs, GeolocationJacobians* jac = nullptr) const;

  /// The condition and, when wanted, all its partials. Parameters outside `needed` get no
  /// column computed (left at zero), keeping the per-return cost at O(n).
  /// With `with_rotation`, also d_drotation.
  void condition(const Observation& obs, const SurfaceSegment& surface, const ParamMask& needed,
                 Condition& out, bool with_partials = true, bool with_rotation = false) const;
  /// The sliding window's per-return kernel, condition()'s fast path (the tests hold it to
  /// condition()): returns the misclosure and writes the block accumulation's row
  ///   [d_drotation (with_rotation) | d_dparams of `linear`, in order | d_dsurface |
  ///    d_dobservables' roll, pitch, heading | misclosure]
  /// with what the window weights and bounds the block with in `extras`. Nothing else of the
  /// condition is formed: no zeroed 13-wide row, no per-parameter test, no square roots.
  double window_row(const Observation& obs, const SurfaceSegment& surface, std::span<const Param> linear,
                    bool with_rotation, double* row, WindowRowExtras& extras) const;
  /// window_row of four returns at once, each in a lane of 4-wide vectors: the same algebra in
  /// the same order (the tests hold it to window_row), without the rotation's entries. False,
  /// with nothing written, where it does not apply: a sensor without an inline beam, or a return
  /// whose cosine and sine are not its scan angle's (window_row then, one by one).
  bool window_rows4(const Observation* const obs[4], const SurfaceSegment* const surface[4],
                    std::span<const Param> linear, WindowRows4& out) const;
  /// R_s = R_b_s * offset_rotation(scan_azimuth_offset) at this parameter vector.
  const Eigen::Matrix3d& sensor_rotation() const { return R_s_; }

 private:
  // The geometry of one return at this parameter vector.
  struct Ray {
    double dt;                // latency estimate minus the latency the INS was interpolated at
    Beam beam;
    double range;             // range + range_bias
    Eigen::Vector3d beam_b;   // R_b_s u_s
    Eigen::Vector3d q_b;      // R_b_v a_v + range R_b_s u_s
    Eigen::Vector3d rate_q_b; // omega_b x q_b
    Eigen::Vector3d body_n;   // R_eff q_b, R_eff = R_n_b (I + dt [omega_b]x)
    Eigen::Vector3d d_n;      // v_n dt + body_n
  };
  Ray ray(const Observation& obs) const;
  // The beam of the return: inline for the known sensors, from the cached cosine and sine when
  // they are the scan angle's.
  [[gnu::always_inline]] inline Beam beam_at(const Observation& obs) const;
  enum class Kind : std::uint8_t { palmer, fan, other };  // the sensor, for an inline beam
  Kind kind_ = Kind::other;
  Eigen::Vector3d offset_impl(const Observation& obs, const ParamMask& needed,
                              GeolocationJacobians* jac) const;
  const SensorModel& sensor_;
  ParamVector x_;
  EulerWithDerivatives boresight_;  // R_b_s
  EulerWithDerivatives vessel_;     // R_b_v
  Eigen::Vector3d lever_arm_v_;
  Eigen::Vector3d lever_b_;         // R_b_v * lever_arm_v
  Eigen::Matrix3d d_lever_b_;       // columns: d(R_b_v a_v) / d(ins_vessel roll, pitch, yaw)
  Eigen::Matrix3d R_off_;           // offset_rotation(scan_azimuth_offset)
  Eigen::Matrix3d R_s_;             // R_b_s R_off
  BeamTerms beam_terms_;
};

/// Convenience forms of Geolocator for one return.
Eigen::Vector3d geolocate(const SensorModel& sensor, const ParamVector& x, const Observation& obs,
                          GeolocationJacobians* jac = nullptr);
void surface_condition(const SensorModel& sensor, const ParamVector& x, const Observation& obs,
                       const SurfaceSegment& surface, const ParamMask& needed, Condition& out,
                       bool with_partials = true);

/// The share of one INS solution's white error variance in a pose interpolated at fraction f
/// between two solutions with independent errors: (1 - f)^2 + f^2 (1 when the interval is
/// unknown). The weights and the honest covariance assume the same.
inline double ins_interpolation_variance_factor(const Observation& obs) {
  if (obs.ins_start_ns == 0 && obs.ins_end_ns == 0) return 1.0;
  const double f = obs.ins_fraction;
  return (1.0 - f) * (1.0 - f) + f * f;
}

/// The white variance of a reported INS sigma whose slow (correlated) part is modelled
/// separately: total^2 - slow^2, never below a hundredth of total^2 (a tenth of the sigma). The
/// batch and the window weight with it, without a square root.
inline double white_ins_variance(double total, double slow) {
  const double v = total * total;
  return std::max(v - slow * slow, 0.01 * v);
}
/// Its square root for three components: the white sigmas the honest sums take.
inline Eigen::Vector3d white_ins_sigma(const Eigen::Vector3d& total, const Eigen::Vector3d& slow) {
  return {std::sqrt(white_ins_variance(total.x(), slow.x())), std::sqrt(white_ins_variance(total.y(), slow.y())),
          std::sqrt(white_ins_variance(total.z(), slow.z()))};
}

/// The variance a return is weighted with, from its window row (Geolocator::window_row) instead
/// of a Condition: D C_l D^T with the D row's attitude entries `attitude_row` (the row's three
/// after d_dsurface), its position part (-tilt_n, -tilt_e, -1), and the INS part scaled by
/// `ins_factor` (ins_interpolation_variance_factor), as linearise_return weights the batch's
/// returns (tested equal). The INS variances are those the weight uses (white_ins_variance when
/// the slow part is modelled, the reported sigmas squared otherwise).
inline double window_row_variance(const WindowRowExtras& x, const double* attitude_row, const SurfaceSegment& s,
                                  const Eigen::Vector3d& var_attitude_rad2, const Eigen::Vector3d& var_position_m2,
                                  double sigma_range_m, double sigma_scan_angle_rad, double ins_factor) {
  auto sq = [](double v) { return v * v; };
  const double ins = sq(attitude_row[0]) * var_attitude_rad2.x() + sq(attitude_row[1]) * var_attitude_rad2.y() +
                     sq(attitude_row[2]) * var_attitude_rad2.z() + sq(s.tilt_north_rad) * var_position_m2.x() +
                     sq(s.tilt_east_rad) * var_position_m2.y() + var_position_m2.z();
  return sq(x.dg_drange * sigma_range_m) + sq(x.dg_dangle * sigma_scan_angle_rad) + ins_factor * ins;
}

/// Variance of g from the observables: D C_l D^T, C_l diagonal, from obs sigmas and the sensor's.
double condition_variance(const Condition& c, const Observation& obs, double sigma_range_m,
                          double sigma_scan_angle_rad);
/// The same with the INS sigmas given explicitly.
double condition_variance(const Condition& c, const Eigen::Vector3d& sigma_attitude_rad,
                          const Eigen::Vector3d& sigma_position_m, double sigma_range_m,
                          double sigma_scan_angle_rad);

}  // namespace calmon
