#include "calmon/observation.hpp"

#include "calmon/rotation.hpp"

namespace calmon {
namespace {

double at(const ParamVector& x, Param p) { return x[index(p)]; }
bool wanted(const ParamMask& m, Param p) { return m[static_cast<std::size_t>(index(p))]; }

// Everything geolocation needs from the parameter vector, once per call.
struct Mounting {
  EulerWithDerivatives boresight;  // R_b_s and its derivatives
  EulerWithDerivatives vessel;     // R_b_v and its derivatives
  Eigen::Vector3d lever_arm_v;
};

Mounting mounting_of(const ParamVector& x) {
  return {euler_zyx_with_derivatives(at(x, Param::boresight_roll), at(x, Param::boresight_pitch),
                                     at(x, Param::boresight_yaw)),
          euler_zyx_with_derivatives(at(x, Param::ins_vessel_roll), at(x, Param::ins_vessel_pitch),
                                     at(x, Param::ins_vessel_yaw)),
          {at(x, Param::lever_arm_x), at(x, Param::lever_arm_y), at(x, Param::lever_arm_z)}};
}

// d_n and its partials, with the columns of parameters outside `needed` left untouched.
Eigen::Vector3d geolocate_impl(const SensorModel& sensor, const ParamVector& x,
                               const Observation& obs, const ParamMask& needed,
                               GeolocationJacobians* jac) {
  const Mounting m = mounting_of(x);
  const double dt = at(x, Param::time_latency) - obs.latency_lin_s;
  const Beam beam = sensor.beam(obs.scan_angle_rad, at(x, Param::scan_azimuth_offset),
                                at(x, Param::nadir_angle_offset));
  const double range = obs.range_m + at(x, Param::range_bias);

  const Eigen::Vector3d lever_b = m.vessel.R * m.lever_arm_v;
  const Eigen::Vector3d beam_b = m.boresight.R * beam.u_s;
  const Eigen::Vector3d q_b = lever_b + range * beam_b;
  // INS attitude moved to t + tau to first order.
  const Eigen::Vector3d rate_q_b = obs.omega_b_radps.cross(q_b);
  const Eigen::Vector3d d_n = obs.v_n_mps * dt + obs.R_n_b * (q_b + dt * rate_q_b);
  if (jac == nullptr) return d_n;

  const Eigen::Matrix3d R_eff = obs.R_n_b * (Eigen::Matrix3d::Identity() + dt * skew(obs.omega_b_radps));
  auto& J = jac->d_dparams;
  auto col = [&](Param p, const Eigen::Vector3d& v_b) {
    if (wanted(needed, p)) J.col(index(p)) = R_eff * v_b;
  };
  const Eigen::Vector3d ru = range * beam.u_s;
  col(Param::boresight_roll, m.boresight.dR_droll * ru);
  col(Param::boresight_pitch, m.boresight.dR_dpitch * ru);
  col(Param::boresight_yaw, m.boresight.dR_dyaw * ru);
  col(Param::lever_arm_x, m.vessel.R.col(0));
  col(Param::lever_arm_y, m.vessel.R.col(1));
  col(Param::lever_arm_z, m.vessel.R.col(2));
  col(Param::range_bias, beam_b);
  const Eigen::Vector3d d_dangle_b = range * (m.boresight.R * beam.du_dangle);
  col(Param::scan_azimuth_offset, d_dangle_b);
  col(Param::nadir_angle_offset, range * (m.boresight.R * beam.du_dnadir));
  col(Param::ins_vessel_roll, m.vessel.dR_droll * m.lever_arm_v);
  col(Param::ins_vessel_pitch, m.vessel.dR_dpitch * m.lever_arm_v);
  col(Param::ins_vessel_yaw, m.vessel.dR_dyaw * m.lever_arm_v);
  if (wanted(needed, Param::time_latency)) {
    J.col(index(Param::time_latency)) = obs.v_n_mps + obs.R_n_b * rate_q_b;
  }

  auto& Jl = jac->d_dobservables;
  Jl.col(static_cast<int>(Observable::range)) = R_eff * beam_b;
  Jl.col(static_cast<int>(Observable::scan_angle)) = R_eff * d_dangle_b;
  // d R_n_b = [E_n d(angles)]x R_n_b, so d(R_n_b q) = -[R_n_b q]x E_n d(angles).
  const Eigen::Matrix3d d_att = -skew(d_n - obs.v_n_mps * dt) * obs.E_n;
  Jl.middleCols<3>(static_cast<int>(Observable::roll)) = d_att;
  Jl.middleCols<3>(static_cast<int>(Observable::north)).setIdentity();
  return d_n;
}

}  // namespace

void set_attitude(Observation& obs, double roll, double pitch, double heading) {
  const Eigen::Matrix3d Rz = rot_z(heading);
  const Eigen::Matrix3d RzRy = Rz * rot_y(pitch);
  obs.R_n_b = RzRy * rot_x(roll);
  obs.E_n.col(0) = RzRy.col(0);  // roll axis: Rz Ry e_x
  obs.E_n.col(1) = Rz.col(1);    // pitch axis: Rz e_y
  obs.E_n.col(2) = Eigen::Vector3d::UnitZ();
}

Eigen::Vector3d geolocate(const SensorModel& sensor, const ParamVector& x, const Observation& obs,
                          GeolocationJacobians* jac) {
  ParamMask all{};
  all.fill(true);
  return geolocate_impl(sensor, x, obs, all, jac);
}

void surface_condition(const SensorModel& sensor, const ParamVector& x, const Observation& obs,
                       const SurfaceSegment& s, const ParamMask& needed, Condition& out,
                       bool with_partials) {
  GeolocationJacobians jac;
  const Eigen::Vector3d d_n =
      geolocate_impl(sensor, x, obs, needed, with_partials ? &jac : nullptr);
  const double north = obs.north_m + d_n.x();
  const double east = obs.east_m + d_n.y();
  out.point_height_m = height_at_offset(obs.height_m, d_n, obs.radii);
  out.misclosure_m =
      out.point_height_m - (s.height_m + s.tilt_north_rad * north + s.tilt_east_rad * east);
  if (!with_partials) return;

  Eigen::Vector3d G = height_gradient(d_n, obs.radii);
  G.x() -= s.tilt_north_rad;
  G.y() -= s.tilt_east_rad;
  out.d_dparams.setZero();
  for (int i = 0; i < kNumParams; ++i) {
    if (needed[static_cast<std::size_t>(i)]) out.d_dparams[i] = G.dot(jac.d_dparams.col(i));
  }
  out.d_dobservables.leftCols<5>() = G.transpose() * jac.d_dobservables.leftCols<5>();
  // Moving the INS reference point moves the footprint over the tilted surface and the height.
  out.d_dobservables[static_cast<int>(Observable::north)] = -s.tilt_north_rad;
  out.d_dobservables[static_cast<int>(Observable::east)] = -s.tilt_east_rad;
  out.d_dobservables[static_cast<int>(Observable::down)] = -1.0;
  out.d_dsurface = {-1.0, -north, -east};
}

double condition_variance(const Condition& c, const Observation& obs, double sigma_range_m,
                          double sigma_scan_angle_rad) {
  Eigen::Matrix<double, 1, kNumObservables> sigma;
  sigma << sigma_range_m, sigma_scan_angle_rad, obs.sigma_attitude_rad.transpose(),
      obs.sigma_position_m.transpose();
  return c.d_dobservables.cwiseProduct(sigma).squaredNorm();
}

}  // namespace calmon
