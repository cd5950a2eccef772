// The sliding-window estimator: against the batch adjustment on the same returns (oracle),
// against simulated truth and its own sigma under correlated INS errors and waves (Monte
// Carlo), and its handling of bad surfaces, weak geometry, large start errors and memory.
#include "calmon/block_statistics.hpp"
#include "calmon/monitor.hpp"
#include "calmon/simulator.hpp"

#include <Eigen/Cholesky>
#include <gtest/gtest.h>

#include <array>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <functional>
#include <numbers>
#include <deque>
#include <random>
#include <string>

namespace calmon {
namespace {

constexpr double kDeg = std::numbers::pi / 180.0;
const ParamMask kBoresight = mask_of({Param::boresight_roll, Param::boresight_pitch, Param::boresight_yaw});

sim::Scenario production(double rate_hz, double duration_s, std::uint64_t seed) {
  sim::Scenario sc;
  sc.pulse_rate_hz = rate_hz;
  sc.lines = {sim::production_line(0.0, duration_s, 0.3)};
  sc.truth[index(Param::boresight_roll)] = 0.02 * kDeg;
  sc.truth[index(Param::boresight_pitch)] = -0.01 * kDeg;
  sc.truth[index(Param::boresight_yaw)] = 0.03 * kDeg;
  sc.seed = seed;
  return sc;
}

WindowOptions window_options(const sim::Scenario& sc, double roughness_m) {
  WindowOptions w;
  w.adjustment.estimate = kBoresight;
  w.adjustment.sigma_range_m = sc.sigma_range_m;
  w.adjustment.sigma_scan_angle_rad = sc.sigma_scan_angle_rad;
  w.adjustment.surface_roughness_m = roughness_m;
  w.provisional_returns = 250;
  w.adjustment.ins_correlated_attitude_sigma_rad = sc.ins.markov_attitude_rad;
  w.adjustment.ins_correlated_position_sigma_m = sc.ins.markov_position_m;
  w.ins_attitude_correlation_s = sc.ins.markov_attitude_tau_s;
  return w;
}

// Feeds a whole simulated sortie through aligner and window; returns the last estimate.
struct Fed {
  WindowEstimate last;
  std::vector<BlockReport> blocks;
  std::size_t max_blocks = 0, max_bytes = 0;
};
Fed feed(const sim::Scenario& sc, WindowedEstimator& w, double chunk_s = 1.0,
         const std::function<void(ReturnSample&)>& corrupt = {}) {
  AlignerOptions ao;
  ao.return_rate_hz = sc.pulse_rate_hz;
  StreamAligner al(ao);
  sim::SortieSimulator simu(sc);
  Fed f;
  auto sink = [&](const Observation& o, std::int64_t b) {
    if (auto rep = w.add(o, b)) {
      f.blocks.push_back(*rep);
      f.last = w.solve();
      al.set_latency(w.linearisation_point()[index(Param::time_latency)]);
      f.max_blocks = std::max(f.max_blocks, w.blocks_in_window());
      f.max_bytes = std::max(f.max_bytes, w.stored_bytes());
    }
  };
  simu.play(chunk_s, [&](std::span<const InsSample> ins, std::span<const ReturnSample> ret, double) {
    for (const auto& x : ins) al.push_ins(x);
    for (auto r : ret) {
      if (corrupt) corrupt(r);
      al.push_return(r);
    }
    al.release(sink);
    return true;
  });
  al.flush(sink);
  if (auto rep = w.close_block()) {
    f.blocks.push_back(*rep);
    f.last = w.solve();
  }
  return f;
}

// Oracle: with every block in the window, the windowed estimate equals the batch adjustment of
// the same returns with one segment per block.
// The per-return kernel against the plain reference (Eigen's selfadjoint rank update) at the
// fixed sizes and a generic one, one return at a time and kRankBatch at a time: 10,000 updates with weights over six decades agree to 1e-13 of
// the largest entry (different summation order only).
TEST(BlockStatistics, Rank1KernelEqualsTheReference) {
  std::mt19937_64 rng(3);
  std::normal_distribution<double> n(0.0, 1.0);
  for (int m : {3, 7, 16, 25, 11}) {
    Eigen::MatrixXd fast = Eigen::MatrixXd::Zero(m, m), batched = fast, ref = fast;
    Eigen::VectorXd v(m);
    std::vector<double> V, W;  // the rank-k kernel's queue (kRankBatch, and a short last one)
    for (int k = 0; k < 10'000; ++k) {
      for (int i = 0; i < m; ++i) v[i] = n(rng);
      const double w = std::pow(10.0, 3.0 * n(rng));
      rank1_lower(fast.data(), v.data(), w, m);
      V.insert(V.end(), v.data(), v.data() + m);
      W.push_back(w);
      if (W.size() == kRankBatch || k == 9'999) {
        rankk_lower(batched.data(), V.data(), W.data(), static_cast<int>(W.size()), m);
        V.clear();
        W.clear();
      }
      ref.selfadjointView<Eigen::Lower>().rankUpdate(v, w);
    }
    const Eigen::MatrixXd f = fast.triangularView<Eigen::Lower>(), b = batched.triangularView<Eigen::Lower>(),
                          r = ref.triangularView<Eigen::Lower>();
    EXPECT_LT((f - r).cwiseAbs().maxCoeff(), 1e-13 * r.cwiseAbs().maxCoeff()) << m;
    EXPECT_LT((b - r).cwiseAbs().maxCoeff(), 1e-13 * r.cwiseAbs().maxCoeff()) << m;
  }
}

// An n x 3 block coupling of normal entries times scale.
MatN3 random_coupling(int n, double scale, std::mt19937_64& rng, std::normal_distribution<double>& nd) {
  MatN3 A(n, 3);
  for (int i = 0; i < n; ++i)
    for (int j = 0; j < 3; ++j) A(i, j) = scale * nd(rng);
  return A;
}

// A fast kernel sum against its pair-by-pair reference: to 1e-12 of the largest entry, and
// exactly symmetric.
void expect_equals_reference(const MatN& fast, const MatN& ref, const std::string& what) {
  ASSERT_GT(ref.cwiseAbs().maxCoeff(), 0.0) << what;
  EXPECT_LT((fast - ref).cwiseAbs().maxCoeff(), 1e-12 * ref.cwiseAbs().maxCoeff()) << what;
  EXPECT_EQ((fast - fast.transpose()).cwiseAbs().maxCoeff(), 0.0) << what << ": symmetric";
}

// The honest covariance's slow-INS kernel sum, computed with each block's pair sums first,
// against the pair-by-pair derivation. Random couplings of realistic spread (A and N over six
// orders of magnitude between blocks, as blocks of few and many returns), block numbers with
// gaps (excluded blocks), lags from one block to the whole window. The two differ only in
// rounding: the order of about K * lag * n additions, and the fast one's running sums over the
// sliding pair range (each block's terms added once and taken out once, the Bartlett weight
// split into two plain sums). Measured at 2e-15 to 1.7e-14 of the largest entry on these data;
// 1e-12 is sixty times that, and a dropped or mis-weighted term (the factor 2 of the
// off-diagonal pairs, the sign of a cross term) moves entries by order one of it.
TEST(BlockStatistics, SlowAttitudeKernelSumEqualsThePairByPairReference) {
  std::mt19937_64 rng(11);
  std::normal_distribution<double> nd(0.0, 1.0);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  for (int n : {3, 7, 13}) {
    for (int lag : {1, 6, 60}) {
      KernelBlocks b;
      std::int64_t index = 1000;
      double t = 5000.0;
      for (int k = 0; k < 59; ++k) {
        const double scale = std::pow(10.0, 3.0 * (u(rng) - 0.5));
        const MatN3 A = random_coupling(n, scale, rng, nd);
        MatN M(n, n);
        for (int i = 0; i < n; ++i)
          for (int j = 0; j < n; ++j) M(i, j) = nd(rng);
        b.A.push_back(A);
        b.N.push_back(scale * M * M.transpose());
        index += u(rng) < 0.15 ? 3 : 1;
        t += static_cast<double>(index - (b.index.empty() ? index - 1 : b.index.back())) * (0.9 + 0.2 * u(rng));
        b.index.push_back(index);
        b.t.push_back(t);
      }
      MatN R(n, n);
      for (int i = 0; i < n; ++i)
        for (int j = 0; j < n; ++j) R(i, j) = nd(rng);
      const MatN SPD = R * R.transpose() + MatN::Identity(n, n);
      const MatN G = SPD.ldlt().solve(MatN::Identity(n, n));
      const Eigen::Vector3d variance(1e-8, 2e-8, 5e-8);
      expect_equals_reference(slow_attitude_kernel_sum(b, variance, 60.0, G, lag),
                              slow_attitude_kernel_sum_reference(b, variance, 60.0, G, lag),
                              "n " + std::to_string(n) + " lag " + std::to_string(lag));
    }
  }
}

// The slow INS attitude error's effect on a response sum_k W_k e_k, by recursion, against the
// double sum over every pair of blocks. Random W of spread over three decades, uneven block times
// with gaps, rows for 3, 7 and 13 parameters, correlation times from a tenth of a block to far
// longer than the window (a constant error). They differ only in the order of about K^2 additions:
// 1e-12 of the largest entry is far above that rounding, and a mis-weighted pair (a step's decay
// taken once too often, the diagonal counted twice) moves entries by order one of it.
TEST(BlockStatistics, MarkovResponseCovarianceEqualsThePairByPairReference) {
  std::mt19937_64 rng(12);
  std::normal_distribution<double> nd(0.0, 1.0);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  for (int n : {3, 7, 13}) {
    for (double tau : {0.1, 60.0, 1e9}) {
      std::vector<MatN3> W;
      std::vector<double> t;
      double time = 1000.0;
      for (int k = 0; k < 61; ++k) {
        W.push_back(random_coupling(n, std::pow(10.0, 3.0 * (u(rng) - 0.5)), rng, nd));
        time += (u(rng) < 0.15 ? 3.0 : 1.0) * (0.9 + 0.2 * u(rng));
        t.push_back(time);
      }
      const Eigen::Vector3d variance(1e-8, 2e-8, 5e-8);
      expect_equals_reference(markov_response_covariance(W, t, variance, tau),
                              markov_response_covariance_reference(W, t, variance, tau),
                              "n " + std::to_string(n) + " tau " + std::to_string(tau));
    }
  }
}

// And against what it stands for: 20,000 first-order Gauss-Markov paths drawn exactly at uneven
// block times (e_k = r e_{k-1} + sqrt(1 - r^2) sigma n_k, r = exp(-dt / tau)), their responses
// sum_k W_k e_k, and the sample covariance's diagonal within 5 % of the formula (20,000 draws
// estimate a variance to 1 %). W alternates in sign from block to block in one row, as yaw's
// couplings do with the aircraft's oscillation, where the error's mean alone gives about zero.
TEST(BlockStatistics, MarkovResponseCovarianceIsTheSpreadOfSimulatedPaths) {
  std::mt19937_64 rng(13);
  std::normal_distribution<double> nd(0.0, 1.0);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  const int n = 3, K = 60;
  std::vector<MatN3> W;
  std::vector<double> t;
  double time = 0.0;
  for (int k = 0; k < K; ++k) {
    MatN3 A = random_coupling(n, 1.0, rng, nd);
    A.row(2) = std::sin(2.0 * std::numbers::pi * k / 15.0) * Eigen::RowVector3d(1.0, -0.5, 0.2);
    W.push_back(A);
    time += 0.5 + u(rng);
    t.push_back(time);
  }
  const Eigen::Vector3d sigma(1.0, 2.0, 0.5), variance = sigma.cwiseAbs2();
  const double tau = 20.0;
  const MatN C = markov_response_covariance(W, t, variance, tau);
  constexpr int kDraws = 20000;
  Eigen::VectorXd sum = Eigen::VectorXd::Zero(n), sum2 = Eigen::VectorXd::Zero(n);
  for (int d = 0; d < kDraws; ++d) {
    Eigen::Vector3d e;
    for (int j = 0; j < 3; ++j) e[j] = sigma[j] * nd(rng);
    Eigen::VectorXd r = W[0] * e;
    for (int k = 1; k < K; ++k) {
      const double rho = std::exp(-(t[k] - t[k - 1]) / tau);
      for (int j = 0; j < 3; ++j) e[j] = rho * e[j] + std::sqrt(1.0 - rho * rho) * sigma[j] * nd(rng);
      r += W[k] * e;
    }
    sum += r;
    sum2 += r.cwiseAbs2();
  }
  for (int i = 0; i < n; ++i) {
    const double mean = sum[i] / kDraws, var = sum2[i] / kDraws - mean * mean;
    EXPECT_NEAR(var / C(i, i), 1.0, 0.05) << "row " << i;
  }
  // The error's mean over the window times the couplings' sum, the form this replaced, is far
  // from the oscillating row's spread.
  Eigen::Vector3d row_sum = Eigen::Vector3d::Zero();
  for (const auto& A : W) row_sum += A.row(2).transpose();
  EXPECT_LT(row_sum.cwiseAbs2().dot(variance), 0.1 * C(2, 2));
}

TEST(WindowedEstimator, EqualsTheBatchAdjustmentOnTheSameReturns) {
  sim::Scenario sc = production(1000.0, 40.0, 3);
  sc.ins = sim::InsErrors::pos_av_white();
  sc.surface_white_noise_m = 0.05;
  WindowOptions wo = window_options(sc, 0.05);
  wo.window_ns = 1'000'000'000'000;
  wo.honest_covariance = false;
  wo.detect_changes = false;
  wo.estimate_roughness = false;
  wo.adjustment.ins_correlated_attitude_sigma_rad.setZero();
  wo.adjustment.ins_correlated_position_sigma_m.setZero();
  wo.adjustment.initial = sc.truth;
  wo.adjustment.initial[index(Param::boresight_roll)] += 0.01 * kDeg;
  wo.adjustment.initial[index(Param::boresight_yaw)] -= 0.02 * kDeg;
  wo.adjustment.min_returns_per_segment = wo.min_returns_per_block;
  // The window weights every return as independent; the batch is asked to do the same here.
  wo.adjustment.ins_shared_weighting = false;
  const PalmerScanner palmer(sc.nadir_angle_rad);
  WindowedEstimator win(palmer, wo);
  const Fed f = feed(sc, win);
  ASSERT_TRUE(f.last.valid);

  const sim::SimulatedSortie s = sim::simulate(sc);
  PreparationOptions prep;
  prep.segment_ns = wo.block_ns;
  const AdjustmentResult batch = calibrate_batch(palmer, Trajectory(s.ins, 50'000'000), s.returns, prep, wo.adjustment);
  ASSERT_EQ(batch.status, AdjustmentStatus::ok);
  EXPECT_EQ(f.last.blocks_used, batch.segments_used);
  EXPECT_NEAR(static_cast<double>(f.last.returns_used), static_cast<double>(batch.returns_used), 20.0);
  for (Param p : batch.estimated) {
    // One first-order solve from blocks linearised within 0.02 degree of the solution: the
    // second-order remainder is far below 5 % of a sigma; gating may differ by a few returns.
    EXPECT_NEAR(f.last.estimate[index(p)], batch.estimate[index(p)], 0.05 * batch.sigma[index(p)]) << name(p);
    EXPECT_NEAR(f.last.sigma_formal[index(p)], batch.sigma_formal[index(p)], 0.02 * batch.sigma_formal[index(p)]) << name(p);
  }
}

// The final 60 s window's estimate of a production line with POS AV-class INS errors (slow,
// correlated over a minute, and white, shared by the returns of each 200 Hz solution), or without
// the slow attitude error (the same seed: every other draw is the same).
struct HonestyRun {
  Eigen::Vector3d error, sigma, sigma_formal, inflation;
};
HonestyRun honesty_run(double rate_hz, std::uint64_t seed, bool slow_attitude_error = true) {
  const PalmerScanner palmer(0.3490658503988659);
  sim::Scenario sc = production(rate_hz, 60.0, seed);
  sc.ins = sim::InsErrors::pos_av_class();
  sc.surface_white_noise_m = 0.05;
  WindowOptions wo = window_options(sc, 0.05);
  if (!slow_attitude_error) sc.ins.markov_attitude_rad.setZero();  // the window still allows for it
  wo.adjustment.initial = sc.truth;
  WindowedEstimator w(palmer, wo);
  const Fed f = feed(sc, w);
  EXPECT_TRUE(f.last.valid);
  HonestyRun r;
  for (int i = 0; i < 3; ++i) {
    r.error[i] = f.last.estimate[i] - sc.truth[i];
    r.sigma[i] = f.last.sigma[i];
    r.sigma_formal[i] = f.last.sigma_formal[i];
    r.inflation[i] = f.last.inflation[i];
  }
  return r;
}

double spread(const std::vector<double>& x) {
  double mean = 0.0;
  for (double v : x) mean += v / static_cast<double>(x.size());
  double ss = 0.0;
  for (double v : x) ss += (v - mean) * (v - mean);
  return std::sqrt(ss / static_cast<double>(x.size() - 1));
}

// The spread of the final window's estimates over seeds against the mean reported sigma, each
// angle within [low, high] (yaw's lower bound apart).
void expect_honest(double rate_hz, int seeds, double low, double high, double yaw_low) {
  std::array<std::vector<double>, 3> err;
  Eigen::Vector3d sig = Eigen::Vector3d::Zero(), formal = Eigen::Vector3d::Zero();
  for (int k = 1; k <= seeds; ++k) {
    const HonestyRun r = honesty_run(rate_hz, static_cast<std::uint64_t>(k));
    for (int i = 0; i < 3; ++i) {
      err[static_cast<std::size_t>(i)].push_back(r.error[i]);
      sig[i] += r.sigma[i] / seeds;
      formal[i] += r.sigma_formal[i] / seeds;
    }
  }
  for (int i = 0; i < 3; ++i) {
    const double sp = spread(err[static_cast<std::size_t>(i)]);
    std::printf("%s at %.0f Hz: spread / sigma %.3f (spread %.5f, sigma %.5f degree)\n", std::string(name(param_at(i))).c_str(),
                rate_hz, sp / sig[i], sp / kDeg, sig[i] / kDeg);
    EXPECT_GT(sp / sig[i], i == 2 ? yaw_low : low) << name(param_at(i)) << " spread " << sp / kDeg << " sigma " << sig[i] / kDeg;
    EXPECT_LT(sp / sig[i], high) << name(param_at(i)) << " spread " << sp / kDeg << " sigma " << sig[i] / kDeg;
    // And for roll and pitch, which the slow INS attitude error moves one to one, the
    // least-squares sigma alone would have been far too small (what this guards against).
    if (i < 2) {
      EXPECT_GT(sp / formal[i], 1.5) << name(param_at(i));
    }
  }
}

// Honesty on realistic INS errors at 1 kHz: 80 seeds estimate a spread to about 8 %
// (1/sqrt(2N)); [0.8, 1.25] for roll and pitch. Yaw's sigma is conservative here, measured 0.78:
// pairing each seed with the same seed without the slow attitude error
// (ConsiderCovarianceIsTheSlowInsErrorsEffect) puts the rest of yaw's error at 0.0037 degree
// where the sandwich-scaled least-squares sigma says 0.0049. Until the slow error's share was
// carried whole (yaw's part of it had been left out) the two mismatches hid each other (0.97).
TEST(WindowedEstimator, ReportedSigmaMatchesTheSpreadUnderCorrelatedErrors) { expect_honest(1000.0, 80, 0.8, 1.25, 0.7); }

// The same at 10 kHz, a production lidar's rate, where the returns' own noise averages down and
// the INS errors dominate: 32 seeds estimate a spread to about 12.5 %, [0.75, 1.3]. Measured
// roll 1.09, pitch 1.13, yaw 1.07; yaw was 1.54 (its sigma a third too small) when the window
// took the slow error's effect as its mean over the window times the blocks' summed couplings.
TEST(WindowedEstimator, ReportedSigmaMatchesTheSpreadAtTenKilohertz) { expect_honest(10000.0, 32, 0.75, 1.3, 0.75); }

// The consider covariance of the slow INS attitude error is that error's effect: each seed run
// with and without it (every other draw the same), the spread of the difference over 80 seeds
// against the mean of the consider share of the reported variance (sigma^2 - (f sigma_formal)^2),
// within [0.8, 1.25] for all three angles (80 seeds: about 8 %). Measured roll 0.99, pitch 1.06,
// yaw 1.06. Yaw's share was about zero (its couplings, which change sign with the aircraft's
// attitude, sum to nothing over the window), against an effect of 0.0037 degree.
TEST(WindowedEstimator, ConsiderCovarianceIsTheSlowInsErrorsEffect) {
  constexpr int kSeeds = 80;
  std::array<std::vector<double>, 3> diff;
  Eigen::Vector3d consider = Eigen::Vector3d::Zero();
  for (int k = 1; k <= kSeeds; ++k) {
    const HonestyRun with = honesty_run(1000.0, static_cast<std::uint64_t>(k), true);
    const HonestyRun without = honesty_run(1000.0, static_cast<std::uint64_t>(k), false);
    for (int i = 0; i < 3; ++i) {
      diff[static_cast<std::size_t>(i)].push_back(with.error[i] - without.error[i]);
      const double fs = with.inflation[i] * with.sigma_formal[i];
      consider[i] += std::sqrt(std::max(0.0, with.sigma[i] * with.sigma[i] - fs * fs)) / kSeeds;
    }
  }
  for (int i = 0; i < 3; ++i) {
    const double effect = spread(diff[static_cast<std::size_t>(i)]);
    ASSERT_GT(consider[i], 0.0) << name(param_at(i));
    std::printf("%s: slow error's effect / consider sigma %.3f (%.5f, %.5f degree)\n", std::string(name(param_at(i))).c_str(),
                effect / consider[i], effect / kDeg, consider[i] / kDeg);
    EXPECT_GT(effect / consider[i], 0.8) << name(param_at(i)) << " effect " << effect / kDeg << " consider " << consider[i] / kDeg;
    EXPECT_LT(effect / consider[i], 1.25) << name(param_at(i)) << " effect " << effect / kDeg << " consider " << consider[i] / kDeg;
  }
}

TEST(WindowedEstimator, ConvergesFromAOneDegreeStartError) {
  sim::Scenario sc = production(1000.0, 120.0, 5);
  sc.ins = sim::InsErrors::pos_av_class();
  WindowOptions wo = window_options(sc, 0.05);
  wo.adjustment.initial = sc.truth;
  wo.adjustment.initial[index(Param::boresight_roll)] += 1.0 * kDeg;
  wo.adjustment.initial[index(Param::boresight_pitch)] -= 1.0 * kDeg;
  const PalmerScanner palmer(sc.nadir_angle_rad);
  WindowedEstimator w(palmer, wo);
  const Fed f = feed(sc, w);
  ASSERT_TRUE(f.last.valid);
  for (int i = 0; i < 3; ++i) {
    EXPECT_LT(std::abs(f.last.estimate[i] - sc.truth[i]), 3.0 * f.last.sigma[i]) << name(param_at(i));
  }
  // Blocks linearised a degree away were dropped, not kept with a 6 cm second-order error.
  EXPECT_LT(std::abs(w.linearisation_point()[0] - sc.truth[0]), 0.01 * kDeg);
}

// The window cannot collapse: whatever its estimates do (here they start a degree off, over a
// short-crested Hs 1.5 m sea whose first one-block solutions jump by degrees), it holds every
// usable block whose end lies within the window span of the newest block. With change
// detection on, a block leaves early only at a reported change.
TEST(WindowedEstimator, HoldsEveryUsableBlockOfItsSpanWhateverTheEstimatesDo) {
  for (bool detect : {false, true}) {
    sim::Scenario sc = production(1000.0, 150.0, 17);
    sc.ins = sim::InsErrors::pos_av_class();
    sc.sea = sim::SeaState::wind_sea(1.5);
    sc.sea.spreading_s = 1.0;
    WindowOptions wo = window_options(sc, 0.05);  // roughness configured seven times too small
    wo.detect_changes = detect;
    wo.adjustment.initial = sc.truth;
    wo.adjustment.initial[index(Param::boresight_roll)] += 1.0 * kDeg;
    wo.adjustment.initial[index(Param::boresight_yaw)] -= 1.0 * kDeg;
    const PalmerScanner palmer(sc.nadir_angle_rad);
    WindowedEstimator w(palmer, wo);
    AlignerOptions ao;
    ao.return_rate_hz = sc.pulse_rate_hz;
    StreamAligner al(ao);
    sim::SortieSimulator simu(sc);
    std::deque<BlockReport> used;  // the used blocks, as the window reported them
    std::size_t checks = 0, restarts = 0;
    double max_jump = 0.0;
    ParamVector previous = wo.adjustment.initial;
    auto sink = [&](const Observation& o, std::int64_t b) {
      const auto rep = w.add(o, b);
      if (!rep) return;
      if (rep->status == BlockStatus::used) used.push_back(*rep);
      const WindowEstimate e = w.solve();
      if (e.change_at_ns) {
        ++restarts;
        while (!used.empty() && used.front().start_ns < *e.change_at_ns) used.pop_front();
      }
      while (!used.empty() && used.front().end_ns < rep->end_ns - wo.window_ns) used.pop_front();
      EXPECT_EQ(w.blocks_in_window(), used.size()) << "block " << rep->block;
      ++checks;
      max_jump = std::max(max_jump, std::abs(e.estimate[0] - previous[0]));
      previous = e.estimate;
    };
    simu.play(1.0, [&](std::span<const InsSample> ins, std::span<const ReturnSample> ret, double) {
      for (const auto& x : ins) al.push_ins(x);
      for (const auto& r : ret) al.push_return(r);
      al.release(sink);
      return true;
    });
    EXPECT_GT(checks, 140u);
    EXPECT_GT(used.size(), 55u);          // a full window at the end
    EXPECT_GT(max_jump, 0.2 * kDeg);      // the estimates did move a lot (from a degree off)
    EXPECT_EQ(restarts, 0u) << "no calibration change in this sortie";
  }
}

// A block hands its surface to the next one, which is linearised at the same point: the
// surface it hands over is the one at that point. Handed over at the block's own fit instead,
// which trades the surface's height for a range bias or a nadir angle offset when those are
// estimated, the next block was gated around the wrong height and lost every return (a third
// of the blocks excluded as rough_surface on a 1 m sea with all 13 parameters).
TEST(WindowedEstimator, EveryBlockOfAnOrdinarySeaIsUsedWhateverIsEstimated) {
  ParamMask all{};
  all.fill(true);
  const std::vector<std::pair<const char*, ParamMask>> cases = {
      {"boresight", kBoresight},
      {"boresight and range bias", mask_of({Param::boresight_roll, Param::boresight_pitch, Param::boresight_yaw,
                                            Param::range_bias})},
      {"boresight and nadir angle offset", mask_of({Param::boresight_roll, Param::boresight_pitch,
                                                    Param::boresight_yaw, Param::nadir_angle_offset})},
      {"all 13", all}};
  for (const auto& [label, mask] : cases) {
    sim::Scenario sc = production(2000.0, 40.0, 5);
    sc.ins = sim::InsErrors::pos_av_class();
    sc.sea = sim::SeaState::long_crested(1.0, 40.0);
    WindowOptions wo = window_options(sc, 0.25);
    wo.adjustment.estimate = mask;
    wo.adjustment.initial = sc.truth;
    const PalmerScanner palmer(sc.nadir_angle_rad);
    WindowedEstimator w(palmer, wo);
    const Fed f = feed(sc, w);
    std::size_t used = 0, lost = 0;
    for (const auto& r : f.blocks) {
      used += r.status == BlockStatus::used;
      lost += r.returns == 0;
    }
    // 40 one-second blocks of a 1 m sea under a 0.25 m roughness: no reason to exclude one
    // (the first may be partial).
    EXPECT_GE(f.blocks.size(), 40u) << label;
    EXPECT_GE(used + 1, f.blocks.size()) << label;
    EXPECT_EQ(lost, 0u) << label << ": blocks with every return gated out";
  }
}

TEST(WindowedEstimator, BadSurfacesAreExcludedWithTheirReason) {
  sim::Scenario sc = production(1000.0, 30.0, 7);
  sc.outlier_fraction = 0.0;
  WindowOptions wo = window_options(sc, 0.05);
  wo.adjustment.initial = sc.truth;
  const PalmerScanner palmer(sc.nadir_angle_rad);
  // A ship or a coast under 40 % of some blocks' returns (above half, the median surface is the
  // ship and the block goes out as rough_surface instead); then a broken sea.
  WindowedEstimator w(palmer, wo);
  std::mt19937_64 rng(1);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  const Fed f = feed(sc, w, 1.0, [&](ReturnSample& r) {
    const double t = sim::sortie_time_s(sc, r.time_ns);
    if (t >= 10.0 && t < 13.0 && u(rng) < 0.4) r.range_m -= 30.0 * u(rng) + 2.0;
    if (t >= 20.0 && t < 22.0) r.range_m += 1.5 * (u(rng) - 0.5);
  });
  const std::vector<BlockReport>& reps = f.blocks;
  int ship = 0, rough = 0, used = 0;
  for (const auto& r : reps) {
    if (std::getenv("CALMON_TEST_VERBOSE")) std::printf("%.1f %s %zu %zu %.2f\n", sim::sortie_time_s(sc, r.start_ns), std::string(to_string(r.status)).c_str(), r.returns, r.rejected, r.residual_scale);
    const double t = sim::sortie_time_s(sc, r.start_ns);
    if (t >= 10.0 && t < 13.0) ship += r.status == BlockStatus::too_many_outliers;
    if (t >= 20.0 && t < 22.0) rough += r.status == BlockStatus::rough_surface;
    used += r.status == BlockStatus::used;
  }
  EXPECT_EQ(ship, 3);
  EXPECT_EQ(rough, 2);
  EXPECT_GE(used, 24);
  const WindowEstimate e = f.last;
  EXPECT_EQ(e.blocks_excluded, 5u);
  EXPECT_EQ(e.blocks_used, static_cast<std::size_t>(used));
}

TEST(WindowedEstimator, AStraightLevelLineLeavesYawUnobservableWithAdvice) {
  sim::Scenario sc = production(1000.0, 40.0, 11);
  sc.lines[0].roll.clear();
  sc.lines[0].pitch.clear();
  sc.lines[0].yaw.clear();
  sc.lines[0].heave.clear();
  WindowOptions wo = window_options(sc, 0.05);
  wo.adjustment.initial = sc.truth;
  const PalmerScanner palmer(sc.nadir_angle_rad);
  WindowedEstimator w(palmer, wo);
  const Fed f = feed(sc, w);
  ASSERT_TRUE(f.last.valid);
  EXPECT_FALSE(f.last.observable(Param::boresight_yaw));
  EXPECT_TRUE(f.last.observable(Param::boresight_pitch));
  EXPECT_NE(manoeuvre_advice(Param::boresight_yaw).find("roll or pitch"), std::string_view::npos);
  // A sonar's advice is the vessel's motion and the line plan.
  EXPECT_NE(manoeuvre_advice(Param::boresight_pitch, "multibeam_fan").find("vessel"), std::string_view::npos);
  EXPECT_EQ(manoeuvre_advice(Param::boresight_yaw, "multibeam_fan").find("aircraft"), std::string_view::npos);
}

// On a straight level line yaw is undetermined, and its couplings to the slow INS attitude error,
// large block by block though they sum to about zero, must not reach roll's and pitch's slow-error
// share (sigma^2 - (f sigma_formal)^2): with yaw estimated (and left undetermined) it equals the
// share with yaw not estimated at all, to 5 % (0.1 % measured; the formal sigmas differ, pitch's
// by eight times, through the correlation the undetermined yaw and its prior leave). Taken through
// the inverse information with the yaw prior in it, the share came out 4.2 (roll) and 17.7
// (pitch) times too large (tried).
TEST(WindowedEstimator, AnUndeterminedYawDoesNotReachRollAndPitchSigma) {
  auto run = [](const ParamMask& estimate) {
    sim::Scenario sc = production(1000.0, 60.0, 17);
    sc.lines[0].roll.clear();
    sc.lines[0].pitch.clear();
    sc.lines[0].yaw.clear();
    sc.lines[0].heave.clear();
    sc.ins = sim::InsErrors::pos_av_class();
    sc.surface_white_noise_m = 0.05;
    WindowOptions wo = window_options(sc, 0.05);
    wo.adjustment.estimate = estimate;
    wo.adjustment.initial = sc.truth;
    const PalmerScanner palmer(sc.nadir_angle_rad);
    WindowedEstimator w(palmer, wo);
    return feed(sc, w).last;
  };
  const WindowEstimate three = run(kBoresight);
  const WindowEstimate two = run(mask_of({Param::boresight_roll, Param::boresight_pitch}));
  ASSERT_TRUE(three.valid && two.valid);
  ASSERT_FALSE(three.observable(Param::boresight_yaw));
  auto slow_share = [](const WindowEstimate& e, Param p) {
    const double fs = e.inflation[index(p)] * e.sigma_formal[index(p)];
    return std::sqrt(std::max(0.0, e.sigma[index(p)] * e.sigma[index(p)] - fs * fs));
  };
  for (Param p : {Param::boresight_roll, Param::boresight_pitch}) {
    std::printf("%s: slow INS share %.5f degree with yaw estimated, %.5f without (sigma %.5f, %.5f)\n",
                std::string(name(p)).c_str(), slow_share(three, p) / kDeg, slow_share(two, p) / kDeg,
                three.sigma[index(p)] / kDeg, two.sigma[index(p)] / kDeg);
    ASSERT_GT(slow_share(two, p), 0.0) << name(p);
    EXPECT_NEAR(slow_share(three, p) / slow_share(two, p), 1.0, 0.05) << name(p);
  }
}

TEST(WindowedEstimator, MemoryDoesNotGrowWithSortieLength) {
  sim::Scenario sc = production(500.0, 400.0, 13);
  WindowOptions wo = window_options(sc, 0.05);
  wo.adjustment.initial = sc.truth;
  wo.window_ns = 30'000'000'000;
  const PalmerScanner palmer(sc.nadir_angle_rad);
  WindowedEstimator w(palmer, wo);
  const Fed f = feed(sc, w);
  EXPECT_GT(f.blocks.size(), 390u);
  EXPECT_LE(f.max_blocks, 31u);  // window / block + the one that just closed
  EXPECT_LT(f.max_bytes, 200'000u);
}

}  // namespace
}  // namespace calmon
