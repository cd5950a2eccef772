#include "calmon/sound_speed.hpp"

#include "calmon/rotation.hpp"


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

std::size_t refract_beams(const SensorModel& fan, const Trajectory& trajectory, const ParamVector& x,
                          const SoundSpeedProfile& svp, double draft_m, std::span<const double> twtt_s,
                          std::vector<ReturnSample>& beams, double steering_error_mps) {
  std::size_t refused = 0;
  const double c_transducer = svp.speed_at(draft_m);
  const Eigen::Matrix3d R_b_s =
      euler_zyx(x[index(Param::boresight_roll)], x[index(Param::boresight_pitch)], x[index(Param::boresight_yaw)]);
  const BeamTerms terms = fan.terms(x[index(Param::scan_azimuth_offset)], x[index(Param::nadir_angle_offset)]);
  const auto latency_ns = static_cast<std::int64_t>(std::llround(x[index(Param::time_latency)] * 1e9));
  InterpolatedPose pose;
  for (std::size_t i = 0; i < beams.size() && i < twtt_s.size(); ++i) {
    ReturnSample& r = beams[i];
    const double t = twtt_s[i];
    auto refuse = [&] {
      r.range_m = 0.0;
      ++refused;
    };
    if (!(t > 0.0) || !std::isfinite(t) || trajectory.pose_at(r.time_ns + latency_ns, pose, false) != PoseStatus::ok) {
      refuse();
      continue;
    }
    const Eigen::Matrix3d R = pose.R_n_b * R_b_s;
    auto depression = [&](double beta) {
      const Eigen::Vector3d d = R * fan.beam(beta, terms).u_s;
      return std::acos(std::clamp(d.z(), -1.0, 1.0));
    };
    if (steering_error_mps != 0.0) r.scan_angle_rad = steered_beam_angle(r.scan_angle_rad, c_transducer, steering_error_mps);
    if (!std::isfinite(r.scan_angle_rad)) {
      r.scan_angle_rad = 0.0;
      refuse();
      continue;
    }
    const double launch = depression(r.scan_angle_rad);
    const auto eq = launch < 1.5707963267948966 ? equivalent_beam(svp, draft_m, launch, 0.5 * t) : std::nullopt;
    if (!eq) {
      refuse();
      continue;
    }
    // The beam angle whose straight beam leaves at the equivalent angle from the vertical
    // (secant iterations; the angle from the vertical is monotonic in the beam angle on each side).
    const double target = launch + eq->angle_change_rad;
    double b0 = r.scan_angle_rad, f0 = launch - target;
    double b1 = r.scan_angle_rad + (r.scan_angle_rad >= 0 ? 1e-4 : -1e-4), f1 = depression(b1) - target;
    for (int it = 0; it < 20 && std::abs(f1) > 1e-13 && f1 != f0; ++it) {
      const double b2 = b1 - f1 * (b1 - b0) / (f1 - f0);
      b0 = b1;
      f0 = f1;
      b1 = b2;
      f1 = depression(b1) - target;
    }
    r.range_m = eq->range_m;
    r.scan_angle_rad = std::abs(eq->angle_change_rad) < 1e-15 ? r.scan_angle_rad : b1;
  }
  return refused;
}

double steered_beam_angle(double reported_rad, double c_transducer_mps, double steering_error_mps) {
  const double s = std::sin(reported_rad) * c_transducer_mps / (c_transducer_mps + steering_error_mps);
  return std::abs(s) <= 1.0 ? std::asin(s) : std::numeric_limits<double>::quiet_NaN();
}

AdjustmentResult calibrate_refracted(const SensorModel& fan, const Trajectory& trajectory,
                                     std::span<const ReturnSample> beams, std::span<const double> twtt_s,
                                     const SoundSpeedProfile& svp, double draft_m,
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

}  // namespace calmon
