#include "calmon/adjustment.hpp"

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>

#include <algorithm>
#include <map>
#include <cmath>
#include <cstdio>
#include <numbers>

namespace calmon {
namespace {

using MatN = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, kNumParams, kNumParams>;
using VecN = Eigen::Matrix<double, Eigen::Dynamic, 1, 0, kNumParams, 1>;
using MatN3 = Eigen::Matrix<double, Eigen::Dynamic, 3, 0, kNumParams, 3>;

constexpr double kMadToSigma = 1.482602218505602;

// Normal equations of one surface segment before its nuisance parameters are eliminated.
struct SegmentNormals {
  MatN Nxx;
  MatN3 Nxs;
  Eigen::Matrix3d Nss;
  VecN bx;
  Eigen::Vector3d bs;
  std::size_t used = 0;
  std::size_t gated = 0;
  double cost = 0.0;
  // After reduction:
  bool usable = false;
  Eigen::Matrix3d Nss_inv;
  Eigen::Vector3d bs_with_prior;

  void reset(int n) {
    Nxx.setZero(n, n);
    Nxs.setZero(n, 3);
    Nss.setZero();
    bx.setZero(n);
    bs.setZero();
    used = gated = 0;
    cost = 0.0;
    usable = false;
  }
};

// One linearisation of the whole problem at (x, surfaces).
struct Linearisation {
  std::vector<SegmentNormals> segments;
  MatN N;        // reduced normal matrix with parameter priors
  MatN N_data;   // reduced normal matrix of the data alone
  VecN b;        // reduced gradient: N delta = -b
  double cost = 0.0;       // truncated quadratic of all returns plus all priors
  double omega = 0.0;      // weighted squared misclosures of the used returns plus priors
  double sum_g2 = 0.0;     // squared misclosures of used returns, metres^2
  double sum_range = 0.0;
  std::size_t used = 0;
  std::size_t rejected = 0;
  std::size_t segments_used = 0;
  std::size_t prior_equations = 0;
};

struct DeterminedSubspace;

class Adjuster {
 public:
  Adjuster(const SensorModel& sensor, std::span<const Observation> obs, int num_segments,
           const AdjustmentOptions& opt, const ParamVector& start)
      : sensor_(sensor), obs_(obs), num_segments_(num_segments), opt_(opt), start_(start) {
    for (int i = 0; i < kNumParams; ++i) {
      if (opt.estimate[static_cast<std::size_t>(i)] &&
          sensor.applicable()[static_cast<std::size_t>(i)]) {
        estimated_.push_back(param_at(i));
        needed_[static_cast<std::size_t>(i)] = true;
      }
    }
    n_ = static_cast<int>(estimated_.size());
    z_.resize(obs.size());
  }

  AdjustmentResult run();

 private:
  void initial_surfaces(const ParamVector& x, std::vector<SurfaceSegment>& s, double& scale);
  void linearise(const ParamVector& x, const std::vector<SurfaceSegment>& s, double scale,
                 Linearisation& lin);
  bool solve(const Linearisation& lin, double lambda, VecN& dx,
             std::vector<Eigen::Vector3d>& ds) const;
  DeterminedSubspace determined(const Linearisation& lin) const;
  MatN information(const DeterminedSubspace& d) const;
  double bound(Param p) const;
  double robust_scale(std::size_t count);
  void analyse_observability(const Linearisation& lin, AdjustmentResult& r) const;

  const SensorModel& sensor_;
  std::span<const Observation> obs_;
  int num_segments_;
  const AdjustmentOptions& opt_;
  ParamVector start_;
  std::vector<Param> estimated_;
  ParamMask needed_{};
  int n_ = 0;
  int passes_ = 0;
  std::vector<float> z_;  // |normalised misclosure| of every return in the last pass
};

double finite_inverse_square(double sigma) {
  return std::isfinite(sigma) && sigma > 0 ? 1.0 / (sigma * sigma) : 0.0;
}

// Pseudo-inverse of a symmetric positive semi-definite matrix, treating eigenvalues below
// tolerance * largest as zero.
MatN pseudo_inverse(const MatN& N, double tolerance = 1e-14) {
  Eigen::SelfAdjointEigenSolver<MatN> es(N);
  const auto& ev = es.eigenvalues();
  const double cut = tolerance * std::max(ev.maxCoeff(), 0.0);
  VecN inv(ev.size());
  for (int i = 0; i < ev.size(); ++i) inv[i] = ev[i] > cut ? 1.0 / ev[i] : 0.0;
  return es.eigenvectors() * inv.asDiagonal() * es.eigenvectors().transpose();
}

void Adjuster::initial_surfaces(const ParamVector& x, std::vector<SurfaceSegment>& s,
                                double& scale) {
  std::vector<std::vector<double>> heights(static_cast<std::size_t>(num_segments_));
  Condition c;
  const Geolocator geo(sensor_, x);
  for (const auto& o : obs_) {
    geo.condition(o, SurfaceSegment{}, needed_, c, false);
    heights[static_cast<std::size_t>(o.segment)].push_back(c.point_height_m);
  }
  s.assign(static_cast<std::size_t>(num_segments_), SurfaceSegment{});
  for (std::size_t k = 0; k < heights.size(); ++k) {
    auto& h = heights[k];
    if (h.empty()) continue;
    std::nth_element(h.begin(), h.begin() + static_cast<std::ptrdiff_t>(h.size() / 2), h.end());
    s[k].height_m = h[h.size() / 2];
  }
  // Robust scale of the normalised misclosures about the median surfaces.
  std::size_t i = 0;
  for (const auto& o : obs_) {
    geo.condition(o, s[static_cast<std::size_t>(o.segment)], needed_, c, true);
    const double var = condition_variance(c, o, opt_.sigma_range_m, opt_.sigma_scan_angle_rad) +
                       opt_.surface_roughness_m * opt_.surface_roughness_m;
    z_[i++] = static_cast<float>(std::abs(c.misclosure_m) / std::sqrt(var));
  }
  scale = robust_scale(obs_.size());
}

double Adjuster::robust_scale(std::size_t count) {
  if (count == 0) return 1.0;
  std::vector<float> tmp(z_.begin(), z_.begin() + static_cast<std::ptrdiff_t>(count));
  std::nth_element(tmp.begin(), tmp.begin() + static_cast<std::ptrdiff_t>(tmp.size() / 2),
                   tmp.end());
  return std::max(kMadToSigma * static_cast<double>(tmp[tmp.size() / 2]), 1e-6);
}

void Adjuster::linearise(const ParamVector& x, const std::vector<SurfaceSegment>& s, double scale,
                         Linearisation& lin) {
  ++passes_;
  lin.segments.resize(static_cast<std::size_t>(num_segments_));
  for (auto& seg : lin.segments) seg.reset(n_);
  const double gate = opt_.gate_sigma * scale;
  const double rough2 = opt_.surface_roughness_m * opt_.surface_roughness_m;
  lin.sum_g2 = 0.0;
  lin.sum_range = 0.0;
  Condition c;
  VecN a(n_);
  std::size_t i = 0;
  const Geolocator geo(sensor_, x);
  for (const auto& o : obs_) {
    auto& seg = lin.segments[static_cast<std::size_t>(o.segment)];
    geo.condition(o, s[static_cast<std::size_t>(o.segment)], needed_, c, true);
    const double w =
        1.0 / (condition_variance(c, o, opt_.sigma_range_m, opt_.sigma_scan_angle_rad) + rough2);
    const double z = std::abs(c.misclosure_m) * std::sqrt(w);
    z_[i++] = static_cast<float>(z);
    if (z > gate) {
      ++seg.gated;
      seg.cost += gate * gate;
      continue;
    }
    for (int j = 0; j < n_; ++j) a[j] = c.d_dparams[index(estimated_[static_cast<std::size_t>(j)])];
    const Eigen::Vector3d& cs = c.d_dsurface;
    const double g = c.misclosure_m;
    seg.Nxx.selfadjointView<Eigen::Lower>().rankUpdate(a, w);
    seg.Nxs.noalias() += (w * a) * cs.transpose();
    seg.Nss.noalias() += (w * cs) * cs.transpose();
    seg.bx.noalias() += (w * g) * a;
    seg.bs.noalias() += (w * g) * cs;
    seg.cost += w * g * g;
    lin.sum_g2 += g * g;
    lin.sum_range += o.range_m;
    ++seg.used;
  }

  // Eliminate every segment's surface parameters.
  lin.N.setZero(n_, n_);
  lin.b.setZero(n_);
  lin.cost = lin.omega = 0.0;
  lin.used = lin.rejected = lin.segments_used = lin.prior_equations = 0;
  const double wt = finite_inverse_square(opt_.tilt_prior_sigma_rad);
  for (std::size_t k = 0; k < lin.segments.size(); ++k) {
    auto& seg = lin.segments[k];
    seg.Nxx.triangularView<Eigen::StrictlyUpper>() = seg.Nxx.transpose();
    if (seg.used < opt_.min_returns_per_segment) {
      lin.rejected += seg.used + seg.gated;
      lin.cost += static_cast<double>(seg.used + seg.gated) * gate * gate;
      continue;
    }
    Eigen::Matrix3d Nss = seg.Nss;
    seg.bs_with_prior = seg.bs;
    Nss(1, 1) += wt;
    Nss(2, 2) += wt;
    seg.bs_with_prior[1] += wt * s[k].tilt_north_rad;
    seg.bs_with_prior[2] += wt * s[k].tilt_east_rad;
    const double tilt_cost =
        wt * (s[k].tilt_north_rad * s[k].tilt_north_rad + s[k].tilt_east_rad * s[k].tilt_east_rad);
    Eigen::LDLT<Eigen::Matrix3d> ldlt(Nss);
    if (ldlt.info() != Eigen::Success || !ldlt.isPositive() || ldlt.rcond() < 1e-14) {
      lin.rejected += seg.used + seg.gated;
      lin.cost += static_cast<double>(seg.used + seg.gated) * gate * gate;
      continue;
    }
    seg.usable = true;
    seg.Nss_inv = ldlt.solve(Eigen::Matrix3d::Identity());
    const MatN3 K = seg.Nxs * seg.Nss_inv;
    lin.N.noalias() += seg.Nxx - K * seg.Nxs.transpose();
    lin.b.noalias() += seg.bx - K * seg.bs_with_prior;
    lin.cost += seg.cost + tilt_cost;
    lin.omega += (seg.cost - static_cast<double>(seg.gated) * gate * gate) + tilt_cost;
    lin.used += seg.used;
    lin.rejected += seg.gated;
    ++lin.segments_used;
    if (wt > 0) lin.prior_equations += 2;
  }
  lin.N_data = lin.N;
  for (int j = 0; j < n_; ++j) {
    const Param p = estimated_[static_cast<std::size_t>(j)];
    const double wp = finite_inverse_square(opt_.prior_sigma[index(p)]);
    if (wp == 0.0) continue;
    const double r = x[index(p)] - opt_.initial[index(p)];
    lin.N(j, j) += wp;
    lin.b[j] += wp * r;
    lin.cost += wp * r * r;
    lin.omega += wp * r * r;
    ++lin.prior_equations;
  }
}

// The directions that the data determine. In scaled coordinates y = S^-1 delta (S the
// observability bound of each parameter's kind times freeze_sigma_ratio), the data's information
// is M = S N_data S; an eigen-direction with eigenvalue below 1 is one whose data-sigma exceeds
// freeze_sigma_ratio times the bound. Such a
// direction is not estimated: the iterate does not move along it (otherwise an unobservable
// combination drifts, within its weak prior, to where nonlinear coupling contaminates the
// observable parameters), and the covariance there is the prior's, consistent with the value.
struct DeterminedSubspace {
  VecN scale;  // S
  Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, kNumParams, kNumParams> V;  // columns
  VecN eigenvalues;
};

DeterminedSubspace Adjuster::determined(const Linearisation& lin) const {
  DeterminedSubspace d;
  d.scale.resize(n_);
  for (int j = 0; j < n_; ++j) {
    d.scale[j] = opt_.observability.freeze_sigma_ratio * bound(estimated_[static_cast<std::size_t>(j)]);
  }
  const MatN M = d.scale.asDiagonal() * lin.N_data * d.scale.asDiagonal();
  const Eigen::SelfAdjointEigenSolver<MatN> es(M);
  int free = 0;
  for (int e = 0; e < n_; ++e) free += es.eigenvalues()[e] >= 1.0 ? 1 : 0;
  d.V = es.eigenvectors().rightCols(free);  // eigenvalues ascend
  d.eigenvalues = es.eigenvalues().tail(free);
  return d;
}

double Adjuster::bound(Param p) const {
  const auto& o = opt_.observability;
  return by_kind(o.max_sigma_angle_rad, o.max_sigma_length_m, o.max_sigma_time_s)[index(p)];
}

// Information of the estimate: the priors plus the data's information in the determined
// directions only. A parameter without a prior gets a vanishing one (1000 times the default
// sigma), so that an undetermined direction shows a huge sigma instead of a pseudo-inverse's zero.
MatN Adjuster::information(const DeterminedSubspace& d) const {
  const VecN lam = d.eigenvalues;
  MatN N = d.scale.cwiseInverse().asDiagonal() * (d.V * lam.asDiagonal() * d.V.transpose()) *
           d.scale.cwiseInverse().asDiagonal();
  const ParamVector fallback = default_prior_sigma();
  for (int j = 0; j < n_; ++j) {
    const int i = index(estimated_[static_cast<std::size_t>(j)]);
    const double sigma = std::isfinite(opt_.prior_sigma[i]) ? opt_.prior_sigma[i] : 1e3 * fallback[i];
    N(j, j) += 1.0 / (sigma * sigma);
  }
  return N;
}

// The damped Gauss-Newton step within the determined directions.
bool Adjuster::solve(const Linearisation& lin, double lambda, VecN& dx,
                     std::vector<Eigen::Vector3d>& ds) const {
  const DeterminedSubspace d = determined(lin);
  dx.setZero(n_);
  if (d.V.cols() > 0) {
    MatN M = d.scale.asDiagonal() * lin.N * d.scale.asDiagonal();
    M.diagonal() *= (1.0 + lambda);
    const MatN Mr = d.V.transpose() * M * d.V;
    const VecN br = d.V.transpose() * (d.scale.asDiagonal() * lin.b);
    const VecN z = -(pseudo_inverse(Mr) * br);
    dx = d.scale.asDiagonal() * (d.V * z);
  }
  if (!dx.allFinite()) return false;
  ds.assign(lin.segments.size(), Eigen::Vector3d::Zero());
  for (std::size_t k = 0; k < lin.segments.size(); ++k) {
    const auto& seg = lin.segments[k];
    if (!seg.usable) continue;
    ds[k] = -(seg.Nss_inv * (seg.bs_with_prior + seg.Nxs.transpose() * dx));
  }
  return true;
}

AdjustmentResult Adjuster::run() {
  AdjustmentResult r;
  r.estimate = start_;
  r.estimated = estimated_;
  if (n_ == 0) {
    r.status = AdjustmentStatus::nothing_to_estimate;
    return r;
  }
  if (obs_.empty()) return r;

  ParamVector x = start_;
  std::vector<SurfaceSegment> s;
  double scale = 1.0;
  initial_surfaces(x, s, scale);
  Linearisation lin, trial;
  linearise(x, s, scale, lin);

  double lambda = 0.0;
  bool converged = false;
  int it = 0;
  VecN dx;
  std::vector<Eigen::Vector3d> ds;
  while (it < opt_.max_iterations && !converged) {
    ++it;
    if (lin.segments_used == 0 || !solve(lin, lambda, dx, ds)) break;
    ParamVector xt = x;
    for (int j = 0; j < n_; ++j) xt[index(estimated_[static_cast<std::size_t>(j)])] += dx[j];
    std::vector<SurfaceSegment> st = s;
    for (std::size_t k = 0; k < st.size(); ++k) {
      st[k].height_m += ds[k][0];
      st[k].tilt_north_rad += ds[k][1];
      st[k].tilt_east_rad += ds[k][2];
    }
    linearise(xt, st, scale, trial);
    if (trial.cost <= lin.cost * (1.0 + 1e-12)) {
      const MatN cov = pseudo_inverse(information(determined(lin)));
      double step_ratio = 0.0;
      for (int j = 0; j < n_; ++j) {
        step_ratio = std::max(step_ratio, std::abs(dx[j]) / std::sqrt(std::max(cov(j, j), 1e-300)));
      }
      x = xt;
      s = std::move(st);
      std::swap(lin, trial);
      lambda = lambda < 1e-9 ? 0.0 : lambda * 0.1;
      const double new_scale = robust_scale(obs_.size());
      const bool scale_moved = std::abs(new_scale - scale) > 0.1 * scale;
      if (scale_moved) {
        scale = new_scale;
        linearise(x, s, scale, lin);
      }
      converged = step_ratio < opt_.convergence_sigma_ratio && !scale_moved;
    } else {
      lambda = std::max(1e-6, lambda * 10.0);
      if (lambda > 1e10) break;
    }
  }

  r.iterations = it;
  r.passes = passes_ + 2;  // plus the two passes of initial_surfaces
  r.returns_used = lin.used;
  r.returns_rejected = lin.rejected;
  r.segments_used = lin.segments_used;
  r.surfaces = s;
  r.estimate = x;
  const std::size_t unknowns = static_cast<std::size_t>(n_) + 3 * lin.segments_used;
  const std::size_t equations = lin.used + lin.prior_equations;
  if (lin.segments_used == 0 || equations <= unknowns) {
    r.status = AdjustmentStatus::not_enough_returns;
    return r;
  }
  r.status = converged ? AdjustmentStatus::ok : AdjustmentStatus::not_converged;
  r.sigma0_squared = lin.omega / static_cast<double>(equations - unknowns);
  r.residual_rms_m = std::sqrt(lin.sum_g2 / static_cast<double>(lin.used));
  const MatN cov =
      pseudo_inverse(information(determined(lin))) * std::max(1.0, r.sigma0_squared);
  r.covariance = cov;
  r.correlation.resize(n_, n_);
  for (int i = 0; i < n_; ++i) {
    r.sigma[index(estimated_[static_cast<std::size_t>(i)])] = std::sqrt(std::max(cov(i, i), 0.0));
  }
  for (int i = 0; i < n_; ++i) {
    for (int j = 0; j < n_; ++j) {
      const double d = std::sqrt(std::max(cov(i, i) * cov(j, j), 0.0));
      r.correlation(i, j) = d > 0 ? cov(i, j) / d : (i == j ? 1.0 : 0.0);
    }
  }
  analyse_observability(lin, r);
  propagate_tpu(sensor_, x, estimated_, r.covariance, lin.sum_range / static_cast<double>(lin.used),
                r.tpu_horizontal_m, r.tpu_vertical_m);
  return r;
}

void Adjuster::analyse_observability(const Linearisation& lin, AdjustmentResult& r) const {
  std::vector<std::string> reasons(static_cast<std::size_t>(n_));
  auto add = [&](int j, const std::string& why) {
    auto& s = reasons[static_cast<std::size_t>(j)];
    if (!s.empty()) s += "; ";
    s += why;
  };
  auto pname = [&](int j) { return std::string(name(estimated_[static_cast<std::size_t>(j)])); };
  char buf[160];

  // Rank: near-null directions of the data's own (prior-free) information.
  VecN d = lin.N_data.diagonal();
  std::vector<int> informed;
  for (int j = 0; j < n_; ++j) {
    if (!(d[j] > 0.0)) {
      add(j, "the data carry no information on it");
    } else {
      informed.push_back(j);
    }
  }
  const int m = static_cast<int>(informed.size());
  if (m > 0) {
    MatN M(m, m);
    for (int a = 0; a < m; ++a)
      for (int b = 0; b < m; ++b)
        M(a, b) = lin.N_data(informed[a], informed[b]) / std::sqrt(d[informed[a]] * d[informed[b]]);
    Eigen::SelfAdjointEigenSolver<MatN> es(M);
    for (int e = 0; e < m; ++e) {
      if (es.eigenvalues()[e] >= opt_.observability.rank_tolerance) continue;
      const auto v = es.eigenvectors().col(e);
      std::vector<int> members;
      for (int a = 0; a < m; ++a) {
        if (std::abs(v[a]) > 0.2) members.push_back(informed[a]);
      }
      for (int j : members) {
        std::string others;
        for (int k : members) {
          if (k == j) continue;
          others += (others.empty() ? "" : ", ") + pname(k);
        }
        add(j, others.empty() ? "rank-deficient geometry"
                              : "rank-deficient geometry: not separable from " + others);
      }
    }
  }

  for (int j = 0; j < n_; ++j) {
    const Param p = estimated_[static_cast<std::size_t>(j)];
    for (int k = 0; k < n_; ++k) {
      if (k != j && std::abs(r.correlation(j, k)) > opt_.observability.max_correlation) {
        std::snprintf(buf, sizeof buf, "correlation %.5f with %s", r.correlation(j, k),
                      pname(k).c_str());
        add(j, buf);
      }
    }
    const double sigma = r.sigma[index(p)];
    const double limit = bound(p);
    if (sigma > limit) {
      std::snprintf(buf, sizeof buf, "sigma %.4g %s exceeds the bound %.4g %s",
                    to_display(p, sigma), std::string(display_unit(p)).c_str(),
                    to_display(p, limit), std::string(display_unit(p)).c_str());
      add(j, buf);
    }
    const double prior = opt_.prior_sigma[index(p)];
    if (std::isfinite(prior) && sigma > opt_.observability.prior_ratio * prior) {
      add(j, "determined by its prior, not by the data");
    }
  }
  for (int j = 0; j < n_; ++j) {
    if (!reasons[static_cast<std::size_t>(j)].empty()) {
      r.unobservable.push_back({estimated_[static_cast<std::size_t>(j)],
                                reasons[static_cast<std::size_t>(j)]});
    }
  }
}

}  // namespace

ParamVector default_prior_sigma() { return by_kind(30.0 * std::numbers::pi / 180.0, 10.0, 1.0); }

std::string_view to_string(AdjustmentStatus s) {
  switch (s) {
    case AdjustmentStatus::ok:
      return "ok";
    case AdjustmentStatus::not_converged:
      return "not_converged";
    case AdjustmentStatus::not_enough_returns:
      return "not_enough_returns";
    case AdjustmentStatus::nothing_to_estimate:
      return "nothing_to_estimate";
  }
  return "unknown";
}

bool AdjustmentResult::observable(Param p) const {
  return std::none_of(unobservable.begin(), unobservable.end(),
                      [p](const UnobservableParam& u) { return u.param == p; });
}

AdjustmentResult adjust(const SensorModel& sensor, std::span<const Observation> observations,
                        int num_segments, const AdjustmentOptions& options,
                        const ParamVector* start) {
  return Adjuster(sensor, observations, num_segments, options,
                  start != nullptr ? *start : options.initial)
      .run();
}

void propagate_tpu(const SensorModel& sensor, const ParamVector& x,
                   std::span<const Param> estimated, const Eigen::MatrixXd& covariance,
                   double range_m, double& horizontal_m, double& vertical_m) {
  horizontal_m = vertical_m = 0.0;
  if (estimated.empty() || covariance.rows() != static_cast<Eigen::Index>(estimated.size())) return;
  Observation o;
  o.range_m = range_m;
  set_attitude(o, 0.0, 0.0, 0.0);
  o.latency_lin_s = x[index(Param::time_latency)];
  GeolocationJacobians jac;
  const Geolocator geo(sensor, x);
  Eigen::MatrixXd J(3, static_cast<Eigen::Index>(estimated.size()));
  constexpr int kSteps = 72;
  for (int k = 0; k < kSteps; ++k) {
    o.scan_angle_rad = 2.0 * std::numbers::pi * k / kSteps - std::numbers::pi;
    geo.offset(o, &jac);
    for (std::size_t j = 0; j < estimated.size(); ++j) {
      J.col(static_cast<Eigen::Index>(j)) = jac.d_dparams.col(index(estimated[j]));
    }
    const Eigen::Matrix3d C = J * covariance * J.transpose();
    const Eigen::Matrix2d Ch = C.topLeftCorner<2, 2>();
    const double hmax = Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d>(Ch).eigenvalues().maxCoeff();
    horizontal_m = std::max(horizontal_m, std::sqrt(std::max(hmax, 0.0)));
    vertical_m = std::max(vertical_m, std::sqrt(std::max(C(2, 2), 0.0)));
  }
}

PreparedData prepare_observations(const Trajectory& trajectory,
                                  std::span<const ReturnSample> returns,
                                  const PreparationOptions& opt) {
  PreparedData out;
  out.observations.reserve(returns.size());
  if (trajectory.empty()) {
    out.dropped_outside_ins = returns.size();
    return out;
  }
  const std::int64_t t0 = trajectory.start_ns();
  const auto latency_ns = static_cast<std::int64_t>(std::llround(opt.latency_s * 1e9));
  std::map<std::int64_t, std::int32_t> segment_of_bin;
  std::vector<LocalTangentFrame> frames;  // tangent frame of each segment, at its first return
  InterpolatedPose pose;
  for (const auto& rs : returns) {
    if (!std::isfinite(rs.range_m) || !std::isfinite(rs.scan_angle_rad) ||
        rs.range_m < opt.min_range_m || rs.range_m > opt.max_range_m) {
      ++out.dropped_invalid;
      continue;
    }
    if (opt.surface_flag_required && (rs.flags & kFlagWaterSurface) == 0) {
      ++out.dropped_not_surface;
      continue;
    }
    const PoseStatus st = trajectory.pose_at(rs.time_ns + latency_ns, pose);
    if (st == PoseStatus::outside_coverage) {
      ++out.dropped_outside_ins;
      continue;
    }
    if (st == PoseStatus::in_gap) {
      ++out.dropped_ins_gap;
      continue;
    }
    const std::int64_t bin = (rs.time_ns - t0) / std::max<std::int64_t>(opt.segment_ns, 1);
    const auto [it, inserted] =
        segment_of_bin.try_emplace(bin, static_cast<std::int32_t>(frames.size()));
    if (inserted) frames.emplace_back(pose.position);
    const std::int32_t segment = it->second;
    Observation o;
    o.time_ns = rs.time_ns;
    o.range_m = rs.range_m;
    o.scan_angle_rad = rs.scan_angle_rad;
    set_attitude(o, pose.roll_rad, pose.pitch_rad, pose.heading_rad);
    o.R_n_b = pose.R_n_b;
    o.v_n_mps = pose.v_n_mps;
    o.omega_b_radps = pose.omega_b_radps;
    o.height_m = pose.position.height_m;
    const Eigen::Vector3d ned = frames[static_cast<std::size_t>(segment)].ned_of(pose.position);
    o.north_m = ned.x();
    o.east_m = ned.y();
    o.radii = local_radii(pose.position.latitude_rad, pose.position.height_m);
    o.latency_lin_s = opt.latency_s;
    o.sigma_attitude_rad = pose.sigma_attitude_rad;
    o.sigma_position_m = pose.sigma_position_m;
    o.segment = segment;
    out.observations.push_back(o);
  }
  out.num_segments = static_cast<int>(frames.size());
  return out;
}

AdjustmentResult calibrate_batch(const SensorModel& sensor, const Trajectory& trajectory,
                                 std::span<const ReturnSample> returns,
                                 const PreparationOptions& preparation,
                                 const AdjustmentOptions& options, PreparedData* prepared) {
  PreparationOptions prep = preparation;
  prep.latency_s = options.initial[index(Param::time_latency)];
  const bool latency = options.estimate[static_cast<std::size_t>(index(Param::time_latency))];
  ParamVector start = options.initial;
  PreparedData data;
  AdjustmentResult r;
  for (int round = 0; round < 5; ++round) {
    data = prepare_observations(trajectory, returns, prep);
    r = adjust(sensor, data.observations, data.num_segments, options, &start);
    const double tau = r.estimate[index(Param::time_latency)];
    if (!latency || std::abs(tau - prep.latency_s) < 1e-3) break;
    // Re-interpolate at the new latency and go on from the estimate; the prior stays.
    prep.latency_s = tau;
    start = r.estimate;
  }
  if (prepared != nullptr) *prepared = std::move(data);
  return r;
}

}  // namespace calmon
