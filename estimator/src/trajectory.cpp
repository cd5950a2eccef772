#include "calmon/trajectory.hpp"

#include "calmon/rotation.hpp"

#include <Eigen/Geometry>

#include <algorithm>

namespace calmon {
namespace {
struct ByTime {
  template <class Node>
  bool operator()(const Node& n, std::int64_t t) const { return n.sample.time_ns < t; }
  template <class Node>
  bool operator()(std::int64_t t, const Node& n) const { return t < n.sample.time_ns; }
};
}  // namespace

Trajectory::Node Trajectory::make_node(const InsSample& s) {
  return {s, to_ecef(s.position), euler_zyx(s.roll_rad, s.pitch_rad, s.heading_rad)};
}

Trajectory::Trajectory(std::int64_t max_gap_ns, std::int64_t rate_baseline_ns)
    : max_gap_ns_(max_gap_ns), rate_baseline_ns_(rate_baseline_ns) {}

Trajectory::Trajectory(std::vector<InsSample> samples, std::int64_t max_gap_ns,
                       std::int64_t rate_baseline_ns)
    : Trajectory(max_gap_ns, rate_baseline_ns) {
  std::stable_sort(samples.begin(), samples.end(),
                   [](const InsSample& a, const InsSample& b) { return a.time_ns < b.time_ns; });
  for (const auto& s : samples) {
    if (!nodes_.empty() && nodes_.back().sample.time_ns == s.time_ns) {
      ++duplicates_dropped_;
      continue;
    }
    nodes_.push_back(make_node(s));
  }
}

InsertStatus Trajectory::insert(const InsSample& s) {
  if (nodes_.empty() || s.time_ns > nodes_.back().sample.time_ns) {
    nodes_.push_back(make_node(s));
    return InsertStatus::ok;
  }
  if (s.time_ns < horizon_ns_) return InsertStatus::too_old;
  const auto it = std::lower_bound(nodes_.begin(), nodes_.end(), s.time_ns, ByTime{});
  if (it != nodes_.end() && it->sample.time_ns == s.time_ns) {
    ++duplicates_dropped_;
    return InsertStatus::duplicate;
  }
  nodes_.insert(it, make_node(s));
  return InsertStatus::ok;
}

void Trajectory::discard_before(std::int64_t t) {
  const std::int64_t keep_from = t - rate_baseline_ns_ / 2 - max_gap_ns_;
  while (nodes_.size() > 2 && nodes_[1].sample.time_ns < keep_from) nodes_.pop_front();
  if (!nodes_.empty()) horizon_ns_ = std::max(horizon_ns_, nodes_.front().sample.time_ns);
}

PoseStatus Trajectory::pose_at(std::int64_t t, InterpolatedPose& out) const {
  if (nodes_.size() < 2 || t < nodes_.front().sample.time_ns || t > nodes_.back().sample.time_ns) {
    return PoseStatus::outside_coverage;
  }
  auto it = std::upper_bound(nodes_.begin(), nodes_.end(), t, ByTime{});
  std::size_t k1 = static_cast<std::size_t>(it - nodes_.begin());
  if (k1 >= nodes_.size()) k1 = nodes_.size() - 1;
  const std::size_t k0 = k1 - 1;
  const Node& a = nodes_[k0];
  const Node& b = nodes_[k1];
  const std::int64_t span_ns = b.sample.time_ns - a.sample.time_ns;
  if (span_ns > max_gap_ns_) return PoseStatus::in_gap;

  const double f = static_cast<double>(t - a.sample.time_ns) / static_cast<double>(span_ns);
  const Eigen::Vector3d p_e = a.ecef + f * (b.ecef - a.ecef);
  out.position = from_ecef(p_e);

  // Geodesic on SO(3); the n frames of the two solutions differ by well under a microradian.
  const Eigen::Vector3d phi_b = so3_log(a.R_n_b.transpose() * b.R_n_b);
  const double angle = phi_b.norm();
  out.R_n_b = angle > 0 ? Eigen::Matrix3d(a.R_n_b * Eigen::AngleAxisd(f * angle, phi_b / angle).toRotationMatrix())
                        : a.R_n_b;
  const Eigen::Vector3d angles = euler_zyx_angles(out.R_n_b);
  out.roll_rad = angles.x();
  out.pitch_rad = angles.y();
  out.heading_rad = angles.z();

  // Rates over the baseline around t, stopping at gaps.
  std::size_t i0 = k0, i1 = k1;
  const std::int64_t half = rate_baseline_ns_ / 2;
  while (i0 > 0 && t - nodes_[i0 - 1].sample.time_ns <= half &&
         nodes_[i0].sample.time_ns - nodes_[i0 - 1].sample.time_ns <= max_gap_ns_) {
    --i0;
  }
  while (i1 + 1 < nodes_.size() && nodes_[i1 + 1].sample.time_ns - t <= half &&
         nodes_[i1 + 1].sample.time_ns - nodes_[i1].sample.time_ns <= max_gap_ns_) {
    ++i1;
  }
  const double rate_dt_s = static_cast<double>(nodes_[i1].sample.time_ns - nodes_[i0].sample.time_ns) * 1e-9;
  out.omega_b_radps = so3_log(nodes_[i0].R_n_b.transpose() * nodes_[i1].R_n_b) / rate_dt_s;
  out.v_n_mps = R_e_n(out.position.latitude_rad, out.position.longitude_rad).transpose() *
                (nodes_[i1].ecef - nodes_[i0].ecef) / rate_dt_s;
  out.sigma_attitude_rad = (1.0 - f) * a.sample.sigma_attitude_rad + f * b.sample.sigma_attitude_rad;
  out.sigma_position_m = (1.0 - f) * a.sample.sigma_position_m + f * b.sample.sigma_position_m;
  return PoseStatus::ok;
}

std::optional<InterpolatedPose> Trajectory::pose_at(std::int64_t t) const {
  InterpolatedPose p;
  if (pose_at(t, p) != PoseStatus::ok) return std::nullopt;
  return p;
}

}  // namespace calmon
