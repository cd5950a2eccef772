// Rotations in the conventions' order: R = Rz(yaw) * Ry(pitch) * Rx(roll).
//
// Used for the INS attitude R_n_b (yaw = heading), the boresight R_b_s and the INS-to-vessel
// misalignment R_b_v. A rotation R_a_b maps a vector expressed in b into a.
#pragma once

#include <Eigen/Core>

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

/// Wraps an angle to (-pi, pi].
double wrap_pi(double angle_rad);

/// exp of a rotation vector (Rodrigues); below 0.01 rad by the series of sin and 1 - cos to the
/// eighth order (error below 1e-19), so the INS interpolation needs no trigonometry.
Eigen::Matrix3d so3_exp(const Eigen::Vector3d& phi);

}  // namespace calmon
