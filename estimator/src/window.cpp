#include "calmon/window.hpp"

#include "calmon/statistics.hpp"

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>

#include <algorithm>
#include <cmath>
#include <limits>

namespace calmon {
namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();

double median_of(std::vector<double> v) {
  if (v.empty()) return 0.0;
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(v.size() / 2), v.end());
  return v[v.size() / 2];
}

// The slow INS attitude error's correlation time; none (or zero) is a constant error.
double markov_tau(double tau_s) { return tau_s > 0 ? tau_s : kInf; }

std::size_t status_index(BlockStatus s) { return static_cast<std::size_t>(s); }

// Whether parameter j of the layout is among the determined.
bool determined_at(const ParamMask& determined, const ParameterLayout& layout, int j) {
  return determined[static_cast<std::size_t>(index(layout.params[static_cast<std::size_t>(j)]))];
}

// The data-only covariance in the determined directions: D V diag(1/lambda) V^T D.
MatN determined_inverse(const DeterminedSubspace& d) {
  const VecN inv = d.eigenvalues.cwiseInverse();
  return d.scale.asDiagonal() * (d.V * inv.asDiagonal() * d.V.transpose()) * d.scale.asDiagonal();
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
    case BlockStatus::no_returns:
      return "no_returns";
  }
  return "unknown";
}

bool WindowEstimate::observable(Param p) const {
  return std::none_of(unobservable.begin(), unobservable.end(),
                      [p](const UnobservableParam& u) { return u.param == p; });
}

std::string_view manoeuvre_advice(Param p, std::string_view sensor_model) {
  if (sensor_model == "multibeam_fan") {
    switch (p) {
      case Param::boresight_roll:
        return "run reciprocal lines, or let the vessel roll a few degrees; over a flat seafloor keep the tilt prior tight";
      case Param::boresight_pitch:
        return "pitch changes of several degrees (head or following seas), or lines up and down a slope: over a flat "
               "floor a fan shows pitch only through the vessel's pitch";
      case Param::boresight_yaw:
        return "lines over a sloping seafloor with overlapping outer beams, or the vessel rolling and pitching together; "
               "a flat floor and small motion cannot decide yaw";
      case Param::time_latency:
        return "brisk roll (rates of several degrees per second), e.g. across a swell";
      case Param::lever_arm_x:
      case Param::lever_arm_y:
      case Param::lever_arm_z:
        return "roll and pitch of several degrees; better: survey the lever arm and fix it";
      default:
        break;
    }
  }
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
      layout_(make_layout(opt_.adjustment.estimate, sensor)),
      x_lin_(opt_.adjustment.initial),
      last_estimate_(opt_.adjustment.initial),
      roughness_m_(opt_.adjustment.surface_roughness_m) {
  inflation_ = VecN::Ones(layout_.n());
  baseline_inflation_ = inflation_;
}

void WindowedEstimator::set_reference(const ParamVector& value, const ParamVector& sigma) {
  opt_.adjustment.initial = value;
  opt_.adjustment.prior_sigma = sigma;
  for (int i = 0; i < kNumParams; ++i) {
    if (std::find(layout_.params.begin(), layout_.params.end(), param_at(i)) == layout_.params.end()) x_lin_[i] = value[i];
  }
}

std::size_t WindowedEstimator::stored_bytes() const {
  return blocks_.size() * sizeof(StoredBlock) + excluded_.size() * sizeof(BlockReport) +
         cur_.provisional.capacity() * sizeof(Observation) + sizeof(*this);
}

// ---------------------------------------------------------------------------------------------
// Returns into blocks

double WindowedEstimator::weight_variance(const WindowRowExtras& x, const double* attitude_row, const Observation& obs) {
  const AdjustmentOptions& a = opt_.adjustment;
  // The white part of the reported INS sigmas where a slow part is modelled, made for every
  // return as linearise_return makes it (an interpolated pose's sigmas differ from return to
  // return in their last bits, so a cache of the last ones missed at nearly every return).
  Eigen::Vector3d var_att, var_pos;
  if (!a.ins_correlated_attitude_sigma_rad.isZero() || !a.ins_correlated_position_sigma_m.isZero()) {
    for (int c = 0; c < 3; ++c) {
      var_att[c] = white_ins_variance(obs.sigma_attitude_rad[c], a.ins_correlated_attitude_sigma_rad[c]);
      var_pos[c] = white_ins_variance(obs.sigma_position_m[c], a.ins_correlated_position_sigma_m[c]);
    }
  } else {
    var_att = obs.sigma_attitude_rad.cwiseAbs2();
    var_pos = obs.sigma_position_m.cwiseAbs2();
  }
  // As linearise_return: a pose interpolated between two solutions has part of their variance.
  return window_row_variance(x, attitude_row, cur_.surface, var_att, var_pos, a.sigma_range_m, a.sigma_scan_angle_rad,
                             ins_interpolation_variance_factor(obs));
}

void WindowedEstimator::open_block(const Observation& first, std::int64_t block) {
  cur_.open = true;
  cur_.block = block;
  cur_.surface_set = false;
  cur_.provisional.clear();
  cur_.acc.reset(layout_);
  cur_.gated = 0;
  cur_.sum_range = cur_.sum_variance = cur_.footprint_sq_m2 = 0.0;
  cur_.speed_mps = std::hypot(first.v_n_mps.x(), first.v_n_mps.y());
  cur_.start_ns = first.time_ns;
  cur_.x_lin = x_lin_;
  cur_.roughness_m = roughness_m_;
  cur_.geo.emplace(sensor_, cur_.x_lin);
  cur_.histogram.fill(0);
  // A contiguous block at the same linearisation point starts from its predecessor's surface
  // and misclosure scale: no return is held back or visited twice.
  if (carry_.valid && carry_.block + 1 == block && carry_.x_lin == cur_.x_lin) {
    cur_.surface = {carry_.height_m, 0.0, 0.0};
    cur_.gate_m = opt_.adjustment.gate_sigma * carry_.scale_m;
    cur_.surface_set = true;
  } else {
    cur_.provisional.reserve(opt_.provisional_returns);
  }
}

std::optional<BlockReport> WindowedEstimator::add(const Observation& obs, std::int64_t block) {
  if (block <= last_closed_block_) {
    ++late_returns_;
    return std::nullopt;
  }
  std::optional<BlockReport> closed;
  if (cur_.open && block != cur_.block) closed = finish_block();
  if (!cur_.open) open_block(obs, block);
  cur_.end_ns = obs.time_ns;
  if (!cur_.surface_set) {
    cur_.provisional.push_back(obs);
    if (cur_.provisional.size() >= opt_.provisional_returns) set_provisional_surface();
  } else {
    accumulate(obs);
  }
  return closed;
}

std::optional<BlockReport> WindowedEstimator::advance_to(std::int64_t block) {
  if (cur_.open) {
    if (cur_.block < block) return finish_block();
    return std::nullopt;
  }
  // The empty stretch: blocks [from, block - 1], at most a window's worth.
  const std::int64_t first_possible = block - opt_.window_ns / std::max<std::int64_t>(opt_.block_ns, 1);
  const std::int64_t from = last_closed_block_ == std::numeric_limits<std::int64_t>::min()
                                ? block - 1
                                : std::max(last_closed_block_ + 1, first_possible);
  if (from > block - 1) return std::nullopt;
  BlockReport rep;
  rep.block = block - 1;
  rep.start_ns = from * opt_.block_ns;
  rep.end_ns = block * opt_.block_ns;
  rep.status = BlockStatus::no_returns;
  last_closed_block_ = block - 1;
  last_closed_end_ns_ = rep.end_ns;
  carry_.valid = false;
  excluded_.push_back(rep);
  slide(rep.end_ns);
  return rep;
}

void WindowedEstimator::set_provisional_surface() {
  const Geolocator& geo = *cur_.geo;
  std::vector<double> v;
  v.reserve(cur_.provisional.size());
  Condition c;
  for (const auto& o : cur_.provisional) {
    geo.condition(o, SurfaceSegment{}, layout_.needed, c, false);
    v.push_back(c.point_height_m);
  }
  cur_.surface = {median_of(v), 0.0, 0.0};
  for (std::size_t i = 0; i < v.size(); ++i) v[i] = std::abs(v[i] - cur_.surface.height_m);
  const double scale_m = std::max(kMadToSigma * median_of(v), 1e-3);
  cur_.gate_m = opt_.adjustment.gate_sigma * scale_m;
  cur_.surface_set = true;
  for (const auto& o : cur_.provisional) accumulate(o);
  cur_.provisional.clear();
}

void WindowedEstimator::accumulate(const Observation& o) {
  WindowRowExtras x;
  const int p = layout_.features();
  const double misclosure = cur_.geo->window_row(o, cur_.surface, layout_.linear, layout_.rotation, row_.data(), x);
  const double g = std::abs(misclosure);
  const double bin = g * (static_cast<double>(cur_.histogram.size()) / cur_.gate_m);
  if (!(g <= cur_.gate_m)) {
    ++cur_.gated;
    return;
  }
  ++cur_.histogram[std::min(cur_.histogram.size() - 1, static_cast<std::size_t>(bin))];
  const double var = weight_variance(x, row_.data() + p + 3, o);
  cur_.acc.add_row(row_.data(), 1.0 / (var + cur_.roughness_m * cur_.roughness_m));
  cur_.sum_variance += var;
  cur_.sum_range += o.range_m;
  // Blocks overlap along the track: a scan circle by its radius, a multibeam fan by its small
  // along-track extent (not its swath). Squared here, its root taken as the block closes.
  cur_.footprint_sq_m2 = std::max(cur_.footprint_sq_m2, x.along_track_offset_sq_m2);
}

std::optional<BlockReport> WindowedEstimator::close_block() {
  if (!cur_.open) return std::nullopt;
  return finish_block();
}

BlockReport WindowedEstimator::finish_block() {
  if (!cur_.surface_set && !cur_.provisional.empty()) set_provisional_surface();
  cur_.open = false;
  last_closed_block_ = cur_.block;
  last_closed_end_ns_ = cur_.end_ns;
  carry_.valid = false;
  BlockReport rep;
  rep.block = cur_.block;
  rep.start_ns = cur_.start_ns;
  rep.end_ns = cur_.end_ns;
  rep.returns = cur_.acc.count();
  rep.rejected = cur_.gated;
  const std::size_t all = rep.returns + rep.rejected;
  const double wt = finite_inverse_square(opt_.adjustment.tilt_prior_sigma_rad);
  StoredBlock sb;
  const Eigen::Matrix3d R_lin = sensor_rotation(sensor_, cur_.x_lin).R;
  if (2 * rep.rejected > all) {
    // Most returns far from where the last block had the surface: the sea broke up, or what
    // lies below is not the sea.
    rep.status = BlockStatus::rough_surface;
  } else if (rep.returns < opt_.min_returns_per_block) {
    rep.status = BlockStatus::too_few_returns;
  } else if (static_cast<double>(rep.rejected) > opt_.max_outlier_fraction * static_cast<double>(all)) {
    rep.status = BlockStatus::too_many_outliers;
  } else if (!eliminate_surface(cur_.acc, wt, cur_.surface, cur_.x_lin, R_lin, sb.q)) {
    rep.status = BlockStatus::surface_undetermined;
  } else {
    // The block's own fit (weak prior): a misalignment fits out, a rough sea or glint does not.
    // Its residual measures the sea the block saw.
    QuadraticProblem own(sensor_, layout_, cur_.x_lin);
    own.add_in_frame(sb.q.Q);
    const QuadraticSolution fit =
        calmon::solve(own, cur_.x_lin, cur_.x_lin, default_prior_sigma(), opt_.adjustment.observability, 8);
    const double equations = static_cast<double>(rep.returns) + (wt > 0 ? 2.0 : 0.0);
    const double dof = std::max(1.0, equations - 3.0 - static_cast<double>(fit.determined.V.cols()));
    const double s2 = std::max(fit.at_solution.cost, 0.0) / dof;
    rep.residual_scale = std::sqrt(s2);
    const double v_bar = cur_.sum_variance / static_cast<double>(rep.returns);
    rep.roughness_m = std::sqrt(std::max(0.0, s2 * (v_bar + cur_.roughness_m * cur_.roughness_m) - v_bar));
    const bool established = !opt_.estimate_roughness || roughness_recent_.size() >= 3;
    if (rep.roughness_m > opt_.max_roughness_m || (established && rep.residual_scale > opt_.max_residual_scale)) {
      rep.status = BlockStatus::rough_surface;
    }
    if (opt_.estimate_roughness) {
      roughness_recent_.push_back(rep.roughness_m);
      while (roughness_recent_.size() > opt_.roughness_history) roughness_recent_.pop_front();
      roughness_m_ = std::max(1e-3, median_of({roughness_recent_.begin(), roughness_recent_.end()}));
    }
    // Hand the block's surface and misclosure scale to a contiguous successor. It starts at the
    // same linearisation point, so the surface it needs is this block's at x_lin (z = 0), not at
    // the block's own fit: that fit trades the surface's height for a range bias or a nadir angle
    // offset, and a successor gated around it lost all its returns (all 13 parameters: a third
    // of the blocks excluded as rough_surface on a 1 m sea).
    const Eigen::Vector3d ds = sb.q.surface_gain.col(sb.q.surface_gain.cols() - 1);
    std::size_t seen = 0, half = (rep.returns + rep.rejected + 1) / 2;
    double median_g = cur_.gate_m;
    for (std::size_t i = 0; i < cur_.histogram.size(); ++i) {
      if (seen + cur_.histogram[i] >= half) {
        const double frac = cur_.histogram[i] > 0 ? static_cast<double>(half - seen) / cur_.histogram[i] : 0.0;
        median_g = cur_.gate_m * (static_cast<double>(i) + frac) / static_cast<double>(cur_.histogram.size());
        break;
      }
      seen += cur_.histogram[i];
    }
    carry_ = {true, cur_.block, cur_.surface.height_m + ds[0], std::max(kMadToSigma * median_g, 1e-3), cur_.x_lin};
  }
  if (rep.status == BlockStatus::used) {
    sb.report = rep;
    sb.tilt_equations = wt > 0 ? 2 : 0;
    sb.sum_range = cur_.sum_range;
    sb.footprint_m = std::sqrt(cur_.footprint_sq_m2);
    sb.speed_mps = cur_.speed_mps;
    blocks_.push_back(std::move(sb));
  } else {
    excluded_.push_back(rep);
  }
  slide(rep.end_ns);
  return rep;
}

void WindowedEstimator::slide(std::int64_t newest) {
  while (!blocks_.empty() && blocks_.front().report.end_ns < newest - opt_.window_ns) blocks_.pop_front();
  while (!excluded_.empty() && excluded_.front().end_ns < newest - opt_.window_ns) excluded_.pop_front();
}

// ---------------------------------------------------------------------------------------------
// The window's estimate

WindowEstimate WindowedEstimator::solve() { return estimate_window(opt_.detect_changes); }

VecN WindowedEstimator::history_inflation(bool change_test) const {
  const int n = layout_.n();
  VecN f(n);
  std::vector<double> v;
  for (int j = 0; j < n; ++j) {
    v.clear();
    for (const auto& h : inflation_history_) v.push_back(change_test ? h.all[j] : h.determined[j]);
    double m = 0.0;
    if (change_test) {
      m = median_of(v);
    } else {
      for (double x : v) m += x / static_cast<double>(v.size());
    }
    f[j] = std::sqrt(std::max(1.0, m));
  }
  return f;
}

WindowEstimate WindowedEstimator::estimate_window(bool detect) {
  WindowEstimate est;
  est.estimated = layout_.params;
  est.estimate = last_valid_ ? last_estimate_ : x_lin_;
  est.time_ns = last_closed_end_ns_;
  est.roughness_m = roughness_m_;
  est.changes_detected = changes_;
  est.blocks_excluded = excluded_.size();
  for (const auto& e : excluded_) ++est.excluded_by_reason[status_index(e.status)];
  for (Param p : layout_.params) est.sigma[index(p)] = est.sigma_formal[index(p)] = kInf;
  const int n = layout_.n();
  const std::size_t K = blocks_.size();
  if (K == 0 || n == 0) return est;

  const AdjustmentOptions& a = opt_.adjustment;
  QuadraticProblem prob(sensor_, layout_, x_lin_);
  std::vector<BlockQuadratic> framed;
  framed.reserve(K);
  std::size_t used = 0, rejected = 0, equations = 0;
  double sum_range = 0.0, footprint = 0.0, speed = 0.0;
  for (const auto& blk : blocks_) {
    framed.push_back(blk.q.shifted_to(x_lin_, prob.frame_rotation(), layout_));
    prob.add_in_frame(framed.back().Q);
    used += blk.report.returns;
    rejected += blk.report.rejected;
    equations += blk.report.returns + blk.tilt_equations;
    sum_range += blk.sum_range;
    footprint += blk.footprint_m / static_cast<double>(K);
    speed += blk.speed_mps / static_cast<double>(K);
  }
  const QuadraticSolution sol = calmon::solve(prob, last_valid_ ? last_estimate_ : x_lin_, a.initial, a.prior_sigma,
                                              a.observability);
  const ParamVector& xh = sol.x;
  const DeterminedSubspace& det = sol.determined;

  // Weighted SSR at the solution and the variance factor.
  double omega = sol.at_solution.cost;
  VecN prior_w(n);
  for (int j = 0; j < n; ++j) {
    const Param p = layout_.params[static_cast<std::size_t>(j)];
    prior_w[j] = finite_inverse_square(a.prior_sigma[index(p)]);
    omega += prior_w[j] * (xh[index(p)] - a.initial[index(p)]) * (xh[index(p)] - a.initial[index(p)]);
    if (prior_w[j] > 0) ++equations;
  }
  const std::size_t unknowns = static_cast<std::size_t>(n) + 3 * K;
  est.sigma0_squared = equations > unknowns ? omega / static_cast<double>(equations - unknowns) : 0.0;
  const MatN information = estimate_information(det, layout_.params, a.prior_sigma);
  const MatN C_info = pseudo_inverse(information);
  const MatN C_formal = C_info * std::max(1.0, est.sigma0_squared);
  ParamMask determined{};
  for (int j = 0; j < n; ++j) {
    const Param p = layout_.params[static_cast<std::size_t>(j)];
    determined[static_cast<std::size_t>(index(p))] =
        std::sqrt(std::max(C_info(j, j), 0.0)) <= a.observability.freeze_sigma_ratio * observability_bound(p, a.observability);
  }

  // Sandwich of the blocks' scores with Bartlett weights. Blocks are correlated while their
  // footprints overlap (scan diameter over the distance flown per block) and beyond, with
  // changing sign: waves longer than the distance flown per block, the aircraft's attitude
  // oscillations (periods of 10-20 s). The lag covers a third of the window, and at least the
  // overlap.
  VecN f = VecN::Ones(n);
  const double overlap = std::ceil(2.0 * footprint / std::max(speed * static_cast<double>(opt_.block_ns) * 1e-9, 1e-3));
  const double third = std::max(1.0, std::round(static_cast<double>(K) / 3.0));
  const int lag = static_cast<int>(std::clamp(std::max(overlap, third), 1.0, third));
  est.correlation_lag_blocks = lag;
  // Each block's coupling to a constant INS attitude error at the solution, and its mid-time:
  // the slow error's consider covariance, its share of the kernel sum and the change test.
  VecF z;
  Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, kMaxFeatures, kNumParams> J;
  prob.features_at(xh, z, J);
  const int pf = layout_.features(), g = pf + 3;
  std::vector<MatN3> coupling(K);
  std::vector<double> mid_s(K);
  // And, where the sandwich or the change test takes them, each block's score (its gradient at
  // the solution) and normal matrix in the parameters, J^T Q_zz J.
  std::vector<VecN> score;
  std::vector<MatN> normal;
  const bool sums = det.V.cols() > 0 && (opt_.honest_covariance || detect);
  if (sums) {
    score.resize(K);
    normal.resize(K);
  }
  Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, kMaxFeatures, kNumParams> QJ;
  for (std::size_t k = 0; k < K; ++k) {
    coupling[k].noalias() = J.transpose().lazyProduct(framed[k].Q.block(0, pf, pf, 3));
    mid_s[k] = 0.5e-9 * static_cast<double>(blocks_[k].report.start_ns + blocks_[k].report.end_ns);
    if (sums) {
      QJ.noalias() = framed[k].Q.topLeftCorner(pf, pf).lazyProduct(J);
      normal[k].noalias() = J.transpose().lazyProduct(QJ);
      score[k].noalias() = J.transpose() * (framed[k].Q.topLeftCorner(pf, pf) * z + framed[k].Q.block(0, g, pf, 1));
    }
  }
  if (opt_.honest_covariance && det.V.cols() > 0) {
    // sum over pairs k <= l within the lag of kw (s_k s_l^T + s_l s_k^T) / 2, each block's pair
    // sum over l taken first.
    MatN B = MatN::Zero(n, n);
    for (std::size_t k = 0; k < K; ++k) {
      VecN pair_sum = VecN::Zero(n);
      for (std::size_t l = k; l < K; ++l) {
        const std::int64_t d = blocks_[l].report.block - blocks_[k].report.block;
        if (d > lag) break;
        pair_sum += (bartlett_weight(d, lag) * (l == k ? 1.0 : 2.0)) * score[l];
      }
      B.noalias() += score[k] * pair_sum.transpose();
    }
    B = (0.5 * (B + B.transpose())).eval();
    const MatN G = determined_inverse(det);
    {
      // The slow INS attitude error's expected share of the kernel sum: its variation inside the
      // window shows in the scores, though the estimate moves only with its mean, which the
      // consider covariance carries. With the block couplings H_k and the demeaning by the
      // solution, s_k = H_k e_k - N_k G sum_m H_m e_m, Cov(e_k, e_l) = C_a exp(-|t_k - t_l| / tau).
      KernelBlocks kb;
      kb.A = coupling;
      kb.N = normal;
      kb.t = mid_s;
      kb.index.resize(K);
      for (std::size_t k = 0; k < K; ++k) kb.index[k] = blocks_[k].report.block;
      const MatN Bgm = slow_attitude_kernel_sum(kb, a.ins_correlated_attitude_sigma_rad.cwiseAbs2(),
                                                markov_tau(opt_.ins_attitude_correlation_s), G, lag);
      B -= Bgm;
    }
    // Demeaned scores (they sum to the prior's gradient, about zero) make a kernel estimate low
    // by about (lag + 1) / K.
    B *= static_cast<double>(K) / std::max(1.0, static_cast<double>(K) - lag - 1.0);
    const MatN C_hac = G * B * G;
    VecN ratio = VecN::Ones(n);
    for (int j = 0; j < n; ++j) {
      const Param p = layout_.params[static_cast<std::size_t>(j)];
      if (!determined[static_cast<std::size_t>(index(p))] || !(C_formal(j, j) > 0)) continue;
      ratio[j] = C_hac(j, j) / C_formal(j, j);
      f[j] = std::sqrt(std::max(1.0, ratio[j]));
    }
    // The sandwich needs several footprints' worth of blocks to be estimated at all.
    if (K >= std::max<std::size_t>(opt_.min_blocks_to_calibrate, 4 * static_cast<std::size_t>(overlap + 1))) {
      // A parameter determined only in combination takes, for the change test, the ratio of the
      // determined directions it lies in (y = V^T D^-1 x, weighted by its share of each).
      VecN ratio_all = ratio;
      {
        const MatN Vi = det.scale.cwiseInverse().asDiagonal() * det.V;
        const MatN Cy_hac = Vi.transpose() * C_hac * Vi, Cy_formal = Vi.transpose() * C_formal * Vi;
        for (int j = 0; j < n; ++j) {
          if (determined_at(determined, layout_, j)) continue;
          double w = 0.0, r = 0.0;
          for (int q = 0; q < det.V.cols(); ++q) {
            if (!(Cy_formal(q, q) > 0)) continue;
            const double share = det.V(j, q) * det.V(j, q);
            w += share;
            r += share * Cy_hac(q, q) / Cy_formal(q, q);
          }
          if (w > 1e-6) ratio_all[j] = r / w;
        }
      }
      inflation_history_.push_back({est.time_ns, ratio, ratio_all});
      while (!inflation_history_.empty() && inflation_history_.front().t < est.time_ns - 2 * opt_.window_ns) {
        inflation_history_.pop_front();
      }
      inflation_ = history_inflation(false);
      baseline_inflation_ = history_inflation(true);
      calibrated_ = true;
    }
    if (calibrated_) f = inflation_;
    est.calibrated = calibrated_;
  } else {
    est.calibrated = K >= opt_.min_blocks_to_calibrate;
  }

  // Consider covariance of the slow INS attitude error the window's blocks share: the estimate
  // moves by -R sum_k A_k e_k (R below), whose covariance over the error's correlation between
  // blocks is R (sum_kl A_k Ca rho_kl A_l^T) R^T. Roll and pitch move with the error's mean over
  // the window; yaw, whose couplings change sign with the aircraft's attitude, with its variation
  // inside the window (taken as the mean alone, yaw's sigma was 1.5-2 times too small at 10 kHz).
  const double span_s = static_cast<double>(blocks_.back().report.end_ns - blocks_.front().report.start_ns) * 1e-9;
  const Eigen::Vector3d attitude_variance = a.ins_correlated_attitude_sigma_rad.cwiseAbs2();
  const Eigen::Matrix3d Ca_full = attitude_variance.asDiagonal();
  const MatN3 S = -(C_info * sol.at_solution.H);
  // The solver steps in the determined directions only (D V z): a gradient g moves the estimate
  // by -R g, R = D V (V^T D I D V)^-1 V^T D with I the information (prior included), which is
  // C_info where every direction is determined. R keeps an undetermined yaw's couplings, large
  // block by block on a straight level line, out of roll's and pitch's share (C_info would not:
  // there the prior's inverse mixes them in).
  MatN R = MatN::Zero(n, n);
  if (det.V.cols() > 0) {
    const MatN DV = det.scale.asDiagonal() * det.V;
    R = DV * (DV.transpose() * information * DV).ldlt().solve(DV.transpose());
  }
  const MatN C_slow =
      R * markov_response_covariance(coupling, mid_s, attitude_variance, markov_tau(opt_.ins_attitude_correlation_s)) *
      R.transpose();
  const MatN C = f.asDiagonal() * C_formal * f.asDiagonal() + 0.5 * (C_slow + C_slow.transpose());

  est.valid = true;
  est.newest_used_ns = blocks_.back().report.end_ns;
  est.span_s = span_s;
  est.estimate = xh;
  est.determined = determined;
  for (int j = 0; j < n; ++j) {
    const Param p = layout_.params[static_cast<std::size_t>(j)];
    const bool d = determined[static_cast<std::size_t>(index(p))];
    est.sigma[index(p)] = d ? std::sqrt(std::max(C(j, j), 0.0)) : kInf;
    est.sigma_formal[index(p)] = d ? std::sqrt(std::max(C_formal(j, j), 0.0)) : kInf;
    est.inflation[index(p)] = f[j];
  }
  est.covariance = C;
  est.correlation = correlation_of(C);
  est.blocks_used = K;
  est.returns_used = used;
  est.returns_rejected = rejected;
  est.mean_range_m = used > 0 ? sum_range / static_cast<double>(used) : 0.0;
  {
    ParamVector sigma_for_verdict = est.sigma;
    for (int j = 0; j < n; ++j) {
      const Param p = layout_.params[static_cast<std::size_t>(j)];
      if (!determined[static_cast<std::size_t>(index(p))]) sigma_for_verdict[index(p)] = std::sqrt(std::max(C(j, j), 0.0));
    }
    est.unobservable = analyse_observability(sol.at_solution.N, est.correlation, sigma_for_verdict, layout_.params,
                                             a.prior_sigma, a.observability);
    for (auto& u : est.unobservable) {
      if (!determined[static_cast<std::size_t>(index(u.param))]) u.reason = "undetermined by the data in this window; " + u.reason;
      u.advice = std::string(manoeuvre_advice(u.param, sensor_.name()));
    }
  }
  {
    std::vector<Param> det_params;
    std::vector<int> rows;
    for (int j = 0; j < n; ++j) {
      if (determined_at(determined, layout_, j)) {
        det_params.push_back(layout_.params[static_cast<std::size_t>(j)]);
        rows.push_back(j);
      }
    }
    Eigen::MatrixXd Cd(rows.size(), rows.size());
    for (std::size_t r = 0; r < rows.size(); ++r)
      for (std::size_t c = 0; c < rows.size(); ++c) Cd(r, c) = C(rows[r], rows[c]);
    propagate_tpu(sensor_, xh, det_params, Cd, est.mean_range_m, est.tpu_horizontal_m, est.tpu_vertical_m);
  }

  // A change inside the window: restart it at the change and estimate from what follows.
  if (detect && est.calibrated && K >= 2 * opt_.change_min_blocks) {
    const MatN3 Sf = S;
    const MatN consider_full = Sf * Ca_full * Sf.transpose();
    const auto m = detect_change(score, normal, det, calibrated_ ? baseline_inflation_ : f,
                                 std::max(1.0, est.sigma0_squared), consider_full, coupling, mid_s, determined);
    if (suspected_ && !m) {
      if (suspected_since_ns_ < 0) suspected_since_ns_ = est.time_ns;
      est.change_suspected = static_cast<double>(est.time_ns - suspected_since_ns_) * 1e-9 <= opt_.max_suspicion_s;
    } else {
      suspected_since_ns_ = -1;
    }
    if (m) {
      const std::int64_t t_change = blocks_[*m].report.start_ns;
      blocks_.erase(blocks_.begin(), blocks_.begin() + static_cast<std::ptrdiff_t>(*m));
      ++changes_;
      // The factors of windows that held the change describe a mixed window, not the sea:
      // keep those calibrated before it.
      while (!inflation_history_.empty() && inflation_history_.back().t >= t_change) inflation_history_.pop_back();
      if (!inflation_history_.empty()) {
        inflation_ = history_inflation(false);
        baseline_inflation_ = history_inflation(true);
      }
      last_estimate_ = xh;
      last_valid_ = true;
      WindowEstimate after = estimate_window(false);
      after.change_at_ns = blocks_.front().report.start_ns;
      return after;
    }
  }

  // Linearisation policy (see window.hpp).
  if (est.calibrated) {
    for (int j = 0; j < n; ++j) {
      const Param p = layout_.params[static_cast<std::size_t>(j)];
      const double s = est.sigma[index(p)];
      if (determined[static_cast<std::size_t>(index(p))] && est.observable(p) &&
          std::abs(xh[index(p)] - x_lin_[index(p)]) > opt_.relinearize_sigma_ratio * s) {
        x_lin_[index(p)] = xh[index(p)];
      }
    }
  }
  // The block just opened has only raw returns waiting for its surface: linearise it here too.
  if (cur_.open && !cur_.surface_set && cur_.x_lin != x_lin_) {
    cur_.x_lin = x_lin_;
    cur_.geo.emplace(sensor_, cur_.x_lin);
  }
  last_estimate_ = xh;
  last_valid_ = true;
  return est;
}

std::optional<std::size_t> WindowedEstimator::detect_change(const std::vector<VecN>& score,
                                                            const std::vector<MatN>& normal,
                                                            const DeterminedSubspace& det,
                                                            const VecN& f, double variance_factor,
                                                            const MatN& consider_full,
                                                            const std::vector<MatN3>& coupling,
                                                            const std::vector<double>& mid_s,
                                                            const ParamMask& determined) {
  const std::size_t K = score.size(), m_min = opt_.change_min_blocks;
  const int n = layout_.n(), nd = static_cast<int>(det.V.cols());
  if (nd == 0) return std::nullopt;
  // Per block, its half-gradient and normal matrix at the window solution: each part's estimate
  // is one Newton step from there (the parts differ by a change of the order of a tolerance).
  // In the window's determined directions, scaled: y = V^T D^-1 x.
  const MatN DV = det.scale.asDiagonal() * det.V;  // n x nd
  std::vector<VecN> pre_b(K + 1, VecN::Zero(nd));
  std::vector<MatN> pre_N(K + 1, MatN::Zero(nd, nd));
  for (std::size_t k = 0; k < K; ++k) {
    pre_b[k + 1] = pre_b[k] + DV.transpose() * score[k];
    pre_N[k + 1] = pre_N[k] + DV.transpose() * normal[k] * DV;
  }
  MatN Fv = det.V.transpose() * f.asDiagonal() * det.V;  // f in the determined basis
  // A direction made mostly of parameters not determined on their own is scaled by its own
  // factor alone, not mixed with the others'.
  for (int q = 0; q < nd; ++q) {
    double undetermined = 0.0;
    for (int j = 0; j < n; ++j) {
      if (!determined_at(determined, layout_, j)) {
        undetermined += det.V(j, q) * det.V(j, q);
      }
    }
    if (undetermined <= 0.5) continue;
    const double own = Fv(q, q);
    Fv.row(q).setZero();
    Fv.col(q).setZero();
    Fv(q, q) = own;
  }
  const MatN Sv = DV.transpose() * det.scale.cwiseInverse().cwiseAbs2().asDiagonal() * consider_full *
                  det.scale.cwiseInverse().cwiseAbs2().asDiagonal() * DV;
  const MatN eps = 1e-6 * MatN::Identity(nd, nd);
  // The change is located by the likelihood ratio (the split that most reduces the misfit,
  // formal covariances), and tested with the honest ones including the slow INS floor, which
  // does not depend on where the split is and would bias the location.
  // The window split before block m: each part's normal matrix, the difference of the parts'
  // estimates (post - pre) and its formal covariance.
  struct Split {
    Eigen::LDLT<MatN> pre, post;
    VecN d;
    MatN Cf;
  };
  auto split_at = [&](std::size_t m) {
    Split sp{Eigen::LDLT<MatN>(pre_N[m] + eps), Eigen::LDLT<MatN>(pre_N[K] - pre_N[m] + eps), VecN(), MatN()};
    const VecN ypre = -sp.pre.solve(pre_b[m]);
    const VecN ypost = -sp.post.solve(pre_b[K] - pre_b[m]);
    sp.d = ypost - ypre;
    sp.Cf = sp.pre.solve(MatN::Identity(nd, nd)) + sp.post.solve(MatN::Identity(nd, nd));
    return sp;
  };
  double best_lr = 0.0, best = 0.0;
  std::size_t best_m = 0;
  for (std::size_t m = m_min; m + m_min <= K; ++m) {
    const Split sp = split_at(m);
    const double lr = sp.d.dot(sp.Cf.ldlt().solve(sp.d));
    if (lr > best_lr) {
      best_lr = lr;
      best_m = m;
    }
  }
  if (best_m > 0) {
    // Tested at the split located: the honest covariances with twice the slow INS error's floor
    // (as if the two parts saw independent errors), or with the difference that error's variation
    // between and inside the parts makes, whichever is larger: part j's estimate moves by
    // -N_j^-1 sum_{k in j} A_k e_k, so the difference post - pre by sum_k W_k e_k with
    // W_k = N_pre^-1 A_k before the split and -N_post^-1 A_k after it (in the determined basis).
    // Yaw, which the floor does not reach (its couplings sum to about zero), differed between the
    // parts by that variation, and restarted the window at changes that were not there (4.5 an
    // hour at 10 kHz).
    const Split sp = split_at(best_m);
    const VecN& d = sp.d;
    const MatN& Cf = sp.Cf;
    std::vector<MatN3> W(K);
    for (std::size_t k = 0; k < K; ++k) {
      const MatN3 Ay = DV.transpose() * coupling[k];
      W[k] = k < best_m ? MatN3(sp.pre.solve(Ay)) : MatN3(-sp.post.solve(Ay));
    }
    const MatN Dgm = markov_response_covariance(W, mid_s, opt_.adjustment.ins_correlated_attitude_sigma_rad.cwiseAbs2(),
                                                markov_tau(opt_.ins_attitude_correlation_s));
    // The larger of the two in every direction: the floor where it is the larger (roll and
    // pitch, so that their steps are seen as before), the variation where the floor does not
    // reach (yaw). With L L^T the floor's form, the eigenvalues of L^-1 (exact form) L^-T are
    // raised to at least one.
    const MatN white = variance_factor * Fv * Cf * Fv.transpose();
    const MatN floor_form = white + 2.0 * Sv;
    const MatN exact_form = white + Dgm;
    MatN Cd = floor_form;
    const Eigen::LLT<MatN> llt(floor_form);
    if (llt.info() == Eigen::Success) {
      const MatN L = llt.matrixL();
      const MatN Li = L.triangularView<Eigen::Lower>().solve(MatN::Identity(nd, nd));
      const Eigen::SelfAdjointEigenSolver<MatN> es(Li * exact_form * Li.transpose());
      const VecN raised = es.eigenvalues().cwiseMax(1.0);
      Cd = L * es.eigenvectors() * raised.asDiagonal() * es.eigenvectors().transpose() * L.transpose();
    } else {
      Cd += Dgm;  // not positive definite: both, which bounds either
    }
    best = d.dot(Cd.ldlt().solve(d));
  }
  const double threshold = chi2_quantile(1.0 - opt_.change_alpha, nd);
  // A change is located once the statistic peaks inside the candidates: at the newest one it is
  // still growing, because the true boundary is not yet a candidate.
  suspected_ = best > threshold;
  if (!suspected_ || best_m + m_min + 2 > K) {
    if (!suspected_) change_count_ = 0;
    return std::nullopt;
  }
  const std::int64_t t = blocks_[best_m].report.start_ns;
  change_count_ = (change_count_ > 0 && std::llabs(t - change_candidate_ns_) <= 2 * opt_.block_ns) ? change_count_ + 1 : 1;
  change_candidate_ns_ = t;
  if (change_count_ < opt_.change_persistence) return std::nullopt;
  change_count_ = 0;
  return best_m;
}

}  // namespace calmon
