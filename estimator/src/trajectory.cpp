#include "calmon/trajectory.hpp"

#include "calmon/rotation.hpp"

#include <Eigen/Geometry>

#include <algorithm>
#include <cmath>

namespace calmon {

const char* ins_sample_problem(const InsSample& s) {
  constexpr double kPi = 3.141592653589793;
  auto finite = [](std::initializer_list<double> v) {
    for (double x : v) {
      if (!std::isfinite(x)) return false;
    }
    return true;
  };
  if (s.time_ns > kMaxAbsTimeNs || s.time_ns < -kMaxAbsTimeNs) return "time beyond +-4e18 ns (126 years from the GPS epoch)";
  if (!finite({s.position.latitude_rad, s.position.longitude_rad, s.position.height_m, s.roll_rad, s.pitch_rad,
               s.heading_rad})) {
    return "non-finite position or attitude";
  }
  if (std::abs(s.position.latitude_rad) > kPi / 2) return "latitude beyond +-90 degrees";
  if (std::abs(s.position.longitude_rad) > 2 * kPi) return "longitude beyond +-360 degrees";
  if (s.position.height_m < -1e4 || s.position.height_m > 1e5) return "height outside -10 km to +100 km";
  if (std::abs(s.roll_rad) > kPi) return "roll beyond +-180 degrees";
  if (std::abs(s.pitch_rad) > kPi / 2) return "pitch beyond +-90 degrees";
  if (std::abs(s.heading_rad) > 4 * kPi) return "heading beyond +-720 degrees";
  for (int i = 0; i < 3; ++i) {
    const double a = s.sigma_attitude_rad[i], p = s.sigma_position_m[i];
    if (!std::isfinite(a) || a < 0 || a > 10.0) return "attitude sigma not in [0, 10 rad]";
    if (!std::isfinite(p) || p < 0 || p > 1e4) return "position sigma not in [0, 10 km]";
  }
  return nullptr;
}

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
  ++generation_;
  return InsertStatus::ok;
}

void Trajectory::discard_before(std::int64_t t) {
  const std::int64_t keep_from = t - rate_baseline_ns_ / 2 - max_gap_ns_;
  while (nodes_.size() > 2 && nodes_[1].sample.time_ns < keep_from) nodes_.pop_front();
  if (!nodes_.empty()) horizon_ns_ = std::max(horizon_ns_, nodes_.front().sample.time_ns);
}

bool Trajectory::fill_interval(std::int64_t t, Interval& iv, PoseStatus& status) const {
  if (nodes_.size() < 2 || t < nodes_.front().sample.time_ns || t > nodes_.back().sample.time_ns) {
    status = PoseStatus::outside_coverage;
    return false;
  }
  auto it = std::upper_bound(nodes_.begin(), nodes_.end(), t, ByTime{});
  std::size_t k1 = static_cast<std::size_t>(it - nodes_.begin());
  if (k1 >= nodes_.size()) k1 = nodes_.size() - 1;
  const std::size_t k0 = k1 - 1;
  const Node& a = nodes_[k0];
  const Node& b = nodes_[k1];
  if (b.sample.time_ns - a.sample.time_ns > max_gap_ns_) {
    status = PoseStatus::in_gap;
    return false;
  }
  iv.t_a = a.sample.time_ns;
  iv.t_b = b.sample.time_ns;
  iv.generation = generation_;
  iv.a = a.sample.position;
  iv.b = b.sample.position;
  iv.dlon = wrap_pi(b.sample.position.longitude_rad - a.sample.position.longitude_rad);
  // The radii of curvature change by 1e-9 of themselves over an interval: taken at its start.
  const LocalRadii r0 = local_radii(iv.a.latitude_rad, 0.0);
  iv.meridian_m = r0.meridian_plus_h_m;
  iv.prime_vertical_m = r0.prime_vertical_plus_h_m;
  iv.R_a = a.R_n_b;
  // Geodesic on SO(3); the n frames of the two solutions differ by well under a microradian.
  iv.phi_b = so3_log(a.R_n_b.transpose() * b.R_n_b);
  // Rates over the baseline around the interval, stopping at gaps.
  const std::int64_t mid = (iv.t_a + iv.t_b) / 2;
  std::size_t i0 = k0, i1 = k1;
  const std::int64_t half = rate_baseline_ns_ / 2;
  while (i0 > 0 && mid - nodes_[i0 - 1].sample.time_ns <= half &&
         nodes_[i0].sample.time_ns - nodes_[i0 - 1].sample.time_ns <= max_gap_ns_) {
    --i0;
  }
  while (i1 + 1 < nodes_.size() && nodes_[i1 + 1].sample.time_ns - mid <= half &&
         nodes_[i1 + 1].sample.time_ns - nodes_[i1].sample.time_ns <= max_gap_ns_) {
    ++i1;
  }
  const double rate_dt_s = static_cast<double>(nodes_[i1].sample.time_ns - nodes_[i0].sample.time_ns) * 1e-9;
  iv.omega_b = so3_log(nodes_[i0].R_n_b.transpose() * nodes_[i1].R_n_b) / rate_dt_s;
  iv.v_n = R_e_n(iv.a.latitude_rad, iv.a.longitude_rad).transpose() * (nodes_[i1].ecef - nodes_[i0].ecef) / rate_dt_s;
  iv.sig_att_a = a.sample.sigma_attitude_rad;
  iv.sig_att_b = b.sample.sigma_attitude_rad;
  iv.sig_pos_a = a.sample.sigma_position_m;
  iv.sig_pos_b = b.sample.sigma_position_m;
  status = PoseStatus::ok;
  return true;
}

namespace {
// R_a * so3_exp((x, y, z)) in scalars: the INS interpolation's hot step. Through Eigen's
// temporaries (f * phi, then so3_exp's result) a vector stored in two pieces and read back in
// one made a store-forwarding stall that took most of pose_at's time, more still while the
// other core's writes kept the store buffer full (perf annotate).
inline void rotate_by_exp(const Eigen::Matrix3d& Ra, double x, double y, double z, Eigen::Matrix3d& out) {
  double e[9];
  so3_exp_columns(x, y, z, e);
  const double* r = Ra.data();
  double* o = out.data();
  // Written out, not as a loop over the columns: g++ vectorised that loop by storing the
  // entries one by one and loading them in pairs, the same stall again.
  o[0] = r[0] * e[0] + r[3] * e[1] + r[6] * e[2];
  o[1] = r[1] * e[0] + r[4] * e[1] + r[7] * e[2];
  o[2] = r[2] * e[0] + r[5] * e[1] + r[8] * e[2];
  o[3] = r[0] * e[3] + r[3] * e[4] + r[6] * e[5];
  o[4] = r[1] * e[3] + r[4] * e[4] + r[7] * e[5];
  o[5] = r[2] * e[3] + r[5] * e[4] + r[8] * e[5];
  o[6] = r[0] * e[6] + r[3] * e[7] + r[6] * e[8];
  o[7] = r[1] * e[6] + r[4] * e[7] + r[7] * e[8];
  o[8] = r[2] * e[6] + r[5] * e[7] + r[8] * e[8];
}
}  // namespace

PoseStatus Trajectory::pose_at(std::int64_t t, InterpolatedPose& out, bool with_angles) const {
  // The interval of the previous call serves while t stays in it and no insertion changed it
  // (appending and forgetting the past never change an existing interval).
  if (!(t >= cache_.t_a && t <= cache_.t_b && cache_.generation == generation_)) {
    PoseStatus st;
    if (!fill_interval(t, cache_, st)) {
      cache_.t_b = -1;
      cache_.t_a = 0;
      return st;
    }
  }
  const Interval& iv = cache_;
  const double f = static_cast<double>(t - iv.t_a) / static_cast<double>(iv.t_b - iv.t_a);
  out.position = {iv.a.latitude_rad + f * (iv.b.latitude_rad - iv.a.latitude_rad),
                  wrap_pi(iv.a.longitude_rad + f * iv.dlon),
                  iv.a.height_m + f * (iv.b.height_m - iv.a.height_m)};
  rotate_by_exp(iv.R_a, f * iv.phi_b.x(), f * iv.phi_b.y(), f * iv.phi_b.z(), out.R_n_b);
  if (with_angles) {
    const Eigen::Vector3d angles = euler_zyx_angles(out.R_n_b);
    out.roll_rad = angles.x();
    out.pitch_rad = angles.y();
    out.heading_rad = angles.z();
  }
  out.omega_b_radps = iv.omega_b;
  out.v_n_mps = iv.v_n;
  out.sigma_attitude_rad = (1.0 - f) * iv.sig_att_a + f * iv.sig_att_b;
  out.sigma_position_m = (1.0 - f) * iv.sig_pos_a + f * iv.sig_pos_b;
  const double m = iv.meridian_m + out.position.height_m, n = iv.prime_vertical_m + out.position.height_m;
  out.radii = {m, n, 1.0 / m, 1.0 / n};
  out.interval_start_ns = iv.t_a;
  out.interval_end_ns = iv.t_b;
  out.fraction = f;
  return PoseStatus::ok;
}

std::optional<InterpolatedPose> Trajectory::pose_at(std::int64_t t) const {
  InterpolatedPose p;
  if (pose_at(t, p) != PoseStatus::ok) return std::nullopt;
  return p;
}

}  // namespace calmon
