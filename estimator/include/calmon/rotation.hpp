// Rotations in the conventions' order: R = Rz(yaw) * Ry(pitch) * Rx(roll).
//
// Used for the INS attitude R_n_b (yaw = heading), the boresight R_b_s and the INS-to-vessel
// misalignment R_b_v. A rotation R_a_b maps a vector expressed in b into a.
#pragma once

#include <Eigen/Core>

#include <cmath>
#include <numbers>

namespace calmon {

Eigen::Matrix3d rot_x(double angle_rad);
Eigen::Matrix3d rot_y(double angle_rad);
Eigen::Matrix3d rot_z(double angle_rad);

/// Rz(yaw) * Ry(pitch) * Rx(roll).
Eigen::Matrix3d euler_zyx(double roll_rad, double pitch_rad, double yaw_rad);

/// The rotation and its partial derivatives with respect to each of its three angles.
struct EulerWithDerivatives {
  Eigen::Matrix3d R;
  Eigen::Matrix3d dR_droll;
  Eigen::Matrix3d dR_dpitch;
  Eigen::Matrix3d dR_dyaw;
};
EulerWithDerivatives euler_zyx_with_derivatives(double roll_rad, double pitch_rad, double yaw_rad);

/// Roll, pitch, yaw of R = Rz(yaw) Ry(pitch) Rx(roll); yaw in (-pi, pi]. Pitch is clamped to
/// [-pi/2, pi/2]; at exactly +-pi/2 the split between roll and yaw is arbitrary.
Eigen::Vector3d euler_zyx_angles(const Eigen::Matrix3d& R);

/// Skew-symmetric matrix [w]x with [w]x v = w x v.
Eigen::Matrix3d skew(const Eigen::Vector3d& w);

/// Rotation angle vector of R (SO(3) logarithm), |result| in [0, pi].
Eigen::Vector3d so3_log(const Eigen::Matrix3d& R);

/// Wraps an angle to (-pi, pi]. Inline: the aligner calls it twice a return (the longitude's
/// interpolation and its offset from the block's origin), almost always on an angle in range.
inline double wrap_pi(double a) {
  if (a > -std::numbers::pi && a <= std::numbers::pi) return a;
  a = std::remainder(a, 2.0 * std::numbers::pi);
  return a <= -std::numbers::pi ? a + 2.0 * std::numbers::pi : a;
}

/// exp of a rotation vector (Rodrigues); below 0.01 rad by the series of sin and 1 - cos to the
/// eighth order (error below 1e-19), so the INS interpolation needs no trigonometry.
Eigen::Matrix3d so3_exp(const Eigen::Vector3d& phi);

/// so3_exp((x, y, z)) into nine doubles, column-major like Eigen's: Rodrigues' I + a K + b K^2
/// with K = [phi]x, written out with K^2 = phi phi^T - t^2 I. so3_exp is this; the INS
/// interpolation calls it for every return of every pass (Trajectory::pose_at), almost always on
/// the series' side (5 ms of attitude change), where the divisions by constants are
/// multiplications by their reciprocals (a chain of eight divisions made it the aligner's
/// slowest step).
inline void so3_exp_columns(double x, double y, double z, double* e) {
  const double t2 = x * x + y * y + z * z;
  double a, b;  // sin(t)/t and (1 - cos t)/t^2
  if (t2 < 1e-4) {
    a = 1.0 - t2 * (1.0 / 6.0) * (1.0 - t2 * (1.0 / 20.0) * (1.0 - t2 * (1.0 / 42.0) * (1.0 - t2 * (1.0 / 72.0))));
    b = 0.5 * (1.0 - t2 * (1.0 / 12.0) * (1.0 - t2 * (1.0 / 30.0) * (1.0 - t2 * (1.0 / 56.0) * (1.0 - t2 * (1.0 / 90.0)))));
  } else {
    const double t = std::sqrt(t2);
    a = std::sin(t) / t;
    b = (1.0 - std::cos(t)) / t2;
  }
  const double c = 1.0 - b * t2;
  const double bxy = b * x * y, bxz = b * x * z, byz = b * y * z;
  e[0] = c + b * x * x, e[1] = bxy + a * z, e[2] = bxz - a * y;
  e[3] = bxy - a * z, e[4] = c + b * y * y, e[5] = byz + a * x;
  e[6] = bxz + a * y, e[7] = byz - a * x, e[8] = c + b * z * z;
}

}  // namespace calmon
