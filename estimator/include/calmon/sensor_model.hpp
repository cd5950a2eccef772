// Beam geometry of a sensor head in its frame s (x forward, y starboard, z down).
//
// A sensor model maps the reported scan angle and the two scanner calibration parameters
// (scan_azimuth_offset, nadir_angle_offset) to the unit beam direction u_s, with the partial
// derivatives the adjustment needs. Everything else of the geolocation is common to all sensors.
#pragma once

#include "calmon/params.hpp"

#include <Eigen/Core>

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
  Beam beam(double scan_azimuth_rad, const BeamTerms& terms) const override;
  using SensorModel::beam;
  Eigen::Matrix3d offset_rotation(double azimuth_offset_rad) const override;             // Rz(offset)
  Eigen::Matrix3d offset_rotation_derivative(double azimuth_offset_rad) const override;
  std::string_view name() const override { return "palmer"; }
  ParamMask applicable() const override;
  double nadir_angle_rad() const { return nadir_angle_rad_; }

 private:
  double nadir_angle_rad_;
};

/// Multibeam fan: u_s = [0, sin(beta), cos(beta)], beta across-track, positive to starboard.
/// scan_azimuth_offset acts as a beam-angle offset; nadir_angle_offset does not apply.
class MultibeamFan final : public SensorModel {
 public:
  BeamTerms terms(double angle_offset_rad, double nadir_offset_rad) const override;
  Beam beam(double beam_angle_rad, const BeamTerms& terms) const override;
  using SensorModel::beam;
  Eigen::Matrix3d offset_rotation(double angle_offset_rad) const override;             // Rx(-offset)
  Eigen::Matrix3d offset_rotation_derivative(double angle_offset_rad) const override;
  std::string_view name() const override { return "multibeam_fan"; }
  ParamMask applicable() const override;
};

}  // namespace calmon
