// Building blocks shared by the batch adjustment and the sliding-window estimator: the normal
// equations of one surface segment (or time block), the elimination of its surface height and
// tilt, the directions the data determine, and the observability verdict.
//
// Sign convention: N delta = -b, with b = sum w a g the gradient at the linearisation point.
#pragma once

#include "calmon/adjustment.hpp"
#include "calmon/observation.hpp"
#include "calmon/params.hpp"

#include <Eigen/Core>

#include <cstdint>
#include <span>
#include <vector>

namespace calmon {

using MatN = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, kNumParams, kNumParams>;
using VecN = Eigen::Matrix<double, Eigen::Dynamic, 1, 0, kNumParams, 1>;
using MatN3 = Eigen::Matrix<double, Eigen::Dynamic, 3, 0, kNumParams, 3>;

inline constexpr double kMadToSigma = 1.482602218505602;

/// 1/sigma^2, or 0 for an infinite (absent) sigma.
double finite_inverse_square(double sigma);
/// Pseudo-inverse of a symmetric positive semi-definite matrix.
MatN pseudo_inverse(const MatN& N, double tolerance = 1e-14);

/// The estimated parameters of a run, in row order, and the mask of their partials.
struct Selection {
  std::vector<Param> params;
  ParamMask needed{};
  int n() const { return static_cast<int>(params.size()); }
};
Selection select(const ParamMask& estimate, const SensorModel& sensor);

/// One return, linearised: what the batch needs of its condition, its equivalent weight and its
/// gathered A row.
struct LinearisedReturn {
  using Vec6 = Eigen::Matrix<double, 6, 1>;
  double misclosure_m = 0.0;   // g
  double point_height_m = 0.0; // h(p)
  Eigen::Vector3d d_dsurface;  // d g / d(height, tilt_n, tilt_e)
  double weight = 0.0;   // 1 / (D C_l D^T + roughness^2)
  double weight_sensor = 0.0;  // 1 / (range and scan-angle part of D C_l D^T + roughness^2)
  Vec6 d_ins;            // partials by the INS observables: roll, pitch, heading, north, east, down
  Vec6 sigma_ins;        // the white INS sigmas those errors have (the weight's INS part)
  double z2 = 0.0;       // g^2 w, the squared normalised misclosure (gated as z2 > gate^2)
  VecN a;                // A row of the estimated parameters
};
/// The batch's linearisation of one return, from Geolocator::window_row (the condition's algebra
/// written out in scalars, with fused multiply-adds where the CPU has them).
void linearise_return(const Geolocator& geo, const Observation& obs, const SurfaceSegment& surface,
                      const Selection& sel, const AdjustmentOptions& opt, LinearisedReturn& out);
/// linearise_return of four returns at once (Geolocator::window_rows4; the tests hold it to
/// linearise_return). False, with nothing written, where window_rows4 does not apply.
bool linearise_returns4(const Geolocator& geo, const Observation* const obs[4], const SurfaceSegment* const surface[4],
                        const Selection& sel, const AdjustmentOptions& opt, LinearisedReturn* const out[4]);
/// The same from Geolocator::condition (Eigen's vectors, the plain reference the tests hold the
/// fast form to: 1e-12 relative).
void linearise_return_reference(const Geolocator& geo, const Observation& obs, const SurfaceSegment& surface,
                                const Selection& sel, const AdjustmentOptions& opt, LinearisedReturn& out);

/// Normal equations of one segment before its surface parameters are eliminated. Returns are
/// accumulated as one rank-1 update of the augmented matrix of [a, c_s, (d_att,) g]; finalize()
/// (called by eliminate()) unpacks it into the blocks below.
struct SegmentNormals {
  using Augmented = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, kNumParams + 7, kNumParams + 7>;
  using AugmentedVec = Eigen::Matrix<double, Eigen::Dynamic, 1, 0, kNumParams + 7, 1>;
  Augmented M;
  AugmentedVec v;
  int n = 0;
  bool with_consider = false;
  // Three parameters without the consider columns (m = 7, the common case): the returns' rank-1
  // updates go to P, full columns of eight (two 4-lane registers each, rank1_padded7), and are
  // added to M's lower triangle by finalize(): the same products as rank1_lower_7's.
  bool padded = false;
  alignas(32) double P[7][8];
  MatN3 Hx;                  // sum w a d_att^T (with_consider)
  Eigen::Matrix3d Hs;        // sum w c_s d_att^T (with_consider)
  MatN Nxx;
  MatN3 Nxs;
  Eigen::Matrix3d Nss;
  VecN bx;
  Eigen::Vector3d bs;
  std::size_t used = 0;
  std::size_t gated = 0;
  double cost = 0.0;  // sum w g^2 of the used returns
  // After eliminate():
  bool usable = false;
  Eigen::Matrix3d Nss_inv;
  Eigen::Vector3d bs_with_prior;

  void reset(int n, bool with_consider = false);
  void add(const LinearisedReturn& r);
  /// The return's augmented vector [a, c_s, (d_att,) g], in v.
  const AugmentedVec& augmented(const LinearisedReturn& r);
  void finalize();
  /// Adds the tilt prior (weight wt, residual = current tilts) and eliminates the surface:
  /// N += Nxx - Nxs Nss^-1 Nsx, b += bx - Nxs Nss^-1 bs. Returns false (segment unusable) when
  /// the surface is not determined. tilt_cost receives the tilt prior's cost.
  bool eliminate(double tilt_weight, const SurfaceSegment& surface, MatN& N, VecN& b,
                 double& tilt_cost);
  /// Surface correction for a parameter step dx: ds = -Nss^-1 (bs + Nsx dx).
  Eigen::Vector3d surface_step(const VecN& dx) const;
};

/// What the batch's sums read of an observation besides its linearisation: its time, segment
/// and range, and the INS interval it was interpolated in. A pass whose returns are linearised
/// where they are prepared carries these instead of the observation (adjustment.cpp).
struct ReturnKeys {
  std::int64_t time_ns = 0;
  std::int32_t segment = 0;
  double range_m = 0.0;
  std::int64_t ins_start_ns = 0, ins_end_ns = 0;
  double ins_fraction = 0.0;
};
inline ReturnKeys keys_of(const Observation& o) {
  return {o.time_ns, o.segment, o.range_m, o.ins_start_ns, o.ins_end_ns, o.ins_fraction};
}

/// The INS share of one group of returns that were interpolated between the same two INS
/// solutions (adjustment.hpp, "Weights"): a return's INS error is (1 - f) e_a + f e_b, so the
/// group's misclosures depend on the twelve errors of its two solutions through the columns
/// [(1 - f) d, f d]. Added return by return beside the segment's own rank-1 update with the
/// sensor weight; flush() applies the group's Woodbury correction to the segment.
struct InsShare {
  static constexpr int kDim = 12;
  using MatQ = Eigen::Matrix<double, kDim, kDim>;
  using VecQ = Eigen::Matrix<double, kDim, 1>;
  using MatAugQ = Eigen::Matrix<double, Eigen::Dynamic, kDim, 0, kNumParams + 7, kDim>;
  bool open = false;
  std::int32_t segment = 0;
  std::int64_t start_ns = 0, end_ns = 0;
  MatAugQ B;    // sum w v u^T
  MatQ C;       // sum w u u^T (lower triangle)
  VecQ sigma;   // white INS sigmas of the two solutions (from the group's first return)
  /// The return's columns u = [(1 - f) d, f d].
  static VecQ columns(const ReturnKeys& obs, const LinearisedReturn& r);
  /// Whether obs belongs to the open group (an unknown INS interval never shares).
  bool holds(const ReturnKeys& obs) const;
  /// Opens the group (if not open) with obs's segment, interval and sigmas, B of `rows` rows.
  void open_for(const ReturnKeys& obs, const LinearisedReturn& r, int rows);
  void add(const ReturnKeys& obs, const SegmentNormals::AugmentedVec& v, const LinearisedReturn& r);
  /// Q = (S^-1 + C)^-1, formed as Sh (I + Sh C Sh)^-1 Sh with Sh = diag(sigma), so that a zero
  /// sigma simply contributes nothing.
  MatQ q() const;
  /// M -= B Q B^T on the segment's augmented matrix (lower triangle), and closes the group.
  void flush(std::vector<SegmentNormals>& segments);
};

/// The slow INS errors' share of one group of returns in the honest covariance (adjustment.cpp):
/// A += v (u f^T + f u^T - u u^T) in the lower triangle of the column-major n x n A, for one INS
/// component of variance v, the group's column u of it and f of the forward recursion
/// F_G = rho F_G-1 + U_G (already updated), so that the sum over groups is sum_GG' rho U_G U_G'^T.
void slow_share_lower(double* A, const double* u, const double* f, double v, int n);
/// The same for a group of one return, whose six columns are u_c = d_c h: updates the recursion
/// F (column-major n x 6) as f_c = rho f_c + d_c h (rho_att for the three attitude components,
/// rho_pos for the three of position) and adds the six shares at once as h q^T + q h^T - s h h^T,
/// q = sum_c v_c d_c f_c, s = sum_c v_c d_c^2, v_c = sigma_c^2: one rank-2 update where six calls
/// of slow_share_lower make six (the same to rounding; Adjustment.SlowShareOfOneReturnEquals...).
void slow_share_single(double* A, double* F, const double* h, const double* d, const double* sigma, double rho_att,
                       double rho_pos, int n);
/// A return's white INS columns and score in the same sums, for a return weighted as independent
/// with influence h (n) and INS partials d (6) at fraction f of its interval and misclosure g:
/// Ta += (1 - f) h d^T and Tb += f h d^T (column-major n x 6: its shares of the errors of the
/// solutions before and after it), score += g h. Summed over an interval's returns before they
/// meet the solutions' records (Adjustment.WhiteShareOfReturnsEqualsTheirOuterProducts).
void white_share_single(double* Ta, double* Tb, double* score, const double* h, const double* d, double f, double g,
                        int n);

/// The honest covariance's sums of returns weighted as independent with three parameters (the
/// boresight alone, the common case), kept in columns of four whose fourth entry stays zero, so
/// that one return's work is a few dozen 4-lane operations (AVX2 where the CPU has it):
/// `sensor` and `slow` are the full 3 x 3 sensor and slow INS shares by columns, `F` the slow
/// recursion per INS component, `Ta` and `Tb` the open INS interval's white columns.
struct alignas(32) HonestSums3 {
  double sensor[3][4] = {};
  double slow[3][4] = {};
  double F[6][4] = {};
  double Ta[6][4] = {}, Tb[6][4] = {};
};
/// One return into them: h = w (a - K c) with K's three columns K[m] (3 entries and a zero), then
/// what rank1_lower (h h^T / w_sensor), white_share_single (into Ta and Tb, and g h into score)
/// and, with `slow`, slow_share_single add, the same products in the same order but for fused
/// multiply-adds and full columns for lower triangles (Adjustment.IntervalSumsEqualTheReturnBy-
/// ReturnSums holds the sigmas to 1e-11 of the per-parameter-count kernels').
void honest_sums3_add(HonestSums3& s, double (*Ta)[4], double (*Tb)[4], const double* a, const double (*K)[4],
                      const double* c, double w, double w_sensor, const double* d, double f, double g, double* score,
                      bool slow, const double* sigma, double rho_att, double rho_pos);

/// Directions that the data determine to within freeze_sigma_ratio times the bounds. A direction
/// outside is not estimated: steps do not move along it and its covariance is the prior's.
struct DeterminedSubspace {
  VecN scale;  // per parameter: freeze_sigma_ratio * bound
  MatN V;      // orthonormal columns in scaled coordinates
  VecN eigenvalues;
};
double observability_bound(Param p, const ObservabilityOptions& o);
DeterminedSubspace determined_subspace(const MatN& N_data, std::span<const Param> params,
                                       const ObservabilityOptions& o);
/// Information of the estimate: priors plus the data's information in the determined directions.
/// A parameter without a prior gets a vanishing one (1000 times the default sigma).
MatN estimate_information(const DeterminedSubspace& d, std::span<const Param> params,
                          const ParamVector& prior_sigma);
/// The damped Gauss-Newton step within the determined directions: (N + lambda diag) dx = -b.
VecN determined_step(const DeterminedSubspace& d, const MatN& N, const VecN& b, double lambda);

/// The observability verdict (see adjustment.hpp): rank of the data's information, correlation,
/// sigma against the bound, and the prior's share.
std::vector<UnobservableParam> analyse_observability(const MatN& N_data, const Eigen::MatrixXd& correlation,
                                                     const ParamVector& sigma,
                                                     std::span<const Param> params,
                                                     const ParamVector& prior_sigma,
                                                     const ObservabilityOptions& o);

/// The information of a score covariance C (of the reduced gradient) within the determined
/// directions: what estimate_information() keeps of N_data when C = N_data.
MatN project_to_determined(const DeterminedSubspace& d, const MatN& C);
/// The prior information estimate_information() adds (diagonal).
MatN prior_information(std::span<const Param> params, const ParamVector& prior_sigma);

/// Correlation matrix of a covariance.
Eigen::MatrixXd correlation_of(const MatN& covariance);

}  // namespace calmon
