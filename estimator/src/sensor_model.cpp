#include "calmon/sensor_model.hpp"

#include "calmon/rotation.hpp"

#include <cmath>

namespace calmon {

BeamTerms PalmerScanner::terms(double az_offset, double nadir_offset) const {
  const double nu = nadir_angle_rad_ + nadir_offset;
  return {az_offset, std::cos(nu), std::sin(nu), std::cos(az_offset), std::sin(az_offset)};
}

Eigen::Matrix3d PalmerScanner::offset_rotation(double a) const { return rot_z(a); }
Eigen::Matrix3d PalmerScanner::offset_rotation_derivative(double a) const {
  return skew(Eigen::Vector3d::UnitZ()) * rot_z(a);
}

ParamMask PalmerScanner::applicable() const {
  ParamMask m{};
  m.fill(true);
  return m;
}

BeamTerms MultibeamFan::terms(double beta_offset, double /*nadir_offset*/) const {
  return {beta_offset, 1.0, 0.0, std::cos(beta_offset), std::sin(beta_offset)};
}

Eigen::Matrix3d MultibeamFan::offset_rotation(double a) const { return rot_x(-a); }
Eigen::Matrix3d MultibeamFan::offset_rotation_derivative(double a) const {
  return -(skew(Eigen::Vector3d::UnitX()) * rot_x(-a));
}

ParamMask MultibeamFan::applicable() const {
  ParamMask m{};
  m.fill(true);
  m[static_cast<std::size_t>(index(Param::nadir_angle_offset))] = false;
  return m;
}

}  // namespace calmon
