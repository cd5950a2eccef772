// The sliding-window monitor: throughput and memory of the recursive update, and the honesty of
// its sigma under correlated INS errors on a calm sea. Detection delays, cross-talk and false
// alerts over real seas are in bench_sea.
//   bench_monitor [--quick]
#include "calmon/monitor.hpp"
#include "calmon/simulator.hpp"
#include "machine.hpp"

#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <memory>
#include <numbers>
#include <string>

using namespace calmon;

namespace {

constexpr double kDeg = std::numbers::pi / 180.0;
using Clock = std::chrono::steady_clock;
double seconds_since(Clock::time_point t0) { return std::chrono::duration<double>(Clock::now() - t0).count(); }

const ParamMask kBoresight = mask_of({Param::boresight_roll, Param::boresight_pitch, Param::boresight_yaw});

// Nominal production conditions of the issue: POS AV-class INS with correlated errors, 1 m
// significant wave height, +-2 degree roll and pitch.
sim::Scenario nominal(double rate_hz, std::uint64_t seed) {
  sim::Scenario sc;
  sc.pulse_rate_hz = rate_hz;
  sc.ins = sim::InsErrors::pos_av_class();
  sc.sea = sim::SeaState::long_crested(1.0, 40.0);
  sc.seed = seed;
  sc.truth[index(Param::boresight_roll)] = 0.02 * kDeg;
  sc.truth[index(Param::boresight_pitch)] = -0.01 * kDeg;
  sc.truth[index(Param::boresight_yaw)] = 0.03 * kDeg;
  return sc;
}

MonitorOptions options_for(const sim::Scenario& sc, const ParamMask& estimate) {
  AdjustmentOptions a;
  a.estimate = estimate;
  a.initial = sc.truth;  // the installed calibration is right until the sortie changes it
  a.sigma_range_m = sc.sigma_range_m;
  a.sigma_scan_angle_rad = sc.sigma_scan_angle_rad;
  a.surface_roughness_m = std::max(0.02, sc.sea.significant_height_m / 4.0);
  a.ins_correlated_attitude_sigma_rad = sc.ins.markov_attitude_rad;
  a.ins_correlated_position_sigma_m = sc.ins.markov_position_m;
  MonitorOptions m = monitor_options(a, by_kind(0.001 * kDeg, 0.01, 0.0005), default_tolerance());
  m.aligner.return_rate_hz = sc.pulse_rate_hz;
  m.window.ins_attitude_correlation_s = sc.ins.markov_attitude_tau_s;
  if (sc.pulse_rate_hz < 1000) {
    m.window.provisional_returns = 100;
    m.window.min_returns_per_block = 100;
  }
  return m;
}

// --profile-window: the window's update alone, repeated, for a profiler (perf record).
int g_window_passes = 3;
bool g_window_only = false;
int g_monitor_threads_only = 0;  // --profile-monitor T: the monitor on T threads alone, repeated

void throughput(const char* label, const ParamMask& estimate) {
  sim::Scenario sc = nominal(10'000.0, 3);
  sc.lines = {sim::production_line(0.0, 60.0, 0.3)};
  const sim::SimulatedSortie s = sim::simulate(sc);
  MonitorOptions mo = options_for(sc, estimate);
  // Georeference once (the aligner), then time the window's per-return update alone.
  StreamAligner al(mo.aligner);
  std::vector<std::pair<Observation, std::int64_t>> obs;
  obs.reserve(s.returns.size());
  std::size_t k = 0;
  auto t0 = Clock::now();
  for (const auto& x : s.ins) {
    al.push_ins(x);
    while (k < s.returns.size() && s.returns[k].time_ns <= x.time_ns) al.push_return(s.returns[k++]);
    al.release([&](const Observation& o, std::int64_t b) { obs.emplace_back(o, b); });
  }
  al.flush([&](const Observation& o, std::int64_t b) { obs.emplace_back(o, b); });
  // The aligner alone, into a counting sink (storing 328-byte observations would time the page
  // faults of the store): best of three.
  double align_s = 1e300;
  for (int rep = 0; rep < 3; ++rep) {
    StreamAligner a2(mo.aligner);
    std::size_t n = 0, j = 0;
    const auto ta = Clock::now();
    for (const auto& x : s.ins) {
      a2.push_ins(x);
      while (j < s.returns.size() && s.returns[j].time_ns <= x.time_ns) a2.push_return(s.returns[j++]);
      a2.release([&](const Observation&, std::int64_t) { ++n; });
    }
    a2.flush([&](const Observation&, std::int64_t) { ++n; });
    align_s = std::min(align_s, seconds_since(ta));
    if (n != obs.size()) std::printf("aligner repeat released %zu, not %zu\n", n, obs.size());
  }
  const PalmerScanner palmer(sc.nadir_angle_rad);
  // The window's update: best of three passes over the same observations.
  double add_s = 1e300;
  std::unique_ptr<WindowedEstimator> wp;
  for (int rep = 0; rep < g_window_passes; ++rep) {
    wp = std::make_unique<WindowedEstimator>(palmer, mo.window);
    t0 = Clock::now();
    for (const auto& [o, b] : obs) wp->add(o, b);
    add_s = std::min(add_s, seconds_since(t0));
  }
  WindowedEstimator& w = *wp;
  t0 = Clock::now();
  for (int i = 0; i < 20; ++i) w.solve();
  const double solve_s = seconds_since(t0) / 20.0;
  std::printf("  %-26s n=%2d: window update %.1f M returns/s; aligner (INS interpolation) %.2f M returns/s; "
              "window solve (%zu blocks) %.0f us\n",
              label, count(estimate), static_cast<double>(obs.size()) / add_s / 1e6,
              static_cast<double>(obs.size()) / align_s / 1e6, w.blocks_in_window(), solve_s * 1e6);
  if (g_window_only) return;
  // The whole monitor as calmond drives it: INS and returns pushed in 1000-return batches (a DDS
  // sample), poll() after each; one thread, then the two-thread pipeline. Best of three each.
  double monitor_s[2] = {1e300, 1e300};
  std::size_t updates[2] = {0, 0};
  bool pipelined = false;
  for (int rep = 0; rep < (g_monitor_threads_only ? 10 : 3); ++rep) {
    for (int threads = 1; threads <= 2; ++threads) {
      if (g_monitor_threads_only && threads != g_monitor_threads_only) continue;
      MonitorOptions m2 = mo;
      m2.threads = threads;
      Monitor m(std::make_shared<PalmerScanner>(sc.nadir_angle_rad), m2);
      std::size_t i = 0, j = 0, ups = 0;
      const auto tm = Clock::now();
      while (j < s.returns.size()) {
        const std::size_t end = std::min(j + 1000, s.returns.size());
        while (i < s.ins.size() && s.ins[i].time_ns <= s.returns[end - 1].time_ns) m.push_ins(s.ins[i++]);
        for (; j < end; ++j) m.push_return(s.returns[j]);
        ups += m.poll().size();
      }
      while (i < s.ins.size()) m.push_ins(s.ins[i++]);
      ups += m.poll().size();
      ups += m.finish().size();
      monitor_s[threads - 1] = std::min(monitor_s[threads - 1], seconds_since(tm));
      updates[threads - 1] = ups;
      if (threads == 2) pipelined = m.pipelined();
    }
  }
  const double n_ret = static_cast<double>(s.returns.size());
  std::printf("  %-26s       monitor end to end (align + window + solve + detect): 1 thread %.2f M returns/s, "
              "2 threads%s %.2f M returns/s (x%.2f); updates %zu / %zu\n",
              "", n_ret / monitor_s[0] / 1e6, pipelined ? "" : " (not pipelined)",
              n_ret / monitor_s[1] / 1e6, monitor_s[0] / monitor_s[1], updates[0], updates[1]);
}

void memory(double rate_hz, double seconds) {
  sim::Scenario sc = nominal(rate_hz, 5);
  sc.lines = {sim::production_line(0.0, seconds, 0.3)};
  const MonitorOptions mo = options_for(sc, kBoresight);
  Monitor m(std::make_shared<PalmerScanner>(sc.nadir_angle_rad), mo);
  sim::SortieSimulator simu(sc);
  double rss_first = 0, rss_max = 0;
  std::size_t est_max = 0, pend_max = 0, ins_max = 0, n = 0;
  simu.play(0.25, [&](std::span<const InsSample> ins, std::span<const ReturnSample> ret, double t) {
    n += ret.size();
    for (const auto& x : ins) m.push_ins(x);
    for (const auto& r : ret) m.push_return(r);
    m.poll();
    est_max = std::max(est_max, m.window().stored_bytes());
    pend_max = std::max(pend_max, m.aligner().pending());
    ins_max = std::max(ins_max, m.aligner().ins_buffered());
    const double rss = bench::current_rss_mib();
    if (t >= seconds / 4 && rss_first == 0) rss_first = rss;
    rss_max = std::max(rss_max, rss);
    return true;
  });
  const double bound_bytes = static_cast<double>(est_max) + static_cast<double>(m.aligner().capacity()) * sizeof(ReturnSample) +
                             static_cast<double>(ins_max) * (sizeof(InsSample) + 96);
  std::printf("  %7.0f Hz, %4.0f s (%zu returns): window %.0f kB, return buffer peak %zu of %zu (%.1f MB at capacity), "
              "INS buffer %zu; bound %.1f MB, independent of sortie length. Process RSS %.0f MiB after a quarter, %.0f MiB peak.\n",
              rate_hz, seconds, n, static_cast<double>(est_max) / 1e3, pend_max, m.aligner().capacity(),
              static_cast<double>(m.aligner().capacity() * sizeof(ReturnSample)) / 1e6, ins_max, bound_bytes / 1e6, rss_first,
              rss_max);
}

// Spread of final 60 s window estimates over seeds against the mean reported sigma.
void honesty(double rate_hz, int seeds) {
  double s1[3] = {0, 0, 0}, s2[3] = {0, 0, 0}, sig[3] = {0, 0, 0}, formal[3] = {0, 0, 0};
  for (int k = 1; k <= seeds; ++k) {
    sim::Scenario sc = nominal(rate_hz, 500 + static_cast<std::uint64_t>(k));
    sc.sea = sim::SeaState::calm();
    sc.surface_white_noise_m = 0.05;
    sc.lines = {sim::production_line(0.0, 60.0, 0.3)};
    MonitorOptions mo = options_for(sc, kBoresight);
    mo.window.adjustment.surface_roughness_m = 0.05;
    const PalmerScanner palmer(sc.nadir_angle_rad);
    StreamAligner al(mo.aligner);
    WindowedEstimator w(palmer, mo.window);
    WindowEstimate e;
    auto sink = [&](const Observation& o, std::int64_t b) {
      if (w.add(o, b)) e = w.solve();
    };
    sim::SortieSimulator simu(sc);
    simu.play(1.0, [&](std::span<const InsSample> ins, std::span<const ReturnSample> ret, double) {
      for (const auto& x : ins) al.push_ins(x);
      for (const auto& r : ret) al.push_return(r);
      al.release(sink);
      return true;
    });
    al.flush(sink);
    if (w.close_block()) e = w.solve();
    for (int i = 0; i < 3; ++i) {
      const double d = e.estimate[i] - sc.truth[i];
      s1[i] += d;
      s2[i] += d * d;
      sig[i] += e.sigma[i] / seeds;
      formal[i] += e.sigma_formal[i] / seeds;
    }
  }
  std::printf("  %6.0f Hz, %d seeds: spread / reported sigma", rate_hz, seeds);
  for (int i = 0; i < 3; ++i) {
    const double m = s1[i] / seeds, sd = std::sqrt((s2[i] - seeds * m * m) / (seeds - 1));
    std::printf(" %s %.2f", i == 0 ? "roll" : i == 1 ? "pitch" : "yaw", sd / sig[i]);
  }
  std::printf("; spread / least-squares sigma alone");
  for (int i = 0; i < 3; ++i) {
    const double m = s1[i] / seeds, sd = std::sqrt((s2[i] - seeds * m * m) / (seeds - 1));
    std::printf(" %.1f", sd / formal[i]);
  }
  std::printf("\n");
}

}  // namespace

int main(int argc, char** argv) {
  bool quick = false, throughput_only = false;
  for (int i = 1; i < argc; ++i) {
    if (!std::strcmp(argv[i], "--quick")) quick = true;
    if (!std::strcmp(argv[i], "--throughput")) throughput_only = true;
    if (!std::strcmp(argv[i], "--profile-window")) g_window_only = throughput_only = true, g_window_passes = 30;
    if (!std::strcmp(argv[i], "--profile-monitor") && i + 1 < argc) {
      g_monitor_threads_only = std::atoi(argv[++i]);
      throughput_only = true;
      g_window_passes = 1;
    }
  }
  std::printf("calmon monitor benchmark\nmachine: %s\n", bench::machine_description().c_str());
  std::printf("conditions: POS AV-class INS (white + Gauss-Markov 60 s attitude / 300 s position), 1 m waves,\n"
              "production lines +-2 deg roll and pitch, 400 m, 60 m/s; window 60 s of 1 s blocks; tolerance\n"
              "0.005 deg, reference sigma 0.001 deg; drift at T > %.1f, warning at T > %.1f, persistence %d.\n\n",
              DriftOptions{}.k_drift, DriftOptions{}.k_warning, DriftOptions{}.persistence);

  // The two-thread figures below are the host's as much as calmon's: how it let both cores work
  // just before and just after them.
  const bool profiling = g_window_only || g_monitor_threads_only != 0;
  if (!profiling) {
    bench::print_host("before");
    std::printf("\n");
  }
  std::printf("Throughput (one core)\n");
  throughput("boresight", kBoresight);
  if (profiling) return 0;
  ParamMask all{};
  all.fill(true);
  throughput("all thirteen parameters", all);
  std::printf("\n");
  bench::print_host("after");
  if (throughput_only) return 0;

  std::printf("\nSigma honesty of the 60 s window (POS AV-class INS, white 0.05 m surface; 1.00 is honest)\n");
  honesty(1000.0, quick ? 20 : 80);
  honesty(10'000.0, quick ? 8 : 30);
  honesty(9973.0, quick ? 8 : 30);

  std::printf("\nMemory\n");
  memory(10'000.0, quick ? 60.0 : 600.0);
  memory(1'000'000.0, quick ? 2.0 : 8.0);

  std::printf("peak RSS %.0f MiB\n", bench::peak_rss_mib());
  return 0;
}
