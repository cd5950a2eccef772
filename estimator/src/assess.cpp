#include "calmon/assess.hpp"

#include "calmon/normal_equations.hpp"
#include "calmon/rotation.hpp"

#include <Eigen/Cholesky>

#include <algorithm>
#include <cmath>
#include <random>

namespace calmon {
namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr double kDeg = 180.0 / kPi;

Observation observation_at(const InterpolatedPose& pose, double range_m, double scan_angle_rad, double latency_s) {
  ReturnSample r;
  r.range_m = range_m;
  r.scan_angle_rad = scan_angle_rad;
  return make_observation(r, pose, latency_s, 0.0, 0.0, 0);
}

// Newton on the estimator's own surface condition g(range) = h(point) - surface; g is nearly
// linear in the range (its slope is minus the beam's vertical component, curvature aside).
// Returns the range and |dg/drange|.
std::optional<std::pair<double, double>> range_and_slope(const Geolocator& geo, const InterpolatedPose& pose,
                                                         double scan_angle_rad, double surface_height_m,
                                                         double latency_s) {
  Observation obs = observation_at(pose, 1.0, scan_angle_rad, latency_s);
  const SurfaceSegment surface{surface_height_m, 0.0, 0.0};
  Condition c;
  double slope = 0.0;
  for (int it = 0; it < 8; ++it) {
    geo.condition(obs, surface, ParamMask{}, c, true);
    slope = c.d_dobservables[static_cast<int>(Observable::range)];
    // Less than 3 degrees below the horizon: no usable surface return.
    if (!(slope < -std::sin(3.0 / kDeg))) return std::nullopt;
    const double step = -c.misclosure_m / slope;
    obs.range_m += step;
    if (!(obs.range_m > 1.0 && obs.range_m < 1e5)) return std::nullopt;
    if (std::abs(step) < 1e-7) break;
  }
  geo.condition(obs, surface, ParamMask{}, c, false);
  if (!(std::abs(c.misclosure_m) < 1e-5)) return std::nullopt;
  return std::make_pair(obs.range_m, -slope);
}

// The trajectory plus drawn INS errors: what the aircraft really did if the INS said `traj`.
std::vector<InsSample> perturbed(const Trajectory& traj, const InsErrorModel& m, std::uint64_t seed) {
  std::mt19937_64 rng(seed ^ 0x9e3779b97f4a7c15ull);
  std::normal_distribution<double> n01;
  std::vector<InsSample> out;
  out.reserve(traj.size());
  Eigen::Vector3d att_slow, pos_slow;
  for (int i = 0; i < 3; ++i) att_slow[i] = m.slow_attitude_rad[i] * n01(rng), pos_slow[i] = m.slow_position_m[i] * n01(rng);
  std::int64_t prev = traj.sample(0).time_ns;
  for (std::size_t k = 0; k < traj.size(); ++k) {
    InsSample s = traj.sample(k);
    const double dt = static_cast<double>(s.time_ns - prev) * 1e-9;
    prev = s.time_ns;
    const double a_att = std::exp(-dt / std::max(m.attitude_correlation_s, 1e-3));
    const double a_pos = std::exp(-dt / std::max(m.position_correlation_s, 1e-3));
    for (int i = 0; i < 3; ++i) {
      att_slow[i] = a_att * att_slow[i] + std::sqrt(1.0 - a_att * a_att) * m.slow_attitude_rad[i] * n01(rng);
      pos_slow[i] = a_pos * pos_slow[i] + std::sqrt(1.0 - a_pos * a_pos) * m.slow_position_m[i] * n01(rng);
    }
    Eigen::Vector3d att, pos;
    for (int i = 0; i < 3; ++i) {
      att[i] = att_slow[i] + m.white_attitude_rad[i] * n01(rng);
      pos[i] = pos_slow[i] + m.white_position_m[i] * n01(rng);
    }
    s.roll_rad += att[0];
    s.pitch_rad += att[1];
    s.heading_rad = wrap_pi(s.heading_rad + att[2]);
    const LocalRadii r = local_radii(s.position.latitude_rad, s.position.height_m);
    s.position.latitude_rad += pos[0] * r.inv_meridian_plus_h;
    s.position.longitude_rad += pos[1] * r.inv_prime_vertical_plus_h / std::cos(s.position.latitude_rad);
    s.position.height_m -= pos[2];
    out.push_back(s);
  }
  return out;
}

bool judged(ParamState s) { return s == ParamState::nominal || s == ParamState::warning || s == ParamState::drift; }

}  // namespace

std::optional<double> range_to_level_surface(const Geolocator& geo, const InterpolatedPose& pose, double scan_angle_rad,
                                             double surface_height_m, double latency_s) {
  const auto r = range_and_slope(geo, pose, scan_angle_rad, surface_height_m, latency_s);
  if (!r) return std::nullopt;
  return r->first;
}

std::optional<InverseGeoreference> invert_georeference(const Geolocator& geo, const InterpolatedPose& pose,
                                                       const GeodeticPoint& target, double scan_angle_guess_rad,
                                                       double latency_s) {
  const Eigen::Matrix3d Ren = R_e_n(pose.position.latitude_rad, pose.position.longitude_rad);
  const Eigen::Vector3d want = Ren.transpose() * (to_ecef(target) - to_ecef(pose.position));
  if (!(want.norm() > 1.0 && want.norm() < 1e5)) return std::nullopt;
  Observation obs = observation_at(pose, want.norm(), scan_angle_guess_rad, latency_s);
  InverseGeoreference out;
  GeolocationJacobians jac;
  for (int it = 0; it < 20; ++it) {
    const Eigen::Vector3d r = geo.offset(obs, &jac) - want;
    Eigen::Matrix<double, 3, 2> J;
    J.col(0) = jac.d_dobservables.col(static_cast<int>(Observable::range));
    J.col(1) = jac.d_dobservables.col(static_cast<int>(Observable::scan_angle));
    const Eigen::Vector2d step = -(J.transpose() * J).ldlt().solve(J.transpose() * r);
    if (!step.allFinite()) return std::nullopt;
    obs.range_m += step[0];
    obs.scan_angle_rad = wrap_pi(obs.scan_angle_rad + step[1]);
    out.iterations = it + 1;
    if (std::abs(step[0]) < 1e-7 && std::abs(step[1]) * obs.range_m < 1e-7) break;
  }
  out.range_m = obs.range_m;
  out.scan_angle_rad = obs.scan_angle_rad;
  out.miss_m = (geo.offset(obs) - want).norm();
  if (!(out.range_m > 0.0) || !std::isfinite(out.miss_m)) return std::nullopt;
  return out;
}

AssessResult combine_realizations(const std::vector<AssessResult>& runs) {
  if (runs.empty()) return {};
  AssessResult out = runs.front();
  if (runs.size() == 1) return out;
  for (std::size_t r = 1; r < runs.size(); ++r) {
    out.pulses += runs[r].pulses, out.missed += runs[r].missed, out.outside_trajectory += runs[r].outside_trajectory;
  }
  std::vector<std::size_t> at(runs.size(), 0);
  for (auto& row : out.rows) {
    std::vector<const AssessRow*> same;
    for (std::size_t r = 0; r < runs.size(); ++r) {
      const auto& rows = runs[r].rows;
      while (at[r] < rows.size() && rows[at[r]].time_ns < row.time_ns) ++at[r];
      if (at[r] < rows.size() && rows[at[r]].time_ns == row.time_ns) same.push_back(&rows[at[r]]);
    }
    for (int i = 0; i < kNumParams; ++i) {
      std::vector<double> v;
      std::size_t j = 0;
      for (const AssessRow* x : same) v.push_back(x->sigma[i]), j += x->judged[static_cast<std::size_t>(i)];
      std::sort(v.begin(), v.end());
      row.sigma[i] = v.size() % 2 ? v[v.size() / 2] : 0.5 * (v[v.size() / 2 - 1] + v[v.size() / 2]);
      if (!std::isfinite(row.sigma[i])) row.sigma[i] = v[v.size() / 2];
      row.judged[static_cast<std::size_t>(i)] = 2 * j >= same.size();
    }
  }
  return out;
}

const char* motion_kind(const BlockMotion& m, double block_s) {
  if (std::abs(m.heading_change_deg) > 1.5 * block_s) return "turn";
  if (m.roll_span_deg > 2.0 || m.pitch_span_deg > 2.0) return "dynamic";
  return "calm";
}

AssessResult assess_trajectory(const Trajectory& traj, std::shared_ptr<const SensorModel> sensor,
                               const MonitorOptions& mo, const AssessOptions& ao,
                               const std::function<void(double)>& progress) {
  AssessResult out;
  for (int i = 0; i < kNumParams; ++i) {
    const Param p = static_cast<Param>(i);
    out.bound[i] = observability_bound(p, mo.window.adjustment.observability);
    if (mo.window.adjustment.estimate[static_cast<std::size_t>(i)]) out.monitored.push_back(p);
  }
  if (traj.size() < 2 || !(ao.pulse_rate_hz > 0)) return out;
  Monitor monitor(sensor, mo);
  const Trajectory truth(perturbed(traj, ao.ins, ao.seed), traj.max_gap_ns());
  const ParamVector x = mo.reference;
  const Geolocator geo(*sensor, x);
  const double latency_s = x[index(Param::time_latency)];
  const auto latency_ns = static_cast<std::int64_t>(std::llround(latency_s * 1e9));
  const std::int64_t t0 = std::max(traj.start_ns(), ao.from_ns);
  const std::int64_t t1 = std::min(traj.end_ns(), ao.to_ns);
  if (t1 <= t0) return out;
  out.start_ns = t0;
  out.end_ns = t1;
  std::mt19937_64 rng(ao.seed);
  std::normal_distribution<double> n01;

  auto motion_of = [&](std::int64_t end_ns) {
    BlockMotion m;
    const std::int64_t start = end_ns - mo.window.block_ns;
    double rmin = 1e9, rmax = -1e9, pmin = 1e9, pmax = -1e9, h_first = 0, h_last = 0, speed = 0, height = 0;
    int n = 0;
    InterpolatedPose pose;
    for (int k = 0; k <= 10; ++k) {
      const std::int64_t t = start + mo.window.block_ns * k / 10;
      if (traj.pose_at(t, pose, true) != PoseStatus::ok) continue;
      rmin = std::min(rmin, pose.roll_rad), rmax = std::max(rmax, pose.roll_rad);
      pmin = std::min(pmin, pose.pitch_rad), pmax = std::max(pmax, pose.pitch_rad);
      if (n == 0) h_first = pose.heading_rad;
      h_last = pose.heading_rad;
      speed += std::hypot(pose.v_n_mps.x(), pose.v_n_mps.y());
      height += pose.position.height_m;
      ++n;
    }
    if (n > 0) {
      m.roll_span_deg = (rmax - rmin) * kDeg;
      m.pitch_span_deg = (pmax - pmin) * kDeg;
      m.heading_change_deg = wrap_pi(h_last - h_first) * kDeg;
      m.speed_mps = speed / n;
      m.height_m = height / n;
    }
    return m;
  };
  auto take = [&](std::vector<MonitorUpdate> ups) {
    for (auto& u : ups) {
      AssessRow row;
      row.time_ns = u.estimate.time_ns;
      row.valid = u.estimate.valid;
      row.sigma = u.estimate.sigma;
      for (Param p : out.monitored) {
        row.judged[static_cast<std::size_t>(index(p))] = judged(monitor.detector().status(p).state);
      }
      row.position = u.window_position;
      row.motion = motion_of(u.block.block * mo.window.block_ns + mo.window.block_ns);
      row.returns_used = u.estimate.returns_used;
      row.data_problem = u.data.reason;
      out.rows.push_back(std::move(row));
    }
  };

  // The INS as the monitor would receive it, a little ahead of the pulses.
  std::size_t next_ins = 0;
  const double dt_ns = 1e9 / ao.pulse_rate_hz;
  const double az_step = 2.0 * kPi * ao.scan_rate_hz / ao.pulse_rate_hz;
  const auto first_k = static_cast<std::int64_t>(std::ceil(static_cast<double>(t0 - traj.start_ns()) / dt_ns));
  const auto last_k = static_cast<std::int64_t>(std::floor(static_cast<double>(t1 - traj.start_ns()) / dt_ns));
  InterpolatedPose pose;
  std::int64_t last_progress_ns = t0;
  // The wave field's frame: local level at the trajectory's first position.
  const GeodeticPoint origin = traj.sample(0).position;
  const Eigen::Vector3d origin_e = to_ecef(origin);
  const Eigen::Matrix3d R_n_e = R_e_n(origin.latitude_rad, origin.longitude_rad).transpose();
  for (std::int64_t k = first_k; k <= last_k; ++k) {
    const std::int64_t t = traj.start_ns() + static_cast<std::int64_t>(std::llround(static_cast<double>(k) * dt_ns));
    while (next_ins < traj.size() && traj.sample(next_ins).time_ns <= t + 200'000'000) {
      monitor.push_ins(traj.sample(next_ins++));
    }
    ++out.pulses;
    const double az = wrap_pi(az_step * static_cast<double>(k));
    if (truth.pose_at(t + latency_ns, pose, false) != PoseStatus::ok) {
      ++out.outside_trajectory;
      continue;
    }
    const auto hit = range_and_slope(geo, pose, az, ao.surface_height_m, latency_s);
    if (!hit) {
      ++out.missed;
      continue;
    }
    // The sea's roughness moves the surface point along the vertical: along the beam by
    // roughness / cos(incidence), cos(incidence) being the condition's range slope.
    double range = hit->first;
    if (ao.sea_elevation) {
      // A crest ahead of the level surface shortens the range by its height / cos(incidence).
      Observation obs = observation_at(pose, range, az, latency_s);
      const Eigen::Vector3d d_n = geo.offset(obs);
      const Eigen::Vector3d ins_n = R_n_e * (to_ecef(pose.position) - origin_e);
      const double zeta = ao.sea_elevation(ins_n.x() + d_n.x(), ins_n.y() + d_n.y(),
                                           static_cast<double>(t - traj.start_ns()) * 1e-9);
      range -= zeta / hit->second;
    }
    ReturnSample r;
    r.time_ns = t;
    r.range_m = range + ao.roughness_m * n01(rng) / hit->second + ao.sigma_range_m * n01(rng);
    r.scan_angle_rad = wrap_pi(az + ao.sigma_scan_angle_rad * n01(rng));
    r.flags = kFlagWaterSurface;
    monitor.push_return(r);
    if ((k & 1023) == 0) {
      take(monitor.poll());
      if (progress && t - last_progress_ns > 1'000'000'000) {
        progress(static_cast<double>(t - t0) / static_cast<double>(t1 - t0));
        last_progress_ns = t;
      }
    }
  }
  while (next_ins < traj.size()) monitor.push_ins(traj.sample(next_ins++));
  take(monitor.poll());
  take(monitor.finish());
  if (progress) progress(1.0);
  return out;
}

}  // namespace calmon
