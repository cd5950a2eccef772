#include "calmon/sensor_model.hpp"

#include <cmath>

namespace calmon {

Beam PalmerScanner::beam(double az, double az_offset, double nadir_offset) const {
  const double a = az + az_offset;
  const double nu = nadir_angle_rad_ + nadir_offset;
  const double ca = std::cos(a), sa = std::sin(a), cn = std::cos(nu), sn = std::sin(nu);
  return {{sn * ca, sn * sa, cn}, {-sn * sa, sn * ca, 0.0}, {cn * ca, cn * sa, -sn}};
}

ParamMask PalmerScanner::applicable() const {
  ParamMask m{};
  m.fill(true);
  return m;
}

Beam MultibeamFan::beam(double beta, double beta_offset, double /*nadir_offset*/) const {
  const double b = beta + beta_offset;
  const double cb = std::cos(b), sb = std::sin(b);
  return {{0.0, sb, cb}, {0.0, cb, -sb}, Eigen::Vector3d::Zero()};
}

ParamMask MultibeamFan::applicable() const {
  ParamMask m{};
  m.fill(true);
  m[static_cast<std::size_t>(index(Param::nadir_angle_offset))] = false;
  return m;
}

}  // namespace calmon
