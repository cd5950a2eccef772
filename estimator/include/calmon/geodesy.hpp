// WGS84 geodesy for calmon, on GeographicLib.
//
// The sea surface is level in WGS84 ellipsoidal height. A return lies a few hundred metres from
// its INS reference point, so its ellipsoidal height follows from its NED offset d_n with
//   h = h_ins - d_D + d_N^2 / (2 (M + h_ins)) + d_E^2 / (2 (N + h_ins)),
// M and N the meridian and prime-vertical radii of curvature. The neglected terms are of order
// |d|^3 / R^2: 0.2 micrometre at 200 m, 30 micrometre at 1 km (tests/test_geodesy.cpp checks this
// against GeographicLib's exact inverse). No Cartesian plane is ever fitted over kilometres.
#pragma once

#include <Eigen/Core>

#include <GeographicLib/LocalCartesian.hpp>

namespace calmon {

struct GeodeticPoint {
  double latitude_rad = 0.0;
  double longitude_rad = 0.0;
  double height_m = 0.0;  // WGS84 ellipsoidal height
};

/// ECEF (frame e) coordinates of a geodetic point.
Eigen::Vector3d to_ecef(const GeodeticPoint& p);
/// Geodetic coordinates of an ECEF point (GeographicLib's exact inverse).
GeodeticPoint from_ecef(const Eigen::Vector3d& p_e);

/// R_e_n: maps a NED vector at (latitude, longitude) into ECEF.
Eigen::Matrix3d R_e_n(double latitude_rad, double longitude_rad);

/// Radii of curvature plus height at a point, the denominators of the height expansion.
struct LocalRadii {
  double meridian_plus_h_m = 0.0;       // M + h
  double prime_vertical_plus_h_m = 0.0;  // N + h
  double inv_meridian_plus_h = 0.0;     // 1 / (M + h), so the per-return expansion divides nowhere
  double inv_prime_vertical_plus_h = 0.0;
};
LocalRadii local_radii(double latitude_rad, double height_m);

/// Ellipsoidal height of the point at NED offset d_n from a reference point of height h_ref_m.
inline double height_at_offset(double h_ref_m, const Eigen::Vector3d& d, const LocalRadii& r) {
  return h_ref_m - d.z() + 0.5 * (d.x() * d.x() * r.inv_meridian_plus_h + d.y() * d.y() * r.inv_prime_vertical_plus_h);
}

/// Gradient of height_at_offset with respect to d_n.
inline Eigen::Vector3d height_gradient(const Eigen::Vector3d& d, const LocalRadii& r) {
  return {d.x() * r.inv_meridian_plus_h, d.y() * r.inv_prime_vertical_plus_h, -1.0};
}

/// North/east/down coordinates in the tangent frame of a fixed origin (GeographicLib's
/// LocalCartesian, which is exact; it reports ENU and this class converts to NED).
class LocalTangentFrame {
 public:
  LocalTangentFrame() = default;
  explicit LocalTangentFrame(const GeodeticPoint& origin);
  Eigen::Vector3d ned_of(const GeodeticPoint& p) const;
  GeodeticPoint geodetic_of(const Eigen::Vector3d& ned_m) const;
  const GeodeticPoint& origin() const { return origin_; }

 private:
  GeodeticPoint origin_;
  GeographicLib::LocalCartesian frame_;
};

}  // namespace calmon
