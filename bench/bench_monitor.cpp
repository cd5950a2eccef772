// The sliding-window monitor: throughput and memory of the recursive update, detection delay
// of boresight steps and a ramp, and false alerts over 100 simulated flight hours.
//   bench_monitor [--hours H] [--quick]
#include "calmon/monitor.hpp"
#include "calmon/simulator.hpp"
#include "machine.hpp"

#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <future>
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
  MonitorOptions m = monitor_options(a, by_kind(0.001 * kDeg, 0.01, 0.0005), by_kind(0.005 * kDeg, 0.05, 0.001));
  m.aligner.return_rate_hz = sc.pulse_rate_hz;
  m.window.ins_attitude_correlation_s = sc.ins.markov_attitude_tau_s;
  if (sc.pulse_rate_hz < 1000) {
    m.window.provisional_returns = 100;
    m.window.min_returns_per_block = 100;
  }
  return m;
}

struct RunStats {
  std::vector<Alert> alerts;
  std::size_t updates = 0;
  std::size_t returns = 0;
  double flight_s = 0.0;
};

RunStats run(const sim::Scenario& sc, const MonitorOptions& mo) {
  Monitor m(std::make_shared<PalmerScanner>(sc.nadir_angle_rad), mo);
  sim::SortieSimulator simu(sc);
  std::vector<InsSample> ins;
  std::vector<ReturnSample> ret;
  RunStats st;
  auto take = [&](const std::vector<MonitorUpdate>& ups) {
    for (const auto& u : ups) {
      ++st.updates;
      st.alerts.insert(st.alerts.end(), u.alerts.begin(), u.alerts.end());
    }
  };
  for (double t = 1.0;; t += 1.0) {
    ins.clear();
    ret.clear();
    const bool more = simu.advance(t, ins, ret);
    st.returns += ret.size();
    for (const auto& x : ins) m.push_ins(x);
    for (const auto& r : ret) m.push_return(r);
    take(m.poll());
    if (!more) break;
  }
  take(m.finish());
  for (const auto& l : sc.lines) st.flight_s += l.duration_s;
  return st;
}

// Racetrack of 10-minute reciprocal lines with 40 s turns (no data) between them.
std::vector<sim::FlightLine> racetrack(double hours) {
  std::vector<sim::FlightLine> lines;
  const double line_s = 600.0, turn_s = 40.0;
  for (int i = 0; i * line_s < hours * 3600.0; ++i) {
    sim::FlightLine l = sim::production_line(i * (line_s + turn_s), line_s, i % 2 ? 0.3 + std::numbers::pi : 0.3);
    const double along = i % 2 ? 36'000.0 : 0.0;
    l.start_north_m = along * std::cos(0.3) + 300.0 * i * std::sin(0.3);
    l.start_east_m = along * std::sin(0.3) - 300.0 * i * std::cos(0.3);
    lines.push_back(l);
  }
  return lines;
}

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
  const double align_s = seconds_since(t0);
  const PalmerScanner palmer(sc.nadir_angle_rad);
  WindowedEstimator w(palmer, mo.window);
  std::size_t blocks = 0;
  t0 = Clock::now();
  for (const auto& [o, b] : obs) {
    if (w.add(o, b)) ++blocks;
  }
  const double add_s = seconds_since(t0);
  t0 = Clock::now();
  for (int i = 0; i < 20; ++i) w.solve();
  const double solve_s = seconds_since(t0) / 20.0;
  std::printf("  %-26s n=%2d: window update %.1f M returns/s; aligner (INS interpolation) %.2f M returns/s; "
              "window solve (%zu blocks) %.0f us\n",
              label, count(estimate), static_cast<double>(obs.size()) / add_s / 1e6,
              static_cast<double>(obs.size()) / align_s / 1e6, w.blocks_in_window(), solve_s * 1e6);
}

void memory(double rate_hz, double seconds) {
  sim::Scenario sc = nominal(rate_hz, 5);
  sc.lines = {sim::production_line(0.0, seconds, 0.3)};
  const MonitorOptions mo = options_for(sc, kBoresight);
  Monitor m(std::make_shared<PalmerScanner>(sc.nadir_angle_rad), mo);
  sim::SortieSimulator simu(sc);
  std::vector<InsSample> ins;
  std::vector<ReturnSample> ret;
  double rss_first = 0, rss_max = 0;
  std::size_t est_max = 0, pend_max = 0, ins_max = 0, n = 0;
  for (double t = 0.25;; t += 0.25) {
    ins.clear();
    ret.clear();
    const bool more = simu.advance(t, ins, ret);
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
    if (!more) break;
  }
  const double bound_bytes = static_cast<double>(est_max) + static_cast<double>(m.aligner().capacity()) * sizeof(ReturnSample) +
                             static_cast<double>(ins_max) * (sizeof(InsSample) + 96);
  std::printf("  %7.0f Hz, %4.0f s (%zu returns): window %.0f kB, return buffer peak %zu of %zu (%.1f MB at capacity), "
              "INS buffer %zu; bound %.1f MB, independent of sortie length. Process RSS %.0f MiB after a quarter, %.0f MiB peak.\n",
              rate_hz, seconds, n, static_cast<double>(est_max) / 1e3, pend_max, m.aligner().capacity(),
              static_cast<double>(m.aligner().capacity() * sizeof(ReturnSample)) / 1e6, ins_max, bound_bytes / 1e6, rss_first,
              rss_max);
}

void detection(const char* label, Param p, double amount_deg, double ramp_s, bool quick) {
  sim::Scenario sc = nominal(quick ? 2000.0 : 10'000.0, 7);
  const double step_t = 120.0;
  sc.lines = {sim::production_line(0.0, 300.0, 0.3)};
  sc.changes = {{p, step_t, amount_deg * kDeg, ramp_s}};
  const RunStats st = run(sc, options_for(sc, kBoresight));
  double warn = -1, drift = -1;
  std::string others;
  for (const auto& a : st.alerts) {
    const double t = sim::sortie_time_s(sc, a.time_ns);
    if (a.param == p && a.level == ParamState::warning && warn < 0 && t >= step_t) warn = t - step_t;
    if (a.param == p && a.level == ParamState::drift && drift < 0 && t >= step_t) drift = t - step_t;
    if (a.param != p && (a.level == ParamState::drift)) others += std::string(name(a.param)) + " ";
  }
  auto fmt = [](double v) {
    char b[32];
    if (v < 0) return std::string("not within 180 s");
    std::snprintf(b, sizeof b, "%.0f s", v);
    return std::string(b);
  };
  std::printf("| %-34s | %8s | %16s | %16s | %s\n", label, ramp_s > 0 ? "ramp" : "step", fmt(warn).c_str(),
              fmt(drift).c_str(), others.empty() ? "-" : others.c_str());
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
    std::vector<InsSample> ins;
    std::vector<ReturnSample> ret;
    for (double t = 1.0;; t += 1.0) {
      ins.clear();
      ret.clear();
      const bool more = simu.advance(t, ins, ret);
      for (const auto& x : ins) al.push_ins(x);
      for (const auto& r : ret) al.push_return(r);
      al.release(sink);
      if (!more) break;
    }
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
  bool quick = false;
  double hours = 100.0;
  for (int i = 1; i < argc; ++i) {
    if (!std::strcmp(argv[i], "--quick")) quick = true;
    if (!std::strcmp(argv[i], "--hours") && i + 1 < argc) hours = std::atof(argv[++i]);
  }
  if (quick) hours = std::min(hours, 4.0);
  std::printf("calmon monitor benchmark\nmachine: %s\n", bench::machine_description().c_str());
  std::printf("conditions: POS AV-class INS (white + Gauss-Markov 60 s attitude / 300 s position), 1 m waves,\n"
              "production lines +-2 deg roll and pitch, 400 m, 60 m/s; window 60 s of 1 s blocks; tolerance\n"
              "0.005 deg, reference sigma 0.001 deg; drift at T > %.1f, warning at T > %.1f, persistence %d.\n\n",
              DriftOptions{}.k_drift, DriftOptions{}.k_warning, DriftOptions{}.persistence);

  std::printf("Throughput (one core)\n");
  throughput("boresight", kBoresight);
  ParamMask all{};
  all.fill(true);
  throughput("all thirteen parameters", all);

  std::printf("\nSigma honesty of the 60 s window (POS AV-class INS, white 0.05 m surface; 1.00 is honest)\n");
  honesty(1000.0, quick ? 20 : 80);
  honesty(10'000.0, quick ? 8 : 30);
  honesty(9973.0, quick ? 8 : 30);

  std::printf("\nMemory\n");
  memory(10'000.0, quick ? 60.0 : 600.0);
  memory(1'000'000.0, quick ? 2.0 : 8.0);

  std::printf("\nDetection delay after a change at t = 120 s (%s)\n", quick ? "2 kHz, --quick" : "10 kHz");
  std::printf("| %-34s | %8s | %16s | %16s | other parameters in drift\n|%s|----------|------------------|------------------|---\n",
              "change", "kind", "first warning", "drift", std::string(36, '-').c_str());
  for (Param p : {Param::boresight_roll, Param::boresight_pitch, Param::boresight_yaw}) {
    for (double a : {0.02, 0.05, 0.1}) {
      char label[64];
      std::snprintf(label, sizeof label, "%s %+.2f deg", std::string(name(p)).c_str(), a);
      detection(label, p, a, 0.0, quick);
    }
  }
  detection("boresight_roll +0.10 deg over 300 s", Param::boresight_roll, 0.1, 300.0, quick);
  detection("boresight_pitch +0.10 deg over 300 s", Param::boresight_pitch, 0.1, 300.0, quick);

  // False alerts: independent sorties of 5 hours on two threads, returns decimated to 197 Hz
  // (1/51 of 10 kHz; not commensurate with the 200 Hz INS).
  const int sorties = std::max(1, static_cast<int>(std::lround(hours / 5.0)));
  const double per = hours / sorties;
  auto t0 = Clock::now();
  std::vector<std::future<RunStats>> jobs;
  std::vector<RunStats> done;
  for (int i = 0; i < sorties; ++i) {
    jobs.push_back(std::async(std::launch::async, [i, per] {
      sim::Scenario sc = nominal(197.0, 100 + static_cast<std::uint64_t>(i));
      sc.lines = racetrack(per);
      return run(sc, options_for(sc, kBoresight));
    }));
    if (jobs.size() == 2 || i + 1 == sorties) {
      for (auto& j : jobs) done.push_back(j.get());
      jobs.clear();
    }
  }
  double flight_s = 0;
  std::size_t returns = 0, updates = 0;
  int drift = 0, warning = 0;
  std::string which;
  for (const auto& st : done) {
    flight_s += st.flight_s;
    returns += st.returns;
    updates += st.updates;
    for (const auto& a : st.alerts) {
      if (a.level == ParamState::drift) {
        ++drift;
        which += "    " + a.message + "\n";
      }
      if (a.level == ParamState::warning) ++warning;
    }
  }
  std::printf("\nFalse alerts under nominal conditions: %.1f flight hours (%d sorties, %zu returns at 197 Hz, "
              "%zu window updates) in %.0f s\n  drift alerts: %d (%.3f per flight hour); warnings: %d (%.3f per "
              "flight hour)\n%s",
              flight_s / 3600.0, sorties, returns, updates, seconds_since(t0), drift, drift / (flight_s / 3600.0),
              warning, warning / (flight_s / 3600.0), which.c_str());
  std::printf("peak RSS %.0f MiB\n", bench::peak_rss_mib());
  return 0;
}
