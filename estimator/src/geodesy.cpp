#include "calmon/geodesy.hpp"

#include <GeographicLib/Constants.hpp>
#include <GeographicLib/Geocentric.hpp>

#include <cmath>
#include <numbers>

namespace calmon {
namespace {
constexpr double kDegPerRad = 180.0 / std::numbers::pi;
const GeographicLib::Geocentric& earth() { return GeographicLib::Geocentric::WGS84(); }
}  // namespace

Eigen::Vector3d to_ecef(const GeodeticPoint& p) {
  Eigen::Vector3d e;
  earth().Forward(p.latitude_rad * kDegPerRad, p.longitude_rad * kDegPerRad, p.height_m, e.x(),
                  e.y(), e.z());
  return e;
}

GeodeticPoint from_ecef(const Eigen::Vector3d& p_e) {
  double lat_deg = 0, lon_deg = 0, h = 0;
  earth().Reverse(p_e.x(), p_e.y(), p_e.z(), lat_deg, lon_deg, h);
  return {lat_deg / kDegPerRad, lon_deg / kDegPerRad, h};
}

Eigen::Matrix3d R_e_n(double lat, double lon) {
  const double sl = std::sin(lat), cl = std::cos(lat), so = std::sin(lon), co = std::cos(lon);
  Eigen::Matrix3d R;
  // Columns: north, east, down unit vectors expressed in ECEF.
  R << -sl * co, -so, -cl * co,
       -sl * so,  co, -cl * so,
             cl, 0.0,      -sl;
  return R;
}

LocalRadii local_radii(double lat, double h) {
  const double a = GeographicLib::Constants::WGS84_a();
  const double f = GeographicLib::Constants::WGS84_f();
  const double e2 = f * (2.0 - f);
  const double s = std::sin(lat);
  const double w = std::sqrt(1.0 - e2 * s * s);
  const double m = a * (1.0 - e2) / (w * w * w) + h, n = a / w + h;
  return {m, n, 1.0 / m, 1.0 / n};
}

LocalTangentFrame::LocalTangentFrame(const GeodeticPoint& origin)
    : origin_(origin),
      frame_(origin.latitude_rad * kDegPerRad, origin.longitude_rad * kDegPerRad, origin.height_m,
             earth()) {}

Eigen::Vector3d LocalTangentFrame::ned_of(const GeodeticPoint& p) const {
  double x = 0, y = 0, z = 0;
  frame_.Forward(p.latitude_rad * kDegPerRad, p.longitude_rad * kDegPerRad, p.height_m, x, y, z);
  return {y, x, -z};
}

GeodeticPoint LocalTangentFrame::geodetic_of(const Eigen::Vector3d& ned) const {
  double lat = 0, lon = 0, h = 0;
  frame_.Reverse(ned.y(), ned.x(), -ned.z(), lat, lon, h);
  return {lat / kDegPerRad, lon / kDegPerRad, h};
}

}  // namespace calmon
