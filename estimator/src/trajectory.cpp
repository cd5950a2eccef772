#include "calmon/trajectory.hpp"

#include "calmon/rotation.hpp"

#include <Eigen/Geometry>

#include <algorithm>

namespace calmon {

Trajectory::Trajectory(std::vector<InsSample> samples, std::int64_t max_gap_ns,
                       std::int64_t rate_baseline_ns)
    : samples_(std::move(samples)), max_gap_ns_(max_gap_ns) {
  std::stable_sort(samples_.begin(), samples_.end(),
                   [](const InsSample& a, const InsSample& b) { return a.time_ns < b.time_ns; });
  const auto last = std::unique(samples_.begin(), samples_.end(),
                                [](const InsSample& a, const InsSample& b) {
                                  return a.time_ns == b.time_ns;
                                });
  duplicates_dropped_ = static_cast<std::size_t>(samples_.end() - last);
  samples_.erase(last, samples_.end());
  ecef_.reserve(samples_.size());
  R_n_b_.reserve(samples_.size());
  for (const auto& s : samples_) {
    ecef_.push_back(to_ecef(s.position));
    R_n_b_.push_back(euler_zyx(s.roll_rad, s.pitch_rad, s.heading_rad));
  }
  const std::size_t n = samples_.size();
  run_first_.resize(n);
  run_last_.resize(n);
  for (std::size_t i = 0; i < n; ++i) {
    const bool joined = i > 0 && samples_[i].time_ns - samples_[i - 1].time_ns <= max_gap_ns_;
    run_first_[i] = joined ? run_first_[i - 1] : i;
  }
  for (std::size_t i = n; i-- > 0;) {
    const bool joined = i + 1 < n && samples_[i + 1].time_ns - samples_[i].time_ns <= max_gap_ns_;
    run_last_[i] = joined ? run_last_[i + 1] : i;
  }
  if (n >= 2) {
    std::vector<std::int64_t> steps(n - 1);
    for (std::size_t i = 0; i + 1 < n; ++i) steps[i] = samples_[i + 1].time_ns - samples_[i].time_ns;
    std::nth_element(steps.begin(), steps.begin() + static_cast<std::ptrdiff_t>(steps.size() / 2),
                     steps.end());
    const std::int64_t step = std::max<std::int64_t>(steps[steps.size() / 2], 1);
    rate_half_width_ = std::max<std::size_t>(1, static_cast<std::size_t>(rate_baseline_ns / (2 * step)));
  }
}

PoseStatus Trajectory::pose_at(std::int64_t t, InterpolatedPose& out) const {
  if (samples_.size() < 2 || t < samples_.front().time_ns || t > samples_.back().time_ns) {
    return PoseStatus::outside_coverage;
  }
  auto it = std::upper_bound(samples_.begin(), samples_.end(), t,
                             [](std::int64_t v, const InsSample& s) { return v < s.time_ns; });
  std::size_t k1 = static_cast<std::size_t>(it - samples_.begin());
  if (k1 >= samples_.size()) k1 = samples_.size() - 1;
  const std::size_t k0 = k1 - 1;
  const InsSample& a = samples_[k0];
  const InsSample& b = samples_[k1];
  const std::int64_t span_ns = b.time_ns - a.time_ns;
  if (span_ns > max_gap_ns_) return PoseStatus::in_gap;

  const double f = static_cast<double>(t - a.time_ns) / static_cast<double>(span_ns);
  const Eigen::Vector3d p_e = ecef_[k0] + f * (ecef_[k1] - ecef_[k0]);
  out.position = from_ecef(p_e);

  // Geodesic on SO(3); the n frames of the two solutions differ by well under a microradian.
  const Eigen::Matrix3d R_a_b = R_n_b_[k0].transpose() * R_n_b_[k1];
  const Eigen::Vector3d phi_b = so3_log(R_a_b);
  out.R_n_b = R_n_b_[k0] * Eigen::AngleAxisd(f * phi_b.norm(), phi_b.norm() > 0 ? phi_b.normalized()
                                                                                : Eigen::Vector3d::UnitX())
                               .toRotationMatrix();
  const Eigen::Vector3d angles = euler_zyx_angles(out.R_n_b);
  out.roll_rad = angles.x();
  out.pitch_rad = angles.y();
  out.heading_rad = angles.z();
  const std::size_t i0 = std::max(run_first_[k0], k0 >= rate_half_width_ ? k0 - rate_half_width_ : 0);
  const std::size_t i1 = std::min(run_last_[k1], k1 + rate_half_width_);
  const double rate_dt_s = static_cast<double>(samples_[i1].time_ns - samples_[i0].time_ns) * 1e-9;
  out.omega_b_radps = so3_log(R_n_b_[i0].transpose() * R_n_b_[i1]) / rate_dt_s;
  out.v_n_mps = R_e_n(out.position.latitude_rad, out.position.longitude_rad).transpose() *
                (ecef_[i1] - ecef_[i0]) / rate_dt_s;
  out.sigma_attitude_rad = (1.0 - f) * a.sigma_attitude_rad + f * b.sigma_attitude_rad;
  out.sigma_position_m = (1.0 - f) * a.sigma_position_m + f * b.sigma_position_m;
  return PoseStatus::ok;
}

std::optional<InterpolatedPose> Trajectory::pose_at(std::int64_t t) const {
  InterpolatedPose p;
  if (pose_at(t, p) != PoseStatus::ok) return std::nullopt;
  return p;
}

}  // namespace calmon
