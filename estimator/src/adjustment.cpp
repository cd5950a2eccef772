#include "calmon/adjustment.hpp"
#include "calmon/memory.hpp"

#include "calmon/block_statistics.hpp"
#include "calmon/median_histogram.hpp"
#include "calmon/normal_equations.hpp"
#include "calmon/stream.hpp"

#include <Eigen/Eigenvalues>

#include <algorithm>
#include <bit>
#include <chrono>
#include <condition_variable>
#include <deque>
#include <exception>
#include <mutex>
#include <thread>
#include <utility>
#include <limits>
#include <stdexcept>
#include <string>
#include <cmath>
#include <map>
#include <numbers>
#include <optional>

#include <pthread.h>  // pthread_setname_np

namespace calmon {
namespace {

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

// The robust scale is the square root of the median of the returns' squared normalised
// misclosures (MedianHistogram: memory does not grow with the returns, so the in-memory and
// streaming adjustments share it and agree exactly); its bins move the 4-sigma gate by at most
// 1.0e-3 of itself. Squares, so that no return's z needs a square root (its latency was a
// twentieth of a pass).

// How observations held in memory are laid out, from one scan of them: in time order, and every
// segment's observations following one another. (The scan reads a line or two of each record:
// on bench_ceres' 2 M returns about 5 % of adjust()'s samples, the same as the two scans it
// replaced, one for each, in paired runs.)
struct SpanLayout {
  bool sorted = true;
  bool contiguous = true;
};

SpanLayout layout_of(std::span<const Observation> obs, int num_segments) {
  SpanLayout l;
  std::vector<bool> ended(static_cast<std::size_t>(std::max(num_segments, 0)), false);
  for (std::size_t i = 1; i < obs.size(); ++i) {
    const Observation& a = obs[i - 1];
    const Observation& b = obs[i];
    if (b.time_ns < a.time_ns) {
      l.sorted = false;  // the contiguity that matters is the sorted observations'
      return l;
    }
    if (!l.contiguous || b.segment == a.segment) continue;
    if (std::max(b.segment, a.segment) >= num_segments || std::min(b.segment, a.segment) < 0) {
      l.contiguous = false;  // adjust() names the observation
      continue;
    }
    ended[static_cast<std::size_t>(a.segment)] = true;
    l.contiguous = !ended[static_cast<std::size_t>(b.segment)];
  }
  return l;
}

// Observations held in memory, in time order, as one chunk.
class SpanSource final : public ObservationSource {
 public:
  SpanSource(std::span<const Observation> obs, int num_segments, bool contiguous)
      : obs_(obs), num_segments_(num_segments), contiguous_(contiguous) {}
  void for_each(const std::function<void(std::span<const Observation>)>& chunk) override {
    if (!obs_.empty()) chunk(obs_);
  }
  int num_segments() const override { return num_segments_; }
  bool segments_contiguous() const override { return contiguous_; }

 private:
  std::span<const Observation> obs_;
  int num_segments_;
  bool contiguous_;
};

// The honest covariance's sums: the covariance of the reduced gradient's score under the noise
// model, return by return with each segment's surface elimination gain K = Nxs Nss^-1 of a
// linearisation. Made in a pass of its own at the solution (score_covariance) or, when the step
// about to be tried is small enough to be expected to be the last, in the pass that linearises
// its point, with the gains of the linearisation before (run(): one pass fewer).
struct ScoreCovariance {
  MatN sensor, ins_white, ins_slow, batch;  // of the reduced gradient
  std::size_t batches = 0;
};

class ScoreSums {
 public:
  using Vec6 = Eigen::Matrix<double, 6, 1>;
  using VecQ = InsShare::VecQ;
  using MatN6 = Eigen::Matrix<double, Eigen::Dynamic, 6, 0, kNumParams, 6>;
  using MatNQ = Eigen::Matrix<double, Eigen::Dynamic, InsShare::kDim, 0, kNumParams, InsShare::kDim>;

  // The gains and the usable segments are copied from `gains`.
  ScoreSums(int n, const AdjustmentOptions& opt, const Linearisation& gains) : n_(n), opt_(opt) {
    out_.sensor.setZero(n, n);
    out_.ins_white.setZero(n, n);
    out_.ins_slow.setZero(n, n);
    out_.batch.setZero(n, n);
    K_.resize(gains.segments.size());
    usable_.resize(gains.segments.size());
    for (std::size_t k = 0; k < gains.segments.size(); ++k) {
      usable_[k] = gains.segments[k].usable;
      if (usable_[k]) K_[k] = gains.segments[k].Nxs * gains.segments[k].Nss_inv;
    }
    seg_score_.assign(gains.segments.size(), VecN::Zero(n));
    slow_sigma_ << opt_.ins_correlated_attitude_sigma_rad, opt_.ins_correlated_position_sigma_m;
    inv_tau_.head<3>().setConstant(1.0 / std::max(opt_.ins_attitude_correlation_s, 1e-9));
    inv_tau_.tail<3>().setConstant(1.0 / std::max(opt_.ins_position_correlation_s, 1e-9));
    slow_ = !slow_sigma_.isZero();
    F_.setZero(n, 6);
    fixed3_ = n == 3 && !opt_.ins_shared_weighting && opt_.sum_ins_intervals;
    if (fixed3_) {
      K4_.assign(K_.size(), Gains4{});
      for (std::size_t k = 0; k < K_.size(); ++k) {
        if (!usable_[k]) continue;
        for (int m = 0; m < 3; ++m) {
          for (int i = 0; i < 3; ++i) K4_[k].K[m][i] = K_[k](i, m);
        }
      }
    }
  }

  // A bound on how far these sums, made with the gains given to the constructor, can be from the
  // same sums made with lin's gains (lin a linearisation at another point, the sums' own), as a
  // fraction of themselves; infinite where the segments used differ. With the older gains a
  // return's reduced row a - K c is off by dK c; over a segment's returns those errors'
  // information is dK Nss dK^T (Nss = sum w c c^T), and over the segments it is E. With e the
  // largest eigenvalue of E in the metric of lin's reduced normal matrix (with the priors, so that
  // it is positive definite), the rows are off by sqrt(e) of themselves in that metric, and sums
  // of their products by at most 2 sqrt(e) + e (Cauchy-Schwarz).
  double gain_error(const Linearisation& lin) const {
    constexpr double kNever = std::numeric_limits<double>::infinity();
    if (!same_segments(lin)) return kNever;
    MatN E = MatN::Zero(n_, n_);
    for (std::size_t k = 0; k < lin.segments.size(); ++k) {
      const SegmentNormals& seg = lin.segments[k];
      if (!seg.usable) continue;
      const MatN3 dK = seg.Nxs * seg.Nss_inv - K_[k];
      E.noalias() += dK * seg.Nss * dK.transpose();
    }
    const Eigen::LLT<MatN> llt(lin.N);
    if (llt.info() != Eigen::Success) return kNever;
    const MatN L_inv = llt.matrixL().solve(MatN::Identity(n_, n_));
    const Eigen::SelfAdjointEigenSolver<MatN> es(L_inv * E * L_inv.transpose(), Eigen::EigenvaluesOnly);
    if (es.info() != Eigen::Success) return kNever;
    const double e = std::max(es.eigenvalues().maxCoeff(), 0.0);
    return 2.0 * std::sqrt(e) + e;
  }

  // Whether the returns of segment k count (it was usable in the gains' linearisation).
  bool takes(std::int32_t k) const { return usable_[static_cast<std::size_t>(k)]; }
  const std::vector<bool>& usable() const { return usable_; }
  // Whether lin used the same segments as the gains' linearisation.
  bool same_segments(const Linearisation& lin) const {
    if (lin.segments.size() != usable_.size()) return false;
    for (std::size_t k = 0; k < usable_.size(); ++k) {
      if (lin.segments[k].usable != usable_[k]) return false;
    }
    return true;
  }

  // One return that passed the gate, in time order.
  void add(const ReturnKeys& o, const LinearisedReturn& lr) {
    if (!opt_.ins_shared_weighting) {
      add_single(o, lr);
      return;
    }
    // Weighted in groups: the returns of one INS interval are one group, closed when the next
    // begins.
    const auto k = static_cast<std::size_t>(o.segment);
    if (!group_.holds(o)) close_group();
    Member m;
    m.a_red = lr.a - K_[k] * lr.d_dsurface;
    m.d = lr.d_ins;
    m.u = InsShare::columns(o, lr);
    m.g = lr.misclosure_m;
    m.f = o.ins_fraction;
    m.w_sensor = lr.weight_sensor;
    m.w = lr.weight_sensor;  // the INS share is eliminated per group
    if (!group_.open) {
      group_.open_for(o, lr, 1);
      B_red_.setZero(n_, InsShare::kDim);
      group_time_ns_ = o.time_ns;
    }
    B_red_.noalias() += (m.w * m.a_red) * m.u.transpose();
    group_.C.selfadjointView<Eigen::Lower>().rankUpdate(m.u, m.w);
    members_.push_back(std::move(m));
  }

  // The sums, with the tilt prior's share from lin's gains (the solution's).
  ScoreCovariance finish(const Linearisation& lin) {
    close_group();
    flush_interval();
    for (const auto& rec : records_) record_flush(rec);
    records_.clear();
    if (fixed3_) {
      for (int j = 0; j < 3; ++j) {
        for (int i = j; i < 3; ++i) {
          out_.sensor(i, j) += s3_.sensor[j][i];
          out_.ins_slow(i, j) += s3_.slow[j][i];
        }
      }
    }
    out_.sensor = out_.sensor.selfadjointView<Eigen::Lower>();
    out_.ins_slow = out_.ins_slow.selfadjointView<Eigen::Lower>();
    // The tilt prior is an observation of each segment's tilt (the geoid's slope is not known to
    // better): its share of the score, K T K^T, as the parameters' priors' share is added later.
    const double wt = finite_inverse_square(opt_.tilt_prior_sigma_rad);
    for (std::size_t k = 0; k < lin.segments.size(); ++k) {
      if (!lin.segments[k].usable || wt == 0.0) continue;
      const MatN3 K = lin.segments[k].Nxs * lin.segments[k].Nss_inv;
      const Eigen::Matrix<double, Eigen::Dynamic, 2, 0, kNumParams, 2> Kt = K.rightCols<2>() * std::sqrt(wt);
      out_.sensor.noalias() += Kt * Kt.transpose();
    }

    // Batch means: the scatter of the usable segments' scores.
    std::vector<const VecN*> used;
    for (std::size_t k = 0; k < usable_.size(); ++k) {
      if (usable_[k]) used.push_back(&seg_score_[k]);
    }
    out_.batches = used.size();
    if (used.size() >= 2) {
      VecN mean = VecN::Zero(n_);
      for (const VecN* b : used) mean += *b;
      mean /= static_cast<double>(used.size());
      for (const VecN* b : used) out_.batch.noalias() += (*b - mean) * (*b - mean).transpose();
      out_.batch *= static_cast<double>(used.size()) / static_cast<double>(used.size() - 1);
    }
    return out_;
  }

 private:
  struct Member {
    VecN a_red;  // a - K c
    double w;         // the weight the estimate gave it
    double w_sensor;  // 1 / its sensor and sea variance (the INS part is summed per solution)
    Vec6 d;
    VecQ u;      // [(1 - f) d, f d]
    double g;
    double f;
  };
  // White errors of each INS solution: accumulated per solution until no later group uses it.
  struct Record {
    std::int64_t time_ns;
    MatN6 T;
    Vec6 sigma;
  };

  void record_flush(const Record& rec) {
    const MatN6 TS = rec.T * rec.sigma.asDiagonal();
    out_.ins_white.noalias() += TS * TS.transpose();
  }
  void record_add(std::int64_t t, const MatN6& T, const Vec6& sigma) {
    for (auto& rec : records_) {
      if (rec.time_ns == t) {
        rec.T += T;
        return;
      }
    }
    records_.push_back({t, T, sigma});
  }
  void close_group();
  void add_single(const ReturnKeys& o, const LinearisedReturn& lr);  // weighted as independent
  void add_single3(const ReturnKeys& o, const LinearisedReturn& lr);  // the same, fixed3_
  void flush_interval();  // interval_'s sums to the solutions' records
  // The return's INS interval becomes interval_, the one before flushed, where it is another;
  // true when it was (the caller zeroes the interval's columns).
  bool open_interval(const ReturnKeys& o, const LinearisedReturn& lr);
  // s3_'s padded columns (six of four) as a 3 x 6 matrix.
  static void columns_of(const double (*T)[4], MatN6& out);
  // The white INS share of a group (or one return) interpolated between the solutions at
  // start_ns and end_ns, its columns Ta and Tb split between them (an unknown interval: both 0).
  void add_white_ins(std::int64_t start_ns, std::int64_t end_ns, const MatN6& Ta, const MatN6& Tb,
                     const Vec6& sigma_start, const Vec6& sigma_end);
  // The slow errors' correlation factors rho_att_, rho_pos_ from the group before to one at time_ns.
  void step_correlation(std::int64_t time_ns);

  int n_;
  const AdjustmentOptions& opt_;
  ScoreCovariance out_;
  std::vector<MatN3> K_;         // each usable segment's surface elimination gain
  std::vector<bool> usable_;
  std::vector<VecN> seg_score_;
  Vec6 slow_sigma_, inv_tau_;    // the slow INS errors' sigmas and correlation factors per unit time
  bool slow_ = false;
  std::vector<Member> members_;
  InsShare group_;  // its C and sigma; B_red_ below is the reduced form of its B
  MatNQ B_red_;
  std::int64_t group_time_ns_ = 0;
  std::vector<Record> records_;
  // add_single's sums of the white INS columns of the returns of one interval so far.
  struct OpenInterval {
    bool open = false;
    std::int64_t start_ns = 0, end_ns = 0;
    Vec6 sigma;
    MatN6 Ta, Tb;
  } interval_;
  std::int64_t last_start_ns_ = std::numeric_limits<std::int64_t>::min();  // records older are flushed
  // Three parameters weighted as independent, the white columns summed per interval: the sensor
  // and slow shares, the slow recursion and the open interval's columns in s3_ (honest_sums3_add)
  // instead of out_.sensor, out_.ins_slow, F_ and interval_.Ta/Tb; the gains by columns of four.
  bool fixed3_ = false;
  HonestSums3 s3_;
  struct Gains4 {
    alignas(32) double K[3][4] = {};
  };
  std::vector<Gains4> K4_;
  MatN6 F_;  // the slow errors' forward recursion
  double rho_dt_ = 0.0, rho_att_ = 1.0, rho_pos_ = 1.0;  // the correlation factors over rho_dt_
  bool have_previous_ = false;
  std::int64_t previous_ns_ = 0;
};

// Linearises the returns of `run` in order, four at a time where linearise_returns4 applies (the
// same values as linearise_return one by one, to the bit: the tests hold them to it), one by one
// otherwise. surface_of(o): the surface o is linearised at, or null where it is not linearised;
// each(o, lr) is called for every return in order, lr null where it was not linearised.
//
// The records some returns ahead are asked for from memory as a group starts: four returns'
// kernel is longer than the out-of-order window, so the next group's loads did not start before
// this one's work was done, and without the prefetch the four lanes were slower than one by one
// (48 against 35 ns a return; 27 against 35 with it, in a micro-benchmark on bench_ceres' 0.6 M
// returns).
struct LinearisedQuad {
  LinearisedReturn lr[4];
};

template <class SurfaceOf, class Each>
void linearise_run(const Geolocator& geo, std::span<const Observation> run, const Selection& sel,
                   const AdjustmentOptions& opt, LinearisedQuad& q, SurfaceOf&& surface_of, Each&& each) {
  constexpr std::size_t kAhead = 16;  // returns
  const std::size_t n = run.size();
  LinearisedReturn* const out[4] = {&q.lr[0], &q.lr[1], &q.lr[2], &q.lr[3]};
  auto alone = [&](const Observation& o, const SurfaceSegment* s) {
    if (s == nullptr) {
      each(o, static_cast<LinearisedReturn*>(nullptr));
      return;
    }
    linearise_return(geo, o, *s, sel, opt, q.lr[0]);
    each(o, &q.lr[0]);
  };
  std::size_t i = 0;
  for (; i + 4 <= n; i += 4) {
    if (i + kAhead + 4 <= n) {
      const char* ahead = reinterpret_cast<const char*>(run.data() + i + kAhead);
      for (std::size_t b = 0; b < 4 * sizeof(Observation); b += 64) __builtin_prefetch(ahead + b);
    }
    const Observation* o[4] = {&run[i], &run[i + 1], &run[i + 2], &run[i + 3]};
    const SurfaceSegment* s[4] = {surface_of(*o[0]), surface_of(*o[1]), surface_of(*o[2]), surface_of(*o[3])};
    if (s[0] != nullptr && s[1] != nullptr && s[2] != nullptr && s[3] != nullptr &&
        linearise_returns4(geo, o, s, sel, opt, out)) {
      for (int l = 0; l < 4; ++l) each(*o[l], &q.lr[l]);
      continue;
    }
    for (int l = 0; l < 4; ++l) alone(*o[l], s[l]);
  }
  for (; i < n; ++i) alone(run[i], surface_of(run[i]));
}

// A linearised return as a pass hands it from the thread that prepares and linearises it to the
// one that sums it (ObservationSource::for_each_mapped): its keys and what the sums read of its
// linearisation, 26 + n doubles (29 with three parameters, 232 bytes; the observation is 328).
struct LinearisedRecord {
  static constexpr std::size_t kFixed = 26;
  static std::size_t stride(int n) { return kFixed + static_cast<std::size_t>(n); }
  // lr null: the return was not linearised (its segment is not wanted, or not valid).
  static void pack(const Observation& o, const LinearisedReturn* lr, int n, double* r) {
    r[0] = std::bit_cast<double>(o.time_ns);
    r[1] = static_cast<double>(o.segment);
    r[2] = o.range_m;
    r[3] = std::bit_cast<double>(o.ins_start_ns);
    r[4] = std::bit_cast<double>(o.ins_end_ns);
    r[5] = o.ins_fraction;
    r[6] = lr != nullptr ? 1.0 : 0.0;
    if (lr == nullptr) return;
    r[7] = lr->misclosure_m;
    r[8] = lr->weight;
    r[9] = lr->weight_sensor;
    r[10] = lr->z2;
    for (int c = 0; c < 3; ++c) r[11 + c] = lr->d_dsurface[c];
    for (int c = 0; c < 6; ++c) r[14 + c] = lr->d_ins[c];
    for (int c = 0; c < 6; ++c) r[20 + c] = lr->sigma_ins[c];
    for (int j = 0; j < n; ++j) r[kFixed + static_cast<std::size_t>(j)] = lr->a[j];
  }
  // Whether the return was linearised; lr's `a` has n entries already.
  static bool unpack(const double* r, int n, ReturnKeys& k, LinearisedReturn& lr) {
    k.time_ns = std::bit_cast<std::int64_t>(r[0]);
    k.segment = static_cast<std::int32_t>(r[1]);
    k.range_m = r[2];
    k.ins_start_ns = std::bit_cast<std::int64_t>(r[3]);
    k.ins_end_ns = std::bit_cast<std::int64_t>(r[4]);
    k.ins_fraction = r[5];
    if (r[6] == 0.0) return false;
    lr.misclosure_m = r[7];
    lr.weight = r[8];
    lr.weight_sensor = r[9];
    lr.z2 = r[10];
    // Copied as Eigen copies them elsewhere (whole packets): the sums load these vectors a
    // packet at a time, and a packet loaded from entries stored one by one just before waits
    // until every one of those stores has reached the cache (scalar copies here made the
    // nine-parameter sums' rank-1 update 28 % slower).
    lr.d_dsurface = Eigen::Map<const Eigen::Vector3d>(r + 11);
    lr.d_ins = Eigen::Map<const LinearisedReturn::Vec6>(r + 14);
    lr.sigma_ins = Eigen::Map<const LinearisedReturn::Vec6>(r + 20);
    lr.a = Eigen::Map<const VecN>(r + kFixed, n);
    return true;
  }
};

class Adjuster {
 public:
  Adjuster(const SensorModel& sensor, ObservationSource& src, const AdjustmentOptions& opt,
           const ParamVector& start)
      : sensor_(sensor),
        src_(src),
        opt_(opt),
        start_(start),
        sel_(select(opt.estimate, sensor)),
        n_(sel_.n()) {}

  AdjustmentResult run();

 private:
  // With lin0, the first linearisation (at x and the surfaces found) is made in the same pass
  // when it can be; returns whether it was.
  bool initial_surfaces(const ParamVector& x, std::vector<SurfaceSegment>& s, double& scale, Linearisation* lin0);
  // The reduced normal equations of a linearisation whose segments hold their returns' sums.
  void eliminate_segments(const ParamVector& x, const std::vector<SurfaceSegment>& s, double gate,
                          Linearisation& lin) const;
  // With `score`, its sums are made in the same pass (of the returns that pass the gate in the
  // segments it takes).
  void linearise(const ParamVector& x, const std::vector<SurfaceSegment>& s, double scale,
                 Linearisation& lin, ScoreSums* score = nullptr);
  double robust_scale() const;
  // Refuses an observation earlier than the last or with a segment out of range (naming it
  // by `count`, the observations before it in the pass); counts it.
  void check_next(std::int64_t time_ns, std::int32_t segment, std::int64_t& last, std::size_t& count);
  // One pass over the observations, checking their time order, each linearised at x (geo) and
  // surface_of(o) (never null here) and f(o, lr) called for it.
  template <class SurfaceOf, class F>
  void pass(const Geolocator& geo, SurfaceOf&& surface_of, F&& f);
  // The same, each return linearised at x and its segment's surface in s (those of the segments
  // `wanted` holds, or all) where the source prepares it, on its preparing thread if it has one,
  // and take(keys, lr) called here for each linearised return in time order: the sums' work
  // stays on this thread and the linearisation's moves to the other, with 26 + n doubles a
  // return crossing instead of the observation. The same linearisations as pass() with
  // linearise_return in f, to the bit.
  template <class Take>
  void linearised_pass(const ParamVector& x, const std::vector<SurfaceSegment>& s, const std::vector<bool>* wanted,
                       Take&& take);
  ScoreCovariance score_covariance(const ParamVector& x, const std::vector<SurfaceSegment>& s,
                                   double scale, const Linearisation& lin);
  void honest_covariance(const ScoreCovariance& sc, const Linearisation& lin, AdjustmentResult& r) const;

  const SensorModel& sensor_;
  ObservationSource& src_;
  int num_segments_ = 0;
  const AdjustmentOptions& opt_;
  ParamVector start_;
  Selection sel_;
  int n_ = 0;
  int passes_ = 0;
  // When each pass began (initial_surfaces' first): pass_seconds.
  std::vector<std::chrono::steady_clock::time_point> pass_started_;
  void begin_pass() { pass_started_.push_back(std::chrono::steady_clock::now()); }
  void time_passes(AdjustmentResult& r, std::chrono::steady_clock::time_point started) const;
  std::size_t count_ = 0;  // observations in a pass
  bool growing_ = false;   // the first pass: segments are being counted
  MedianHistogram z_;      // |normalised misclosure| of every return in the last pass
};

void Adjuster::check_next(std::int64_t time_ns, std::int32_t segment, std::int64_t& last, std::size_t& count) {
  if (time_ns < last) {
    throw std::invalid_argument("adjust: observation " + std::to_string(count) + " is earlier than the one before");
  }
  if (segment < 0 || (segment >= num_segments_ && !growing_)) {
    throw std::invalid_argument("adjust: observation " + std::to_string(count) + " has segment " +
                                std::to_string(segment) + " outside [0, " + std::to_string(num_segments_) + ")");
  }
  last = time_ns;
  ++count;
  if (segment >= num_segments_) num_segments_ = segment + 1;
}

template <class SurfaceOf, class F>
void Adjuster::pass(const Geolocator& geo, SurfaceOf&& surface_of, F&& f) {
  std::int64_t last = std::numeric_limits<std::int64_t>::min();
  std::size_t count = 0;
  LinearisedQuad quad;
  src_.for_each([&](std::span<const Observation> chunk) {
    linearise_run(geo, chunk, sel_, opt_, quad, surface_of, [&](const Observation& o, LinearisedReturn* lr) {
      check_next(o.time_ns, o.segment, last, count);
      if (lr != nullptr) f(o, *lr);  // never null: surface_of gives every return a surface
    });
  });
  count_ = count;
}

template <class Take>
void Adjuster::linearised_pass(const ParamVector& x, const std::vector<SurfaceSegment>& s,
                               const std::vector<bool>* wanted, Take&& take) {
  const std::size_t stride = LinearisedRecord::stride(n_);
  // What the mapping side reads and writes, copied into cache lines of its own: the other thread
  // writes its sums and this frame's variables all the while, and a line shared with them would
  // move between the cores at every return (the first form of this, which read these from the
  // Adjuster and this frame, was 16 % slower than linearising here).
  struct alignas(64) MapSide {
    Geolocator geo;
    Selection sel;
    AdjustmentOptions opt;
    std::vector<SurfaceSegment> surfaces;
    std::vector<bool> wanted;
    int n;
    LinearisedQuad made;  // runs are mapped one at a time
  };
  const auto side = std::make_unique<MapSide>(
      MapSide{Geolocator(sensor_, x), sel_, opt_,
              std::vector<SurfaceSegment>(s.begin(), s.begin() + std::min<std::ptrdiff_t>(static_cast<std::ptrdiff_t>(s.size()), num_segments_)),
              wanted != nullptr ? *wanted : std::vector<bool>(), n_, LinearisedQuad{}});
  side->opt.on_pass = nullptr;
  auto map = [m = side.get(), stride](std::span<const Observation> run, double* out) {
    const auto segments = static_cast<std::int32_t>(m->surfaces.size());
    // A segment out of range is not linearised here; the check below names the observation.
    auto surface_of = [m, segments](const Observation& o) -> const SurfaceSegment* {
      const bool linearised = o.segment >= 0 && o.segment < segments &&
                              (m->wanted.empty() || m->wanted[static_cast<std::size_t>(o.segment)]);
      return linearised ? &m->surfaces[static_cast<std::size_t>(o.segment)] : nullptr;
    };
    linearise_run(m->geo, run, m->sel, m->opt, m->made, surface_of, [&](const Observation& o, const LinearisedReturn* lr) {
      LinearisedRecord::pack(o, lr, m->n, out);
      out += stride;
    });
  };
  std::int64_t last = std::numeric_limits<std::int64_t>::min();
  std::size_t count = 0;
  ReturnKeys k;
  LinearisedReturn lr;
  lr.a.resize(n_);
  const Geolocator geo(sensor_, x);
  LinearisedQuad quad;
  auto consume = [&](std::span<const double> records, std::span<const Observation> observations) {
    for (std::size_t at = 0; at < records.size(); at += stride) {
      const bool linearised = LinearisedRecord::unpack(records.data() + at, n_, k, lr);
      check_next(k.time_ns, k.segment, last, count);
      if (linearised) take(static_cast<const ReturnKeys&>(k), lr);
    }
    // A segment out of range is not linearised; check_next names the observation.
    auto surface_of = [&](const Observation& o) -> const SurfaceSegment* {
      if (o.segment < 0 || o.segment >= num_segments_) return nullptr;
      if (wanted != nullptr && !(*wanted)[static_cast<std::size_t>(o.segment)]) return nullptr;
      return &s[static_cast<std::size_t>(o.segment)];
    };
    linearise_run(geo, observations, sel_, opt_, quad, surface_of, [&](const Observation& o, LinearisedReturn* l) {
      check_next(o.time_ns, o.segment, last, count);
      if (l != nullptr) take(keys_of(o), *l);
    });
  };
  src_.for_each_mapped(stride, map, consume);
  count_ = count;
}

bool Adjuster::initial_surfaces(const ParamVector& x, std::vector<SurfaceSegment>& s, double& scale,
                                Linearisation* lin0) {
  // Each segment's median height and the robust scale of the normalised misclosures about those
  // level surfaces, in one pass. A return's weight does not depend on the height of a level
  // surface (only on its slope), and its misclosure about one at height h is its point's height
  // less h: so linearise_return at the level surface of height 0 gives, bit for bit, the weight
  // and the point height that it would give at the median surface, and |point - median|
  // sqrt(weight) is its z there. With contiguous segments, each is finished as it ends (one
  // segment's heights in memory at a time).
  //
  // For the same reason its A row and surface columns are those of the first linearisation (at
  // x and the median surfaces): with lin0, each return's row is kept until its segment's median
  // is known and then added to that segment's sums, as linearise() would, unless its z there is
  // beyond 0.75 of the gate the robust scale so far gives. Those few are kept to the end of the
  // pass and gated with the final scale. When that gate turns out smaller than one of the 0.75
  // bounds used (a sortie whose sea calms), or they are too many to keep, or segments are not
  // contiguous, or INS errors are weighted in groups, lin0 is not made here (false) and a pass of
  // its own makes it.
  struct Open {
    std::vector<double> height, weight;
    std::vector<double> rows;  // with lin0: a, c, w, range per return
  };
  begin_pass();
  std::vector<Open> open_seg(static_cast<std::size_t>(num_segments_));
  // A finished segment's buffers, emptied, for the next one to open (contiguous segments: one
  // is open at a time, so the memory is one segment's and is not allocated again per segment).
  Open spare;
  std::vector<double> scratch;
  s.assign(static_cast<std::size_t>(num_segments_), SurfaceSegment{});
  z_.clear();
  const bool contiguous = src_.segments_contiguous();
  bool fusing = lin0 != nullptr && contiguous && !opt_.ins_shared_weighting;
  const std::size_t stride = static_cast<std::size_t>(n_) + 5;
  // Returns whose z at their segment's median exceeds the bound: a, c, w, range, g, z^2, segment.
  std::vector<double> late;
  constexpr std::size_t kMaxLateBytes = std::size_t{256} << 20;
  double highest_bound = 0.0;
  LinearisedReturn row;
  row.a.resize(n_);
  if (fusing) {
    lin0->segments.resize(static_cast<std::size_t>(num_segments_));
    for (auto& seg : lin0->segments) seg.reset(n_);
    lin0->sum_g2 = lin0->sum_range = 0.0;
  }
  auto unpack = [&](const double* r, double g) {
    for (int j = 0; j < n_; ++j) row.a[j] = r[j];
    row.d_dsurface = Eigen::Vector3d(r[n_], r[n_ + 1], r[n_ + 2]);
    row.weight = r[n_ + 3];
    row.misclosure_m = g;
  };
  auto finish = [&](std::size_t k) {
    auto& h = open_seg[k];
    if (h.height.empty()) return;
    scratch.assign(h.height.begin(), h.height.end());
    std::nth_element(scratch.begin(), scratch.begin() + static_cast<std::ptrdiff_t>(scratch.size() / 2), scratch.end());
    const double median = scratch[scratch.size() / 2];
    s[k].height_m = median;
    for (std::size_t i = 0; i < h.height.size(); ++i) {
      const double g = h.height[i] - median;
      z_.add(static_cast<float>(g * g * h.weight[i]));
    }
    if (fusing) {
      const double bound = 0.75 * opt_.gate_sigma * robust_scale(), bound2 = bound * bound;
      highest_bound = std::max(highest_bound, bound);
      auto& seg = lin0->segments[k];
      for (std::size_t i = 0; i < h.height.size(); ++i) {
        const double* r = h.rows.data() + i * stride;
        const double g = h.height[i] - median;
        const double z2 = g * g * h.weight[i];
        if (z2 > bound2) {
          late.insert(late.end(), r, r + stride);
          late.push_back(g);
          late.push_back(z2);
          late.push_back(static_cast<double>(k));
          continue;
        }
        unpack(r, g);
        seg.add(row);
        lin0->sum_g2 += g * g;
        lin0->sum_range += r[n_ + 4];
      }
      if (late.size() * sizeof(double) > kMaxLateBytes) {
        fusing = false;
        std::vector<double>().swap(late);
      }
    }
    h.height.clear();
    h.weight.clear();
    h.rows.clear();
    if (contiguous) {
      std::swap(spare, h);
    } else {
      h = Open{};
    }
  };
  const Geolocator geo(sensor_, x);
  const SurfaceSegment level{};
  std::int32_t last = -1;
  growing_ = true;
  pass(geo, [&](const Observation&) { return &level; }, [&](const Observation& o, const LinearisedReturn& lr) {
    if (open_seg.size() < static_cast<std::size_t>(num_segments_)) {
      open_seg.resize(static_cast<std::size_t>(num_segments_));
      s.resize(static_cast<std::size_t>(num_segments_));
      if (fusing) {
        const std::size_t before = lin0->segments.size();
        lin0->segments.resize(static_cast<std::size_t>(num_segments_));
        for (std::size_t k = before; k < lin0->segments.size(); ++k) lin0->segments[k].reset(n_);
      }
    }
    if (contiguous && o.segment != last) {
      if (last >= 0) finish(static_cast<std::size_t>(last));
      last = o.segment;
    }
    auto& h = open_seg[static_cast<std::size_t>(o.segment)];
    if (h.height.empty() && h.height.capacity() < spare.height.capacity()) std::swap(h, spare);
    h.height.push_back(lr.point_height_m);
    h.weight.push_back(lr.weight);
    if (fusing) {
      // Written in place: two range inserts a return were a tenth of the adjusting thread's
      // first pass (perf), most of it in the generic insert's bookkeeping.
      const std::size_t at = h.rows.size();
      h.rows.resize(at + stride);
      double* r = h.rows.data() + at;
      for (int j = 0; j < n_; ++j) r[j] = lr.a[j];
      r[n_] = lr.d_dsurface[0];
      r[n_ + 1] = lr.d_dsurface[1];
      r[n_ + 2] = lr.d_dsurface[2];
      r[n_ + 3] = lr.weight;
      r[n_ + 4] = o.range_m;
    }
  });
  growing_ = false;
  num_segments_ = std::max(num_segments_, src_.num_segments());
  open_seg.resize(static_cast<std::size_t>(num_segments_));
  s.resize(static_cast<std::size_t>(num_segments_));
  for (std::size_t k = 0; k < open_seg.size(); ++k) finish(k);
  scale = robust_scale();
  const double gate = opt_.gate_sigma * scale;
  if (!fusing || highest_bound > gate) return false;
  for (std::size_t k = lin0->segments.size(); k < static_cast<std::size_t>(num_segments_); ++k) {
    lin0->segments.emplace_back().reset(n_);  // segments the source declares but no return had
  }
  for (std::size_t i = 0; i < late.size(); i += stride + 3) {
    const double* r = late.data() + i;
    auto& seg = lin0->segments[static_cast<std::size_t>(r[stride + 2])];
    if (r[stride + 1] > gate * gate) {
      ++seg.gated;
      continue;
    }
    unpack(r, r[stride]);
    seg.add(row);
    lin0->sum_g2 += r[stride] * r[stride];
    lin0->sum_range += r[n_ + 4];
  }
  eliminate_segments(x, s, gate, *lin0);
  return true;
}

double Adjuster::robust_scale() const {
  if (z_.size() == 0) return 1.0;
  return std::max(kMadToSigma * std::sqrt(z_.median()), 1e-6);
}

void Adjuster::linearise(const ParamVector& x, const std::vector<SurfaceSegment>& s, double scale,
                         Linearisation& lin, ScoreSums* score) {
  ++passes_;
  begin_pass();
  if (opt_.on_pass) opt_.on_pass(passes_ + 1);
  lin.segments.resize(static_cast<std::size_t>(num_segments_));
  for (auto& seg : lin.segments) seg.reset(n_);
  const double gate = opt_.gate_sigma * scale, gate2 = gate * gate;
  lin.sum_g2 = 0.0;
  lin.sum_range = 0.0;
  InsShare share;
  z_.clear();
  auto take = [&](const ReturnKeys& o, LinearisedReturn& lr) {
    auto& seg = lin.segments[static_cast<std::size_t>(o.segment)];
    z_.add(static_cast<float>(lr.z2));
    if (lr.z2 > gate2) {
      ++seg.gated;
      return;
    }
    if (score != nullptr && score->takes(o.segment)) score->add(o, lr);
    if (opt_.ins_shared_weighting) {
      // The sensor weight here, the INS share once per group (Woodbury).
      if (!share.holds(o)) share.flush(lin.segments);
      const double w_total = lr.weight;
      lr.weight = lr.weight_sensor;
      seg.add(lr);
      share.add(o, seg.augmented(lr), lr);
      lr.weight = w_total;
    } else {
      seg.add(lr);
    }
    lin.sum_g2 += lr.misclosure_m * lr.misclosure_m;
    lin.sum_range += o.range_m;
  };
  linearised_pass(x, s, nullptr, take);
  share.flush(lin.segments);
  eliminate_segments(x, s, gate, lin);
}

void Adjuster::eliminate_segments(const ParamVector& x, const std::vector<SurfaceSegment>& s, double gate,
                                  Linearisation& lin) const {
  // Eliminate every segment's surface parameters.
  lin.N.setZero(n_, n_);
  lin.b.setZero(n_);
  lin.cost = lin.omega = 0.0;
  lin.used = lin.rejected = lin.segments_used = lin.prior_equations = 0;
  const double wt = finite_inverse_square(opt_.tilt_prior_sigma_rad);
  for (std::size_t k = 0; k < lin.segments.size(); ++k) {
    auto& seg = lin.segments[k];
    const double gated_cost = static_cast<double>(seg.gated) * gate * gate;
    double tilt_cost = 0.0;
    if (seg.used < opt_.min_returns_per_segment || !seg.eliminate(wt, s[k], lin.N, lin.b, tilt_cost)) {
      if (seg.used > 0) seg.finalize();
      seg.usable = false;
      lin.rejected += seg.used + seg.gated;
      lin.cost += static_cast<double>(seg.used + seg.gated) * gate * gate;
      continue;
    }
    lin.cost += seg.cost + gated_cost + tilt_cost;
    lin.omega += seg.cost + tilt_cost;
    lin.used += seg.used;
    lin.rejected += seg.gated;
    ++lin.segments_used;
    if (wt > 0) lin.prior_equations += 2;
  }
  lin.N_data = lin.N;
  for (int j = 0; j < n_; ++j) {
    const Param p = sel_.params[static_cast<std::size_t>(j)];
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

// Weighted as independent, every group is one return and nothing of the INS share is
// eliminated: its influence is h = w a_red, and its INS columns U = h d^T are of rank one, so
// the slow errors' share is one rank-2 update (slow_share_single) instead of close_group's six.
void ScoreSums::add_single(const ReturnKeys& o, const LinearisedReturn& lr) {
  if (fixed3_) {
    add_single3(o, lr);
    return;
  }
  const auto k = static_cast<std::size_t>(o.segment);
  const int n = n_;
  // h = w (a - K c)
  std::array<double, kNumParams> h{};
  const MatN3& K = K_[k];
  for (int i = 0; i < n; ++i) {
    const double a_red = lr.a[i] - (K(i, 0) * lr.d_dsurface[0] + K(i, 1) * lr.d_dsurface[1] + K(i, 2) * lr.d_dsurface[2]);
    h[static_cast<std::size_t>(i)] = lr.weight * a_red;
  }
  rank1_lower(out_.sensor.data(), h.data(), 1.0 / lr.weight_sensor, n);
  const Vec6& d = lr.d_ins;
  if ((o.ins_start_ns == 0 && o.ins_end_ns == 0) || !opt_.sum_ins_intervals) {
    // An unknown interval (the return's INS errors are its own), or the plain form: the return's
    // columns meet the records by themselves.
    MatN6 Ta = MatN6::Zero(n, 6), Tb = MatN6::Zero(n, 6);
    white_share_single(Ta.data(), Tb.data(), seg_score_[k].data(), h.data(), d.data(), o.ins_fraction,
                       lr.misclosure_m, n);
    add_white_ins(o.ins_start_ns, o.ins_end_ns, Ta, Tb, lr.sigma_ins, lr.sigma_ins);
  } else {
    // The interval's returns are summed together and meet the solutions' records once, when the
    // next interval begins (at 10 kHz and 200 Hz, 50 returns an interval).
    if (open_interval(o, lr)) {
      interval_.Ta.setZero(n, 6);
      interval_.Tb.setZero(n, 6);
    }
    white_share_single(interval_.Ta.data(), interval_.Tb.data(), seg_score_[k].data(), h.data(), d.data(),
                       o.ins_fraction, lr.misclosure_m, n);
  }
  if (slow_) {
    step_correlation(o.time_ns);
    slow_share_single(out_.ins_slow.data(), F_.data(), h.data(), d.data(), slow_sigma_.data(), rho_att_, rho_pos_, n);
  }
}

// The same with three parameters and the white columns summed per interval (fixed3_): one
// fixed kernel, honest_sums3_add, for the sensor, white and slow shares.
void ScoreSums::add_single3(const ReturnKeys& o, const LinearisedReturn& lr) {
  const auto k = static_cast<std::size_t>(o.segment);
  const double(*K)[4] = K4_[k].K;
  if (o.ins_start_ns == 0 && o.ins_end_ns == 0) {
    // An unknown interval: the return's INS errors are its own, its columns meet the records alone.
    alignas(32) double Ta[6][4] = {}, Tb[6][4] = {};
    if (slow_) step_correlation(o.time_ns);
    honest_sums3_add(s3_, Ta, Tb, lr.a.data(), K, lr.d_dsurface.data(), lr.weight, lr.weight_sensor, lr.d_ins.data(),
                     o.ins_fraction, lr.misclosure_m, seg_score_[k].data(), slow_, slow_sigma_.data(), rho_att_, rho_pos_);
    MatN6 ta, tb;
    columns_of(Ta, ta);
    columns_of(Tb, tb);
    add_white_ins(o.ins_start_ns, o.ins_end_ns, ta, tb, lr.sigma_ins, lr.sigma_ins);
    return;
  }
  if (open_interval(o, lr)) {
    for (int c = 0; c < 6; ++c) {
      for (int i = 0; i < 4; ++i) s3_.Ta[c][i] = s3_.Tb[c][i] = 0.0;
    }
  }
  if (slow_) step_correlation(o.time_ns);
  honest_sums3_add(s3_, s3_.Ta, s3_.Tb, lr.a.data(), K, lr.d_dsurface.data(), lr.weight, lr.weight_sensor,
                   lr.d_ins.data(), o.ins_fraction, lr.misclosure_m, seg_score_[k].data(), slow_, slow_sigma_.data(),
                   rho_att_, rho_pos_);
}

bool ScoreSums::open_interval(const ReturnKeys& o, const LinearisedReturn& lr) {
  if (interval_.open && o.ins_start_ns == interval_.start_ns && o.ins_end_ns == interval_.end_ns) return false;
  flush_interval();
  interval_.open = true;
  interval_.start_ns = o.ins_start_ns;
  interval_.end_ns = o.ins_end_ns;
  interval_.sigma = lr.sigma_ins;  // a record keeps the sigmas of the first return that meets it
  return true;
}

void ScoreSums::columns_of(const double (*T)[4], MatN6& out) {
  out.resize(3, 6);
  for (int c = 0; c < 6; ++c) {
    for (int i = 0; i < 3; ++i) out(i, c) = T[c][i];
  }
}

void ScoreSums::flush_interval() {
  if (!interval_.open) return;
  if (fixed3_) {
    columns_of(s3_.Ta, interval_.Ta);
    columns_of(s3_.Tb, interval_.Tb);
  }
  add_white_ins(interval_.start_ns, interval_.end_ns, interval_.Ta, interval_.Tb, interval_.sigma, interval_.sigma);
  interval_.open = false;
}

void ScoreSums::add_white_ins(std::int64_t start_ns, std::int64_t end_ns, const MatN6& Ta, const MatN6& Tb,
                              const Vec6& sigma_start, const Vec6& sigma_end) {
  if (start_ns == 0 && end_ns == 0) {
    // An unknown interval: the returns' INS errors are their own.
    record_flush({0, Ta + Tb, sigma_start});
    return;
  }
  // Solutions before this interval are complete (observations are in time order); nothing new
  // is complete while the interval repeats.
  if (start_ns != last_start_ns_) {
    std::erase_if(records_, [&](const Record& rec) {
      if (rec.time_ns >= start_ns) return false;
      record_flush(rec);
      return true;
    });
    last_start_ns_ = start_ns;
  }
  record_add(start_ns, Ta, sigma_start);
  record_add(end_ns, Tb, sigma_end);
}

void ScoreSums::step_correlation(std::int64_t time_ns) {
  const double dt = have_previous_ ? std::abs(static_cast<double>(time_ns - previous_ns_)) * 1e-9 : 0.0;
  if (dt != rho_dt_) {  // returns at a fixed rate repeat their spacing
    rho_dt_ = dt;
    rho_att_ = std::exp(-dt * inv_tau_[0]);
    rho_pos_ = std::exp(-dt * inv_tau_[3]);
  }
  have_previous_ = true;
  previous_ns_ = time_ns;
}

void ScoreSums::close_group() {
  if (members_.empty()) return;
  MatNQ BQ;
  BQ.noalias() = B_red_ * group_.q();
  MatN6 U(n_, 6), Ta(n_, 6), Tb(n_, 6);
  VecN& score = seg_score_[static_cast<std::size_t>(group_.segment)];
  // Per member h d^T split between the interval's two solutions, (1 - f) and f of it; their
  // sum U is the group's. Written as scalar column updates and the fixed-size rank-1 kernel:
  // Eigen's dynamic outer products and rank update were a sixth of the batch's time. The first
  // member's products are assigned, the others' added, so nothing is zeroed.
  for (std::size_t k = 0; k < members_.size(); ++k) {
    const Member& m = members_[k];
    std::array<double, kNumParams> h;
    const VecN hs = m.w * (m.a_red - BQ * m.u);
    for (int i = 0; i < n_; ++i) h[static_cast<std::size_t>(i)] = hs[i];
    rank1_lower(out_.sensor.data(), h.data(), 1.0 / m.w_sensor, n_);
    for (int c = 0; c < 6; ++c) {
      const double fa = (1.0 - m.f) * m.d[c], fb = m.f * m.d[c];
      double* ta = Ta.col(c).data();
      double* tb = Tb.col(c).data();
      for (int i = 0; i < n_; ++i) {
        const double hi = h[static_cast<std::size_t>(i)];
        ta[i] = k == 0 ? fa * hi : ta[i] + fa * hi;
        tb[i] = k == 0 ? fb * hi : tb[i] + fb * hi;
      }
    }
    for (int i = 0; i < n_; ++i) score[i] += m.g * h[static_cast<std::size_t>(i)];
  }
  U = Ta + Tb;
  add_white_ins(group_.start_ns, group_.end_ns, Ta, Tb, group_.sigma.head<6>(), group_.sigma.tail<6>());
  if (slow_) {
    // F_G = rho(t_G - t_G-1) F_G-1 + U_G = sum over earlier groups of rho U; then
    // sum_GG' rho U_G U_G'^T = sum_G (U_G F_G^T + F_G U_G^T - U_G U_G^T), per component.
    // The lower triangle only, as a fixed loop (Eigen's dynamic outer products, three per
    // component and group, were the honest covariance's slowest step); attitude and position
    // each have one correlation time.
    step_correlation(group_time_ns_);
    for (int c = 0; c < 6; ++c) {
      F_.col(c) = (c < 3 ? rho_att_ : rho_pos_) * F_.col(c) + U.col(c);
      const double v = slow_sigma_[c] * slow_sigma_[c];
      if (v == 0.0) continue;
      slow_share_lower(out_.ins_slow.data(), U.col(c).data(), F_.col(c).data(), v, n_);
    }
  }
  members_.clear();
  group_.open = false;
}

ScoreCovariance Adjuster::score_covariance(const ParamVector& x, const std::vector<SurfaceSegment>& s,
                                           double scale, const Linearisation& lin) {
  ++passes_;
  begin_pass();
  if (opt_.on_pass) opt_.on_pass(passes_ + 1);
  ScoreSums sums(n_, opt_, lin);
  const double gate = opt_.gate_sigma * scale;
  linearised_pass(x, s, &sums.usable(), [&](const ReturnKeys& o, const LinearisedReturn& lr) {
    if (lr.z2 <= gate * gate) sums.add(o, lr);
  });
  return sums.finish(lin);
}

void Adjuster::honest_covariance(const ScoreCovariance& sc, const Linearisation& lin, AdjustmentResult& r) const {
  const DeterminedSubspace det = determined_subspace(lin.N_data, sel_.params, opt_.observability);
  const MatN P = pseudo_inverse(estimate_information(det, sel_.params, opt_.prior_sigma));
  const MatN L = prior_information(sel_.params, opt_.prior_sigma);
  const double f = std::max(1.0, r.sigma0_squared);
  const MatN model = project_to_determined(det, sc.sensor + sc.ins_white + sc.ins_slow);
  MatN honest = f * (P * (model + L) * P);
  const MatN slow = f * (P * project_to_determined(det, sc.ins_slow) * P);
  r.covariance_formal = f * P;
  r.noise_model = {opt_.sigma_range_m,
                   opt_.sigma_scan_angle_rad,
                   opt_.surface_roughness_m,
                   opt_.ins_shared_weighting,
                   opt_.ins_correlated_attitude_sigma_rad,
                   opt_.ins_correlated_position_sigma_m,
                   opt_.ins_attitude_correlation_s,
                   opt_.ins_position_correlation_s};
  r.floor_factor.assign(static_cast<std::size_t>(n_), 1.0);
  r.floor_batches = 0;
  if (sc.batches >= std::max<std::size_t>(opt_.batch_means_min_segments, 2)) {
    r.floor_batches = sc.batches;
    const MatN floor = P * (project_to_determined(det, sc.batch) + L) * P;
    VecN scale = VecN::Ones(n_);
    for (int j = 0; j < n_; ++j) {
      if (honest(j, j) > 0.0 && floor(j, j) > honest(j, j)) scale[j] = std::sqrt(floor(j, j) / honest(j, j));
      r.floor_factor[static_cast<std::size_t>(j)] = scale[j];
    }
    honest = scale.asDiagonal() * honest * scale.asDiagonal();
  }
  r.covariance = honest;
  for (int i = 0; i < n_; ++i) {
    const int p = index(sel_.params[static_cast<std::size_t>(i)]);
    r.sigma[p] = std::sqrt(std::max(honest(i, i), 0.0));
    r.sigma_formal[p] = std::sqrt(std::max(r.covariance_formal(i, i), 0.0));
    r.sigma_ins_slow[p] = std::sqrt(std::max(slow(i, i), 0.0));
  }
}

// Each pass's wall time runs to the next pass's start, the last's to now: the solve and the
// bookkeeping between two passes are counted with the pass before them.
void Adjuster::time_passes(AdjustmentResult& r, std::chrono::steady_clock::time_point started) const {
  const auto now = std::chrono::steady_clock::now();
  r.solve_seconds = std::chrono::duration<double>(now - started).count();
  r.pass_seconds.clear();
  for (std::size_t k = 0; k < pass_started_.size(); ++k) {
    const auto end = k + 1 < pass_started_.size() ? pass_started_[k + 1] : now;
    r.pass_seconds.push_back(std::chrono::duration<double>(end - pass_started_[k]).count());
  }
}

AdjustmentResult Adjuster::run() {
  const auto started = std::chrono::steady_clock::now();
  AdjustmentResult r;
  r.estimate = start_;
  r.estimated = sel_.params;
  if (n_ == 0) {
    r.status = AdjustmentStatus::nothing_to_estimate;
    return r;
  }
  num_segments_ = src_.num_segments();  // a streaming source's grow in its first pass

  ParamVector x = start_;
  std::vector<SurfaceSegment> s;
  double scale = 1.0;
  Linearisation lin, trial;
  const bool first_made = initial_surfaces(x, s, scale, opt_.fuse_passes ? &lin : nullptr);
  if (count_ == 0) return r;
  if (!first_made) linearise(x, s, scale, lin);
  // The honest covariance's sums at lin's point, when the pass that made lin made them too, and
  // the bound on their error from the older gains they were made with (ScoreSums::gain_error).
  std::optional<ScoreCovariance> score_at_lin;
  double gain_error_at_lin = 0.0;
  // Sums made with gains one step old are kept where their error bound is below kMaxGainError:
  // half a percent of the sums, far below the honest sigma's own uncertainty (10 % over 40 seeds,
  // Adjustment.HonestSigmaMatchesTheSpread...).
  constexpr double kMaxGainError = 5e-3;
  // The step into lin's point, in formal sigmas (none yet: infinite).
  double step_before = std::numeric_limits<double>::infinity();

  double lambda = 0.0;
  bool converged = false;
  int it = 0;
  while (it < opt_.max_iterations && !converged) {
    ++it;
    if (lin.segments_used == 0) break;
    const DeterminedSubspace det = determined_subspace(lin.N_data, sel_.params, opt_.observability);
    const VecN dx = determined_step(det, lin.N, lin.b, lambda);
    if (!dx.allFinite()) break;
    const MatN cov = pseudo_inverse(estimate_information(det, sel_.params, opt_.prior_sigma));
    double step_ratio = 0.0;
    for (int j = 0; j < n_; ++j) {
      step_ratio = std::max(step_ratio, std::abs(dx[j]) / std::sqrt(std::max(cov(j, j), 1e-300)));
    }
    if (lambda == 0.0 && step_ratio < opt_.convergence_sigma_ratio) {
      // The Gauss-Newton step itself is negligible: this is the minimum, to within a step no
      // cost comparison can resolve (its change is below the rounding of the sums).
      converged = true;
      break;
    }
    ParamVector xt = x;
    for (int j = 0; j < n_; ++j) xt[index(sel_.params[static_cast<std::size_t>(j)])] += dx[j];
    std::vector<SurfaceSegment> st = s;
    for (std::size_t k = 0; k < st.size(); ++k) {
      if (!lin.segments[k].usable) continue;
      const Eigen::Vector3d ds = lin.segments[k].surface_step(dx);
      st[k].height_m += ds[0];
      st[k].tilt_north_rad += ds[1];
      st[k].tilt_east_rad += ds[2];
    }
    // What the step after this one is expected to be, in formal sigmas: Gauss-Newton's steps
    // shrink by their ratio before (s^2 / s_before); after the first, by 1000 (60-16,000 on the
    // sortie simulations and bench_ceres' lines; under a gate moving returns across it on a rough
    // sea, as little as 4).
    const double step_after = std::isfinite(step_before) ? step_ratio * step_ratio / step_before : step_ratio / 1000.0;
    // A step below 0.1 sigma (1000 times the convergence ratio) whose successor is expected below
    // 0.01 sigma is the last where lin's point already has the honest covariance's sums: taken
    // without the pass at its point, which would only confirm it. The estimate is the one that
    // pass would have ended with where its step is below the convergence ratio (the same step from
    // the same point), and otherwise within that successor of it; the covariance, weights and gate
    // are lin's, of a point less than 0.1 sigma from the estimate. Estimates the same to the bit on
    // 1 minute to 1 hour, 3e-4 sigma on 5 hours; sigmas within 2e-4 of themselves
    // (bench/batch_scale.sh against the release before).
    if (opt_.fuse_passes && lambda == 0.0 && score_at_lin && step_ratio < 1000.0 * opt_.convergence_sigma_ratio &&
        step_after < 0.01) {
      x = xt;
      s = std::move(st);
      converged = true;
      break;
    }
    // The honest covariance's sums are made in the pass that linearises the point tried wherever
    // the step from that point may be the last (expected below one sigma), with lin's gains: the
    // point's own are known only at the end of that pass. They are kept when the pass's gains are
    // near enough lin's for the sums to be within kMaxGainError of those its own gains give
    // (ScoreSums::gain_error: a bound computed from both, not assumed), and dropped otherwise; a
    // later pass then makes them. A first step of up to 0.05-0.1 degree from the start passes
    // that bound (a calibration near its reference: bench_ceres' 0.036 degree, 128 formal sigmas,
    // bounds the sums' error at 2.3e-3, and the honest sigma moves by 9e-4 of itself), and the
    // step above then ends the adjustment after two passes.
    std::optional<ScoreSums> sums;
    if (opt_.fuse_passes && step_after < 1.0) sums.emplace(n_, opt_, lin);
    linearise(xt, st, scale, trial, sums ? &*sums : nullptr);
    if (trial.cost <= lin.cost * (1.0 + 1e-12)) {
      x = xt;
      s = std::move(st);
      std::swap(lin, trial);
      score_at_lin.reset();
      if (sums) {
        const double e = sums->gain_error(lin);
        if (e <= kMaxGainError) {
          score_at_lin = sums->finish(lin);
          gain_error_at_lin = e;
        }
      }
      step_before = step_ratio;
      lambda = lambda < 1e-9 ? 0.0 : lambda * 0.1;
      const double new_scale = robust_scale();
      const bool scale_moved = std::abs(new_scale - scale) > 0.1 * scale;
      if (scale_moved) {
        scale = new_scale;
        linearise(x, s, scale, lin);
        score_at_lin.reset();
      }
      converged = step_ratio < opt_.convergence_sigma_ratio && !scale_moved;
    } else if (lambda == 0.0 && -lin.b.dot(dx) <= 1e-9 * lin.cost) {
      // The Gauss-Newton step promises less than the sums' rounding can show: the minimum.
      converged = true;
    } else {
      lambda = std::max(1e-6, lambda * 10.0);
      if (lambda > 1e10) break;
    }
  }

  r.iterations = it;
  r.passes = passes_ + 1;  // plus initial_surfaces' pass
  time_passes(r, started);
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
  r.weighted_cost = lin.omega;
  r.sigma0_squared = lin.omega / static_cast<double>(equations - unknowns);
  r.residual_rms_m = std::sqrt(lin.sum_g2 / static_cast<double>(lin.used));
  r.covariance_gain_error = score_at_lin ? gain_error_at_lin : 0.0;
  honest_covariance(score_at_lin ? *score_at_lin : score_covariance(x, s, scale, lin), lin, r);
  r.passes = passes_ + 1;
  time_passes(r, started);
  r.correlation = correlation_of(r.covariance);
  r.unobservable = analyse_observability(lin.N_data, r.correlation, r.sigma, sel_.params,
                                         opt_.prior_sigma, opt_.observability);
  propagate_tpu(sensor_, x, sel_.params, r.covariance, lin.sum_range / static_cast<double>(lin.used),
                r.tpu_horizontal_m, r.tpu_vertical_m);
  return r;
}

}  // namespace

const char* return_sample_problem(const ReturnSample& r, double max_range_m) {
  if (r.time_ns > kMaxAbsTimeNs || r.time_ns < -kMaxAbsTimeNs) return "time beyond +-4e18 ns (126 years from the GPS epoch)";
  if (!std::isfinite(r.range_m) || !(r.range_m > 0.0) || r.range_m > max_range_m) return "range not in (0, max]";
  if (!std::isfinite(r.scan_angle_rad) || std::abs(r.scan_angle_rad) > 4.0 * std::numbers::pi) {
    return "scan angle not finite within +-720 degrees";
  }
  return nullptr;
}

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
  const ParamVector& x0 = start != nullptr ? *start : options.initial;
  const SpanLayout layout = layout_of(observations, num_segments);
  if (!layout.sorted) {
    // The INS groups and the slow errors' recursion walk the returns in time order.
    auto earlier = [](const Observation& a, const Observation& b) { return a.time_ns < b.time_ns; };
    std::vector<Observation> sorted(observations.begin(), observations.end());
    std::stable_sort(sorted.begin(), sorted.end(), earlier);
    SpanSource src(sorted, num_segments, layout_of(sorted, num_segments).contiguous);
    return Adjuster(sensor, src, options, x0).run();
  }
  SpanSource src(observations, num_segments, layout.contiguous);
  return Adjuster(sensor, src, options, x0).run();
}

AdjustmentResult adjust(const SensorModel& sensor, ObservationSource& observations,
                        const AdjustmentOptions& options, const ParamVector* start) {
  return Adjuster(sensor, observations, options, start != nullptr ? *start : options.initial).run();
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
  // Fixed-capacity matrices: no allocation in the loop (the window calls this after every solve).
  const Eigen::Index m = static_cast<Eigen::Index>(estimated.size());
  Eigen::Matrix<double, 3, Eigen::Dynamic, 0, 3, kNumParams> J(3, m), JC(3, m);
  const Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, kNumParams, kNumParams> Cp = covariance;
  constexpr int kSteps = 72;
  for (int k = 0; k < kSteps; ++k) {
    o.scan_angle_rad = 2.0 * std::numbers::pi * k / kSteps - std::numbers::pi;
    geo.offset(o, &jac);
    for (std::size_t j = 0; j < estimated.size(); ++j) {
      J.col(static_cast<Eigen::Index>(j)) = jac.d_dparams.col(index(estimated[j]));
    }
    JC.noalias() = J.lazyProduct(Cp);
    const Eigen::Matrix3d C = JC.lazyProduct(J.transpose());
    const Eigen::Matrix2d Ch = C.topLeftCorner<2, 2>();
    const double hmax = Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d>(Ch).eigenvalues().maxCoeff();
    horizontal_m = std::max(horizontal_m, std::sqrt(std::max(hmax, 0.0)));
    vertical_m = std::max(vertical_m, std::sqrt(std::max(C(2, 2), 0.0)));
  }
}

Observation make_observation(const ReturnSample& r, const InterpolatedPose& pose, double latency_lin_s,
                             double north_m, double east_m, std::int32_t segment, bool with_scan_trig) {
  Observation o;
  o.time_ns = r.time_ns;
  o.range_m = r.range_m;
  if (with_scan_trig) {
    set_scan_angle(o, r.scan_angle_rad);
  } else {
    o.scan_angle_rad = r.scan_angle_rad;
  }
  set_attitude(o, pose.R_n_b);
  o.v_n_mps = pose.v_n_mps;
  o.omega_b_radps = pose.omega_b_radps;
  o.height_m = pose.position.height_m;
  o.north_m = north_m;
  o.east_m = east_m;
  o.radii = pose.radii;
  o.latency_lin_s = latency_lin_s;
  o.sigma_attitude_rad = pose.sigma_attitude_rad;
  o.sigma_position_m = pose.sigma_position_m;
  o.segment = segment;
  o.ins_start_ns = pose.interval_start_ns;
  o.ins_end_ns = pose.interval_end_ns;
  o.ins_fraction = pose.fraction;
  return o;
}

namespace {

// Why a return is left out of the adjustment, or kept.
enum class Drop : std::uint8_t { kept, invalid, not_surface, outside_ins, ins_gap };

// The checks and the INS pose of one return (the segment is the caller's).
Drop prepare_return(const Trajectory& trajectory, const ReturnSample& rs, const PreparationOptions& opt,
                    std::int64_t latency_ns, InterpolatedPose& pose) {
  if (!std::isfinite(rs.range_m) || !std::isfinite(rs.scan_angle_rad) || rs.range_m < opt.min_range_m ||
      rs.range_m > opt.max_range_m) {
    return Drop::invalid;
  }
  if (opt.surface_flag_required && (rs.flags & kFlagWaterSurface) == 0) return Drop::not_surface;
  const PoseStatus st = trajectory.pose_at(rs.time_ns + latency_ns, pose, false);
  if (st == PoseStatus::outside_coverage) return Drop::outside_ins;
  if (st == PoseStatus::in_gap) return Drop::ins_gap;
  return Drop::kept;
}

void count_drop(Drop d, PreparationCounts& c) {
  switch (d) {
    case Drop::invalid: ++c.dropped_invalid; break;
    case Drop::not_surface: ++c.dropped_not_surface; break;
    case Drop::outside_ins: ++c.dropped_outside_ins; break;
    case Drop::ins_gap: ++c.dropped_ins_gap; break;
    case Drop::kept: ++c.kept; break;
  }
}

std::int64_t latency_ns_of(double latency_s) { return static_cast<std::int64_t>(std::llround(latency_s * 1e9)); }

// North and east of interpolated poses in a segment's tangent frame. The pose's latitude,
// longitude and height are linear in time between the interval's two INS solutions; their
// north and east are GeographicLib's at the two solutions and linear between them. Over an
// interval (5 ms at 200 Hz, 0.3 m at 60 m/s) the frame's curvature makes that differ from
// GeographicLib's at the pose by nanometres (8 nm at most in the test
// PreparationNorthEastAreTheTangentFrames). GeographicLib's conversion at every return was a
// tenth of the preparation's time.
class TangentOfPose {
 public:
  Eigen::Vector2d at(const Trajectory& trajectory, const LocalTangentFrame& frame, std::size_t segment,
                     const InterpolatedPose& pose) {
    if (segment != segment_ || pose.interval_start_ns != start_ns_ || pose.interval_end_ns != end_ns_) {
      // The pose at the interval's ends: the same interval (pose_at's cache holds it), f = 0 and 1.
      auto at_end = [&](std::int64_t t, InterpolatedPose& end) {
        return trajectory.pose_at(t, end, false) == PoseStatus::ok && end.interval_start_ns == pose.interval_start_ns &&
               end.interval_end_ns == pose.interval_end_ns;
      };
      InterpolatedPose a, b;
      if (pose.interval_end_ns <= pose.interval_start_ns || !at_end(pose.interval_start_ns, a) ||
          !at_end(pose.interval_end_ns, b)) {
        return frame.ned_of(pose.position).head<2>();
      }
      a_ = frame.ned_of(a.position).head<2>();
      d_ = frame.ned_of(b.position).head<2>() - a_;
      segment_ = segment;
      start_ns_ = pose.interval_start_ns;
      end_ns_ = pose.interval_end_ns;
    }
    return a_ + pose.fraction * d_;
  }

 private:
  std::size_t segment_ = std::numeric_limits<std::size_t>::max();
  std::int64_t start_ns_ = 0, end_ns_ = 0;
  Eigen::Vector2d a_ = Eigen::Vector2d::Zero(), d_ = Eigen::Vector2d::Zero();
};

}  // namespace

PreparedData prepare_observations(const Trajectory& trajectory,
                                  std::span<const ReturnSample> returns,
                                  const PreparationOptions& opt) {
  PreparedData out;
  reserve_huge(out.observations, returns.size());
  if (trajectory.empty()) {
    out.dropped_outside_ins = returns.size();
    return out;
  }
  const std::int64_t latency_ns = latency_ns_of(opt.latency_s);
  std::map<std::int64_t, std::int32_t> segment_of_bin;
  std::vector<LocalTangentFrame> frames;  // tangent frame of each segment, at its first return
  InterpolatedPose pose;
  TangentOfPose tangent;
  for (const auto& rs : returns) {
    const Drop d = prepare_return(trajectory, rs, opt, latency_ns, pose);
    count_drop(d, out);
    if (d != Drop::kept) continue;
    // Segments on a fixed grid of sensor time (multiples of segment_ns), not from the INS start:
    // a stretch cut from a sortie (--from-s, --to-s, a shorter INS file) gets the same segments.
    const std::int64_t bin = block_of(rs.time_ns, std::max<std::int64_t>(opt.segment_ns, 1));
    const auto [it, inserted] =
        segment_of_bin.try_emplace(bin, static_cast<std::int32_t>(frames.size()));
    if (inserted) frames.emplace_back(pose.position);
    const std::int32_t segment = it->second;
    const Eigen::Vector2d ne = tangent.at(trajectory, frames[static_cast<std::size_t>(segment)],
                                          static_cast<std::size_t>(segment), pose);
    out.observations.push_back(make_observation(rs, pose, opt.latency_s, ne.x(), ne.y(), segment));
  }
  out.num_segments = static_cast<int>(frames.size());
  // In time order (adjust() walks INS intervals in order); replay files and streams normally are.
  auto earlier = [](const Observation& a, const Observation& b) { return a.time_ns < b.time_ns; };
  if (!std::is_sorted(out.observations.begin(), out.observations.end(), earlier)) {
    std::stable_sort(out.observations.begin(), out.observations.end(), earlier);
  }
  return out;
}

StreamingPreparation::StreamingPreparation(ReturnStream& returns, InsStream& ins, std::int64_t ins_max_gap_ns,
                                           const PreparationOptions& options, std::size_t chunk, int threads)
    : returns_(returns),
      ins_(ins),
      max_gap_ns_(ins_max_gap_ns),
      opt_(options),
      chunk_(std::max<std::size_t>(chunk, 1)),
      threads_(threads) {}

namespace {

// Which way the two threads of a pipelined pass are out of balance when the preparing thread
// starts a chunk: the caller's thread is behind (the queue was full, the preparing thread had to
// wait for room), or ahead (it found the queue empty and waited since the last chunk), or neither.
enum class Balance { caller_behind, caller_ahead, even };

// Chunks are made on a second thread, up to three ahead of the caller's; the caller's thread
// consumes them in order. An error of either side ends both and is rethrown here. Chunk buffers
// are taken from and given back to `spare`. produce(chunk, balance) -> false at the end.
template <class Chunk, class Produce, class Consume>
void pipelined(Produce&& produce, Consume&& consume, std::vector<Chunk>& spare) {
  constexpr std::size_t kAhead = 3;
  std::mutex m;
  std::condition_variable cv;
  std::deque<Chunk> ready;
  bool done = false, stop = false, caller_waited = false;
  std::exception_ptr error;
  std::thread producer([&] {
    pthread_setname_np(pthread_self(), "calmon-prepare");  // for top -H and perf
    try {
      for (;;) {
        Chunk chunk;
        Balance balance = Balance::even;
        {
          std::unique_lock lock(m);
          if (ready.size() >= kAhead) balance = Balance::caller_behind;
          cv.wait(lock, [&] { return ready.size() < kAhead || stop; });
          if (stop) return;
          if (caller_waited) balance = Balance::caller_ahead;
          caller_waited = false;
          if (!spare.empty()) {
            chunk = std::move(spare.back());
            spare.pop_back();
          }
        }
        const bool more = produce(chunk, balance);
        std::lock_guard lock(m);
        if (!more) {
          spare.push_back(std::move(chunk));
          done = true;
          cv.notify_all();
          return;
        }
        ready.push_back(std::move(chunk));
        cv.notify_all();
      }
    } catch (...) {
      std::lock_guard lock(m);
      error = std::current_exception();
      done = true;
      cv.notify_all();
    }
  });
  try {
    for (;;) {
      Chunk chunk;
      {
        std::unique_lock lock(m);
        if (ready.empty() && !done) caller_waited = true;
        cv.wait(lock, [&] { return !ready.empty() || done; });
        if (ready.empty()) break;
        chunk = std::move(ready.front());
        ready.pop_front();
        cv.notify_all();
      }
      consume(std::as_const(chunk));
      std::lock_guard lock(m);
      spare.push_back(std::move(chunk));
    }
  } catch (...) {
    {
      std::lock_guard lock(m);
      stop = true;
    }
    cv.notify_all();
    producer.join();
    throw;
  }
  producer.join();
  if (error) std::rethrow_exception(error);
}

// The same on the caller's thread alone.
template <class Chunk, class Produce, class Consume>
void in_turn(Produce&& produce, Consume&& consume, std::vector<Chunk>& spare) {
  Chunk chunk;
  if (!spare.empty()) {
    chunk = std::move(spare.back());
    spare.pop_back();
  }
  while (produce(chunk, Balance::even)) consume(std::as_const(chunk));
  spare.push_back(std::move(chunk));
}

// Into a chunk's room (made for `size` observations, once per buffer): on two threads with
// non-temporal stores, which the reading thread then takes from memory, and which take no line
// back from its core when the buffer comes back (memory.hpp); on one, as they are.
void make_room(ObservationChunk& c, std::size_t size) {
  if (c.room.size() >= size) return;
  reserve_huge(c.room, size);
  c.room.resize(size);
}
inline void put_observation(ObservationChunk& c, const Observation& o, bool streamed) {
  if (streamed) {
    stream_copy(c.room.data() + c.used, &o, sizeof(Observation));
  } else {
    c.room[c.used] = o;
  }
  ++c.used;
}

// Where a pass's observations go as they are made: into the chunk itself, or, for a mapped
// pass, run by run either mapped to records (through a run small enough to stay in the cache)
// or into the chunk as they are.
struct ObservationSink {
  ObservationChunk& out;
  bool streamed;
  void begin() { out.used = 0; }
  void put(Observation&& o) { put_observation(out, o, streamed); }
  bool any() const { return out.used > 0; }
};
struct MixedSink {
  static constexpr std::size_t kRun = 256;
  static constexpr int kLevels = 16;
  MappedChunk& out;
  std::vector<Observation>& staged;  // the run being mapped
  std::size_t stride;
  const ObservationSource::MapRun& map;
  int level;    // of every kLevels runs, this many are mapped
  int& credit;  // carried from chunk to chunk: level / kLevels of the runs of a pass mapped
  std::size_t in_run = kRun;
  bool mapping = false;
  void begin() {
    out.records_used = 0;
    out.observations.used = 0;
    out.runs.clear();
  }
  void put(Observation&& o) {
    if (in_run == kRun) start_run();
    ++in_run;
    if (!mapping) {
      put_observation(out.observations, o, true);  // mapped passes run on two threads only
      return;
    }
    staged.push_back(std::move(o));
    if (in_run == kRun) flush();
  }
  void start_run() {
    flush();
    credit += level;
    mapping = credit >= kLevels;
    if (mapping) credit -= kLevels;
    out.runs.push_back({mapping, 0});
    in_run = 0;
  }
  void flush() {
    if (out.runs.empty()) return;
    out.runs.back().count = in_run;
    if (staged.empty()) return;
    const std::size_t at = out.records_used;
    out.records_used += staged.size() * stride;
    // The room is made once per buffer (produce_chunk): resize zeroes what it adds, and zeroing
    // every run's records before they are written took 4 % of the preparing thread (perf, nine
    // parameters).
    if (out.records.size() < out.records_used) out.records.resize(out.records_used);
    map(staged, out.records.data() + at);
    staged.clear();
  }
  bool any() {
    flush();
    in_run = kRun;
    return !out.runs.empty();
  }
};

}  // namespace

void ObservationSource::for_each_mapped(std::size_t, const MapRun&, const ConsumeRun& consume) {
  for_each([&](std::span<const Observation> chunk) { consume({}, chunk); });
}

void StreamingPreparation::for_each(const std::function<void(std::span<const Observation>)>& f) {
  run_pass(&f, 0, nullptr, nullptr);
}

void StreamingPreparation::for_each_mapped(std::size_t stride, const MapRun& map, const ConsumeRun& consume) {
  run_pass(nullptr, stride, &map, &consume);
}

void StreamingPreparation::run_pass(const std::function<void(std::span<const Observation>)>* chunk_fn,
                                    std::size_t stride, const MapRun* map, const ConsumeRun* consume) {
  const bool first = passes_++ == 0;
  if (first) {
    counts_ = {};
    bins_.clear();
    frames_.clear();
  }
  returns_.rewind();
  ins_.rewind();
  const std::int64_t latency_ns = latency_ns_of(opt_.latency_s);
  // INS solutions are taken until they reach this far past the chunk's last return (its pose,
  // the rate baseline around it and any interval it falls in), and forgotten behind its first.
  const std::int64_t ahead_ns = 10'000'000'000 + 2 * max_gap_ns_;
  Trajectory traj(max_gap_ns_);
  std::vector<InsSample> ins_buf(4096);
  std::size_t ins_have = 0, ins_next = 0;
  bool ins_done = false;
  std::int64_t ins_last_ns = std::numeric_limits<std::int64_t>::min();
  auto feed_ins_until = [&](std::int64_t t) {
    while (!ins_done && ins_last_ns <= t) {
      if (ins_next == ins_have) {
        ins_have = ins_.read(ins_buf);
        ins_next = 0;
        if (ins_have == 0) {
          ins_done = true;
          break;
        }
      }
      const InsSample& s = ins_buf[ins_next++];
      traj.insert(s);
      ins_last_ns = std::max(ins_last_ns, s.time_ns);
    }
  };

  std::vector<ReturnSample> rbuf;
  reserve_huge(rbuf, chunk_);
  rbuf.resize(chunk_);
  std::int64_t last_ns = std::numeric_limits<std::int64_t>::min();
  std::uint64_t index = 0;
  std::size_t segment = 0;  // later passes: the segment of the last return kept
  InterpolatedPose pose;
  TangentOfPose tangent;
  PreparationCounts counts;
  // The next chunk of observations into `sink` (false at the end of the returns).
  auto produce = [&](auto& sink) -> bool {
   // The INS stream's first solutions are read before the first returns, where the loop below
   // would read them after: the same solutions, taken in the same order. On two threads a CSV
   // file makes its reader at its first read (the returns' on the reading thread before they
   // reach this one): so the two files' first 32 MB are read on both cores at once, not in turn.
   if (ins_have == 0 && !ins_done) {
     ins_have = ins_.read(ins_buf);
     ins_next = 0;
     ins_done = ins_have == 0;
   }
   for (;;) {
    const std::size_t n = returns_.read(rbuf);
    if (n == 0) return false;
    if (rbuf[0].time_ns < last_ns) {
      throw std::runtime_error("returns out of time order: return " + std::to_string(index + 1) +
                               " is earlier than the one before (streaming needs returns in time order)");
    }
    for (std::size_t i = 1; i < n; ++i) {
      if (rbuf[i].time_ns < rbuf[i - 1].time_ns) {
        throw std::runtime_error("returns out of time order: return " + std::to_string(index + i + 1) +
                                 " is earlier than the one before (streaming needs returns in time order)");
      }
    }
    last_ns = rbuf[n - 1].time_ns;
    // The poses of this chunk need the INS up to its last return (plus the latency) and nothing
    // before its first.
    traj.discard_before(rbuf[0].time_ns + latency_ns);
    feed_ins_until(last_ns + latency_ns + ahead_ns);
    sink.begin();
    for (std::size_t i = 0; i < n; ++i) {
      const ReturnSample& rs = rbuf[i];
      // As prepare_observations: with no INS at all, every return is outside it.
      const Drop d = traj.empty() ? Drop::outside_ins : prepare_return(traj, rs, opt_, latency_ns, pose);
      count_drop(d, counts);
      if (d != Drop::kept) continue;
      const std::int64_t bin = block_of(rs.time_ns, std::max<std::int64_t>(opt_.segment_ns, 1));
      if (first) {
        if (bins_.empty() || bins_.back() != bin) {
          bins_.push_back(bin);
          frames_.emplace_back(pose.position);
        }
        segment = bins_.size() - 1;
      } else {
        while (segment < bins_.size() && bins_[segment] < bin) ++segment;
        if (segment >= bins_.size() || bins_[segment] != bin) {
          throw std::runtime_error("returns changed between passes (a segment's time bin is new)");
        }
      }
      const Eigen::Vector2d ne = tangent.at(traj, frames_[segment], segment, pose);
      sink.put(make_observation(rs, pose, opt_.latency_s, ne.x(), ne.y(), static_cast<std::int32_t>(segment)));
    }
    index += n;
    if (sink.any()) return true;
   }
  };
  if (map == nullptr || threads_ < 2) {
    // The observation buffers of mapped passes before, their memory mapped already.
    for (auto& c : spare_mapped_) spare_.push_back(std::move(c.observations));
    spare_mapped_.clear();
    const bool streamed = threads_ >= 2;
    auto produce_chunk = [&](ObservationChunk& chunk, Balance) {
      make_room(chunk, chunk_);
      ObservationSink sink{chunk, streamed};
      const bool more = produce(sink);
      if (streamed) stream_fence();  // before the chunk is handed over (under the pipeline's lock)
      return more;
    };
    // One thread maps nothing: mapping here would only add the records' writing and reading.
    auto consume_chunk = [&](const ObservationChunk& chunk) {
      if (map == nullptr) {
        (*chunk_fn)(chunk.observations());
      } else {
        (*consume)({}, chunk.observations());
      }
      // Not evicted: on two threads this path is the first pass's alone (the later ones are
      // mapped, below, and evict their chunks). Its chunks were handed over in the cache the
      // cores share (kDefaultChunk) until they were written with non-temporal stores: on
      // 2026-12-25's host, whose cores hand lines to each other slowly, the first pass of the
      // 10-minute sortie took 0.99-1.04 s so against 1.00-1.18 s with plain stores (five runs
      // each in turn). Evicting plain-stored chunks had sent every chunk through memory and back
      // on a host where two threads reading memory get x0.7-1.5 of one thread's rate
      // (bench_host). Keeping the eviction in the mapped passes measured better there: without
      // it, four of sixteen runs took 0.55-1.03 s for the second pass instead of 0.34-0.39.
    };
    if (threads_ < 2) {
      in_turn(produce_chunk, consume_chunk, spare_);
    } else {
      pipelined(produce_chunk, consume_chunk, spare_);
    }
  } else {
    // As many runs mapped here as keep the caller's thread as busy as this one: a level moved
    // by a sixteenth at each chunk toward the side that waited. Which runs are mapped does not
    // change what the pass computes, only where. The observation buffers of the passes before
    // become the mapped chunks' (their memory mapped already).
    for (auto& v : spare_) spare_mapped_.push_back(MappedChunk{{}, 0, std::move(v), {}});
    spare_.clear();
    std::vector<Observation> staged;  // this (the preparing) thread's alone
    staged.reserve(MixedSink::kRun);
    int level = map_level_, credit = 0;
    auto produce_chunk = [&](MappedChunk& chunk, Balance balance) {
      if (balance == Balance::caller_behind) level = std::min(level + 1, MixedSink::kLevels);
      if (balance == Balance::caller_ahead) level = std::max(level - 1, 0);
      make_room(chunk.observations, chunk_);
      if (chunk.records.size() < chunk_ * stride) {
        reserve_huge(chunk.records, chunk_ * stride);
        chunk.records.resize(chunk_ * stride);
      }
      MixedSink sink{chunk, staged, stride, *map, level, credit};
      const bool more = produce(sink);
      stream_fence();  // the observations' non-temporal stores, before the chunk is handed over
      mapped_runs_ += static_cast<std::size_t>(std::count_if(chunk.runs.begin(), chunk.runs.end(), [](const MappedChunk::Run& r) { return r.mapped; }));
      runs_ += chunk.runs.size();
      return more;
    };
    auto consume_chunk = [&](const MappedChunk& chunk) {
      std::size_t record = 0, observation = 0;
      for (const MappedChunk::Run& r : chunk.runs) {
        if (r.mapped) {
          (*consume)(std::span<const double>(chunk.records).subspan(record, r.count * stride), {});
          record += r.count * stride;
        } else {
          (*consume)({}, chunk.observations.observations().subspan(observation, r.count));
          observation += r.count;
        }
      }
      // Handed back to the preparing thread, which writes it next. The observations, written
      // there with non-temporal stores, are evicted too: with them left in this core's cache the
      // 10-minute sortie took 1.36-1.47 s on two threads, evicted 1.35-1.42 (eight runs each in
      // turn; the plain stores before, evicted, 1.47-1.64).
      evict_from_cache(chunk.observations.room.data(), chunk.observations.used * sizeof(Observation));
      evict_from_cache(chunk.records.data(), chunk.records_used * sizeof(double));
    };
    pipelined(produce_chunk, consume_chunk, spare_mapped_);
    map_level_ = level;  // the next mapped pass starts where this one ended
  }
  if (first) {
    counts_ = counts;
    counts_.num_segments = static_cast<int>(frames_.size());
  } else if (counts.kept != counts_.kept || counts.dropped() != counts_.dropped()) {
    throw std::runtime_error("returns changed between passes (" + std::to_string(counts.kept) + " observations, " +
                             std::to_string(counts_.kept) + " in the first pass)");
  }
}

namespace {

// The latency rounds of calibrate_batch: prepare and adjust at a latency, and while the latency
// estimate moves by a millisecond or more, re-interpolate at the new one and go on from the
// estimate (the prior stays). Passes, iterations and time are summed over the rounds: each is a
// whole adjustment.
template <class Round>
AdjustmentResult latency_rounds(const PreparationOptions& preparation, const AdjustmentOptions& options, Round&& round) {
  PreparationOptions prep = preparation;
  prep.latency_s = options.initial[index(Param::time_latency)];
  const bool latency = options.estimate[static_cast<std::size_t>(index(Param::time_latency))];
  ParamVector start = options.initial;
  AdjustmentResult r;
  int passes = 0, iterations = 0;
  double seconds = 0.0;
  std::vector<double> pass_seconds;
  for (int k = 0; k < 5; ++k) {
    r = round(static_cast<const PreparationOptions&>(prep), static_cast<const ParamVector&>(start));
    passes += r.passes;
    iterations += r.iterations;
    seconds += r.solve_seconds;
    pass_seconds.insert(pass_seconds.end(), r.pass_seconds.begin(), r.pass_seconds.end());
    const double tau = r.estimate[index(Param::time_latency)];
    if (!latency || std::abs(tau - prep.latency_s) < 1e-3) break;
    prep.latency_s = tau;
    start = r.estimate;
  }
  r.passes = passes;
  r.iterations = iterations;
  r.solve_seconds = seconds;
  r.pass_seconds = std::move(pass_seconds);
  return r;
}

}  // namespace

AdjustmentResult calibrate_batch(const SensorModel& sensor, ReturnStream& returns, InsStream& ins,
                                 std::int64_t ins_max_gap_ns, const PreparationOptions& preparation,
                                 const AdjustmentOptions& options, PreparationCounts* counts, int threads) {
  return latency_rounds(preparation, options, [&](const PreparationOptions& prep, const ParamVector& start) {
    StreamingPreparation source(returns, ins, ins_max_gap_ns, prep, StreamingPreparation::kDefaultChunk, threads);
    AdjustmentResult r = adjust(sensor, source, options, &start);
    if (counts != nullptr) *counts = source.counts();
    return r;
  });
}

AdjustmentResult calibrate_batch(const SensorModel& sensor, const Trajectory& trajectory,
                                 std::span<const ReturnSample> returns,
                                 const PreparationOptions& preparation,
                                 const AdjustmentOptions& options, PreparedData* prepared) {
  PreparedData data;
  AdjustmentResult r = latency_rounds(preparation, options, [&](const PreparationOptions& prep, const ParamVector& start) {
    data = prepare_observations(trajectory, returns, prep);
    return adjust(sensor, data.observations, data.num_segments, options, &start);
  });
  if (prepared != nullptr) *prepared = std::move(data);
  return r;
}

}  // namespace calmon
