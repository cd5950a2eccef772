#include "calmon/normal_equations.hpp"

#include "dispatch.hpp"

#include "calmon/block_statistics.hpp"

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <string>

namespace calmon {

double finite_inverse_square(double sigma) {
  return std::isfinite(sigma) && sigma > 0 ? 1.0 / (sigma * sigma) : 0.0;
}

MatN pseudo_inverse(const MatN& N, double tolerance) {
  Eigen::SelfAdjointEigenSolver<MatN> es(N);
  const auto& ev = es.eigenvalues();
  const double cut = tolerance * std::max(ev.maxCoeff(), 0.0);
  VecN inv(ev.size());
  for (int i = 0; i < ev.size(); ++i) inv[i] = ev[i] > cut ? 1.0 / ev[i] : 0.0;
  return es.eigenvectors() * inv.asDiagonal() * es.eigenvectors().transpose();
}

Selection select(const ParamMask& estimate, const SensorModel& sensor) {
  Selection s;
  for (int i = 0; i < kNumParams; ++i) {
    const auto k = static_cast<std::size_t>(i);
    if (estimate[k] && sensor.applicable()[k]) {
      s.params.push_back(param_at(i));
      s.needed[k] = true;
    }
  }
  return s;
}

namespace {

// A linearised return's INS sigmas, weights and z, from its D row's range and scan-angle
// entries (its misclosure and INS columns already set).
//
// The same values to the bit as the four-lane form in linearise_returns4: every product that is
// summed is rounded on its own in both (one_by_one here, opaque4 there), so that g++ fuses no
// multiply into an add in either. Left to itself it fused differently in the two (a square of
// a constant is folded in the lanes before it could be fused; the roughness' square was fused
// into the sum here), and the weights differed in their last bits.
[[gnu::always_inline]] inline void weigh(const Observation& obs, double dg_drange, double dg_dangle, const AdjustmentOptions& opt,
           LinearisedReturn& out) {
  const double var_sensor = one_by_one(dg_drange * dg_drange * opt.sigma_range_m * opt.sigma_range_m) +
                            one_by_one(dg_dangle * dg_dangle * opt.sigma_scan_angle_rad * opt.sigma_scan_angle_rad);
  // The white part of the reported INS variances where a slow part is modelled
  // (white_ins_variance; its root, white_ins_sigma's, kept for the honest sums), made here for
  // every return: the sigmas of an interpolated pose differ from return to return
  // in their last bits even where the INS reports the same ones, so a cache of the last ones
  // missed at nearly every return and its stores and reloads cost a tenth of the pass.
  const bool slow = !opt.ins_correlated_attitude_sigma_rad.isZero() || !opt.ins_correlated_position_sigma_m.isZero();
  // The INS errors of a pose interpolated between two solutions with independent white errors:
  // (1 - f) e_a + f e_b (the sandwich assumes the same).
  // Entry by entry: d_ins was just stored that way, and loading two of them at once (Eigen's
  // squaredNorm, or g++'s vectoriser on a plain loop) stalls until both stores have reached the
  // cache (a tenth of this function's samples on that one load, perf annotate).
  double dsigma2 = 0.0;
  for (int c = 0; c < 6; ++c) {
    const double total = c < 3 ? obs.sigma_attitude_rad[c] : obs.sigma_position_m[c - 3];
    const double s = c < 3 ? opt.ins_correlated_attitude_sigma_rad[c] : opt.ins_correlated_position_sigma_m[c - 3];
    // white_ins_variance, with the slow part's square rounded apart (one_by_one): so it is in
    // the lanes, and so it is in linearise_return_reference, whose generic code fuses nothing
    // (the white sigmas are held equal to it by a test).
    const double var = slow ? std::max(total * total - one_by_one(s * s), 0.01 * (total * total)) : total * total;
    out.sigma_ins[c] = slow ? std::sqrt(var) : total;
    const double d = one_by_one(out.d_ins[c]);
    dsigma2 += one_by_one(d * d * var);
  }
  const double var_ins = one_by_one(ins_interpolation_variance_factor(obs) * dsigma2);
  const double rough2 = one_by_one(opt.surface_roughness_m * opt.surface_roughness_m);
  out.weight = 1.0 / (var_sensor + var_ins + rough2);
  out.weight_sensor = 1.0 / (var_sensor + rough2);
  out.z2 = out.misclosure_m * out.misclosure_m * out.weight;
}

}  // namespace

CALMON_CLONES void linearise_return(const Geolocator& geo, const Observation& obs, const SurfaceSegment& surface,
                                    const Selection& sel, const AdjustmentOptions& opt, LinearisedReturn& out) {
  // The row is [A of the estimated parameters, c_s, d g / d(roll, pitch, heading), g].
  std::array<double, kNumParams + 7> row;
  WindowRowExtras extras;
  const int n = sel.n();
  out.misclosure_m = geo.window_row(obs, surface, sel.params, false, row.data(), extras);
  out.point_height_m = extras.point_height_m;
  // Entry by entry into a vector of the right size already (Eigen's dynamic assignment calls
  // memcpy: a tenth of this function's instructions).
  if (out.a.size() != n) out.a.resize(n);
  for (int j = 0; j < n; ++j) out.a[j] = row[static_cast<std::size_t>(j)];
  out.d_dsurface = {row[static_cast<std::size_t>(n)], row[static_cast<std::size_t>(n + 1)], row[static_cast<std::size_t>(n + 2)]};
  // Moving the INS reference point moves the footprint over the tilted surface and the height.
  out.d_ins << row[static_cast<std::size_t>(n + 3)], row[static_cast<std::size_t>(n + 4)], row[static_cast<std::size_t>(n + 5)],
      -surface.tilt_north_rad, -surface.tilt_east_rad, -1.0;
  weigh(obs, extras.dg_drange, extras.dg_dangle, opt, out);
}

void linearise_return_reference(const Geolocator& geo, const Observation& obs, const SurfaceSegment& surface,
                                const Selection& sel, const AdjustmentOptions& opt, LinearisedReturn& out) {
  Condition c;
  geo.condition(obs, surface, sel.needed, c, true);
  const auto& D = c.d_dobservables;
  out.misclosure_m = c.misclosure_m;
  out.point_height_m = c.point_height_m;
  out.d_dsurface = c.d_dsurface;
  out.d_ins = D.segment<6>(static_cast<int>(Observable::roll)).transpose();
  out.a.resize(sel.n());
  for (int j = 0; j < sel.n(); ++j) {
    out.a[j] = c.d_dparams[index(sel.params[static_cast<std::size_t>(j)])];
  }
  weigh(obs, D[static_cast<int>(Observable::range)], D[static_cast<int>(Observable::scan_angle)], opt, out);
}

void slow_share_lower(double* __restrict A, const double* __restrict u, const double* __restrict f, double v, int n) {
  // u f^T + f u^T - u u^T = u (f - u)^T + f u^T
  for (int j = 0; j < n; ++j) {
    const double p = v * (f[j] - u[j]), q = v * u[j];
    double* __restrict col = A + j * n;
    for (int i = j; i < n; ++i) col[i] += u[i] * p + f[i] * q;
  }
}

namespace {

// slow_share_single's sums, the same products in the same order; N fixed: the inputs, which the
// caller just stored entry by entry, are taken into registers one by one and the loops are
// unrolled, so nothing is loaded two at once from single stores (its most sampled load).
template <int N>
void slow_share_fixed(double* __restrict A, double* __restrict F, const double* __restrict h_in,
                      const double* __restrict d, const double* __restrict sigma, double rho_att, double rho_pos) {
  double h[N], q[N] = {};
#pragma GCC unroll 16
  for (int i = 0; i < N; ++i) h[i] = one_by_one(h_in[i]);
  double s = 0.0;
#pragma GCC unroll 6
  for (int c = 0; c < 6; ++c) {
    const double rho = c < 3 ? rho_att : rho_pos;
    const double sc = one_by_one(sigma[c]);
    const double v = sc * sc;
    double* __restrict fc = F + c * N;
    const double dc = one_by_one(d[c]);
#pragma GCC unroll 16
    for (int i = 0; i < N; ++i) fc[i] = rho * fc[i] + dc * h[i];
    if (v == 0.0) continue;
    const double vd = v * dc;
#pragma GCC unroll 16
    for (int i = 0; i < N; ++i) q[i] += vd * fc[i];
    s += vd * dc;
  }
#pragma GCC unroll 16
  for (int j = 0; j < N; ++j) {
    const double p = q[j] - s * h[j], r = h[j];
    double* __restrict col = A + j * N;
#pragma GCC unroll 16
    for (int i = j; i < N; ++i) col[i] += h[i] * p + q[i] * r;
  }
}

}  // namespace

void slow_share_single(double* __restrict A, double* __restrict F, const double* __restrict h, const double* __restrict d,
                       const double* __restrict sigma, double rho_att, double rho_pos, int n) {
  if (n == 3) return slow_share_fixed<3>(A, F, h, d, sigma, rho_att, rho_pos);  // boresight alone
  std::array<double, kNumParams> q{};
  double s = 0.0;
  for (int c = 0; c < 6; ++c) {
    const double rho = c < 3 ? rho_att : rho_pos;
    const double v = sigma[c] * sigma[c];
    double* __restrict fc = F + c * n;
    const double dc = d[c];
    for (int i = 0; i < n; ++i) fc[i] = rho * fc[i] + dc * h[i];
    if (v == 0.0) continue;
    const double vd = v * dc;
    for (int i = 0; i < n; ++i) q[static_cast<std::size_t>(i)] += vd * fc[i];
    s += vd * dc;
  }
  // h q^T + q h^T - s h h^T = h (q - s h)^T + q h^T
  for (int j = 0; j < n; ++j) {
    const double p = q[static_cast<std::size_t>(j)] - s * h[j], r = h[j];
    double* __restrict col = A + j * n;
    for (int i = j; i < n; ++i) col[i] += h[i] * p + q[static_cast<std::size_t>(i)] * r;
  }
}

namespace {

// white_share_single's sums, the same products in the same order; N fixed, the inputs taken into
// registers one by one (as slow_share_fixed: h was just stored entry by entry).
template <int N>
void white_share_fixed(double* __restrict Ta, double* __restrict Tb, double* __restrict score,
                       const double* __restrict h_in, const double* __restrict d, double f, double g) {
  double h[N];
#pragma GCC unroll 16
  for (int i = 0; i < N; ++i) h[i] = one_by_one(h_in[i]);
#pragma GCC unroll 16
  for (int i = 0; i < N; ++i) score[i] += g * h[i];
#pragma GCC unroll 6
  for (int c = 0; c < 6; ++c) {
    const double dc = one_by_one(d[c]);
    const double fa = (1.0 - f) * dc, fb = f * dc;
    double* __restrict ta = Ta + c * N;
    double* __restrict tb = Tb + c * N;
#pragma GCC unroll 16
    for (int i = 0; i < N; ++i) {
      ta[i] += fa * h[i];
      tb[i] += fb * h[i];
    }
  }
}

}  // namespace

void white_share_single(double* __restrict Ta, double* __restrict Tb, double* __restrict score, const double* __restrict h,
                        const double* __restrict d, double f, double g, int n) {
  if (n == 3) return white_share_fixed<3>(Ta, Tb, score, h, d, f, g);  // boresight alone
  for (int i = 0; i < n; ++i) score[i] += g * h[i];
  for (int c = 0; c < 6; ++c) {
    const double fa = (1.0 - f) * d[c], fb = f * d[c];
    double* __restrict ta = Ta + c * n;
    double* __restrict tb = Tb + c * n;
    for (int i = 0; i < n; ++i) {
      ta[i] += fa * h[i];
      tb[i] += fb * h[i];
    }
  }
}

namespace {
// GCC's vector extension: four doubles, one AVX register in the x86-64-v3 clone, two SSE2 ones
// in the generic one. The helpers below and the kernel's values are inlined and never cross an
// ABI boundary, so g++'s note that a 32-byte vector is passed differently without AVX does not
// apply (-Wpsabi, off for the estimator: its CMakeLists.txt).
using V4 = double __attribute__((vector_size(32)));
inline V4 load4(const double* p) {
  V4 v;
  __builtin_memcpy(&v, p, sizeof v);
  return v;
}
inline void store4(double* p, const V4& v) { __builtin_memcpy(p, &v, sizeof v); }
// field(l) of the four lanes l.
template <class F>
inline V4 lanes4(F&& field) {
  return V4{field(0), field(1), field(2), field(3)};
}
// v, rounded and out of g++'s sight, so that it is fused into no later add (through memory: a
// 32-byte vector has no register in the generic clone).
inline V4 opaque4(V4 v) {
  asm("" : "+m"(v));
  return v;
}
}  // namespace

CALMON_CLONES void honest_sums3_add(HonestSums3& s, double (*Ta)[4], double (*Tb)[4], const double* a,
                                    const double (*K)[4], const double* c, double w, double w_sensor, const double* d,
                                    double f, double g, double* score, bool slow, const double* sigma, double rho_att,
                                    double rho_pos) {
  // h = w (a - K c); a is taken entry by entry (it was just stored so), the fourth lane zero.
  const V4 av = {one_by_one(a[0]), one_by_one(a[1]), one_by_one(a[2]), 0.0};
  const V4 h = w * (av - (load4(K[0]) * c[0] + load4(K[1]) * c[1] + load4(K[2]) * c[2]));
  const double inv_ws = 1.0 / w_sensor;
  for (int j = 0; j < 3; ++j) store4(s.sensor[j], load4(s.sensor[j]) + h * (h[j] * inv_ws));
  for (int i = 0; i < 3; ++i) score[i] += g * h[i];
  for (int k = 0; k < 6; ++k) {
    store4(Ta[k], load4(Ta[k]) + ((1.0 - f) * d[k]) * h);
    store4(Tb[k], load4(Tb[k]) + (f * d[k]) * h);
  }
  if (!slow) return;
  V4 q = {0.0, 0.0, 0.0, 0.0};
  double sum = 0.0;
  for (int k = 0; k < 6; ++k) {
    const V4 F = (k < 3 ? rho_att : rho_pos) * load4(s.F[k]) + d[k] * h;
    store4(s.F[k], F);
    const double vd = sigma[k] * sigma[k] * d[k];
    q += vd * F;
    sum += vd * d[k];
  }
  // h q^T + q h^T - s h h^T = h (q - s h)^T + q h^T, by columns
  for (int j = 0; j < 3; ++j) store4(s.slow[j], load4(s.slow[j]) + h * (q[j] - sum * h[j]) + q * h[j]);
}

namespace {
// P[j] += (w v_j) v for the seven entries of v = [a, c_s, g] (padded with a zero), full columns.
CALMON_CLONES void rank1_padded7(double (*P)[8], const double* a, const double* c, double g, double w) {
  const double v[7] = {one_by_one(a[0]), one_by_one(a[1]), one_by_one(a[2]), one_by_one(c[0]),
                       one_by_one(c[1]),  one_by_one(c[2]), g};
  const V4 lo = {v[0], v[1], v[2], v[3]}, hi = {v[4], v[5], v[6], 0.0};
  for (int j = 0; j < 7; ++j) {
    const double wv = w * v[j];
    store4(P[j], load4(P[j]) + wv * lo);
    store4(P[j] + 4, load4(P[j] + 4) + wv * hi);
  }
}
}  // namespace

// linearise_return's weighing (weigh) of four returns in the lanes of vectors, in the same order.
CALMON_CLONES bool linearise_returns4(const Geolocator& geo, const Observation* const obs[4],
                                      const SurfaceSegment* const surface[4], const Selection& sel,
                                      const AdjustmentOptions& opt, LinearisedReturn* const out[4]) {
  WindowRows4 rows;
  if (!geo.window_rows4(obs, surface, sel.params, rows)) return false;
  const int n = sel.n();
  auto row = [&](int k) { return load4(rows.row + 4 * k); };
  const V4 dg_drange = load4(rows.dg_drange);
  const V4 dg_dangle = load4(rows.dg_dangle);
  // weigh's values, each summed product rounded on its own as there (opaque4).
  const V4 var_sensor = opaque4(dg_drange * dg_drange * opt.sigma_range_m * opt.sigma_range_m) +
                        opaque4(dg_dangle * dg_dangle * opt.sigma_scan_angle_rad * opt.sigma_scan_angle_rad);
  const bool slow = !opt.ins_correlated_attitude_sigma_rad.isZero() || !opt.ins_correlated_position_sigma_m.isZero();
  const V4 d_ins[6] = {row(n + 3), row(n + 4), row(n + 5),
                       -lanes4([&](int l) { return surface[l]->tilt_north_rad; }),
                       -lanes4([&](int l) { return surface[l]->tilt_east_rad; }), V4{-1.0, -1.0, -1.0, -1.0}};
  V4 sigma_ins[6], terms[6];
  for (int c = 0; c < 6; ++c) {
    const V4 total = lanes4([&](int l) { return c < 3 ? obs[l]->sigma_attitude_rad[c] : obs[l]->sigma_position_m[c - 3]; });
    V4 var = total * total;
    if (slow) {  // white_ins_variance: max(total^2 - slow^2, total^2 / 100)
      const double s = c < 3 ? opt.ins_correlated_attitude_sigma_rad[c] : opt.ins_correlated_position_sigma_m[c - 3];
      const V4 white = var - s * s, floor = 0.01 * var;
      var = white < floor ? floor : white;
      for (int l = 0; l < 4; ++l) sigma_ins[c][l] = std::sqrt(var[l]);
    } else {
      sigma_ins[c] = total;
    }
    terms[c] = d_ins[c] * d_ins[c] * var;
  }
  asm("" : "+m"(terms));  // opaque4 of all six at once
  V4 dsigma2 = {0.0, 0.0, 0.0, 0.0};
  for (const V4& t : terms) dsigma2 += t;
  const V4 factor = lanes4([&](int l) { return ins_interpolation_variance_factor(*obs[l]); });
  const V4 var_ins = opaque4(factor * dsigma2);
  const double rough2 = opt.surface_roughness_m * opt.surface_roughness_m;  // not fused: a scalar here
  const V4 weight = 1.0 / (var_sensor + var_ins + rough2);
  const V4 weight_sensor = 1.0 / (var_sensor + rough2);
  const V4 misclosure = row(n + 6);
  const V4 z2 = misclosure * misclosure * weight;
  for (int l = 0; l < 4; ++l) {
    LinearisedReturn& o = *out[l];
    o.misclosure_m = misclosure[l];
    o.point_height_m = rows.point_height_m[l];
    if (o.a.size() != n) o.a.resize(n);
    for (int j = 0; j < n; ++j) o.a[j] = rows.row[4 * j + l];
    for (int j = 0; j < 3; ++j) o.d_dsurface[j] = rows.row[4 * (n + j) + l];
    for (int c = 0; c < 6; ++c) {
      o.d_ins[c] = d_ins[c][l];
      o.sigma_ins[c] = sigma_ins[c][l];
    }
    o.weight = weight[l];
    o.weight_sensor = weight_sensor[l];
    o.z2 = z2[l];
  }
  return true;
}

void SegmentNormals::reset(int n_params, bool consider) {
  n = n_params;
  with_consider = consider;
  const int m = n + 3 + (consider ? 3 : 0) + 1;
  M.setZero(m, m);
  v.resize(m);
  padded = m == 7;
  if (padded) {
    for (auto& col : P) std::fill(std::begin(col), std::end(col), 0.0);
  }
  used = gated = 0;
  cost = 0.0;
  usable = false;
}

const SegmentNormals::AugmentedVec& SegmentNormals::augmented(const LinearisedReturn& r) {
  v.head(n) = r.a;
  v.segment<3>(n) = r.d_dsurface;
  if (with_consider) v.segment<3>(n + 3) = r.d_ins.head<3>();
  v[v.size() - 1] = r.misclosure_m;
  return v;
}

void SegmentNormals::add(const LinearisedReturn& r) {
  if (padded) {
    rank1_padded7(P, r.a.data(), r.d_dsurface.data(), r.misclosure_m, r.weight);
  } else {
    rank1_lower(M.data(), augmented(r).data(), r.weight, static_cast<int>(M.rows()));
  }
  ++used;
}

void SegmentNormals::finalize() {
  if (padded) {
    // The padded columns' lower triangle into M (once: P is emptied).
    for (int j = 0; j < 7; ++j) {
      for (int i = j; i < 7; ++i) M(i, j) += P[j][i];
      std::fill(std::begin(P[j]), std::end(P[j]), 0.0);
    }
  }
  const int g = static_cast<int>(M.rows()) - 1;
  Nxx = M.topLeftCorner(n, n).selfadjointView<Eigen::Lower>();
  Nxs = M.block(n, 0, 3, n).transpose();
  Nss = M.block<3, 3>(n, n).selfadjointView<Eigen::Lower>();
  bx = M.block(g, 0, 1, n).transpose();
  bs = M.block<1, 3>(g, n).transpose();
  cost = M(g, g);
  if (with_consider) {
    Hx = M.block(n + 3, 0, 3, n).transpose();
    Hs = M.block<3, 3>(n + 3, n).transpose();
  }
}

bool SegmentNormals::eliminate(double wt, const SurfaceSegment& s, MatN& N, VecN& b, double& tilt_cost) {
  finalize();
  Eigen::Matrix3d Ns = Nss;
  bs_with_prior = bs;
  Ns(1, 1) += wt;
  Ns(2, 2) += wt;
  bs_with_prior[1] += wt * s.tilt_north_rad;
  bs_with_prior[2] += wt * s.tilt_east_rad;
  tilt_cost = wt * (s.tilt_north_rad * s.tilt_north_rad + s.tilt_east_rad * s.tilt_east_rad);
  Eigen::LDLT<Eigen::Matrix3d> ldlt(Ns);
  usable = ldlt.info() == Eigen::Success && ldlt.isPositive() && ldlt.rcond() >= 1e-14;
  if (!usable) return false;
  Nss_inv = ldlt.solve(Eigen::Matrix3d::Identity());
  const MatN3 K = Nxs * Nss_inv;
  N.noalias() += Nxx - K * Nxs.transpose();
  b.noalias() += bx - K * bs_with_prior;
  return true;
}

Eigen::Vector3d SegmentNormals::surface_step(const VecN& dx) const {
  return -(Nss_inv * (bs_with_prior + Nxs.transpose() * dx));
}

InsShare::VecQ InsShare::columns(const ReturnKeys& obs, const LinearisedReturn& r) {
  VecQ u;
  u << (1.0 - obs.ins_fraction) * r.d_ins, obs.ins_fraction * r.d_ins;
  return u;
}

bool InsShare::holds(const ReturnKeys& obs) const {
  return open && obs.segment == segment && obs.ins_start_ns == start_ns && obs.ins_end_ns == end_ns &&
         (start_ns != 0 || end_ns != 0);
}

void InsShare::open_for(const ReturnKeys& obs, const LinearisedReturn& r, int rows) {
  if (open) return;
  open = true;
  segment = obs.segment;
  start_ns = obs.ins_start_ns;
  end_ns = obs.ins_end_ns;
  B.setZero(rows, kDim);
  C.setZero();
  sigma << r.sigma_ins, r.sigma_ins;
}

void InsShare::add(const ReturnKeys& obs, const SegmentNormals::AugmentedVec& v, const LinearisedReturn& r) {
  open_for(obs, r, static_cast<int>(v.size()));
  const double w = r.weight_sensor;
  const VecQ u = columns(obs, r);
  B.noalias() += (w * v) * u.transpose();
  C.selfadjointView<Eigen::Lower>().rankUpdate(u, w);
}

InsShare::MatQ InsShare::q() const {
  MatQ M = C.selfadjointView<Eigen::Lower>();
  M = sigma.asDiagonal() * M * sigma.asDiagonal();
  M.diagonal().array() += 1.0;
  return sigma.asDiagonal() * M.llt().solve(MatQ::Identity()) * sigma.asDiagonal();
}

void InsShare::flush(std::vector<SegmentNormals>& segments) {
  if (!open) return;
  open = false;
  // B Q B^T = Wt^T Wt with Wt = L^-1 Sh B^T, L L^T = I + Sh C Sh.
  MatQ M = C.selfadjointView<Eigen::Lower>();
  M = sigma.asDiagonal() * M * sigma.asDiagonal();
  M.diagonal().array() += 1.0;
  const Eigen::LLT<MatQ> llt(M);
  const Eigen::Matrix<double, kDim, Eigen::Dynamic, 0, kDim, kNumParams + 7> Wt =
      llt.matrixL().solve(sigma.asDiagonal() * B.transpose());
  segments[static_cast<std::size_t>(segment)].M.selfadjointView<Eigen::Lower>().rankUpdate(Wt.transpose(), -1.0);
}

MatN project_to_determined(const DeterminedSubspace& d, const MatN& C) {
  const MatN Pv = d.V * d.V.transpose();
  const MatN Cy = Pv * (d.scale.asDiagonal() * C * d.scale.asDiagonal()) * Pv;
  return d.scale.cwiseInverse().asDiagonal() * Cy * d.scale.cwiseInverse().asDiagonal();
}

MatN prior_information(std::span<const Param> params, const ParamVector& prior_sigma) {
  const int n = static_cast<int>(params.size());
  MatN L = MatN::Zero(n, n);
  const ParamVector fallback = default_prior_sigma();
  for (int j = 0; j < n; ++j) {
    const int i = index(params[static_cast<std::size_t>(j)]);
    const double sigma = std::isfinite(prior_sigma[i]) ? prior_sigma[i] : 1e3 * fallback[i];
    L(j, j) = 1.0 / (sigma * sigma);
  }
  return L;
}

double observability_bound(Param p, const ObservabilityOptions& o) {
  return by_kind(o.max_sigma_angle_rad, o.max_sigma_length_m, o.max_sigma_time_s)[index(p)];
}

DeterminedSubspace determined_subspace(const MatN& N_data, std::span<const Param> params,
                                       const ObservabilityOptions& o) {
  const int n = static_cast<int>(params.size());
  DeterminedSubspace d;
  d.scale.resize(n);
  for (int j = 0; j < n; ++j) d.scale[j] = o.freeze_sigma_ratio * observability_bound(params[static_cast<std::size_t>(j)], o);
  const MatN M = d.scale.asDiagonal() * N_data * d.scale.asDiagonal();
  const Eigen::SelfAdjointEigenSolver<MatN> es(M);
  int free = 0;
  for (int e = 0; e < n; ++e) free += es.eigenvalues()[e] >= 1.0 ? 1 : 0;
  d.V = es.eigenvectors().rightCols(free);  // eigenvalues ascend
  d.eigenvalues = es.eigenvalues().tail(free);
  return d;
}

MatN estimate_information(const DeterminedSubspace& d, std::span<const Param> params,
                          const ParamVector& prior_sigma) {
  const VecN lam = d.eigenvalues;
  return d.scale.cwiseInverse().asDiagonal() * (d.V * lam.asDiagonal() * d.V.transpose()) *
             d.scale.cwiseInverse().asDiagonal() +
         prior_information(params, prior_sigma);
}

VecN determined_step(const DeterminedSubspace& d, const MatN& N, const VecN& b, double lambda) {
  VecN dx = VecN::Zero(N.rows());
  if (d.V.cols() == 0) return dx;
  MatN M = d.scale.asDiagonal() * N * d.scale.asDiagonal();
  M.diagonal() *= (1.0 + lambda);
  const MatN Mr = d.V.transpose() * M * d.V;
  const VecN br = d.V.transpose() * (d.scale.asDiagonal() * b);
  const VecN z = -(pseudo_inverse(Mr) * br);
  return d.scale.asDiagonal() * (d.V * z);
}

Eigen::MatrixXd correlation_of(const MatN& cov) {
  const auto n = cov.rows();
  Eigen::MatrixXd c(n, n);
  for (Eigen::Index i = 0; i < n; ++i) {
    for (Eigen::Index j = 0; j < n; ++j) {
      const double d = std::sqrt(std::max(cov(i, i) * cov(j, j), 0.0));
      c(i, j) = d > 0 ? cov(i, j) / d : (i == j ? 1.0 : 0.0);
    }
  }
  return c;
}

std::vector<UnobservableParam> analyse_observability(const MatN& N_data, const Eigen::MatrixXd& correlation,
                                                     const ParamVector& sigma_all,
                                                     std::span<const Param> params,
                                                     const ParamVector& prior_sigma,
                                                     const ObservabilityOptions& o) {
  const int n = static_cast<int>(params.size());
  std::vector<std::string> reasons(static_cast<std::size_t>(n));
  std::vector<double> bound_ratio(static_cast<std::size_t>(n), 0.0);
  auto add = [&](int j, const std::string& why) {
    auto& s = reasons[static_cast<std::size_t>(j)];
    if (!s.empty()) s += "; ";
    s += why;
  };
  auto pname = [&](int j) { return std::string(name(params[static_cast<std::size_t>(j)])); };
  char buf[160];

  // Rank: near-null directions of the data's own (prior-free) information.
  const VecN d = N_data.diagonal();
  std::vector<int> informed;
  for (int j = 0; j < n; ++j) {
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
        M(a, b) = N_data(informed[a], informed[b]) / std::sqrt(d[informed[a]] * d[informed[b]]);
    Eigen::SelfAdjointEigenSolver<MatN> es(M);
    for (int e = 0; e < m; ++e) {
      if (es.eigenvalues()[e] >= o.rank_tolerance) continue;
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

  for (int j = 0; j < n; ++j) {
    const Param p = params[static_cast<std::size_t>(j)];
    for (int k = 0; k < n; ++k) {
      if (k != j && std::abs(correlation(j, k)) > o.max_correlation) {
        std::snprintf(buf, sizeof buf, "correlation %.5f with %s", correlation(j, k), pname(k).c_str());
        add(j, buf);
      }
    }
    const double sigma = sigma_all[index(p)];
    const double limit = observability_bound(p, o);
    if (sigma > limit) {
      std::snprintf(buf, sizeof buf, "sigma %.4g %s exceeds the bound %.4g %s", to_display(p, sigma),
                    std::string(display_unit(p)).c_str(), to_display(p, limit),
                    std::string(display_unit(p)).c_str());
      const bool alone = reasons[static_cast<std::size_t>(j)].empty();
      add(j, buf);
      if (alone) bound_ratio[static_cast<std::size_t>(j)] = sigma / limit;
    }
    const double prior = prior_sigma[index(p)];
    if (std::isfinite(prior) && sigma > o.prior_ratio * prior) {
      bound_ratio[static_cast<std::size_t>(j)] = 0.0;
      add(j, "determined by its prior, not by the data");
    }
  }
  std::vector<UnobservableParam> out;
  for (int j = 0; j < n; ++j) {
    if (!reasons[static_cast<std::size_t>(j)].empty()) {
      out.push_back({params[static_cast<std::size_t>(j)], reasons[static_cast<std::size_t>(j)], bound_ratio[static_cast<std::size_t>(j)], {}});
    }
  }
  return out;
}

}  // namespace calmon
