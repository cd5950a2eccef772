// Reproduces the seed paper's Table 1 on simulated data and prints the paper's sigma and TPU
// beside calmon's; then the honesty of sigma when returns share INS errors; then the solver's
// throughput and memory.
#include "calmon/adjustment.hpp"
#include "calmon/simulator.hpp"
#include "machine.hpp"

#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <numbers>
#include <string>

using namespace calmon;

namespace {

constexpr double kDeg = std::numbers::pi / 180.0;
using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

struct PaperRow {
  const char* name;
  double roll, pitch, yaw, h, v;
};

const ParamMask kBoresight = mask_of({Param::boresight_roll, Param::boresight_pitch, Param::boresight_yaw});
const ParamMask kEleven = mask_of({Param::boresight_roll, Param::boresight_pitch, Param::boresight_yaw,
                                   Param::lever_arm_x, Param::lever_arm_y, Param::lever_arm_z, Param::range_bias,
                                   Param::scan_azimuth_offset, Param::nadir_angle_offset, Param::time_latency,
                                   Param::ins_vessel_yaw});
const ParamMask kNine = mask_of({Param::boresight_roll, Param::boresight_pitch, Param::boresight_yaw,
                                 Param::lever_arm_x, Param::lever_arm_y, Param::lever_arm_z, Param::range_bias,
                                 Param::nadir_angle_offset, Param::time_latency});

bool g_shared_weighting = false;

AdjustmentOptions options(const sim::Scenario& sc, const ParamMask& m) {
  AdjustmentOptions o;
  o.ins_shared_weighting = g_shared_weighting;
  o.estimate = m;
  o.sigma_range_m = sc.sigma_range_m;
  o.sigma_scan_angle_rad = sc.sigma_scan_angle_rad;
  o.surface_roughness_m = std::max(sc.surface_white_noise_m, sc.sea.significant_height_m / 4.0);
  // The correlated part of the INS errors, as a configuration gives it (ins.correlated_*).
  o.ins_correlated_attitude_sigma_rad = sc.ins.markov_attitude_rad;
  o.ins_correlated_position_sigma_m = sc.ins.markov_position_m;
  o.ins_attitude_correlation_s = sc.ins.markov_attitude_tau_s;
  o.ins_position_correlation_s = sc.ins.markov_position_tau_s;
  // Parameters not estimated are held at their true values (a surveyed installation).
  o.initial = sc.truth;
  for (int i = 0; i < kNumParams; ++i) {
    if (m[static_cast<std::size_t>(i)]) o.initial[i] = 0.0;
  }
  return o;
}

struct Outcome {
  AdjustmentResult r;
  std::size_t strikes = 0;
  double prepare_ms = 0;   // INS interpolation of all returns, once
  double adjust_ms = 0;    // adjust() alone on the prepared returns, at the true latency
  int passes = 0;
};

Outcome run(const sim::Scenario& sc, const ParamMask& m, bool with_timing = true) {
  const sim::SimulatedSortie s = sim::simulate(sc);
  const Trajectory traj(s.ins, 20'000'000);
  Outcome o;
  o.strikes = s.returns.size();
  const PalmerScanner palmer(sc.nadir_angle_rad);
  PreparationOptions prep;
  o.r = calibrate_batch(palmer, traj, s.returns, prep, options(sc, m));
  if (!with_timing) return o;
  // Timing on its own: one interpolation, then the adjustment (no re-interpolation rounds).
  prep.latency_s = sc.truth[index(Param::time_latency)];
  auto t0 = Clock::now();
  const PreparedData d = prepare_observations(traj, s.returns, prep);
  o.prepare_ms = ms_since(t0);
  t0 = Clock::now();
  const AdjustmentResult timed = adjust(palmer, d.observations, d.num_segments, options(sc, m));
  o.adjust_ms = ms_since(t0);
  o.passes = timed.passes;
  return o;
}

void print_row(const char* label, const Outcome& o, int params, const PaperRow& paper) {
  auto deg = [&](Param p) { return o.r.sigma[index(p)] / kDeg; };
  std::printf("| %-44s | %7zu | %2d | %.4f / %.4f | %.4f / %.4f | %.4f / %.4f | %.3f / %.3f | %.3f / %.3f |\n",
              label, o.r.returns_used, params, paper.roll, deg(Param::boresight_roll), paper.pitch,
              deg(Param::boresight_pitch), paper.yaw, deg(Param::boresight_yaw), paper.h, o.r.tpu_horizontal_m,
              paper.v, o.r.tpu_vertical_m);
}

void print_unobservable(const Outcome& o) {
  for (const auto& u : o.r.unobservable) std::printf("    unobservable %s: %s\n", std::string(name(u.param)).c_str(), u.reason.c_str());
}

// Spread of the estimates about the truth over seeds, divided by the mean reported sigma (honest
// and formal), and the slow INS errors' share of the honest variance, for the three angles.
void honesty(const char* label, sim::Scenario sc, int seeds) {
  double sum2[3] = {0, 0, 0}, sig[3] = {0, 0, 0}, formal[3] = {0, 0, 0}, slow[3] = {0, 0, 0};
  int floored[3] = {0, 0, 0};
  const auto t0 = Clock::now();
  for (int k = 1; k <= seeds; ++k) {
    sc.seed = static_cast<std::uint64_t>(1000 + k);
    const Outcome o = run(sc, kBoresight, false);
    for (int i = 0; i < 3; ++i) {
      const double e = o.r.estimate[i] - sc.truth[i];
      sum2[i] += e * e;
      sig[i] += o.r.sigma[i];
      formal[i] += o.r.sigma_formal[i];
      slow[i] += o.r.sigma_ins_slow[i] * o.r.sigma_ins_slow[i] / (o.r.sigma[i] * o.r.sigma[i]);
      if (static_cast<std::size_t>(i) < o.r.floor_factor.size() && o.r.floor_factor[static_cast<std::size_t>(i)] > 1.0) ++floored[i];
    }
  }
  std::printf("| %-50s | %3d |", label, seeds);
  for (int i = 0; i < 3; ++i) {
    // RMS about the truth (the estimator is unbiased; the truth is known).
    const double rms = std::sqrt(sum2[i] / seeds);
    std::printf(" %5.2f / %5.2f |", rms / (sig[i] / seeds), rms / (formal[i] / seeds));
  }
  std::printf(" %3.0f %% %3.0f %% %3.0f %% | %2d %2d %2d | %5.1f s |\n", 100 * slow[0] / seeds, 100 * slow[1] / seeds,
              100 * slow[2] / seeds, floored[0], floored[1], floored[2], ms_since(t0) / 1e3);
}

}  // namespace

int main(int argc, char** argv) {
  bool quick = false, honesty_only = false;
  int seeds = 50;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--quick") quick = true;
    else if (a == "--honesty") honesty_only = true;
    else if (a == "--seeds" && i + 1 < argc) seeds = std::max(2, std::atoi(argv[++i]));
    else if (a == "--shared-weighting") g_shared_weighting = true;
    else {
      std::fprintf(stderr, "usage: bench_seed_table [--quick] [--honesty] [--seeds N] [--shared-weighting]\n");
      return 2;
    }
  }
  std::printf("calmon seed-table benchmark\nmachine: %s\nweights: %s\n\n", bench::machine_description().c_str(),
              g_shared_weighting ? "shared per INS interval (Woodbury)" : "every return as independent");
  std::printf(
      "Noise (every case): POS AV 610-class INS as white noise at 200 Hz (roll/pitch 0.0025 deg, heading\n"
      "0.005 deg, position 0.05/0.05/0.10 m), range 0.02 m, scan angle 0.001 deg, surface 0.05 m white;\n"
      "altitude 400 m (600 m for two of the four lines), 60 m/s, CZMIL-like scanner (20 deg, 20 Hz).\n"
      "Sigma and TPU are calmon's a-posteriori figures; TPU is the maximum over the scan of the\n"
      "calibration's 1-sigma contribution (horizontal: semi-major axis). Cells: paper / calmon.\n\n");
  std::printf("| %-44s | strikes | n  | sigma roll deg  | sigma pitch deg | sigma yaw deg   | TPU horiz m   | TPU vert m    |\n", "case");
  std::printf("|%s|---------|----|-----------------|-----------------|-----------------|---------------|---------------|\n",
              std::string(46, '-').c_str());

  const Outcome c1 = run(sim::seed_two_opposite_lines(50.0), kBoresight);
  print_row("two lines, opposite, pitch +-10 deg, 50 Hz", c1, 3, {"", 0.0022, 0.0023, 0.0118, 0.074, 0.017});
  const Outcome c2 = run(sim::seed_one_dynamic_line(50.0, 38.0), kBoresight);
  print_row("one line, slow roll and heading, 50 Hz", c2, 3, {"", 0.0155, 0.0061, 0.0370, 0.251, 0.051});
  const Outcome c3 = run(sim::seed_one_dynamic_line(10'000.0, 18.8), kBoresight);
  print_row("one line, slow roll and heading, 10 kHz", c3, 3, {"", 0.0005, 0.0002, 0.0011, 0.008, 0.002});
  const sim::Scenario four = sim::seed_four_lines(10'000.0);
  const Outcome c4 = run(four, kEleven);
  print_row("four lines, 11 parameters, 10 kHz", c4, 11, {"", 0.0014, 0.0014, 0.2415, 0.012, 0.002});
  const Outcome c4b = run(four, kNine);
  print_row("four lines, the 9 separable ones, 10 kHz", c4b, 9, {"", 0.0014, 0.0014, 0.2415, 0.012, 0.002});
  std::printf("\nfour lines, 11 parameters: what calmon reports unobservable\n");
  print_unobservable(c4);
  std::printf("four lines, 9 parameters: estimate - truth (sigma)\n");
  for (Param p : c4b.r.estimated) {
    std::printf("    %-20s %+.5f (%.5f) %s\n", std::string(name(p)).c_str(),
                to_display(p, c4b.r.estimate[index(p)] - four.truth[index(p)]), to_display(p, c4b.r.sigma[index(p)]),
                std::string(display_unit(p)).c_str());
  }
  print_unobservable(c4b);

  if (!quick || honesty_only) {
    std::printf("\nSigma honesty (boresight roll, pitch, yaw): RMS of estimate - truth over seeds / mean reported\n"
                "sigma, honest / formal (1.00 is honest); the slow INS errors' share of the honest variance; in how\n"
                "many seeds the batch-means floor raised the sigma. INS at 200 Hz; POS AV-class: white 0.0008/0.0008/\n"
                "0.0015 deg + Gauss-Markov 0.0024/0.0024/0.0048 deg (60 s), position 0.01/0.01/0.02 m + 0.049/0.049/\n"
                "0.098 m (300 s), the correlated part given to calmon; white: the same totals, all white.\n\n");
    std::printf("| %-50s | n   | roll          | pitch         | yaw           | slow INS share | floored  | time    |\n"
                "|%s|-----|---------------|---------------|---------------|----------------|----------|---------|\n",
                "scenario", std::string(52, '-').c_str());
    const int n = seeds;
    auto both = [&](const char* label, sim::Scenario sc) {
      sc.ins = sim::InsErrors::pos_av_white();
      honesty((std::string(label) + ", white INS").c_str(), sc, n);
      sc.ins = sim::InsErrors::pos_av_class();
      honesty((std::string(label) + ", POS AV-class INS").c_str(), sc, n);
    };
    both("Table 1: two lines, opposite, 50 Hz", sim::seed_two_opposite_lines(50.0));
    both("Table 1: one line, slow roll+heading, 50 Hz", sim::seed_one_dynamic_line(50.0, 38.0));
    both("Table 1: one line, slow roll+heading, 10 kHz", sim::seed_one_dynamic_line(10'000.0, 18.8));
    sim::Scenario prod;
    prod.pulse_rate_hz = 2000.0;
    prod.lines = {sim::production_line(0.0, 120.0, 0.3), sim::production_line(150.0, 120.0, 0.3 + std::numbers::pi)};
    prod.truth[index(Param::boresight_roll)] = 0.02 * kDeg;
    prod.truth[index(Param::boresight_pitch)] = -0.01 * kDeg;
    prod.truth[index(Param::boresight_yaw)] = 0.03 * kDeg;
    prod.surface_white_noise_m = 0.05;
    both("production: two 120 s lines, 2 kHz", prod);
  }
  if (honesty_only) return 0;

  std::printf("\nSolver throughput (one core; the adjustment is single-threaded)\n");
  auto throughput = [](const char* label, const Outcome& o, int n) {
    const double per_pass_ms = o.adjust_ms / o.passes;
    std::printf("  %-40s n=%2d  %zu returns, %d passes in %.0f ms: %.1f ms per pass, %.2f M returns/s per pass; "
                "INS interpolation %.0f ms\n",
                label, n, o.r.returns_used, o.passes, o.adjust_ms, per_pass_ms,
                static_cast<double>(o.r.returns_used) / per_pass_ms / 1e3, o.prepare_ms);
  };
  throughput("one line 10 kHz", c3, 3);
  throughput("four lines 10 kHz", c4, 11);
  std::printf("  observation record: %zu bytes; peak RSS %.0f MiB (simulated sortie, observations and solver)\n",
              sizeof(Observation), bench::peak_rss_mib());
  return 0;
}
