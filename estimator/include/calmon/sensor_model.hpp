// Beam geometry of a sensor head in its frame s (x forward, y starboard, z down).
//
// A sensor model maps the reported scan angle and the two scanner calibration parameters
// (scan_azimuth_offset, nadir_angle_offset) to the unit beam direction u_s, with the partial
// derivatives the adjustment needs. Everything else of the geolocation is common to all sensors.
#pragma once

#include "calmon/params.hpp"

#include <Eigen/Core>

#include <cmath>

#include <memory>
#include <string_view>

namespace calmon {

struct Beam {
  Eigen::Vector3d u_s;         // unit beam direction in s
  Eigen::Vector3d du_dangle;   // d u_s / d(scan angle); also d u_s / d scan_azimuth_offset
  Eigen::Vector3d du_dnadir;   // d u_s / d nadir_angle_offset (zero where it does not apply)
};

/// What a beam computation needs from the parameters, computed once per parameter vector.
struct BeamTerms {
  double angle_offset_rad = 0.0;
  double cos_nadir = 1.0;
  double sin_nadir = 0.0;
  double cos_offset = 1.0;   // of angle_offset_rad (the beam from the reported angle's cosine and sine)
  double sin_offset = 0.0;
};

class SensorModel {
 public:
  virtual ~SensorModel() = default;
  virtual BeamTerms terms(double angle_offset_rad, double nadir_offset_rad) const = 0;
  /// Beam for the reported scan angle, with the offsets of `terms`.
  virtual Beam beam(double scan_angle_rad, const BeamTerms& terms) const = 0;
  /// Beam for the reported scan angle plus the angle offset and the nadir offset (radians).
  Beam beam(double scan_angle_rad, double angle_offset_rad, double nadir_offset_rad) const {
    return beam(scan_angle_rad, terms(angle_offset_rad, nadir_offset_rad));
  }
  /// The rotation by which the angle offset turns the beam: u_s(angle + offset) =
  /// offset_rotation(offset) u_s(angle), exactly (a rotation about the cone's axis for the
  /// Palmer scanner, about x for the fan). With it the sensor's orientation is one rotation,
  /// R_b_s(boresight) offset_rotation(scan_azimuth_offset), in which a return is linear.
  virtual Eigen::Matrix3d offset_rotation(double angle_offset_rad) const = 0;
  /// d offset_rotation / d offset.
  virtual Eigen::Matrix3d offset_rotation_derivative(double angle_offset_rad) const = 0;
  virtual std::string_view name() const = 0;
  /// Parameters that this geometry can influence at all (nadir_angle_offset means nothing to a
  /// multibeam fan). The others are never estimated for this sensor.
  virtual ParamMask applicable() const = 0;
};

/// Circular (Palmer) scanner: u_s = [sin(nu) cos(az), sin(nu) sin(az), cos(nu)], az from +x
/// towards +y, nu the cone's nadir angle (CZMIL: 20 degrees).
class PalmerScanner final : public SensorModel {
 public:
  explicit PalmerScanner(double nadir_angle_rad) : nadir_angle_rad_(nadir_angle_rad) {}
  BeamTerms terms(double azimuth_offset_rad, double nadir_offset_rad) const override;
  Beam beam(double scan_azimuth_rad, const BeamTerms& terms) const override { return cone_beam(scan_azimuth_rad, terms); }
  using SensorModel::beam;
  /// The same, inline, from the angle plus its offset (beam()). The per-return kernels take the
  /// reported angle's cosine and sine instead (cone_beam_trig), cached or not (Geolocator::beam_at).
  static Beam cone_beam(double az, const BeamTerms& t) {
    const double a = az + t.angle_offset_rad;
    return cone_beam_of(std::cos(a), std::sin(a), t);
  }
  /// From the cosine and sine of the reported azimuth (no trigonometry per return).
  static Beam cone_beam_trig(double cos_az, double sin_az, const BeamTerms& t) {
    return cone_beam_of(cos_az * t.cos_offset - sin_az * t.sin_offset, sin_az * t.cos_offset + cos_az * t.sin_offset, t);
  }
  Eigen::Matrix3d offset_rotation(double azimuth_offset_rad) const override;             // Rz(offset)
  Eigen::Matrix3d offset_rotation_derivative(double azimuth_offset_rad) const override;
  std::string_view name() const override { return "palmer"; }
  ParamMask applicable() const override;
  double nadir_angle_rad() const { return nadir_angle_rad_; }

 private:
  // ca, sa: cosine and sine of the azimuth plus its offset.
  static Beam cone_beam_of(double ca, double sa, const BeamTerms& t) {
    const double cn = t.cos_nadir, sn = t.sin_nadir;
    return {{sn * ca, sn * sa, cn}, {-sn * sa, sn * ca, 0.0}, {cn * ca, cn * sa, -sn}};
  }
  double nadir_angle_rad_;
};

/// Multibeam fan: u_s = [0, sin(beta), cos(beta)], beta across-track, positive to starboard.
/// scan_azimuth_offset acts as a beam-angle offset; nadir_angle_offset does not apply.
class MultibeamFan final : public SensorModel {
 public:
  BeamTerms terms(double angle_offset_rad, double nadir_offset_rad) const override;
  Beam beam(double beam_angle_rad, const BeamTerms& terms) const override { return fan_beam(beam_angle_rad, terms); }
  using SensorModel::beam;
  /// The same, inline.
  static Beam fan_beam(double beta, const BeamTerms& t) {
    const double b = beta + t.angle_offset_rad;
    return fan_beam_of(std::cos(b), std::sin(b));
  }
  static Beam fan_beam_trig(double cos_beta, double sin_beta, const BeamTerms& t) {
    return fan_beam_of(cos_beta * t.cos_offset - sin_beta * t.sin_offset, sin_beta * t.cos_offset + cos_beta * t.sin_offset);
  }
  Eigen::Matrix3d offset_rotation(double angle_offset_rad) const override;             // Rx(-offset)
  Eigen::Matrix3d offset_rotation_derivative(double angle_offset_rad) const override;
  std::string_view name() const override { return "multibeam_fan"; }
  ParamMask applicable() const override;

 private:
  static Beam fan_beam_of(double cb, double sb) { return {{0.0, sb, cb}, {0.0, cb, -sb}, Eigen::Vector3d::Zero()}; }
};

}  // namespace calmon
