#include "calmon/observation.hpp"

#include "calmon/rotation.hpp"
#include "dispatch.hpp"

#include <Eigen/Geometry>

#include <array>
#include <cmath>

namespace calmon {
namespace {

double at(const ParamVector& x, Param p) { return x[index(p)]; }
ParamMask all_params_mask() {
  ParamMask m{};
  m.fill(true);
  return m;
}
bool wanted(const ParamMask& m, Param p) { return m[static_cast<std::size_t>(index(p))]; }

}  // namespace

void set_attitude(Observation& obs, double roll, double pitch, double heading) {
  const Eigen::Matrix3d Rz = rot_z(heading);
  const Eigen::Matrix3d RzRy = Rz * rot_y(pitch);
  obs.R_n_b = RzRy * rot_x(roll);
  obs.heading_cos = Rz(0, 0);  // Rz e_y = (-sin, cos, 0)
  obs.heading_sin = Rz(1, 0);
}

void set_attitude(Observation& obs, const Eigen::Matrix3d& R) {
  // cos(pitch), > 0 short of +-90 degrees pitch. Entries of a rotation: no overflow to guard
  // against, so the plain root (std::hypot's care costs 5 % of the aligner).
  const double cp = std::sqrt(R(0, 0) * R(0, 0) + R(1, 0) * R(1, 0));
  if (!(cp > 1e-9)) {
    const Eigen::Vector3d a = euler_zyx_angles(R);
    set_attitude(obs, a.x(), a.y(), a.z());
    return;
  }
  obs.R_n_b = R;
  obs.heading_cos = R(0, 0) / cp;
  obs.heading_sin = R(1, 0) / cp;
}

Geolocator::Geolocator(const SensorModel& sensor, const ParamVector& x)
    : sensor_(sensor),
      x_(x),
      boresight_(euler_zyx_with_derivatives(at(x, Param::boresight_roll),
                                            at(x, Param::boresight_pitch),
                                            at(x, Param::boresight_yaw))),
      vessel_(euler_zyx_with_derivatives(at(x, Param::ins_vessel_roll),
                                         at(x, Param::ins_vessel_pitch),
                                         at(x, Param::ins_vessel_yaw))),
      lever_arm_v_(at(x, Param::lever_arm_x), at(x, Param::lever_arm_y), at(x, Param::lever_arm_z)),
      lever_b_(vessel_.R * lever_arm_v_),
      beam_terms_(sensor.terms(at(x, Param::scan_azimuth_offset), at(x, Param::nadir_angle_offset))) {
  if (dynamic_cast<const PalmerScanner*>(&sensor) != nullptr) kind_ = Kind::palmer;
  if (dynamic_cast<const MultibeamFan*>(&sensor) != nullptr) kind_ = Kind::fan;
  R_off_ = sensor.offset_rotation(at(x, Param::scan_azimuth_offset));
  R_s_ = boresight_.R * R_off_;
  d_lever_b_.col(0) = vessel_.dR_droll * lever_arm_v_;
  d_lever_b_.col(1) = vessel_.dR_dpitch * lever_arm_v_;
  d_lever_b_.col(2) = vessel_.dR_dyaw * lever_arm_v_;
}

Eigen::Vector3d Geolocator::offset(const Observation& obs, GeolocationJacobians* jac) const {
  return offset_impl(obs, all_params_mask(), jac);
}

Beam Geolocator::beam_at(const Observation& obs) const {
  if (kind_ == Kind::other) return sensor_.beam(obs.scan_angle_rad, beam_terms_);
  // The cached cosine and sine, or, left out (the two-thread monitor's window thread), the same
  // function of the same angle.
  const ScanTrig t = obs.scan_trig_of_rad == obs.scan_angle_rad ? ScanTrig{obs.scan_cos, obs.scan_sin}
                                                                 : scan_trig(obs.scan_angle_rad);
  return kind_ == Kind::palmer ? PalmerScanner::cone_beam_trig(t.cos, t.sin, beam_terms_)
                               : MultibeamFan::fan_beam_trig(t.cos, t.sin, beam_terms_);
}

Geolocator::Ray Geolocator::ray(const Observation& obs) const {
  Ray r;
  r.dt = at(x_, Param::time_latency) - obs.latency_lin_s;
  r.beam = beam_at(obs);
  r.range = obs.range_m + at(x_, Param::range_bias);
  r.beam_b = boresight_.R * r.beam.u_s;
  r.q_b = lever_b_ + r.range * r.beam_b;
  // INS position and attitude moved to t + tau to first order.
  r.rate_q_b = obs.omega_b_radps.cross(r.q_b);
  r.body_n = obs.R_n_b * (r.q_b + r.dt * r.rate_q_b);
  r.d_n = obs.v_n_mps * r.dt + r.body_n;
  return r;
}

Eigen::Vector3d Geolocator::offset_impl(const Observation& obs, const ParamMask& needed,
                                        GeolocationJacobians* jac) const {
  const Ray g = ray(obs);
  const double dt = g.dt, range = g.range;
  const Beam& beam = g.beam;
  const Eigen::Vector3d& beam_b = g.beam_b;
  const Eigen::Vector3d& d_n = g.d_n;
  if (jac == nullptr) return d_n;

  const Eigen::Matrix3d R_eff =
      obs.R_n_b * (Eigen::Matrix3d::Identity() + dt * skew(obs.omega_b_radps));
  auto& J = jac->d_dparams;
  auto col = [&](Param p, const Eigen::Vector3d& v_b) {
    if (wanted(needed, p)) J.col(index(p)) = R_eff * v_b;
  };
  const Eigen::Vector3d ru = range * beam.u_s;
  if (wanted(needed, Param::boresight_roll)) col(Param::boresight_roll, boresight_.dR_droll * ru);
  if (wanted(needed, Param::boresight_pitch)) col(Param::boresight_pitch, boresight_.dR_dpitch * ru);
  if (wanted(needed, Param::boresight_yaw)) col(Param::boresight_yaw, boresight_.dR_dyaw * ru);
  col(Param::lever_arm_x, vessel_.R.col(0));
  col(Param::lever_arm_y, vessel_.R.col(1));
  col(Param::lever_arm_z, vessel_.R.col(2));
  col(Param::range_bias, beam_b);
  const Eigen::Vector3d d_dangle_b = range * (boresight_.R * beam.du_dangle);
  col(Param::scan_azimuth_offset, d_dangle_b);
  if (wanted(needed, Param::nadir_angle_offset)) {
    col(Param::nadir_angle_offset, range * (boresight_.R * beam.du_dnadir));
  }
  if (wanted(needed, Param::ins_vessel_roll)) col(Param::ins_vessel_roll, vessel_.dR_droll * lever_arm_v_);
  if (wanted(needed, Param::ins_vessel_pitch)) col(Param::ins_vessel_pitch, vessel_.dR_dpitch * lever_arm_v_);
  if (wanted(needed, Param::ins_vessel_yaw)) col(Param::ins_vessel_yaw, vessel_.dR_dyaw * lever_arm_v_);
  if (wanted(needed, Param::time_latency)) {
    J.col(index(Param::time_latency)) = obs.v_n_mps + obs.R_n_b * g.rate_q_b;
  }

  auto& Jl = jac->d_dobservables;
  Jl.col(static_cast<int>(Observable::range)) = R_eff * beam_b;
  Jl.col(static_cast<int>(Observable::scan_angle)) = R_eff * d_dangle_b;
  // d R_n_b = [E_n d(angles)]x R_n_b, so d(R_n_b q) = -[R_n_b q]x E_n d(angles).
  const Eigen::Matrix3d d_att = -skew(d_n - obs.v_n_mps * dt) * attitude_axes_n(obs);
  Jl.middleCols<3>(static_cast<int>(Observable::roll)) = d_att;
  Jl.middleCols<3>(static_cast<int>(Observable::north)).setIdentity();
  return d_n;
}

// The condition's partials are those of d_n projected on the height gradient G. Projecting G
// into the body frame first (g_b = R_eff^T G) turns every column into a dot product in b; the
// geolocation's own 3-D Jacobian (offset()) is never formed here.
void Geolocator::condition(const Observation& obs, const SurfaceSegment& s,
                           const ParamMask& needed, Condition& out, bool with_partials,
                           bool with_rotation) const {
  const Ray g = ray(obs);
  const double dt = g.dt, range = g.range;
  const Beam& beam = g.beam;
  const Eigen::Vector3d& beam_b = g.beam_b;
  const Eigen::Vector3d& body_n = g.body_n;
  const Eigen::Vector3d& d_n = g.d_n;

  const double north = obs.north_m + d_n.x();
  const double east = obs.east_m + d_n.y();
  out.point_height_m = height_at_offset(obs.height_m, d_n, obs.radii);
  out.horizontal_offset_m = std::sqrt(d_n.x() * d_n.x() + d_n.y() * d_n.y());
  {
    const double speed = std::sqrt(obs.v_n_mps.x() * obs.v_n_mps.x() + obs.v_n_mps.y() * obs.v_n_mps.y());
    out.along_track_offset_m = speed > 0.1 ? std::abs(d_n.x() * obs.v_n_mps.x() + d_n.y() * obs.v_n_mps.y()) / speed
                                           : out.horizontal_offset_m;
  }
  out.misclosure_m =
      out.point_height_m - (s.height_m + s.tilt_north_rad * north + s.tilt_east_rad * east);
  if (!with_partials) return;

  Eigen::Vector3d G = height_gradient(d_n, obs.radii);
  G.x() -= s.tilt_north_rad;
  G.y() -= s.tilt_east_rad;
  const Eigen::Vector3d g_plain = obs.R_n_b.transpose() * G;          // R_n_b^T G
  const Eigen::Vector3d g_b = g_plain - dt * obs.omega_b_radps.cross(g_plain);  // R_eff^T G
  const Eigen::Vector3d g_s = boresight_.R.transpose() * g_b;          // in the sensor frame
  const double dg_drange = g_b.dot(beam_b);
  if (with_rotation) {
    // g = ... + range g_b^T R_s u, u the beam at the reported angle: d g / d R_s(a, b) = range g_b(a) u(b).
    const Eigen::Vector3d u_reported = R_off_.transpose() * beam.u_s;
    for (int b = 0; b < 3; ++b) out.d_drotation.segment<3>(3 * b) = (range * u_reported[b]) * g_b;
  }
  const double dg_dangle = range * g_s.dot(beam.du_dangle);

  auto& A = out.d_dparams;
  A.setZero();
  auto set = [&](Param p, double v) {
    if (wanted(needed, p)) A[index(p)] = v;
  };
  const Eigen::Vector3d ru = range * beam.u_s;
  if (wanted(needed, Param::boresight_roll)) set(Param::boresight_roll, g_b.dot(boresight_.dR_droll * ru));
  if (wanted(needed, Param::boresight_pitch)) set(Param::boresight_pitch, g_b.dot(boresight_.dR_dpitch * ru));
  if (wanted(needed, Param::boresight_yaw)) set(Param::boresight_yaw, g_b.dot(boresight_.dR_dyaw * ru));
  if (wanted(needed, Param::lever_arm_x) || wanted(needed, Param::lever_arm_y) ||
      wanted(needed, Param::lever_arm_z)) {
    const Eigen::Vector3d g_v = vessel_.R.transpose() * g_b;
    set(Param::lever_arm_x, g_v.x());
    set(Param::lever_arm_y, g_v.y());
    set(Param::lever_arm_z, g_v.z());
  }
  set(Param::range_bias, dg_drange);
  set(Param::scan_azimuth_offset, dg_dangle);
  if (wanted(needed, Param::nadir_angle_offset)) set(Param::nadir_angle_offset, range * g_s.dot(beam.du_dnadir));
  if (wanted(needed, Param::ins_vessel_roll)) set(Param::ins_vessel_roll, g_b.dot(d_lever_b_.col(0)));
  if (wanted(needed, Param::ins_vessel_pitch)) set(Param::ins_vessel_pitch, g_b.dot(d_lever_b_.col(1)));
  if (wanted(needed, Param::ins_vessel_yaw)) set(Param::ins_vessel_yaw, g_b.dot(d_lever_b_.col(2)));
  if (wanted(needed, Param::time_latency)) set(Param::time_latency, G.dot(obs.v_n_mps) + g_plain.dot(g.rate_q_b));

  auto& D = out.d_dobservables;
  D[static_cast<int>(Observable::range)] = dg_drange;
  D[static_cast<int>(Observable::scan_angle)] = dg_dangle;
  // d(R_n_b q) = -[R_n_b q]x E_n d(angles), so G^T of it is (body_n x G)^T E_n.
  D.segment<3>(static_cast<int>(Observable::roll)) = (body_n.cross(G)).transpose() * attitude_axes_n(obs);
  // Moving the INS reference point moves the footprint over the tilted surface and the height.
  D[static_cast<int>(Observable::north)] = -s.tilt_north_rad;
  D[static_cast<int>(Observable::east)] = -s.tilt_east_rad;
  D[static_cast<int>(Observable::down)] = -1.0;
  out.d_dsurface = {-1.0, -north, -east};
}

// The same algebra as ray() and condition(), in the same order, for the entries the window
// reads, written out in scalars: with Eigen's 3-vectors here g++ packs pairs of scalars through
// the stack and stalls on the store forwarding (seen in a profile, a third of the kernel).
CALMON_CLONES double Geolocator::window_row(const Observation& obs, const SurfaceSegment& s, std::span<const Param> linear,
                                            bool with_rotation, double* row, WindowRowExtras& extras) const {
  using V3 = std::array<double, 3>;
  // M v and M^T v for a column-major 3x3.
  auto mul = [](const Eigen::Matrix3d& M, const V3& v) -> V3 {
    const double* m = M.data();
    return {m[0] * v[0] + m[3] * v[1] + m[6] * v[2], m[1] * v[0] + m[4] * v[1] + m[7] * v[2],
            m[2] * v[0] + m[5] * v[1] + m[8] * v[2]};
  };
  auto mul_t = [](const Eigen::Matrix3d& M, const V3& v) -> V3 {
    const double* m = M.data();
    return {m[0] * v[0] + m[1] * v[1] + m[2] * v[2], m[3] * v[0] + m[4] * v[1] + m[5] * v[2],
            m[6] * v[0] + m[7] * v[1] + m[8] * v[2]};
  };
  auto cross = [](const V3& a, const V3& b) -> V3 {
    return {a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]};
  };
  auto dot = [](const V3& a, const V3& b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; };
  auto v3 = [](const Eigen::Vector3d& e) -> V3 { return {e.x(), e.y(), e.z()}; };

  // ray()
  const double dt = at(x_, Param::time_latency) - obs.latency_lin_s;
  const Beam beam = beam_at(obs);
  const V3 u = v3(beam.u_s);
  const double range = obs.range_m + at(x_, Param::range_bias);
  const V3 beam_b = mul(boresight_.R, u);
  const V3 q_b = {lever_b_.x() + range * beam_b[0], lever_b_.y() + range * beam_b[1], lever_b_.z() + range * beam_b[2]};
  const V3 omega = v3(obs.omega_b_radps);
  const V3 rate_q_b = cross(omega, q_b);
  const V3 body_n = mul(obs.R_n_b, V3{q_b[0] + dt * rate_q_b[0], q_b[1] + dt * rate_q_b[1], q_b[2] + dt * rate_q_b[2]});
  const V3 vel = v3(obs.v_n_mps);
  const V3 d_n = {vel[0] * dt + body_n[0], vel[1] * dt + body_n[1], vel[2] * dt + body_n[2]};

  // condition()
  const double north = obs.north_m + d_n[0];
  const double east = obs.east_m + d_n[1];
  const LocalRadii& radii = obs.radii;
  extras.point_height_m = obs.height_m - d_n[2] +
                          0.5 * (d_n[0] * d_n[0] * radii.inv_meridian_plus_h + d_n[1] * d_n[1] * radii.inv_prime_vertical_plus_h);
  {
    const double speed_sq = vel[0] * vel[0] + vel[1] * vel[1];
    const double along = d_n[0] * vel[0] + d_n[1] * vel[1];
    extras.along_track_offset_sq_m2 = speed_sq > 0.01 ? along * along / speed_sq : d_n[0] * d_n[0] + d_n[1] * d_n[1];
  }
  const double misclosure = extras.point_height_m - (s.height_m + s.tilt_north_rad * north + s.tilt_east_rad * east);

  const V3 G = {d_n[0] * radii.inv_meridian_plus_h - s.tilt_north_rad,
                d_n[1] * radii.inv_prime_vertical_plus_h - s.tilt_east_rad, -1.0};
  const V3 g_plain = mul_t(obs.R_n_b, G);
  const V3 wxg = cross(omega, g_plain);
  const V3 g_b = {g_plain[0] - dt * wxg[0], g_plain[1] - dt * wxg[1], g_plain[2] - dt * wxg[2]};
  const V3 g_s = mul_t(boresight_.R, g_b);
  extras.dg_drange = dot(g_b, beam_b);
  extras.dg_dangle = range * dot(g_s, v3(beam.du_dangle));
  int k = 0;
  if (with_rotation) {
    const V3 u_reported = mul_t(R_off_, u);
    for (int b = 0; b < 3; ++b) {
      const double f = range * u_reported[static_cast<std::size_t>(b)];
      row[k++] = f * g_b[0];
      row[k++] = f * g_b[1];
      row[k++] = f * g_b[2];
    }
  }
  const V3 ru = {range * u[0], range * u[1], range * u[2]};
  for (const Param p : linear) {
    double v = 0.0;
    switch (p) {
      case Param::lever_arm_x:
        v = dot(v3(vessel_.R.col(0)), g_b);
        break;
      case Param::lever_arm_y:
        v = dot(v3(vessel_.R.col(1)), g_b);
        break;
      case Param::lever_arm_z:
        v = dot(v3(vessel_.R.col(2)), g_b);
        break;
      case Param::range_bias:
        v = extras.dg_drange;
        break;
      case Param::scan_azimuth_offset:
        v = extras.dg_dangle;
        break;
      case Param::nadir_angle_offset:
        v = range * dot(g_s, v3(beam.du_dnadir));
        break;
      case Param::ins_vessel_roll:
        v = dot(g_b, v3(d_lever_b_.col(0)));
        break;
      case Param::ins_vessel_pitch:
        v = dot(g_b, v3(d_lever_b_.col(1)));
        break;
      case Param::ins_vessel_yaw:
        v = dot(g_b, v3(d_lever_b_.col(2)));
        break;
      case Param::time_latency:
        v = dot(G, vel) + dot(g_plain, rate_q_b);
        break;
      case Param::boresight_roll:
        v = dot(g_b, mul(boresight_.dR_droll, ru));
        break;
      case Param::boresight_pitch:
        v = dot(g_b, mul(boresight_.dR_dpitch, ru));
        break;
      case Param::boresight_yaw:
        v = dot(g_b, mul(boresight_.dR_dyaw, ru));
        break;
    }
    row[k++] = v;
  }
  row[k++] = -1.0;
  row[k++] = -north;
  row[k++] = -east;
  // d(R_n_b q) = -[R_n_b q]x E_n d(angles), so G^T of it is (body_n x G)^T E_n.
  const V3 bxg = cross(body_n, G);
  // E_n's columns (attitude_axes_n): the roll axis R_n_b e_x, the pitch axis (-sin h, cos h, 0)
  // and e_z, whose zeros and one leave the products exactly these.
  row[k++] = dot(bxg, v3(obs.R_n_b.col(0)));
  row[k++] = bxg[0] * -obs.heading_sin + bxg[1] * obs.heading_cos;
  row[k++] = bxg[2];
  row[k] = misclosure;
  return misclosure;
}

// Four lanes of doubles (GCC's vector extension: AVX2 registers in the x86-64-v3 clone, pairs of
// SSE2 registers in the generic one). The kernel's values are inlined and never cross an ABI
// boundary, so g++'s note that a 32-byte vector is passed differently without AVX does not apply
// (-Wpsabi, off for the estimator: its CMakeLists.txt).
using Lanes4 = double __attribute__((vector_size(32)));

namespace {

using V3 = std::array<Lanes4, 3>;
using M3 = std::array<Lanes4, 9>;  // column-major 3x3 by lanes
using S3 = std::array<double, 3>;

inline Lanes4 splat(double v) { return Lanes4{v, v, v, v}; }
// One value of each of four records, into the lanes.
template <class T, class F>
inline Lanes4 lanes(const T* const r[4], F&& field) {
  return Lanes4{field(*r[0]), field(*r[1]), field(*r[2]), field(*r[3])};
}
template <class F>
inline V3 vec3(const Observation* const o[4], F&& field) {
  return {lanes(o, [&](const Observation& b) { return field(b).x(); }), lanes(o, [&](const Observation& b) { return field(b).y(); }),
          lanes(o, [&](const Observation& b) { return field(b).z(); })};
}
template <class F>
inline M3 matrix(const Observation* const o[4], F&& field) {
  M3 m;
  for (int i = 0; i < 9; ++i) m[static_cast<std::size_t>(i)] = lanes(o, [&](const Observation& b) { return field(b).data()[i]; });
  return m;
}
inline V3 mul(const M3& m, const V3& v) {
  return {m[0] * v[0] + m[3] * v[1] + m[6] * v[2], m[1] * v[0] + m[4] * v[1] + m[7] * v[2],
          m[2] * v[0] + m[5] * v[1] + m[8] * v[2]};
}
inline V3 mul_t(const M3& m, const V3& v) {
  return {m[0] * v[0] + m[1] * v[1] + m[2] * v[2], m[3] * v[0] + m[4] * v[1] + m[5] * v[2],
          m[6] * v[0] + m[7] * v[1] + m[8] * v[2]};
}
inline V3 mul(const Eigen::Matrix3d& M, const V3& v) {
  const double* m = M.data();
  return {m[0] * v[0] + m[3] * v[1] + m[6] * v[2], m[1] * v[0] + m[4] * v[1] + m[7] * v[2],
          m[2] * v[0] + m[5] * v[1] + m[8] * v[2]};
}
inline V3 mul_t(const Eigen::Matrix3d& M, const V3& v) {
  const double* m = M.data();
  return {m[0] * v[0] + m[1] * v[1] + m[2] * v[2], m[3] * v[0] + m[4] * v[1] + m[5] * v[2],
          m[6] * v[0] + m[7] * v[1] + m[8] * v[2]};
}
inline V3 cross(const V3& a, const V3& b) {
  return {a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]};
}
inline Lanes4 dot(const V3& a, const V3& b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
inline Lanes4 dot(const S3& a, const V3& b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
inline S3 col(const Eigen::Matrix3d& M, int c) { return {M(0, c), M(1, c), M(2, c)}; }

}  // namespace

// window_row's algebra with each scalar a vector of four returns' values, in the same order.
CALMON_CLONES bool Geolocator::window_rows4(const Observation* const obs[4], const SurfaceSegment* const surf[4],
                                            std::span<const Param> linear, WindowRows4& out) const {
  if (kind_ == Kind::other) return false;
  for (int l = 0; l < 4; ++l) {
    if (!(obs[l]->scan_trig_of_rad == obs[l]->scan_angle_rad)) return false;
  }
  using V = Lanes4;
  auto store_to = [](double* p, const V& v) { __builtin_memcpy(p, &v, sizeof v); };
  auto store = [&](int k, const V& v) { store_to(out.row + 4 * k, v); };

  // ray(); the beam as beam_at makes it from the cached cosine and sine.
  const V dt = at(x_, Param::time_latency) - lanes(obs, [](const Observation& o) { return o.latency_lin_s; });
  const V cos_a = lanes(obs, [](const Observation& o) { return o.scan_cos; });
  const V sin_a = lanes(obs, [](const Observation& o) { return o.scan_sin; });
  const BeamTerms& t = beam_terms_;
  const V ca = cos_a * t.cos_offset - sin_a * t.sin_offset, sa = sin_a * t.cos_offset + cos_a * t.sin_offset;
  V3 u, du_dangle, du_dnadir;
  if (kind_ == Kind::palmer) {  // PalmerScanner::cone_beam_of
    const double cn = t.cos_nadir, sn = t.sin_nadir;
    u = {sn * ca, sn * sa, splat(cn)};
    du_dangle = {-sn * sa, sn * ca, splat(0.0)};
    du_dnadir = {cn * ca, cn * sa, splat(-sn)};
  } else {  // MultibeamFan::fan_beam_of
    u = {splat(0.0), sa, ca};
    du_dangle = {splat(0.0), ca, -sa};
    du_dnadir = {splat(0.0), splat(0.0), splat(0.0)};
  }
  const V range = lanes(obs, [](const Observation& o) { return o.range_m; }) + at(x_, Param::range_bias);
  const V3 beam_b = mul(boresight_.R, u);
  const V3 q_b = {lever_b_.x() + range * beam_b[0], lever_b_.y() + range * beam_b[1], lever_b_.z() + range * beam_b[2]};
  const V3 omega = vec3(obs, [](const Observation& o) -> const Eigen::Vector3d& { return o.omega_b_radps; });
  const V3 rate_q_b = cross(omega, q_b);
  const M3 R_n_b = matrix(obs, [](const Observation& o) -> const Eigen::Matrix3d& { return o.R_n_b; });
  const V3 body_n = mul(R_n_b, V3{q_b[0] + dt * rate_q_b[0], q_b[1] + dt * rate_q_b[1], q_b[2] + dt * rate_q_b[2]});
  const V3 vel = vec3(obs, [](const Observation& o) -> const Eigen::Vector3d& { return o.v_n_mps; });
  const V3 d_n = {vel[0] * dt + body_n[0], vel[1] * dt + body_n[1], vel[2] * dt + body_n[2]};

  // condition()
  const V north = lanes(obs, [](const Observation& o) { return o.north_m; }) + d_n[0];
  const V east = lanes(obs, [](const Observation& o) { return o.east_m; }) + d_n[1];
  const V inv_m = lanes(obs, [](const Observation& o) { return o.radii.inv_meridian_plus_h; });
  const V inv_p = lanes(obs, [](const Observation& o) { return o.radii.inv_prime_vertical_plus_h; });
  const V point_height = lanes(obs, [](const Observation& o) { return o.height_m; }) - d_n[2] +
                         0.5 * (d_n[0] * d_n[0] * inv_m + d_n[1] * d_n[1] * inv_p);
  V along_sq;
  {
    const V speed_sq = vel[0] * vel[0] + vel[1] * vel[1];
    const V along = d_n[0] * vel[0] + d_n[1] * vel[1];
    along_sq = speed_sq > 0.01 ? along * along / speed_sq : d_n[0] * d_n[0] + d_n[1] * d_n[1];
  }
  const V height = lanes(surf, [](const SurfaceSegment& s) { return s.height_m; });
  const V tilt_n = lanes(surf, [](const SurfaceSegment& s) { return s.tilt_north_rad; });
  const V tilt_e = lanes(surf, [](const SurfaceSegment& s) { return s.tilt_east_rad; });
  const V misclosure = point_height - (height + tilt_n * north + tilt_e * east);

  const V3 G = {d_n[0] * inv_m - tilt_n, d_n[1] * inv_p - tilt_e, splat(-1.0)};
  const V3 g_plain = mul_t(R_n_b, G);
  const V3 wxg = cross(omega, g_plain);
  const V3 g_b = {g_plain[0] - dt * wxg[0], g_plain[1] - dt * wxg[1], g_plain[2] - dt * wxg[2]};
  const V3 g_s = mul_t(boresight_.R, g_b);
  const V dg_drange = dot(g_b, beam_b);
  const V dg_dangle = range * dot(g_s, du_dangle);
  int k = 0;
  const V3 ru = {range * u[0], range * u[1], range * u[2]};
  for (const Param p : linear) {
    V v{};
    switch (p) {
      case Param::lever_arm_x:
        v = dot(col(vessel_.R, 0), g_b);
        break;
      case Param::lever_arm_y:
        v = dot(col(vessel_.R, 1), g_b);
        break;
      case Param::lever_arm_z:
        v = dot(col(vessel_.R, 2), g_b);
        break;
      case Param::range_bias:
        v = dg_drange;
        break;
      case Param::scan_azimuth_offset:
        v = dg_dangle;
        break;
      case Param::nadir_angle_offset:
        v = range * dot(g_s, du_dnadir);
        break;
      case Param::ins_vessel_roll:
        v = dot(g_b, V3{splat(d_lever_b_(0, 0)), splat(d_lever_b_(1, 0)), splat(d_lever_b_(2, 0))});
        break;
      case Param::ins_vessel_pitch:
        v = dot(g_b, V3{splat(d_lever_b_(0, 1)), splat(d_lever_b_(1, 1)), splat(d_lever_b_(2, 1))});
        break;
      case Param::ins_vessel_yaw:
        v = dot(g_b, V3{splat(d_lever_b_(0, 2)), splat(d_lever_b_(1, 2)), splat(d_lever_b_(2, 2))});
        break;
      case Param::time_latency:
        v = dot(G, vel) + dot(g_plain, rate_q_b);
        break;
      case Param::boresight_roll:
        v = dot(g_b, mul(boresight_.dR_droll, ru));
        break;
      case Param::boresight_pitch:
        v = dot(g_b, mul(boresight_.dR_dpitch, ru));
        break;
      case Param::boresight_yaw:
        v = dot(g_b, mul(boresight_.dR_dyaw, ru));
        break;
    }
    store(k++, v);
  }
  store(k++, splat(-1.0));
  store(k++, -north);
  store(k++, -east);
  const V3 bxg = cross(body_n, G);
  // E_n's columns (attitude_axes_n), as in window_row.
  const V heading_cos = lanes(obs, [](const Observation& o) { return o.heading_cos; });
  const V heading_sin = lanes(obs, [](const Observation& o) { return o.heading_sin; });
  store(k++, dot(bxg, V3{R_n_b[0], R_n_b[1], R_n_b[2]}));
  store(k++, bxg[0] * -heading_sin + bxg[1] * heading_cos);
  store(k++, bxg[2]);
  store(k, misclosure);
  store_to(out.point_height_m, point_height);
  store_to(out.along_track_offset_sq_m2, along_sq);
  store_to(out.dg_drange, dg_drange);
  store_to(out.dg_dangle, dg_dangle);
  return true;
}

Eigen::Vector3d geolocate(const SensorModel& sensor, const ParamVector& x, const Observation& obs,
                          GeolocationJacobians* jac) {
  return Geolocator(sensor, x).offset(obs, jac);
}

void surface_condition(const SensorModel& sensor, const ParamVector& x, const Observation& obs,
                       const SurfaceSegment& surface, const ParamMask& needed, Condition& out,
                       bool with_partials) {
  Geolocator(sensor, x).condition(obs, surface, needed, out, with_partials);
}

double condition_variance(const Condition& c, const Observation& obs, double sigma_range_m,
                          double sigma_scan_angle_rad) {
  return condition_variance(c, obs.sigma_attitude_rad, obs.sigma_position_m, sigma_range_m,
                            sigma_scan_angle_rad);
}

double condition_variance(const Condition& c, const Eigen::Vector3d& sigma_attitude_rad,
                          const Eigen::Vector3d& sigma_position_m, double sigma_range_m,
                          double sigma_scan_angle_rad) {
  Eigen::Matrix<double, 1, kNumObservables> sigma;
  sigma << sigma_range_m, sigma_scan_angle_rad, sigma_attitude_rad.transpose(), sigma_position_m.transpose();
  return c.d_dobservables.cwiseProduct(sigma).squaredNorm();
}

}  // namespace calmon
