#include "calmon/block_statistics.hpp"

#include "calmon/rotation.hpp"
#include "dispatch.hpp"

#include <Eigen/Cholesky>

#include <algorithm>
#include <cassert>
#include <cmath>

namespace calmon {
namespace {

constexpr std::array<Param, 4> kRotationParams = {Param::boresight_roll, Param::boresight_pitch, Param::boresight_yaw,
                                                  Param::scan_azimuth_offset};

int rotation_slot(Param p) {
  for (int i = 0; i < 4; ++i) {
    if (kRotationParams[static_cast<std::size_t>(i)] == p) return i;
  }
  return -1;
}

Eigen::Map<const Eigen::Matrix<double, 9, 1>> vec(const Eigen::Matrix3d& R) {
  return Eigen::Map<const Eigen::Matrix<double, 9, 1>>(R.data());
}

}  // namespace

bool is_rotation_param(Param p) { return rotation_slot(p) >= 0; }

ParameterLayout make_layout(const ParamMask& estimate, const SensorModel& sensor) {
  ParameterLayout l;
  l.params = select(estimate, sensor).params;
  for (Param p : l.params) {
    if (is_rotation_param(p)) {
      l.rotation = true;
    } else {
      l.linear.push_back(p);
      l.needed[static_cast<std::size_t>(index(p))] = true;
    }
  }
  return l;
}

SensorRotation sensor_rotation(const SensorModel& sensor, const ParamVector& x) {
  const EulerWithDerivatives b = euler_zyx_with_derivatives(x[index(Param::boresight_roll)], x[index(Param::boresight_pitch)],
                                                            x[index(Param::boresight_yaw)]);
  const double off = x[index(Param::scan_azimuth_offset)];
  const Eigen::Matrix3d R_off = sensor.offset_rotation(off);
  SensorRotation r;
  r.R = b.R * R_off;
  r.dR[0] = b.dR_droll * R_off;
  r.dR[1] = b.dR_dpitch * R_off;
  r.dR[2] = b.dR_dyaw * R_off;
  r.dR[3] = b.R * sensor.offset_rotation_derivative(off);
  return r;
}

void BlockAccumulator::reset(const ParameterLayout& layout) {
  layout_ = &layout;
  p_ = layout.features();
  const int m = p_ + 7;
  M_.setZero(m, m);
  queued_ = 0;
  count_ = 0;
}

namespace {

// The lower triangle of A (column-major, leading dimension M) += w v v^T: the per-return kernel.
// Fixed sizes for the common layouts (3 boresight angles: 16; all thirteen parameters: 25) let
// the compiler unroll and vectorise it, with an AVX2/FMA clone chosen at run time (dispatch.hpp).
// The tests hold it to Eigen's selfadjoint rank update.
template <int M>
inline void rank1_lower_fixed(double* __restrict A, const double* __restrict v, double w) {
  for (int j = 0; j < M; ++j) {
    const double wv = w * v[j];
    double* __restrict col = A + j * M;
    for (int i = j; i < M; ++i) col[i] += wv * v[i];
  }
}

// The same for K returns at once: A += sum_k w_k v_k v_k^T, V holding v_k at V + k * M.
// Each column of A is loaded and stored once per K returns instead of once per return (the
// rank-1 update is bound by that traffic, not by its multiply-adds). Rows from the 4-aligned
// start of the diagonal's group so that the columns vectorise without a scalar head; the few
// entries above the diagonal it also fills are never read.
template <int M, int K>
inline void rankk_lower_fixed(double* __restrict A, const double* __restrict V, const double* __restrict w) {
  for (int j = 0; j < M; ++j) {
    double wv[K];
    for (int k = 0; k < K; ++k) wv[k] = w[k] * V[k * M + j];
    double* __restrict col = A + j * M;
    for (int i = j & ~3; i < M; ++i) {
      double s = col[i];
      for (int k = 0; k < K; ++k) s += wv[k] * V[k * M + i];
      col[i] = s;
    }
  }
}

// The batch's segment sums with three parameters ([a, c_s, g]: 7), and the honest covariance's
// sensor share of three (ScoreSums::add_single). Their row was just stored entry by entry
// (SegmentNormals::add, the influence h), so it is taken into registers one by one first:
// loaded four at a time from memory it stalled (a fifth of rank1_lower_any's samples on that load).
template <int M>
inline void rank1_lower_registers(double* __restrict A, const double* __restrict v_in, double w) {
  double v[M];
#pragma GCC unroll 8
  for (int i = 0; i < M; ++i) v[i] = one_by_one(v_in[i]);
#pragma GCC unroll 8
  for (int j = 0; j < M; ++j) {
    const double wv = w * v[j];
    double* __restrict col = A + j * M;
#pragma GCC unroll 8
    for (int i = j; i < M; ++i) col[i] += wv * v[i];
  }
}
CALMON_CLONES void rank1_lower_3(double* A, const double* v, double w) { rank1_lower_registers<3>(A, v, w); }
CALMON_CLONES void rank1_lower_7(double* A, const double* v, double w) { rank1_lower_registers<7>(A, v, w); }
CALMON_CLONES void rank1_lower_16(double* A, const double* v, double w) { rank1_lower_fixed<16>(A, v, w); }
CALMON_CLONES void rank1_lower_25(double* A, const double* v, double w) { rank1_lower_fixed<25>(A, v, w); }
CALMON_CLONES void rank1_lower_any(double* __restrict A, const double* __restrict v, double w, int m) {
  for (int j = 0; j < m; ++j) {
    const double wv = w * v[j];
    double* __restrict col = A + j * m;
    for (int i = j; i < m; ++i) col[i] += wv * v[i];
  }
}
CALMON_CLONES void rankk_lower_16(double* A, const double* V, const double* w) {
  rankk_lower_fixed<16, kRankBatch>(A, V, w);
}
CALMON_CLONES void rankk_lower_25(double* A, const double* V, const double* w) {
  rankk_lower_fixed<25, kRankBatch>(A, V, w);
}

}  // namespace

void rank1_lower(double* A, const double* v, double w, int m) {
  switch (m) {
    case 3:
      rank1_lower_3(A, v, w);
      break;
    case 7:
      rank1_lower_7(A, v, w);
      break;
    case 16:
      rank1_lower_16(A, v, w);
      break;
    case 25:
      rank1_lower_25(A, v, w);
      break;
    default:
      rank1_lower_any(A, v, w, m);
  }
}

void rankk_lower(double* A, const double* V, const double* w, int k, int m) {
  if (k == kRankBatch && m == 16) return rankk_lower_16(A, V, w);
  if (k == kRankBatch && m == 25) return rankk_lower_25(A, V, w);
  for (int r = 0; r < k; ++r) rank1_lower(A, V + r * m, w[r], m);
}

const BlockAccumulator::Augmented& BlockAccumulator::matrix() const {
  flush();
  return M_;
}

void BlockAccumulator::flush() const {
  if (queued_ == 0) return;
  rankk_lower(M_.data(), V_.data(), w_.data(), queued_, static_cast<int>(M_.rows()));
  queued_ = 0;
}

void BlockAccumulator::add_row(const double* v, double w) {
  const int m = static_cast<int>(M_.rows());
  std::copy(v, v + m, V_.data() + queued_ * m);
  w_[static_cast<std::size_t>(queued_)] = w;
  if (++queued_ == kRankBatch) flush();
  ++count_;
}

bool eliminate_surface(const BlockAccumulator& acc, double wt, const SurfaceSegment& s, const ParamVector& x_lin,
                       const Eigen::Matrix3d& R_lin, BlockQuadratic& out) {
  const int p = acc.features();
  const int S = p, C = p + 3, G = p + 6;
  const BlockAccumulator::Augmented M = acc.matrix().selfadjointView<Eigen::Lower>();
  Eigen::Matrix3d Mss = M.block<3, 3>(S, S);
  // The tilt prior: pseudo-observations tilt_now + d_tilt = 0 with weight wt.
  const double t0[2] = {s.tilt_north_rad, s.tilt_east_rad};
  // Rows/columns kept: [f | d_att | g]; R_of maps them into M's indices.
  const int r = p + 4;
  auto R_of = [&](int i) { return i < p ? i : (i < p + 3 ? C + (i - p) : G); };
  Eigen::Matrix<double, 3, Eigen::Dynamic, 0, 3, kMaxQuadratic> Msr(3, r);
  for (int i = 0; i < r; ++i) Msr.col(i) = M.block<3, 1>(S, R_of(i));
  MatQ Mrr(r, r);
  for (int i = 0; i < r; ++i)
    for (int j = 0; j < r; ++j) Mrr(i, j) = M(R_of(i), R_of(j));
  for (int a = 0; a < 2; ++a) {
    Mss(1 + a, 1 + a) += wt;
    Msr(1 + a, r - 1) += wt * t0[a];
    Mrr(r - 1, r - 1) += wt * t0[a] * t0[a];
  }
  const Eigen::LDLT<Eigen::Matrix3d> ldlt(Mss);
  if (ldlt.info() != Eigen::Success || !ldlt.isPositive() || ldlt.rcond() < 1e-14) return false;
  out.p = p;
  out.surface_gain = -ldlt.solve(Msr);
  out.Q = Mrr + Msr.transpose() * out.surface_gain;
  out.Q = 0.5 * (out.Q + out.Q.transpose()).eval();
  out.x_lin = x_lin;
  out.R_lin = R_lin;
  return true;
}

BlockQuadratic BlockQuadratic::shifted_to(const ParamVector& x_frame, const Eigen::Matrix3d& R_frame,
                                          const ParameterLayout& layout) const {
  // z_block = z_frame + o, so the form's constant column absorbs o (exactly).
  VecF o(p);
  int k = 0;
  if (layout.rotation) {
    o.head<9>() = vec(R_frame) - vec(R_lin);
    k = 9;
  }
  for (Param q : layout.linear) {
    o[k] = x_frame[index(q)] - x_lin[index(q)];
    ++k;
  }
  BlockQuadratic out = *this;
  const int g = p + 3;
  const VecF Qzo = Q.topLeftCorner(p, p) * o;
  out.Q(g, g) += 2.0 * o.dot(Q.block(0, g, p, 1).col(0)) + o.dot(Qzo);
  out.Q.block(0, g, p, 1) += Qzo;
  out.Q.block(p, g, 3, 1) += Q.block(p, 0, 3, p) * o;
  out.Q.block(g, 0, 1, p + 3) = out.Q.block(0, g, p + 3, 1).transpose();
  out.surface_gain.col(g) += surface_gain.leftCols(p) * o;
  out.x_lin = x_frame;
  out.R_lin = R_frame;
  return out;
}

QuadraticProblem::QuadraticProblem(const SensorModel& sensor, const ParameterLayout& layout, const ParamVector& frame)
    : sensor_(sensor), layout_(layout), frame_(frame), R_frame_(sensor_rotation(sensor, frame).R) {
  Q_.setZero(layout.features() + 4, layout.features() + 4);
}

void QuadraticProblem::add(const BlockQuadratic& b) {
  assert(b.p == layout_.features());
  Q_ += b.shifted_to(frame_, R_frame_, layout_).Q;
}

void QuadraticProblem::features_at(const ParamVector& x, VecF& z,
                                   Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, kMaxFeatures, kNumParams>& J) const {
  const int p = layout_.features(), n = layout_.n();
  z.resize(p);
  J.setZero(p, n);
  int k = 0;
  if (layout_.rotation) {
    const SensorRotation rot = sensor_rotation(sensor_, x);
    z.head<9>() = vec(rot.R) - vec(R_frame_);
    for (int j = 0; j < n; ++j) {
      const int slot = rotation_slot(layout_.params[static_cast<std::size_t>(j)]);
      if (slot >= 0) J.col(j).head<9>() = vec(rot.dR[static_cast<std::size_t>(slot)]);
    }
    k = 9;
  }
  for (Param q : layout_.linear) {
    z[k] = x[index(q)] - frame_[index(q)];
    for (int j = 0; j < n; ++j) {
      if (layout_.params[static_cast<std::size_t>(j)] == q) J(k, j) = 1.0;
    }
    ++k;
  }
}

QuadraticEval QuadraticProblem::evaluate(const ParamVector& x) const {
  const int p = layout_.features(), g = p + 3;
  VecF z;
  Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, kMaxFeatures, kNumParams> J;
  features_at(x, z, J);
  const VecF r = Q_.topLeftCorner(p, p) * z + Q_.block(0, g, p, 1);
  QuadraticEval e;
  e.cost = z.dot(r) + z.dot(Q_.block(0, g, p, 1).col(0)) + Q_(g, g);
  e.b = J.transpose() * r;
  e.N = J.transpose() * Q_.topLeftCorner(p, p) * J;
  e.H = J.transpose() * Q_.block(0, p, p, 3);
  return e;
}

VecN gather(const ParameterLayout& layout, const ParamVector& x) {
  VecN v(layout.n());
  for (int j = 0; j < layout.n(); ++j) v[j] = x[index(layout.params[static_cast<std::size_t>(j)])];
  return v;
}

QuadraticSolution solve(const QuadraticProblem& problem, const ParamVector& start, const ParamVector& prior_mean,
                        const ParamVector& prior_sigma, const ObservabilityOptions& obs, int max_iterations) {
  const ParameterLayout& L = problem.layout();
  const int n = L.n();
  QuadraticSolution sol;
  sol.x = start;
  if (n == 0) {
    sol.converged = true;
    return sol;
  }
  VecN pw(n);
  for (int j = 0; j < n; ++j) pw[j] = finite_inverse_square(prior_sigma[index(L.params[static_cast<std::size_t>(j)])]);
  auto total_cost = [&](const ParamVector& x, const QuadraticEval& e) {
    double c = e.cost;
    for (int j = 0; j < n; ++j) {
      const double d = x[index(L.params[static_cast<std::size_t>(j)])] - prior_mean[index(L.params[static_cast<std::size_t>(j)])];
      c += pw[j] * d * d;
    }
    return c;
  };
  QuadraticEval ev = problem.evaluate(sol.x);
  double cost = total_cost(sol.x, ev);
  double lambda = 0.0;
  for (int it = 0; it < max_iterations; ++it) {
    sol.iterations = it + 1;
    const DeterminedSubspace det = determined_subspace(ev.N, L.params, obs);
    MatN N = ev.N;
    VecN b = ev.b;
    for (int j = 0; j < n; ++j) {
      const Param q = L.params[static_cast<std::size_t>(j)];
      N(j, j) += pw[j];
      b[j] += pw[j] * (sol.x[index(q)] - prior_mean[index(q)]);
    }
    const VecN dx = determined_step(det, N, b, lambda);
    if (!dx.allFinite()) break;
    ParamVector xt = sol.x;
    for (int j = 0; j < n; ++j) xt[index(L.params[static_cast<std::size_t>(j)])] += dx[j];
    const QuadraticEval et = problem.evaluate(xt);
    const double ct = total_cost(xt, et);
    if (ct <= cost + 1e-12 * std::abs(cost)) {
      // Converged when no step exceeds a thousandth of its sigma.
      const MatN cov = pseudo_inverse(estimate_information(det, L.params, prior_sigma));
      bool small = true;
      for (int j = 0; j < n; ++j) small = small && std::abs(dx[j]) <= 1e-3 * std::sqrt(std::max(cov(j, j), 1e-300));
      sol.x = xt;
      ev = et;
      cost = ct;
      lambda = lambda < 1e-9 ? 0.0 : 0.1 * lambda;
      if (small) {
        sol.converged = true;
        break;
      }
    } else {
      lambda = std::max(1e-6, 10.0 * lambda);
      if (lambda > 1e10) break;
    }
  }
  sol.at_solution = ev;
  sol.determined = determined_subspace(ev.N, L.params, obs);
  return sol;
}

MatN slow_attitude_kernel_sum_reference(const KernelBlocks& b, const Eigen::Vector3d& attitude_variance,
                                        double tau_s, const MatN& G, int lag) {
  const std::size_t K = b.size();
  const Eigen::Index n = G.rows();
  const Eigen::Matrix3d Ca0 = attitude_variance.asDiagonal();
  auto C = [&](std::size_t k, std::size_t l) { return (Ca0 * std::exp(-std::abs(b.t[k] - b.t[l]) / tau_s)).eval(); };
  std::vector<MatN3> U(K, MatN3::Zero(n, 3));
  MatN W = MatN::Zero(n, n);
  for (std::size_t k = 0; k < K; ++k) {
    for (std::size_t m = 0; m < K; ++m) U[k] += b.A[m] * C(m, k);
    W += U[k] * b.A[k].transpose();
  }
  MatN sum = MatN::Zero(n, n);
  for (std::size_t k = 0; k < K; ++k) {
    for (std::size_t l = k; l < K; ++l) {
      const std::int64_t d = b.index[l] - b.index[k];
      if (d > lag) break;
      const double kw = bartlett_weight(d, lag) * (l == k ? 1.0 : 2.0);
      const MatN E = b.A[k] * C(k, l) * b.A[l].transpose() - b.A[k] * U[k].transpose() * G * b.N[l] -
                     b.N[k] * G * U[l] * b.A[l].transpose() + b.N[k] * G * W * G * b.N[l];
      sum += 0.5 * kw * (E + E.transpose());
    }
  }
  return sum;
}

MatN slow_attitude_kernel_sum(const KernelBlocks& b, const Eigen::Vector3d& attitude_variance, double tau_s,
                              const MatN& G, int lag) {
  const std::size_t K = b.size();
  const Eigen::Index n = G.rows();
  MatN sum = MatN::Zero(n, n);
  if (K == 0) return sum;
  const Eigen::DiagonalMatrix<double, 3> Ca(attitude_variance);
  // rho_k = exp(-(t_{k+1} - t_k) / tau): the correlation of blocks k and l > k is the product of
  // the steps between them (t ascending).
  std::vector<double> rho(K, 0.0);
  for (std::size_t k = 0; k + 1 < K; ++k) rho[k] = std::exp(-(b.t[k + 1] - b.t[k]) / tau_s);
  // U_k = (sum_m w(m, k) A_m) Ca, the sum over every block m by two recursions (the pairs m <= k
  // forward, m > k backward); G U_k; W = sum_k U_k A_k^T.
  std::vector<MatN3> U(K), GU(K);
  std::vector<MatN> GUA(K);  // G U_k A_k^T
  {
    MatN3 F = MatN3::Zero(n, 3);
    for (std::size_t k = 0; k < K; ++k) {
      F = k == 0 ? b.A[0] : MatN3(b.A[k] + rho[k - 1] * F);
      U[k] = F;
    }
    MatN3 P = MatN3::Zero(n, 3);
    for (std::size_t k = K; k-- > 0;) {
      if (k + 1 < K) P = rho[k] * (b.A[k + 1] + P);
      U[k] = (U[k] + P) * Ca;
    }
  }
  MatN W = MatN::Zero(n, n);
  for (std::size_t k = 0; k < K; ++k) {
    GU[k].noalias() = G.lazyProduct(U[k]);
    GUA[k].noalias() = GU[k].lazyProduct(b.A[k].transpose());
    W.noalias() += U[k].lazyProduct(b.A[k].transpose());
  }
  const MatN GWG = G * W * G;
  // E_kl = w_kl A_k Ca A_l^T - A_k U_k^T G N_l - N_k G U_l A_l^T + N_k G W G N_l: with the pair
  // sums over l taken first (SA with the correlations w_kl, SN of N_l, SGUA of G U_l A_l^T),
  //   sum_l kw E_kl = A_k (Ca SA^T - (G U_k)^T SN) + N_k (G W G SN - SGUA).
  // The pairs of block k are l in [k, end) (index[l] - index[k] <= lag), with the Bartlett
  // weights kw (twice off the diagonal). kw is linear in index[l], so the sums of N_l and of
  // G U_l A_l^T are kept over the pair range as it slides (S0 = sum X_l, S1 = sum r_l X_l, r the
  // block numbers from the first block): sum_l kw X_l = (1 + r_k / (lag + 1)) S0 - S1 / (lag + 1).
  const double inv = 1.0 / (lag + 1.0);
  auto r = [&](std::size_t l) { return static_cast<double>(b.index[l] - b.index[0]); };
  MatN S0N = MatN::Zero(n, n), S1N = MatN::Zero(n, n), S0U = MatN::Zero(n, n), S1U = MatN::Zero(n, n);
  MatN SN(n, n), SGUA(n, n), M(n, n);
  MatN3 SA(n, 3);
  Eigen::Matrix<double, 3, Eigen::Dynamic, 0, 3, kNumParams> T(3, n);
  std::size_t end = 0;
  for (std::size_t k = 0; k < K; ++k) {
    if (k > 0) {  // block k - 1 leaves the range
      S0N -= b.N[k - 1];
      S1N -= r(k - 1) * b.N[k - 1];
      S0U -= GUA[k - 1];
      S1U -= r(k - 1) * GUA[k - 1];
    }
    for (; end < K && (end <= k || b.index[end] - b.index[k] <= lag); ++end) {
      S0N += b.N[end];
      S1N += r(end) * b.N[end];
      S0U += GUA[end];
      S1U += r(end) * GUA[end];
    }
    SA = b.A[k];
    double w = 1.0;
    for (std::size_t l = k + 1; l < end; ++l) {
      w *= rho[l - 1];
      SA += (2.0 * bartlett_weight(b.index[l] - b.index[k], lag) * w) * b.A[l];
    }
    const double c0 = 2.0 * (1.0 + r(k) * inv), c1 = 2.0 * inv;
    SN = c0 * S0N - c1 * S1N - b.N[k];
    SGUA = c0 * S0U - c1 * S1U - GUA[k];
    T.noalias() = Ca * SA.transpose();
    T.noalias() -= GU[k].transpose().lazyProduct(SN);
    sum.noalias() += b.A[k].lazyProduct(T);
    M.noalias() = GWG.lazyProduct(SN);
    M -= SGUA;
    sum.noalias() += b.N[k].lazyProduct(M);
  }
  return 0.5 * (sum + sum.transpose());
}

MatN markov_response_covariance_reference(const std::vector<MatN3>& W, const std::vector<double>& t,
                                          const Eigen::Vector3d& attitude_variance, double tau_s) {
  const std::size_t K = W.size();
  const Eigen::Index n = K == 0 ? 0 : W.front().rows();
  MatN sum = MatN::Zero(n, n);
  for (std::size_t k = 0; k < K; ++k)
    for (std::size_t l = 0; l < K; ++l)
      sum += std::exp(-std::abs(t[k] - t[l]) / tau_s) * W[k] * attitude_variance.asDiagonal() * W[l].transpose();
  return sum;
}

MatN markov_response_covariance(const std::vector<MatN3>& W, const std::vector<double>& t,
                                const Eigen::Vector3d& attitude_variance, double tau_s) {
  const std::size_t K = W.size();
  const Eigen::Index n = K == 0 ? 0 : W.front().rows();
  MatN sum = MatN::Zero(n, n);
  if (K == 0) return sum;
  // F_k = sum_{l <= k} rho_kl W_l, the pairs l < k of each k: F_k = W_k + rho_{k,k-1} F_{k-1}.
  // sum_kl = sum_k W_k Ca (F_k + P_k)^T with P_k = sum_{l > k} rho_kl W_l the pairs after it,
  // P_k = rho_{k+1,k} (W_{k+1} + P_{k+1}) (t ascending, so rho_kl factors along the chain).
  std::vector<MatN3> F(K);
  F[0] = W[0];
  for (std::size_t k = 1; k < K; ++k) F[k] = W[k] + std::exp(-(t[k] - t[k - 1]) / tau_s) * F[k - 1];
  MatN3 P = MatN3::Zero(n, 3);
  for (std::size_t k = K; k-- > 0;) {
    if (k + 1 < K) P = std::exp(-(t[k + 1] - t[k]) / tau_s) * (W[k + 1] + P);
    sum.noalias() += W[k] * attitude_variance.asDiagonal() * (F[k] + P).transpose();
  }
  return 0.5 * (sum + sum.transpose());
}

}  // namespace calmon
