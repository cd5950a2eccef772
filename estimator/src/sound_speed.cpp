#include "calmon/sound_speed.hpp"

#include "calmon/normal_equations.hpp"
#include "calmon/rotation.hpp"

#include <Eigen/Cholesky>

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>

namespace calmon {

SoundSpeedProfile::SoundSpeedProfile(std::vector<SoundSpeedSample> samples) : samples_(std::move(samples)) {
  if (samples_.empty()) throw std::invalid_argument("sound-velocity profile: no samples");
  for (std::size_t i = 0; i < samples_.size(); ++i) {
    const auto& s = samples_[i];
    if (!std::isfinite(s.depth_m) || !std::isfinite(s.speed_mps) || !(s.speed_mps > 1000.0 && s.speed_mps < 2000.0)) {
      throw std::invalid_argument("sound-velocity profile: sample " + std::to_string(i + 1) +
                                  ": sound speed not in (1000, 2000) m/s or depth not finite");
    }
    if (i > 0 && !(s.depth_m > samples_[i - 1].depth_m)) {
      throw std::invalid_argument("sound-velocity profile: sample " + std::to_string(i + 1) + ": depths must increase");
    }
  }
}

SoundSpeedProfile SoundSpeedProfile::uniform(double speed_mps) { return SoundSpeedProfile({{0.0, speed_mps}}); }

double SoundSpeedProfile::speed_at(double z) const {
  if (z <= samples_.front().depth_m) return samples_.front().speed_mps;
  if (z >= samples_.back().depth_m) return samples_.back().speed_mps;
  const auto it = std::upper_bound(samples_.begin(), samples_.end(), z,
                                   [](double d, const SoundSpeedSample& s) { return d < s.depth_m; });
  const auto& b = *it;
  const auto& a = *(it - 1);
  return a.speed_mps + (b.speed_mps - a.speed_mps) * (z - a.depth_m) / (b.depth_m - a.depth_m);
}

bool SoundSpeedProfile::layer(double z1, double c1, double z2, double c2, double p, RayPoint& at) {
  const double s1 = p * c1, s2 = p * c2;
  if (s2 >= 1.0) return false;  // the ray turns before z2
  const double cos1 = std::sqrt(1.0 - s1 * s1), cos2 = std::sqrt(1.0 - s2 * s2);
  const double dz = z2 - z1;
  const double g = (c2 - c1) / dz;
  if (std::abs(g) < 1e-9) {
    at.horizontal_m += dz * s1 / cos1;
    at.time_s += dz / (c1 * cos1);
  } else if (p == 0.0) {
    at.time_s += std::log(c2 / c1) / g;  // vertical ray
  } else {
    at.horizontal_m += (cos1 - cos2) / (p * g);
    at.time_s += std::log((c2 * (1.0 + cos1)) / (c1 * (1.0 + cos2))) / g;
  }
  at.depth_m = z2;
  at.angle_rad = std::asin(std::min(s2, 1.0));
  return true;
}

std::optional<RayPoint> SoundSpeedProfile::trace_to_depth(double z0, double launch, double z_end) const {
  if (!(launch >= 0.0 && launch < 1.5707963267948966) || !(z_end > z0)) return std::nullopt;
  const double p = std::sin(launch) / speed_at(z0);
  RayPoint at{0.0, z0, 0.0, launch};
  double z = z0, c = speed_at(z0);
  for (const auto& s : samples_) {
    if (s.depth_m <= z) continue;
    const double zn = std::min(s.depth_m, z_end);
    const double cn = speed_at(zn);
    if (!layer(z, c, zn, cn, p, at)) return std::nullopt;
    z = zn;
    c = cn;
    if (z >= z_end) return at;
  }
  // Below the profile: uniform.
  if (!layer(z, c, z_end, c, p, at)) return std::nullopt;
  return at;
}

std::optional<RayPoint> SoundSpeedProfile::trace_for_time(double z0, double launch, double time_s) const {
  if (!(time_s > 0.0)) return std::nullopt;
  // Time grows with depth along a downgoing ray: find the depth by bisection on trace_to_depth,
  // bracketed by the straight ray at the slowest and fastest speeds of the profile.
  double c_min = samples_.front().speed_mps, c_max = c_min;
  for (const auto& s : samples_) {
    c_min = std::min(c_min, s.speed_mps);
    c_max = std::max(c_max, s.speed_mps);
  }
  double lo = z0, hi = z0 + c_max * time_s + 1.0;
  const auto at_hi = trace_to_depth(z0, launch, hi);
  if (!at_hi || at_hi->time_s < time_s) return std::nullopt;  // turned, or never gets that far
  for (int it = 0; it < 200 && hi - lo > 1e-7; ++it) {
    const double mid = 0.5 * (lo + hi);
    const auto at = trace_to_depth(z0, launch, mid);
    if (!at) return std::nullopt;
    (at->time_s < time_s ? lo : hi) = mid;
  }
  return trace_to_depth(z0, launch, 0.5 * (lo + hi));
}

std::optional<EquivalentBeam> equivalent_beam(const SoundSpeedProfile& svp, double transducer_depth_m,
                                              double launch_rad, double one_way_time_s) {
  const auto at = svp.trace_for_time(transducer_depth_m, launch_rad, one_way_time_s);
  if (!at) return std::nullopt;
  const double dz = at->depth_m - transducer_depth_m;
  EquivalentBeam b;
  b.range_m = std::hypot(at->horizontal_m, dz);
  b.angle_change_rad = std::atan2(at->horizontal_m, dz) - launch_rad;
  return b;
}

std::string_view to_string(CastSelection s) {
  return s == CastSelection::nearest_in_time ? "nearest" : "previous";
}

std::optional<CastSelection> cast_selection_from(std::string_view text) {
  if (text == "previous") return CastSelection::previous_in_time;
  if (text == "nearest") return CastSelection::nearest_in_time;
  return std::nullopt;
}

SoundSpeedCasts::SoundSpeedCasts(SoundSpeedProfile single) { casts_.push_back({0, std::move(single), {}}); }

SoundSpeedCasts::SoundSpeedCasts(std::vector<SoundSpeedCast> casts, CastSelection selection)
    : casts_(std::move(casts)), selection_(selection) {
  if (casts_.empty()) throw std::invalid_argument("no sound-speed casts");
  std::stable_sort(casts_.begin(), casts_.end(), [](const auto& a, const auto& b) { return a.time_ns < b.time_ns; });
  for (std::size_t k = 1; k < casts_.size(); ++k) {
    if (casts_[k].time_ns == casts_[k - 1].time_ns) throw std::invalid_argument("two sound-speed casts at the same time");
  }
}

std::size_t SoundSpeedCasts::index_at(std::int64_t t_ns) const {
  if (casts_.size() == 1) return 0;
  // The first cast after t.
  const auto after = std::upper_bound(casts_.begin(), casts_.end(), t_ns,
                                      [](std::int64_t t, const SoundSpeedCast& c) { return t < c.time_ns; });
  if (after == casts_.begin()) return 0;  // before every cast: the first
  const auto k = static_cast<std::size_t>(after - casts_.begin()) - 1;  // the newest at or before t
  if (selection_ == CastSelection::previous_in_time || after == casts_.end()) return k;
  // Nearest: the later one only when strictly nearer (differences of int64 times within +-9e18).
  return after->time_ns - t_ns < t_ns - casts_[k].time_ns ? k + 1 : k;
}

std::size_t refract_beams(const SensorModel& fan, const Trajectory& trajectory, const ParamVector& x,
                          const SoundSpeedCasts& casts, double draft_m, std::span<const double> twtt_s,
                          std::vector<ReturnSample>& beams, double steering_error_mps) {
  std::size_t refused = 0;
  const Eigen::Matrix3d R_b_s =
      euler_zyx(x[index(Param::boresight_roll)], x[index(Param::boresight_pitch)], x[index(Param::boresight_yaw)]);
  const BeamTerms terms = fan.terms(x[index(Param::scan_azimuth_offset)], x[index(Param::nadir_angle_offset)]);
  const auto latency_ns = static_cast<std::int64_t>(std::llround(x[index(Param::time_latency)] * 1e9));
  InterpolatedPose pose;
  for (std::size_t i = 0; i < beams.size() && i < twtt_s.size(); ++i) {
    ReturnSample& r = beams[i];
    const double t = twtt_s[i];
    const SoundSpeedProfile& svp = casts.at(r.time_ns);
    auto refuse = [&] {
      r.range_m = 0.0;
      ++refused;
    };
    if (!(t > 0.0) || !std::isfinite(t) || trajectory.pose_at(r.time_ns + latency_ns, pose, false) != PoseStatus::ok) {
      refuse();
      continue;
    }
    if (steering_error_mps != 0.0) {
      r.scan_angle_rad = steered_beam_angle(r.scan_angle_rad, svp.speed_at(draft_m), steering_error_mps);
    }
    if (!std::isfinite(r.scan_angle_rad)) {
      r.scan_angle_rad = 0.0;
      refuse();
      continue;
    }
    // The fan's beams in n: d(b) = R [0, sin b, cos b] with b = beta + offset, so the cosine of a
    // beam's angle from the vertical is d_z(b) = A cos(b - phi), A = hypot(R_zy, R_zz),
    // phi = atan2(R_zy, R_zz): phi is the fan's most vertical beam, and the beam at a given angle
    // from the vertical on the launch's side of it is phi +- acos(cos(angle) / A), in closed form.
    // (A secant search on acos(d_z) diverged or found the mirror beam for beams within a few
    // degrees of phi, where acos(d_z) has its kink: 0.9 % of the seed's beams.)
    const Eigen::Matrix3d R = pose.R_n_b * R_b_s;
    const double r_zy = R(2, 1), r_zz = R(2, 2);
    const double A = std::hypot(r_zy, r_zz), phi = std::atan2(r_zy, r_zz);
    const double b_launch = r.scan_angle_rad + terms.angle_offset_rad;
    const double cos_launch = std::clamp(fan.beam(r.scan_angle_rad, terms).u_s.dot(R.row(2).transpose()), -1.0, 1.0);
    const double launch = std::acos(cos_launch);
    const auto eq = launch < 1.5707963267948966 ? equivalent_beam(svp, draft_m, launch, 0.5 * t) : std::nullopt;
    if (!eq || !(A > 0.0)) {
      refuse();
      continue;
    }
    // A ray near the fan's most vertical beam may bend to an angle from the vertical that no beam
    // of the fan reaches (with a pitched fan, none is vertical): then the most vertical beam, with
    // the range that puts its end at the ray's depth. Over a level floor the depth is what the
    // misclosure sees; the end point moves horizontally by depth (tan(acos A) - tan(target)),
    // centimetres.
    const double target = launch + eq->angle_change_rad;
    const double side = wrap_pi(b_launch - phi) >= 0.0 ? 1.0 : -1.0;
    const double c_target = std::cos(target);
    const bool reachable = c_target <= A;
    const double b_eq = reachable ? phi + side * std::acos(std::max(c_target / A, -1.0)) : phi;
    r.range_m = reachable ? eq->range_m : eq->range_m * c_target / A;
    if (std::abs(eq->angle_change_rad) >= 1e-15) r.scan_angle_rad += wrap_pi(b_eq - b_launch);
  }
  return refused;
}

double steered_beam_angle(double reported_rad, double c_transducer_mps, double steering_error_mps) {
  const double s = std::sin(reported_rad) * c_transducer_mps / (c_transducer_mps + steering_error_mps);
  return std::abs(s) <= 1.0 ? std::asin(s) : std::numeric_limits<double>::quiet_NaN();
}

AdjustmentResult calibrate_refracted(const SensorModel& fan, const Trajectory& trajectory,
                                     std::span<const ReturnSample> beams, std::span<const double> twtt_s,
                                     const SoundSpeedCasts& svp, double draft_m,
                                     const PreparationOptions& preparation, const AdjustmentOptions& options,
                                     double steering_error_mps, PreparedData* prepared) {
  ParamVector at = options.initial;
  AdjustmentResult r;
  for (int round = 0; round < 3; ++round) {
    std::vector<ReturnSample> refracted(beams.begin(), beams.end());
    refract_beams(fan, trajectory, at, svp, draft_m, twtt_s, refracted, steering_error_mps);
    r = calibrate_batch(fan, trajectory, refracted, preparation, options, prepared);
    bool moved = false;
    for (Param p : r.estimated) {
      moved = moved || std::abs(r.estimate[index(p)] - at[index(p)]) > 0.01 * std::max(r.sigma[index(p)], 1e-12);
    }
    if (!moved || (r.status != AdjustmentStatus::ok && r.status != AdjustmentStatus::not_converged)) break;
    at = r.estimate;
  }
  return r;
}

SteeringFit fit_steering_error(const SensorModel& fan, const Trajectory& trajectory,
                               std::span<const ReturnSample> beams, std::span<const double> twtt_s,
                               const SoundSpeedCasts& svp, double draft_m,
                               const PreparationOptions& preparation, const AdjustmentOptions& options,
                               double start_mps, double max_sigma_mps, PreparedData* prepared) {
  SteeringFit fit;
  fit.error_mps = start_mps;
  struct Point {
    double e;
    AdjustmentResult r;
  };
  auto run = [&](double e) {
    ++fit.adjustments;
    return calibrate_refracted(fan, trajectory, beams, twtt_s, svp, draft_m, preparation, options, e, prepared);
  };
  auto usable = [](const AdjustmentResult& r) {
    return r.status == AdjustmentStatus::ok || r.status == AdjustmentStatus::not_converged;
  };
  auto profile = [&](double centre, double step, int half) {
    std::vector<Point> pts;
    for (int k = -half; k <= half; ++k) {
      AdjustmentResult r = run(centre + step * k);
      if (usable(r)) pts.push_back({centre + step * k, std::move(r)});
    }
    return pts;
  };
  // Least squares y = c0 + c1 (e - centre) + c2 (e - centre)^2 over the points.
  auto quadratic = [](const std::vector<Point>& pts, double centre, auto&& value) {
    Eigen::Matrix3d N = Eigen::Matrix3d::Zero();
    Eigen::Vector3d b = Eigen::Vector3d::Zero();
    for (const auto& p : pts) {
      const double d = p.e - centre;
      const Eigen::Vector3d a(1.0, d, d * d);
      N += a * a.transpose();
      b += a * value(p.r);
    }
    return Eigen::Vector3d(N.ldlt().solve(b));
  };
  auto cost = [](const AdjustmentResult& r) { return r.weighted_cost; };
  // Not decided: the calibration at the start value (the coarse profile's middle point when it
  // was usable, so no adjustment is run twice).
  std::vector<Point> coarse;
  auto nominal = [&] {
    const auto it = std::find_if(coarse.begin(), coarse.end(), [&](const Point& p) { return p.e == start_mps; });
    fit.result = it != coarse.end() ? it->r : run(start_mps);
    return fit;
  };
  // Coarse: five points 2 m/s apart. Fine: seven points four (coarse) sigmas apart around the
  // coarse vertex, so the profile changes by tens of units of cost across them: a return that the
  // gate takes or leaves moves the cost by at most gate^2 = 16 and the least-squares parabola
  // averages that over the seven.
  coarse = profile(start_mps, 2.0, 2);
  if (coarse.size() < 4) return nominal();
  const Eigen::Vector3d q1 = quadratic(coarse, start_mps, cost);
  if (!(q1[2] > 0.0)) return nominal();  // no minimum: these pings do not decide the steering
  const double v1 = start_mps + std::clamp(-q1[1] / (2.0 * q1[2]), -10.0, 10.0);
  const double sigma1 = std::sqrt(std::max(1.0, coarse[coarse.size() / 2].r.sigma0_squared) / q1[2]);
  const double step = std::clamp(4.0 * sigma1, 0.1, 2.0);
  const std::vector<Point> fine = profile(v1, step, 3);
  if (fine.size() < 5) return nominal();
  const Eigen::Vector3d q2 = quadratic(fine, v1, cost);
  if (!(q2[2] > 0.0)) return nominal();
  const double vertex = v1 - q2[1] / (2.0 * q2[2]);
  const double s0 = std::max(1.0, fine[fine.size() / 2].r.sigma0_squared);
  fit.sigma_mps = std::sqrt(s0 / q2[2]);  // cost = c0 + q2 (e - vertex)^2: Delta cost = 1 at q2 sigma^2 = 1
  if (!(fit.sigma_mps <= max_sigma_mps) || std::abs(vertex - v1) > 3.0 * step) return nominal();
  AdjustmentResult r = run(vertex);
  if (!usable(r)) return nominal();
  fit.observable = true;
  fit.error_mps = vertex;
  const auto n = static_cast<Eigen::Index>(r.estimated.size());
  Eigen::VectorXd slope(n);
  for (Eigen::Index j = 0; j < n; ++j) {
    const int i = index(r.estimated[static_cast<std::size_t>(j)]);
    slope[j] = quadratic(fine, v1, [i](const AdjustmentResult& q) { return q.estimate[i]; })[1];
  }
  const Eigen::MatrixXd share = slope * slope.transpose() * (fit.sigma_mps * fit.sigma_mps);
  r.covariance += share;
  const bool formal = r.covariance_formal.rows() == n;
  if (formal) r.covariance_formal += share;
  for (Eigen::Index j = 0; j < n; ++j) {
    const int i = index(r.estimated[static_cast<std::size_t>(j)]);
    r.sigma[i] = std::sqrt(r.covariance(j, j));
    if (formal) r.sigma_formal[i] = std::sqrt(r.covariance_formal(j, j));
  }
  r.correlation = correlation_of(r.covariance);
  fit.result = std::move(r);
  return fit;
}

}  // namespace calmon
