#include "calmon/window.hpp"

#include <Eigen/Eigenvalues>

#include <algorithm>
#include <cmath>

namespace calmon {
namespace {

double median_of(std::vector<float> v) {
  if (v.empty()) return 0.0;
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(v.size() / 2), v.end());
  return static_cast<double>(v[v.size() / 2]);
}

// Variance of the mean over T of a first-order Gauss-Markov process of unit variance and
// correlation time tau.
double markov_mean_variance(double T, double tau) {
  if (!(T > 0) || !(tau > 0)) return 1.0;
  const double r = T / tau;
  return r < 1e-6 ? 1.0 : 2.0 * (r - 1.0 + std::exp(-r)) / (r * r);
}

}  // namespace

std::string_view to_string(BlockStatus s) {
  switch (s) {
    case BlockStatus::used:
      return "used";
    case BlockStatus::too_few_returns:
      return "too_few_returns";
    case BlockStatus::too_many_outliers:
      return "too_many_outliers";
    case BlockStatus::rough_surface:
      return "rough_surface";
    case BlockStatus::surface_undetermined:
      return "surface_undetermined";
  }
  return "unknown";
}

bool WindowEstimate::observable(Param p) const {
  return std::none_of(unobservable.begin(), unobservable.end(),
                      [p](const UnobservableParam& u) { return u.param == p; });
}

std::string_view manoeuvre_advice(Param p) {
  switch (p) {
    case Param::boresight_roll:
      return "fly reciprocal headings or bank the aircraft; over the sea keep the tilt prior tight";
    case Param::boresight_pitch:
      return "any line with a few degrees of pitch change";
    case Param::boresight_yaw:
      return "roll or pitch the aircraft by a few degrees; a level straight line cannot decide yaw";
    case Param::lever_arm_x:
    case Param::lever_arm_y:
      return "roll and pitch excursions of several degrees";
    case Param::lever_arm_z:
      return "large attitude changes (steep banks or pitch-ups)";
    case Param::range_bias:
    case Param::nadir_angle_offset:
      return "lines at two different altitudes";
    case Param::scan_azimuth_offset:
      return "not separable from boresight_yaw while boresight roll and pitch are small: fix one";
    case Param::ins_vessel_roll:
    case Param::ins_vessel_pitch:
    case Param::ins_vessel_yaw:
      return "not separable from an estimated lever arm: fix the lever arm to the survey";
    case Param::time_latency:
      return "brisk roll oscillations (rates of several degrees per second)";
  }
  return "";
}

WindowedEstimator::WindowedEstimator(const SensorModel& sensor, WindowOptions options)
    : sensor_(sensor),
      opt_(std::move(options)),
      sel_(select(opt_.adjustment.estimate, sensor)),
      x_lin_(opt_.adjustment.initial),
      last_estimate_(opt_.adjustment.initial) {}

void WindowedEstimator::set_reference(const ParamVector& value, const ParamVector& sigma) {
  opt_.adjustment.initial = value;
  opt_.adjustment.prior_sigma = sigma;
  for (int i = 0; i < kNumParams; ++i) {
    if (!sel_.needed[static_cast<std::size_t>(i)]) x_lin_[i] = value[i];
  }
}

std::size_t WindowedEstimator::stored_bytes() const {
  return blocks_.size() * sizeof(StoredBlock) + excluded_.size() * sizeof(BlockReport) +
         cur_.provisional.capacity() * sizeof(Observation) +
         sizeof(*this);
}

std::optional<BlockReport> WindowedEstimator::add(const Observation& obs, std::int64_t block) {
  std::optional<BlockReport> closed;
  if (cur_.open && block != cur_.block) closed = finish_block();
  if (!cur_.open) {
    cur_.open = true;
    cur_.block = block;
    cur_.surface_set = false;
    cur_.provisional.clear();
    cur_.provisional.reserve(opt_.provisional_returns);
    cur_.normals.reset(sel_.n(), true);
    cur_.sum_range = 0.0;
    cur_.start_ns = obs.time_ns;
    cur_.x_lin = x_lin_;
    cur_.geo.emplace(sensor_, cur_.x_lin);
  }
  cur_.end_ns = obs.time_ns;
  if (!cur_.surface_set) {
    cur_.provisional.push_back(obs);
    if (cur_.provisional.size() >= opt_.provisional_returns) set_provisional_surface();
  } else {
    accumulate(obs);
  }
  return closed;
}

void WindowedEstimator::set_provisional_surface() {
  const Geolocator& geo = *cur_.geo;
  std::vector<float> heights;
  heights.reserve(cur_.provisional.size());
  Condition c;
  for (const auto& o : cur_.provisional) {
    geo.condition(o, SurfaceSegment{}, sel_.needed, c, false);
    heights.push_back(static_cast<float>(c.point_height_m));
  }
  // Median in double around a float sample: re-centre to keep the precision of the heights.
  const double h0 = median_of(heights);
  std::vector<float> z;
  z.reserve(cur_.provisional.size());
  for (const auto& o : cur_.provisional) {
    linearise_return(geo, o, {h0, 0.0, 0.0}, sel_, opt_.adjustment, lr_);
    z.push_back(static_cast<float>(lr_.condition.misclosure_m));
  }
  cur_.surface = {h0 + median_of(z), 0.0, 0.0};
  std::vector<float> az;
  for (const auto& o : cur_.provisional) {
    linearise_return(geo, o, cur_.surface, sel_, opt_.adjustment, lr_);
    az.push_back(static_cast<float>(lr_.z));
  }
  cur_.scale = std::max(kMadToSigma * median_of(az), 1e-3);
  cur_.surface_set = true;
  for (const auto& o : cur_.provisional) accumulate(o);
  cur_.provisional.clear();
}

void WindowedEstimator::accumulate(const Observation& o) {
  linearise_return(*cur_.geo, o, cur_.surface, sel_, opt_.adjustment, lr_);
  if (lr_.z > opt_.adjustment.gate_sigma * cur_.scale) {
    ++cur_.normals.gated;
    return;
  }
  cur_.normals.add(lr_);
  cur_.sum_range += o.range_m;
}

std::optional<BlockReport> WindowedEstimator::close_block() {
  if (!cur_.open) return std::nullopt;
  return finish_block();
}

BlockReport WindowedEstimator::finish_block() {
  if (!cur_.surface_set && !cur_.provisional.empty()) set_provisional_surface();
  cur_.open = false;
  BlockReport rep;
  rep.block = cur_.block;
  rep.start_ns = cur_.start_ns;
  rep.end_ns = cur_.end_ns;
  rep.returns = cur_.normals.used;
  rep.rejected = cur_.normals.gated;
  const std::size_t all = rep.returns + rep.rejected;
  StoredBlock sb;
  const int n = sel_.n();
  sb.N.setZero(n, n);
  sb.b.setZero(n);
  double tilt_cost = 0.0;
  const double wt = finite_inverse_square(opt_.adjustment.tilt_prior_sigma_rad);
  if (rep.returns < opt_.min_returns_per_block) {
    rep.status = BlockStatus::too_few_returns;
  } else if (static_cast<double>(rep.rejected) > opt_.max_outlier_fraction * static_cast<double>(all)) {
    rep.status = BlockStatus::too_many_outliers;
  } else if (!cur_.normals.eliminate(wt, cur_.surface, sb.N, sb.b, tilt_cost)) {
    rep.status = BlockStatus::surface_undetermined;
  } else {
    // Roughness after the block's own best fit of the parameters (weak prior): a misalignment
    // fits out, a broken sea or glint does not. Measured at the linearisation point instead,
    // a large misalignment would look like a rough sea and starve the estimator.
    const SegmentNormals& sn = cur_.normals;
    const double omega_lin = sn.cost + tilt_cost - sn.bs_with_prior.dot(sn.Nss_inv * sn.bs_with_prior);
    MatN Nw = sb.N;
    const ParamVector weak = default_prior_sigma();
    for (int j = 0; j < n; ++j) Nw(j, j) += finite_inverse_square(weak[index(sel_.params[static_cast<std::size_t>(j)])]);
    const double omega_fit = omega_lin - sb.b.dot(pseudo_inverse(Nw) * sb.b);
    rep.residual_scale = std::sqrt(std::max(omega_fit, 0.0) / static_cast<double>(rep.returns));
    if (rep.residual_scale > opt_.max_residual_scale) rep.status = BlockStatus::rough_surface;
  }
  const std::int64_t newest = rep.end_ns;
  if (rep.status == BlockStatus::used) {
    const SegmentNormals& s = cur_.normals;
    sb.report = rep;
    sb.H = s.Hx - s.Nxs * (s.Nss_inv * s.Hs);
    sb.x_lin = cur_.x_lin;
    sb.omega = s.cost + tilt_cost - s.bs_with_prior.dot(s.Nss_inv * s.bs_with_prior);
    sb.sum_range = cur_.sum_range;
    sb.tilt_equations = wt > 0 ? 2 : 0;
    blocks_.push_back(std::move(sb));
  } else {
    excluded_.push_back(rep);
  }
  // Slide: keep the blocks that end within the window of the newest one.
  while (!blocks_.empty() && blocks_.front().report.end_ns < newest - opt_.window_ns) blocks_.pop_front();
  while (!excluded_.empty() && excluded_.front().end_ns < newest - opt_.window_ns) excluded_.pop_front();
  return rep;
}

WindowEstimate WindowedEstimator::solve() {
  WindowEstimate est;
  est.estimated = sel_.params;
  est.estimate = last_estimate_;
  const int n = sel_.n();
  // Blocks linearised too far from the current estimate are no longer first-order accurate.
  stale_dropped_ += std::erase_if(blocks_, [&](const StoredBlock& b) {
    for (Param p : sel_.params) {
      if (kind(p) == ParamKind::angle &&
          std::abs(b.x_lin[index(p)] - last_estimate_[index(p)]) > opt_.relinearize_max_angle_rad) {
        return true;
      }
    }
    return false;
  });
  est.blocks_relinearized_away = stale_dropped_;
  if (blocks_.empty() || n == 0) return est;

  const AdjustmentOptions& a = opt_.adjustment;
  auto sub = [&](const ParamVector& v) {
    VecN s(n);
    for (int j = 0; j < n; ++j) s[j] = v[index(sel_.params[static_cast<std::size_t>(j)])];
    return s;
  };
  const VecN xL = sub(x_lin_), x0 = sub(a.initial);
  MatN N_data = MatN::Zero(n, n);
  VecN b = VecN::Zero(n);
  MatN3 H = MatN3::Zero(n, 3);
  std::size_t used = 0, rejected = 0, equations = 0;
  double sum_range = 0.0;
  for (const auto& blk : blocks_) {
    N_data += blk.N;
    b += blk.b + blk.N * (xL - sub(blk.x_lin));
    H += blk.H;
    used += blk.report.returns;
    rejected += blk.report.rejected;
    equations += blk.report.returns + blk.tilt_equations;
    sum_range += blk.sum_range;
  }
  MatN N = N_data;
  VecN prior_w(n);
  for (int j = 0; j < n; ++j) {
    prior_w[j] = finite_inverse_square(a.prior_sigma[index(sel_.params[static_cast<std::size_t>(j)])]);
    N(j, j) += prior_w[j];
    b[j] += prior_w[j] * (xL[j] - x0[j]);
    if (prior_w[j] > 0) ++equations;
  }
  const DeterminedSubspace det = determined_subspace(N_data, sel_.params, a.observability);
  const VecN dx = determined_step(det, N, b, 0.0);
  const VecN xh = xL + dx;

  // Weighted SSR at the solution, from each block's quadratic model.
  double omega = 0.0;
  for (const auto& blk : blocks_) {
    const VecN d = xh - sub(blk.x_lin);
    omega += blk.omega + 2.0 * blk.b.dot(d) + d.dot(blk.N * d);
  }
  for (int j = 0; j < n; ++j) omega += prior_w[j] * (xh[j] - x0[j]) * (xh[j] - x0[j]);
  const std::size_t unknowns = static_cast<std::size_t>(n) + 3 * blocks_.size();
  est.sigma0_squared = equations > unknowns ? omega / static_cast<double>(equations - unknowns) : 0.0;

  const MatN C_info = pseudo_inverse(estimate_information(det, sel_.params, a.prior_sigma));
  const MatN C_formal = C_info * std::max(1.0, est.sigma0_squared);

  // Batch means: block solutions (weak prior) against the window solution.
  VecN f = VecN::Ones(n);
  if (opt_.batch_means && blocks_.size() >= opt_.min_blocks_for_batch_means) {
    const ParamVector weak = default_prior_sigma();
    VecN pw(n);
    for (int j = 0; j < n; ++j) pw[j] = finite_inverse_square(weak[index(sel_.params[static_cast<std::size_t>(j)])]);
    VecN sum = VecN::Zero(n);
    Eigen::VectorXi cnt = Eigen::VectorXi::Zero(n);
    double pooled = 0.0;
    int pooled_n = 0;
    for (const auto& blk : blocks_) {
      MatN Nk = blk.N;
      Nk.diagonal() += pw;
      const MatN Ck = pseudo_inverse(Nk);
      const VecN xk = Ck * (blk.N * sub(blk.x_lin) - blk.b + pw.cwiseProduct(x0));
      for (int j = 0; j < n; ++j) {
        if (!(Ck(j, j) < 0.25 / pw[j])) continue;  // the block alone does not determine it
        const double var = std::max(Ck(j, j) - C_info(j, j), 1e-3 * Ck(j, j));
        const double r2 = (xk[j] - xh[j]) * (xk[j] - xh[j]) / var;
        sum[j] += r2;
        ++cnt[j];
        pooled += r2;
        ++pooled_n;
      }
    }
    const double pooled_f2 = pooled_n >= static_cast<int>(opt_.min_blocks_for_batch_means) ? pooled / pooled_n : 1.0;
    // A window whose blocks disagree (a calibration change inside it, a bad stretch of data)
    // violates the constant-calibration model: the misfit leaks into every parameter through
    // the attitude dynamics, so none is allowed a factor below the pooled one.
    for (int j = 0; j < n; ++j) {
      const double f2 = cnt[j] >= static_cast<int>(opt_.min_blocks_for_batch_means) ? sum[j] / cnt[j] : pooled_f2;
      f[j] = std::sqrt(std::max({1.0, f2, pooled_f2}));
    }
  }

  // Consider covariance of the slow INS attitude error shared by the window's blocks.
  const double span_s = static_cast<double>(blocks_.back().report.end_ns - blocks_.front().report.start_ns) * 1e-9;
  Eigen::Matrix3d Ca = a.ins_correlated_attitude_sigma_rad.cwiseAbs2().asDiagonal();
  Ca *= markov_mean_variance(span_s, opt_.ins_attitude_correlation_s);
  const MatN3 S = -(C_info * H);
  const MatN C = f.asDiagonal() * C_formal * f.asDiagonal() + S * Ca * S.transpose();

  est.valid = true;
  est.time_ns = blocks_.back().report.end_ns;
  est.span_s = span_s;
  est.estimate = x_lin_;
  for (int j = 0; j < n; ++j) {
    const Param p = sel_.params[static_cast<std::size_t>(j)];
    est.estimate[index(p)] = xh[j];
    est.sigma[index(p)] = std::sqrt(std::max(C(j, j), 0.0));
    est.sigma_formal[index(p)] = std::sqrt(std::max(C_formal(j, j), 0.0));
    est.inflation[index(p)] = f[j];
  }
  est.covariance = C;
  est.correlation = correlation_of(C);
  est.blocks_used = blocks_.size();
  est.blocks_excluded = excluded_.size();
  est.returns_used = used;
  est.returns_rejected = rejected;
  est.mean_range_m = used > 0 ? sum_range / static_cast<double>(used) : 0.0;
  est.unobservable = analyse_observability(N_data, est.correlation, est.sigma, sel_.params, a.prior_sigma,
                                           a.observability);
  propagate_tpu(sensor_, est.estimate, sel_.params, est.covariance, est.mean_range_m, est.tpu_horizontal_m,
                est.tpu_vertical_m);

  // Relinearisation policy (see window.hpp).
  bool moved = false;
  for (int j = 0; j < n; ++j) {
    if (std::abs(xh[j] - xL[j]) > opt_.relinearize_sigma_ratio * std::sqrt(std::max(C_info(j, j), 0.0))) moved = true;
  }
  if (moved) x_lin_ = est.estimate;
  // The block just opened has only raw returns waiting for its surface: linearise it here too.
  if (cur_.open && !cur_.surface_set && cur_.x_lin != x_lin_) {
    cur_.x_lin = x_lin_;
    cur_.geo.emplace(sensor_, cur_.x_lin);
  }
  est.blocks_relinearized_away = stale_dropped_;
  last_estimate_ = est.estimate;
  return est;
}

}  // namespace calmon
