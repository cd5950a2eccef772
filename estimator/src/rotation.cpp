#include "calmon/rotation.hpp"

#include <Eigen/Geometry>

#include <cmath>
#include <numbers>

namespace calmon {

Eigen::Matrix3d rot_x(double a) {
  const double c = std::cos(a), s = std::sin(a);
  Eigen::Matrix3d R;
  R << 1, 0, 0, 0, c, -s, 0, s, c;
  return R;
}

Eigen::Matrix3d rot_y(double a) {
  const double c = std::cos(a), s = std::sin(a);
  Eigen::Matrix3d R;
  R << c, 0, s, 0, 1, 0, -s, 0, c;
  return R;
}

Eigen::Matrix3d rot_z(double a) {
  const double c = std::cos(a), s = std::sin(a);
  Eigen::Matrix3d R;
  R << c, -s, 0, s, c, 0, 0, 0, 1;
  return R;
}

Eigen::Matrix3d euler_zyx(double roll, double pitch, double yaw) {
  return rot_z(yaw) * rot_y(pitch) * rot_x(roll);
}

EulerWithDerivatives euler_zyx_with_derivatives(double roll, double pitch, double yaw) {
  const Eigen::Matrix3d Rx = rot_x(roll), Ry = rot_y(pitch), Rz = rot_z(yaw);
  // d/da of an elementary rotation about axis e is [e]x * R(a).
  const Eigen::Matrix3d Kx = skew(Eigen::Vector3d::UnitX());
  const Eigen::Matrix3d Ky = skew(Eigen::Vector3d::UnitY());
  const Eigen::Matrix3d Kz = skew(Eigen::Vector3d::UnitZ());
  EulerWithDerivatives out;
  const Eigen::Matrix3d RzRy = Rz * Ry;
  out.R = RzRy * Rx;
  out.dR_droll = RzRy * Kx * Rx;
  out.dR_dpitch = Rz * Ky * Ry * Rx;
  out.dR_dyaw = Kz * out.R;
  return out;
}

Eigen::Vector3d euler_zyx_angles(const Eigen::Matrix3d& R) {
  const double pitch = std::asin(std::clamp(-R(2, 0), -1.0, 1.0));
  const double roll = std::atan2(R(2, 1), R(2, 2));
  const double yaw = std::atan2(R(1, 0), R(0, 0));
  return {roll, pitch, yaw};
}

Eigen::Matrix3d skew(const Eigen::Vector3d& w) {
  Eigen::Matrix3d K;
  K << 0, -w.z(), w.y(), w.z(), 0, -w.x(), -w.y(), w.x(), 0;
  return K;
}

Eigen::Vector3d so3_log(const Eigen::Matrix3d& R) {
  const Eigen::AngleAxisd aa(R);
  return aa.angle() * aa.axis();
}

Eigen::Matrix3d so3_exp(const Eigen::Vector3d& phi) {
  Eigen::Matrix3d R;
  so3_exp_columns(phi.x(), phi.y(), phi.z(), R.data());
  return R;
}

}  // namespace calmon
