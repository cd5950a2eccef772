#include "calmon/sensor_model.hpp"

#include "calmon/rotation.hpp"

#include <cmath>

namespace calmon {

BeamTerms PalmerScanner::terms(double az_offset, double nadir_offset) const {
  const double nu = nadir_angle_rad_ + nadir_offset;
  return {az_offset, std::cos(nu), std::sin(nu)};
}

Beam PalmerScanner::beam(double az, const BeamTerms& t) const {
  const double a = az + t.angle_offset_rad;
  const double ca = std::cos(a), sa = std::sin(a), cn = t.cos_nadir, sn = t.sin_nadir;
  return {{sn * ca, sn * sa, cn}, {-sn * sa, sn * ca, 0.0}, {cn * ca, cn * sa, -sn}};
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
  return {beta_offset, 1.0, 0.0};
}

Beam MultibeamFan::beam(double beta, const BeamTerms& t) const {
  const double b = beta + t.angle_offset_rad;
  const double cb = std::cos(b), sb = std::sin(b);
  return {{0.0, sb, cb}, {0.0, cb, -sb}, Eigen::Vector3d::Zero()};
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
