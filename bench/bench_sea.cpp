// The monitor over a real sea: short-crested travelling (and frozen) directional seas and the
// long-crested one, through a Monitor configured exactly as calmond's defaults. Production lines
// vary per seed: 400-450 m, 60-65 m/s, +-1.5-2 degree roll and pitch, any heading, any sea
// direction, POS AV-class INS (white and Gauss-Markov). Figures:
//   - fraction of the sortie in which roll and pitch are judged (15-minute lines);
//   - delay from a boresight step to drift, and drift on the other angles (cross-talk);
//   - sigma honesty: spread of the estimates over seeds / mean reported sigma;
//   - false drift, warning and blind alerts, and window restarts, over long no-change sorties.
//   bench_sea [--quick] [--hours H] [--only judged|steps|honesty|false]
#include "calmon/config.hpp"
#include "calmon/monitor.hpp"
#include "calmon/simulator.hpp"
#include "machine.hpp"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <functional>
#include <mutex>
#include <numbers>
#include <random>
#include <string>
#include <thread>
#include <vector>

using namespace calmon;

namespace {

constexpr double kDeg = std::numbers::pi / 180.0;
using Clock = std::chrono::steady_clock;

// Runs jobs on both cores.
void parallel(std::size_t n, const std::function<void(std::size_t)>& job) {
  std::atomic<std::size_t> next{0};
  auto worker = [&] {
    for (std::size_t i = next++; i < n; i = next++) job(i);
  };
  std::thread a(worker), b(worker);
  a.join();
  b.join();
}

struct Sea {
  std::string label;
  sim::SeaState state;
};

Sea directional(double hs, bool frozen = false, double spreading = 1.0) {
  sim::SeaState s = sim::SeaState::wind_sea(hs);
  s.spreading_s = spreading;
  s.frozen = frozen;
  char b[96];
  std::snprintf(b, sizeof b, "short-crested Hs %.1f m%s", hs, frozen ? " (frozen)" : "");
  return {b, s};
}
Sea long_crested(double hs) {
  char b[64];
  std::snprintf(b, sizeof b, "long-crested Hs %.1f m", hs);
  return {b, sim::SeaState::long_crested(hs, 40.0)};
}

// A production sortie of one line, varied by seed as the header says.
sim::Scenario sortie(const Sea& sea, double rate_hz, double duration_s, std::uint64_t seed, bool level = false) {
  std::mt19937_64 rng(seed * 7919 + 17);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  sim::Scenario sc;
  sc.pulse_rate_hz = rate_hz;
  sc.ins = sim::InsErrors::pos_av_class();
  sc.sea = sea.state;
  sc.sea.direction_rad = 2.0 * std::numbers::pi * u(rng);
  if (sea.state.significant_height_m <= 0) sc.surface_white_noise_m = 0.05;
  sc.seed = seed;
  sim::FlightLine l = sim::production_line(0.0, duration_s, 2.0 * std::numbers::pi * u(rng));
  l.altitude_m = 400.0 + 50.0 * u(rng);
  l.speed_mps = 60.0 + 5.0 * u(rng);
  const double amp = 0.75 + 0.25 * u(rng);
  for (auto* o : {&l.roll, &l.pitch}) {
    for (auto& c : *o) c.amplitude *= amp;
  }
  if (level) {
    l.roll.clear();
    l.pitch.clear();
    l.yaw.clear();
    l.heave.clear();
  }
  sc.lines = {l};
  return sc;
}

// calmond's defaults, but for the return rate that sizes the buffers.
MonitorOptions daemon_defaults(double rate_hz) {
  const Config cfg = parse_config(default_config_text(), "<embedded default>");
  MonitorOptions mo = monitor_options(cfg);
  mo.aligner.return_rate_hz = rate_hz;
  return mo;
}

struct Result {
  std::vector<Alert> alerts;
  std::size_t updates = 0, judged_roll = 0, judged_pitch = 0, judged_both = 0;
  std::size_t restarts = 0;
  WindowEstimate last;
  ParamVector truth_last = ParamVector::Zero();
  double flight_s = 0.0;
};

bool judged(ParamState s) { return s == ParamState::nominal || s == ParamState::warning || s == ParamState::drift; }

Result run(const sim::Scenario& sc, const MonitorOptions& mo, double stop_at_s = 1e12) {
  Monitor m(std::make_shared<PalmerScanner>(sc.nadir_angle_rad), mo);
  sim::SortieSimulator simu(sc);
  Result r;
  auto take = [&](std::vector<MonitorUpdate> ups) {
    for (auto& u : ups) {
      if (sim::sortie_time_s(sc, u.estimate.time_ns) > stop_at_s) continue;
      ++r.updates;
      const bool jr = judged(m.detector().status(Param::boresight_roll).state);
      const bool jp = judged(m.detector().status(Param::boresight_pitch).state);
      r.judged_roll += jr;
      r.judged_pitch += jp;
      r.judged_both += jr && jp;
      r.restarts += u.estimate.change_at_ns.has_value();
      r.alerts.insert(r.alerts.end(), u.alerts.begin(), u.alerts.end());
      r.last = std::move(u.estimate);
      r.truth_last = simu.truth_at(sim::sortie_time_s(sc, r.last.time_ns));
    }
  };
  simu.play(1.0, [&](std::span<const InsSample> ins, std::span<const ReturnSample> ret, double t) {
    for (const auto& x : ins) m.push_ins(x);
    for (const auto& x : ret) m.push_return(x);
    take(m.poll());
    return !(t > stop_at_s + 2.0);
  });
  take(m.finish());
  for (const auto& l : sc.lines) r.flight_s += std::min(l.duration_s, stop_at_s);
  return r;
}

double median(std::vector<double> v) {
  if (v.empty()) return NAN;
  std::sort(v.begin(), v.end());
  return v.size() % 2 ? v[v.size() / 2] : 0.5 * (v[v.size() / 2 - 1] + v[v.size() / 2]);
}

std::string seconds(double s) {
  char b[32];
  if (!std::isfinite(s)) return "not detected";
  std::snprintf(b, sizeof b, "%.0f s", s);
  return b;
}

// --- judged fraction ----------------------------------------------------------------------------

void judged_fraction(const std::vector<Sea>& seas, const std::vector<double>& rates, double duration_s, int seeds) {
  std::printf("\n### Fraction of the sortie judged (%.0f-minute lines, %d seed%s each, no calibration change)\n\n",
              duration_s / 60.0, seeds, seeds == 1 ? "" : "s");
  std::printf("| sea | rate | roll judged | pitch judged | sea roughness measured (Hs/4) | alerts (drift / warning / blind) | window restarts |\n");
  std::printf("| --- | --- | --- | --- | --- | --- | --- |\n");
  struct Job {
    std::size_t sea, rate;
    int seed;
  };
  std::vector<Job> jobs;
  for (std::size_t s = 0; s < seas.size(); ++s)
    for (std::size_t r = 0; r < rates.size(); ++r)
      for (int k = 0; k < seeds; ++k) jobs.push_back({s, r, k});
  std::vector<Result> res(jobs.size());
  parallel(jobs.size(), [&](std::size_t i) {
    const Job& j = jobs[i];
    res[i] = run(sortie(seas[j.sea], rates[j.rate], duration_s, 300 + static_cast<std::uint64_t>(j.seed)),
                 daemon_defaults(rates[j.rate]));
  });
  for (std::size_t s = 0; s < seas.size(); ++s) {
    for (std::size_t r = 0; r < rates.size(); ++r) {
      std::size_t upd = 0, jr = 0, jp = 0, restarts = 0;
      int drift = 0, warning = 0, blind = 0;
      double rough = 0.0;
      for (std::size_t i = 0; i < jobs.size(); ++i) {
        if (jobs[i].sea != s || jobs[i].rate != r) continue;
        upd += res[i].updates;
        jr += res[i].judged_roll;
        jp += res[i].judged_pitch;
        restarts += res[i].restarts;
        rough += res[i].last.roughness_m / seeds;
        for (const auto& a : res[i].alerts) {
          drift += a.level == ParamState::drift;
          warning += a.level == ParamState::warning;
          blind += a.level == ParamState::blind;
        }
      }
      std::printf("| %s | %.0f kHz | %.1f %% | %.1f %% | %.3f m (%.3f) | %d / %d / %d | %zu |\n", seas[s].label.c_str(),
                  rates[r] / 1000.0, 100.0 * static_cast<double>(jr) / static_cast<double>(upd),
                  100.0 * static_cast<double>(jp) / static_cast<double>(upd), rough,
                  seas[s].state.significant_height_m / 4.0, drift, warning, blind, restarts);
      std::fflush(stdout);
    }
  }
}

// --- detection delay ----------------------------------------------------------------------------

struct Change {
  Param param;
  double amount_deg;
  double ramp_s = 0.0;
};

void detection(const std::vector<Sea>& seas, const std::vector<Change>& changes, double rate_hz, int seeds,
               bool detect_changes = true) {
  constexpr double kStep = 150.0;
  std::printf("\n### Step to drift at %.0f kHz%s (step at %.0f s of a production line; median over %d seed%s; "
              "\"other in drift\": drift alerts on the other two angles after the step)\n\n",
              rate_hz / 1000.0, detect_changes ? "" : ", change detection off", kStep, seeds, seeds == 1 ? "" : "s");
  std::printf("| sea |");
  for (const auto& c : changes) {
    std::printf(" %s %+.2f deg%s |", std::string(name(c.param)).c_str(), c.amount_deg,
                c.ramp_s > 0 ? (" over " + std::to_string(static_cast<int>(c.ramp_s)) + " s").c_str() : "");
  }
  std::printf("\n| --- |");
  for (std::size_t i = 0; i < changes.size(); ++i) std::printf(" --- |");
  std::printf("\n");
  struct Job {
    std::size_t sea, change;
    int seed;
  };
  std::vector<Job> jobs;
  for (std::size_t s = 0; s < seas.size(); ++s)
    for (std::size_t c = 0; c < changes.size(); ++c)
      for (int k = 0; k < seeds; ++k) jobs.push_back({s, c, k});
  std::vector<double> delay(jobs.size(), INFINITY);
  std::vector<int> cross(jobs.size(), 0);
  parallel(jobs.size(), [&](std::size_t i) {
    const Job& j = jobs[i];
    const Change& c = changes[j.change];
    sim::Scenario sc = sortie(seas[j.sea], rate_hz, kStep + 180.0 + c.ramp_s, 500 + static_cast<std::uint64_t>(j.seed));
    sc.changes = {{c.param, kStep, c.amount_deg * kDeg, c.ramp_s}};
    MonitorOptions mo = daemon_defaults(rate_hz);
    mo.window.detect_changes = detect_changes;
    const Result r = run(sc, mo);
    for (const auto& a : r.alerts) {
      const double t = sim::sortie_time_s(sc, a.time_ns);
      if (t < kStep || a.level != ParamState::drift) continue;
      if (a.param == c.param) {
        delay[i] = std::min(delay[i], t - kStep);
      } else {
        ++cross[i];
      }
    }
  });
  for (std::size_t s = 0; s < seas.size(); ++s) {
    std::printf("| %s |", seas[s].label.c_str());
    for (std::size_t c = 0; c < changes.size(); ++c) {
      std::vector<double> d;
      int missed = 0, other = 0;
      for (std::size_t i = 0; i < jobs.size(); ++i) {
        if (jobs[i].sea != s || jobs[i].change != c) continue;
        if (std::isfinite(delay[i])) {
          d.push_back(delay[i]);
        } else {
          ++missed;
        }
        other += cross[i];
      }
      const std::string within = "not within " + std::to_string(180 + static_cast<int>(changes[c].ramp_s)) + " s";
      std::string cell = d.empty() ? within : seconds(median(d));
      if (!d.empty() && missed > 0) cell += " (" + std::to_string(missed) + " " + within + ")";
      if (other > 0) cell += ", other in drift " + std::to_string(other);
      std::printf(" %s |", cell.c_str());
    }
    std::printf("\n");
    std::fflush(stdout);
  }
}

// --- honesty ------------------------------------------------------------------------------------

void honesty(const std::vector<std::pair<Sea, bool>>& cases, double rate_hz, int seeds, double duration_s) {
  std::printf("\n### Sigma honesty at %g kHz: spread of the %.0f s window's estimates over %d seeds / mean reported "
              "sigma (1.00 is honest; a spread from %d seeds is known to +-%.0f %%)\n\n",
              rate_hz / 1000.0, duration_s, seeds, seeds, 100.0 / std::sqrt(2.0 * seeds));
  std::printf("| sea, line | roll | pitch | yaw | mean sigma roll / pitch / yaw deg | least-squares sigma too small by |\n");
  std::printf("| --- | --- | --- | --- | --- | --- |\n");
  std::uint64_t seed_base = static_cast<std::uint64_t>(rate_hz) * 7;
  for (const auto& [sea, level] : cases) {
    seed_base += 1000;  // independent draws per row
    std::vector<Result> res(static_cast<std::size_t>(seeds));
    parallel(res.size(), [&](std::size_t k) {
      MonitorOptions mo = daemon_defaults(rate_hz);
      mo.window.detect_changes = false;
      res[k] = run(sortie(sea, rate_hz, duration_s, seed_base + k, level), mo);
    });
    std::printf("| %s, %s |", sea.label.c_str(), level ? "straight level" : "production");
    double sig[3] = {0, 0, 0}, formal[3] = {0, 0, 0}, spread[3] = {0, 0, 0};
    for (int i = 0; i < 3; ++i) {
      double s1 = 0, s2 = 0;
      int finite = 0;
      for (const auto& r : res) {
        const double e = r.last.estimate[i] - r.truth_last[i];
        s1 += e;
        s2 += e * e;
        if (std::isfinite(r.last.sigma[i])) {
          sig[i] += r.last.sigma[i];
          formal[i] += r.last.sigma_formal[i];
          ++finite;
        }
      }
      const double mean = s1 / seeds;
      spread[i] = std::sqrt((s2 - seeds * mean * mean) / (seeds - 1));
      if (finite < seeds) {
        std::printf(" undetermined (%d of %d) |", seeds - finite, seeds);
        sig[i] = formal[i] = NAN;
        continue;
      }
      sig[i] /= seeds;
      formal[i] /= seeds;
      std::printf(" %.2f |", spread[i] / sig[i]);
    }
    std::printf(" %.4f / %.4f / %s | %.1f / %.1f / %s |\n", sig[0] / kDeg, sig[1] / kDeg,
                std::isfinite(sig[2]) ? (std::to_string(sig[2] / kDeg).substr(0, 6)).c_str() : "-",
                spread[0] / formal[0], spread[1] / formal[1],
                std::isfinite(formal[2]) ? (std::to_string(spread[2] / formal[2]).substr(0, 3)).c_str() : "-");
    std::fflush(stdout);
  }
}

// --- false alerts -------------------------------------------------------------------------------

void false_alerts(const Sea& sea, double hours, double rate_hz) {
  const double line_s = 900.0;
  const int n = std::max(1, static_cast<int>(std::lround(hours * 3600.0 / line_s)));
  std::vector<Result> res(static_cast<std::size_t>(n));
  const auto t0 = Clock::now();
  parallel(res.size(), [&](std::size_t k) {
    res[k] = run(sortie(sea, rate_hz, line_s, 2000 + k), daemon_defaults(rate_hz));
  });
  double flight_s = 0;
  int drift = 0, warning = 0, blind = 0;
  std::size_t restarts = 0;
  std::string which;
  for (const auto& r : res) {
    flight_s += r.flight_s;
    restarts += r.restarts;
    for (const auto& a : r.alerts) {
      drift += a.level == ParamState::drift;
      warning += a.level == ParamState::warning;
      blind += a.level == ParamState::blind;
      if (a.level == ParamState::drift || a.level == ParamState::warning || a.level == ParamState::blind) {
        which += "    " + a.message + "\n";
      }
    }
  }
  const double h = flight_s / 3600.0;
  std::printf("\n### False alerts, %s, %.0f Hz: %.1f flight hours (%d lines of 15 min, no calibration change, %.0f s)\n\n",
              sea.label.c_str(), rate_hz, h, n, std::chrono::duration<double>(Clock::now() - t0).count());
  std::printf("| drift | warning | blind | window restarts |\n| --- | --- | --- | --- |\n");
  std::printf("| %d (%.2f per 100 h) | %d (%.2f per 100 h) | %d | %zu (%.2f per hour) |\n", drift, 100.0 * drift / h, warning,
              100.0 * warning / h, blind, restarts, static_cast<double>(restarts) / h);
  if (!which.empty()) std::printf("\n%s", which.c_str());
  std::fflush(stdout);
}

}  // namespace

int main(int argc, char** argv) {
  bool quick = false;
  double hours = 100.0;
  std::string only;
  for (int i = 1; i < argc; ++i) {
    if (!std::strcmp(argv[i], "--quick")) quick = true;
    if (!std::strcmp(argv[i], "--hours") && i + 1 < argc) hours = std::atof(argv[++i]);
    if (!std::strcmp(argv[i], "--only") && i + 1 < argc) only = argv[++i];
  }
  auto section = [&](const char* s) { return only.empty() || only == s; };
  if (quick) hours = std::min(hours, 5.0);
  std::printf("calmon sea benchmark (%s)\nmachine: %s\n", quick ? "--quick" : "full", bench::machine_description().c_str());
  std::printf("Monitor on calmond's embedded default configuration; production lines 400-450 m, 60-65 m/s, +-1.5-2 deg roll and\n"
              "pitch, any heading and sea direction; POS AV-class INS (white + Gauss-Markov); short-crested seas: JONSWAP-PM,\n"
              "cos-2s spreading s = 1, travelling with deep-water dispersion unless frozen.\n");
  const auto t0 = Clock::now();

  const std::vector<Sea> seas = {directional(0.5), directional(1.0), directional(2.0), long_crested(1.0)};
  if (section("judged")) judged_fraction(seas, quick ? std::vector<double>{2000.0} : std::vector<double>{2000.0, 10'000.0}, quick ? 300.0 : 900.0, 1);

  const std::vector<Change> changes = {{Param::boresight_roll, 0.05},  {Param::boresight_pitch, 0.05},
                                       {Param::boresight_roll, 0.02},  {Param::boresight_pitch, 0.02},
                                       {Param::boresight_yaw, 0.1},    {Param::boresight_yaw, 0.2},
                                       {Param::boresight_roll, 0.1, 300.0}};
  const std::vector<Sea> step_seas = {directional(0.5), directional(1.0), directional(1.5), directional(1.5, true),
                                      long_crested(1.0)};
  if (section("steps")) {
  detection(step_seas, changes, 2000.0, quick ? 1 : 3);
  if (!quick) detection({directional(1.0), directional(1.5)}, changes, 10'000.0, 1);
  // What restarting the window at a detected change buys: the same steps without it.
  std::vector<Change> with_big = changes;
  with_big.push_back({Param::boresight_roll, 0.1});
  detection({directional(1.0), long_crested(1.0)}, with_big, 2000.0, quick ? 1 : 3, false);
  detection({directional(1.0), long_crested(1.0)}, {{Param::boresight_roll, 0.1}}, 2000.0, quick ? 1 : 3, true);
  }

  const Sea calm{"calm (0.05 m white surface noise)", sim::SeaState::calm()};
  if (section("honesty")) {
  honesty({{directional(0.5), false}, {directional(1.0), false}, {directional(2.0), false}, {directional(1.5, true), false},
           {long_crested(1.0), false}, {calm, false}, {calm, true}, {directional(1.0), true}},
          2000.0, quick ? 12 : 40, 180.0);
  if (!quick) honesty({{directional(1.0), false}}, 10'000.0, 20, 120.0);
  honesty({{directional(1.0), false}}, 500.0, quick ? 12 : 40, 180.0);
  }

  if (section("false")) false_alerts(directional(1.0), hours, 500.0);
  std::printf("\ntotal %.0f s; peak RSS %.0f MiB\n", std::chrono::duration<double>(Clock::now() - t0).count(), bench::peak_rss_mib());
  return 0;
}
