// Sufficient statistics of a block of returns, exact in the sensor rotation.
//
// A return's misclosure is affine in the nine entries of the sensor rotation
// R_s = R_b_s(boresight) * offset_rotation(scan_azimuth_offset) (observation.hpp), and, to
// first order about the block's linearisation point, in the other parameters (lever arm, range
// bias, nadir offset, INS-to-vessel angles, latency; their second-order terms stay under a
// millimetre for the misalignments a monitor meets):
//   g(x, ds, e) = g_lin + f^T z(x) + c_s^T ds + d_att^T e
//   z(x) = [vec R_s(x) - vec R_s(x_lin); y(x) - y(x_lin)]     (y: the linear parameters)
// with ds the change of the block's surface (height, north tilt, east tilt) and e a constant INS
// attitude error (for the consider covariance). A block sums w [f; c_s; d_att; g][..]^T; with its
// surface eliminated (Schur complement, tilt prior included) it becomes a quadratic form Q over
// [z; e; 1] whose value at any x is the block's weighted sum of squared misclosures at its best
// surface: no linearisation point can go stale. Blocks of different linearisation points are
// summed after an exact affine shift into one frame (BlockQuadratic::shifted_to).
//
// Conventions: N delta = -b, b the half-gradient; Q's index layout is [z (p) | e (3) | 1].
#pragma once

#include "calmon/adjustment.hpp"
#include "calmon/normal_equations.hpp"
#include "calmon/observation.hpp"
#include "calmon/params.hpp"

#include <Eigen/Core>

#include <array>
#include <cstdint>
#include <vector>

namespace calmon {

/// boresight_roll, boresight_pitch, boresight_yaw and scan_azimuth_offset: they act through R_s.
bool is_rotation_param(Param p);

struct ParameterLayout {
  std::vector<Param> params;   // estimated and applicable to the sensor, CONVENTIONS.md order
  ParamMask needed{};          // their partials, computed per return
  bool rotation = false;       // some rotation parameter is estimated: z starts with vec R_s
  std::vector<Param> linear;   // the other estimated parameters, in params order
  int n() const { return static_cast<int>(params.size()); }
  int features() const { return (rotation ? 9 : 0) + static_cast<int>(linear.size()); }
};
ParameterLayout make_layout(const ParamMask& estimate, const SensorModel& sensor);

inline constexpr int kMaxFeatures = 9 + kNumParams - 4;
inline constexpr int kMaxQuadratic = kMaxFeatures + 4;       // [z | e | 1]
inline constexpr int kMaxAccumulation = kMaxFeatures + 7;    // [f | c_s | d_att | g]
using MatQ = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, kMaxQuadratic, kMaxQuadratic>;
using VecF = Eigen::Matrix<double, Eigen::Dynamic, 1, 0, kMaxFeatures, 1>;

/// R_s and its partials with respect to roll, pitch, yaw and the scan offset.
struct SensorRotation {
  Eigen::Matrix3d R;
  std::array<Eigen::Matrix3d, 4> dR;
};
SensorRotation sensor_rotation(const SensorModel& sensor, const ParamVector& x);

/// A block's accumulated returns before its surface is eliminated.
/// The per-return kernel: the lower triangle of the m x m column-major A += w v v^T (fixed-size
/// and AVX2 versions for the common sizes; equal to Eigen's selfadjoint rank update, tested).
void rank1_lower(double* A, const double* v, double w, int m);
/// The same for k returns at once: A += sum_r w[r] v_r v_r^T with v_r at V + r * m (the
/// accumulator queues kRankBatch returns and adds them together).
inline constexpr int kRankBatch = 8;
void rankk_lower(double* A, const double* V, const double* w, int k, int m);

class BlockAccumulator {
 public:
  using Augmented = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, kMaxAccumulation, kMaxAccumulation>;
  void reset(const ParameterLayout& layout);
  /// One return's row (Geolocator::window_row): [d_drotation (with the rotation) | linear
  /// partials | d_dsurface | attitude observables | misclosure], features() + 7 entries.
  void add_row(const double* v, double weight);
  /// The accumulated lower triangle (the returns still queued are added first).
  const Augmented& matrix() const;
  int features() const { return p_; }
  std::size_t count() const { return count_; }

 private:
  void flush() const;
  const ParameterLayout* layout_ = nullptr;
  int p_ = 0;
  mutable Augmented M_;
  // Returns queued for the next rank-kRankBatch update: rows at V_ + r * m, weights w_.
  mutable int queued_ = 0;
  std::array<double, kRankBatch * kMaxAccumulation> V_{};
  std::array<double, kRankBatch> w_{};
  std::size_t count_ = 0;
};

/// A block's quadratic form over [z; e; 1] at its own linearisation point.
struct BlockQuadratic {
  Eigen::MatrixXd Q;   // exact size (p + 4): a window stores sixty of these
  ParamVector x_lin = ParamVector::Zero();
  Eigen::Matrix3d R_lin = Eigen::Matrix3d::Identity();  // R_s at x_lin
  // Recovery of the block's surface change at any z: ds = surface_gain * [z; e; 1].
  Eigen::Matrix<double, 3, Eigen::Dynamic> surface_gain;
  int p = 0;
  /// The same form in the frame of another linearisation point (an exact affine shift).
  BlockQuadratic shifted_to(const ParamVector& x_frame, const Eigen::Matrix3d& R_frame,
                            const ParameterLayout& layout) const;
};

/// Adds the tilt prior (weight, prior mean zero, current tilts of `surface`) and eliminates the
/// surface. False when the surface is not determined.
bool eliminate_surface(const BlockAccumulator& acc, double tilt_weight, const SurfaceSegment& surface,
                       const ParamVector& x_lin, const Eigen::Matrix3d& R_lin, BlockQuadratic& out);

/// The value, half-gradient and Gauss-Newton normal matrix of a sum of block forms at x.
struct QuadraticEval {
  double cost = 0.0;
  VecN b;     // half-gradient: N delta = -b
  MatN N;     // J^T Q_zz J
  MatN3 H;    // J^T Q_ze: sensitivity of the gradient to a constant attitude error
};

/// Sum of block forms in one frame (a linearisation point), with Gauss-Newton on it.
class QuadraticProblem {
 public:
  QuadraticProblem(const SensorModel& sensor, const ParameterLayout& layout, const ParamVector& frame);
  void add(const BlockQuadratic& block);           // shifted into the frame
  void add_in_frame(const Eigen::MatrixXd& Q) { Q_ += Q; }  // already in the frame
  void clear() { Q_.setZero(); }
  QuadraticEval evaluate(const ParamVector& x) const;
  /// z(x) and dz/dx_estimated (p x n) in this frame.
  void features_at(const ParamVector& x, VecF& z, Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, kMaxFeatures, kNumParams>& J) const;
  const MatQ& Q() const { return Q_; }
  const ParamVector& frame() const { return frame_; }
  const Eigen::Matrix3d& frame_rotation() const { return R_frame_; }
  const ParameterLayout& layout() const { return layout_; }
  const SensorModel& sensor() const { return sensor_; }

 private:
  const SensorModel& sensor_;
  const ParameterLayout& layout_;
  ParamVector frame_;
  Eigen::Matrix3d R_frame_;
  MatQ Q_;
};

struct QuadraticSolution {
  ParamVector x = ParamVector::Zero();
  QuadraticEval at_solution;     // data only, no priors
  DeterminedSubspace determined;
  int iterations = 0;
  bool converged = false;
};

/// Minimises the problem plus Gaussian priors (mean prior_mean, sigma prior_sigma; kNoPrior: none)
/// by Gauss-Newton with Levenberg-Marquardt damping, stepping only along the directions the data
/// determine (normal_equations.hpp), from `start`.
QuadraticSolution solve(const QuadraticProblem& problem, const ParamVector& start, const ParamVector& prior_mean,
                        const ParamVector& prior_sigma, const ObservabilityOptions& observability,
                        int max_iterations = 30);

/// The estimated parameters of a full vector, in layout order.
VecN gather(const ParameterLayout& layout, const ParamVector& x);

/// The Bartlett kernel's weight of two blocks d apart, for kernel sums over pairs within `lag`
/// blocks: 1 - d / (lag + 1).
inline double bartlett_weight(std::int64_t d, int lag) { return 1.0 - static_cast<double>(d) / (lag + 1.0); }

/// The window's blocks as the honest covariance's kernel sums see them: block k couples to a
/// constant INS attitude error through A[k] = J^T Q_k[z, e] and to the parameters through
/// N[k] = J^T Q_k[z, z] J; t[k] is its mid-time (seconds) and index[k] its block number, both
/// ascending.
struct KernelBlocks {
  std::vector<MatN3> A;
  std::vector<MatN> N;
  std::vector<double> t;
  std::vector<std::int64_t> index;
  std::size_t size() const { return t.size(); }
};

/// The slow INS attitude error's expected share of the Bartlett kernel sum of the blocks'
/// demeaned scores s_k = H_k e_k - N_k G sum_m H_m e_m, with
/// Cov(e_k, e_l) = diag(attitude_variance) exp(-|t_k - t_l| / tau) and G the determined inverse:
///   sum over pairs k <= l with index[l] - index[k] <= lag of kw (E_kl + E_kl^T) / 2,
///   kw = bartlett_weight(d, lag) (twice that when l != k), E_kl = Cov(s_k, s_l).
/// Computed with each block's pair sums taken first (scaled additions), so that its products
/// are O(K n^3), not O(K lag n^3) (window.cpp's solve spent three quarters of its time here).
MatN slow_attitude_kernel_sum(const KernelBlocks& b, const Eigen::Vector3d& attitude_variance, double tau_s,
                              const MatN& G, int lag);
/// The same, pair by pair as derived: the reference the tests hold the fast one to.
MatN slow_attitude_kernel_sum_reference(const KernelBlocks& b, const Eigen::Vector3d& attitude_variance,
                                        double tau_s, const MatN& G, int lag);

/// The covariance that a slow INS attitude error, Cov(e_k, e_l) = diag(attitude_variance)
/// exp(-|t_k - t_l| / tau), gives a response sum_k W[k] e_k:
///   sum over all k, l of W[k] diag(attitude_variance) exp(-|t_k - t_l| / tau) W[l]^T,
/// with t ascending, by one forward and one backward recursion over the blocks (O(K)). The
/// window's estimate moves by -R sum_k A_k e_k (R its response to a gradient, the inverse
/// information where every direction is determined; A_k the block couplings): where the A_k are alike from block to block (roll and pitch, which the error moves
/// one to one) that is the error's mean over the window times their sum, but yaw is seen only
/// through the aircraft's attitude changes, its A_k change sign with them and sum to about zero,
/// and the error's variation inside the window is what moves it.
MatN markov_response_covariance(const std::vector<MatN3>& W, const std::vector<double>& t,
                                const Eigen::Vector3d& attitude_variance, double tau_s);
/// The same, pair by pair as defined: the reference the tests hold the recursion to.
MatN markov_response_covariance_reference(const std::vector<MatN3>& W, const std::vector<double>& t,
                                          const Eigen::Vector3d& attitude_variance, double tau_s);

}  // namespace calmon
