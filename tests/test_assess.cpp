// calmon assess: the inverse georeferencing it (and the LAS reader) rests on, and its prediction
// against the monitor's actual sigma on simulated sorties over a sea it does not model (a
// short-crested travelling wind sea, time-correlated INS errors), with calmond's defaults.
#include "calmon/assess.hpp"
#include "calmon/config.hpp"
#include "calmon/sea.hpp"
#include "calmon/simulator.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <numbers>
#include <random>

namespace calmon {
namespace {

constexpr double kDeg = std::numbers::pi / 180.0;

// A calibration far from zero in every term that moves the beam or its origin.
ParamVector odd_calibration() {
  ParamVector x = ParamVector::Zero();
  x[index(Param::boresight_roll)] = 0.3 * kDeg;
  x[index(Param::boresight_pitch)] = -0.2 * kDeg;
  x[index(Param::boresight_yaw)] = 1.1 * kDeg;
  x[index(Param::lever_arm_x)] = 1.2;
  x[index(Param::lever_arm_y)] = -0.4;
  x[index(Param::lever_arm_z)] = 0.8;
  x[index(Param::range_bias)] = 0.05;
  x[index(Param::scan_azimuth_offset)] = 0.4 * kDeg;
  x[index(Param::nadir_angle_offset)] = -0.1 * kDeg;
  x[index(Param::time_latency)] = 0.003;
  return x;
}

sim::Scenario two_lines(double rate_hz) {
  sim::Scenario sc;
  sc.pulse_rate_hz = rate_hz;
  sc.ins = sim::InsErrors::pos_av_class();
  sc.sea = sim::SeaState::wind_sea(1.0);  // short-crested, travelling, directional
  sc.sea.direction_rad = 1.1;
  sc.seed = 5;
  sim::FlightLine a = sim::production_line(0.0, 150.0, 0.3);
  sim::FlightLine b = sim::production_line(150.0, 120.0, 0.3 + std::numbers::pi);
  b.start_north_m = 9000.0 * std::cos(0.3);
  b.start_east_m = 9000.0 * std::sin(0.3) + 300.0;
  b.roll.clear();  // level and calm: less to see
  b.pitch.clear();
  b.yaw.clear();
  sc.lines = {a, b};
  return sc;
}

TEST(Assess, RangeToTheLevelSurfaceGeolocatesOnItAndInvertsBack) {
  const sim::Scenario sc = two_lines(1000.0);
  const sim::SimulatedSortie s = sim::simulate(sc);
  const Trajectory traj(s.ins, 50'000'000);
  const PalmerScanner scanner(20.0 * kDeg);
  const ParamVector x = odd_calibration();
  const Geolocator geo(scanner, x);
  const double latency = x[index(Param::time_latency)];
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  int tried = 0;
  for (int i = 0; i < 300; ++i) {
    const auto t = traj.start_ns() + 2'000'000'000 +
                   static_cast<std::int64_t>(u(rng) * static_cast<double>(traj.end_ns() - traj.start_ns() - 4'000'000'000));
    const double az = (2.0 * u(rng) - 1.0) * std::numbers::pi;
    const auto pose = traj.pose_at(t + static_cast<std::int64_t>(latency * 1e9));
    ASSERT_TRUE(pose);
    const double h = -25.0 + 10.0 * u(rng);
    const auto range = range_to_level_surface(geo, *pose, az, h, latency);
    ASSERT_TRUE(range) << i;
    ++tried;
    // The estimator's own condition puts the return on the surface (Newton to 1e-7 m steps).
    ReturnSample r{t, *range, az, kFlagWaterSurface};
    const Observation obs = make_observation(r, *pose, latency, 0.0, 0.0, 0);
    Condition c;
    geo.condition(obs, SurfaceSegment{h, 0.0, 0.0}, ParamMask{}, c, false);
    EXPECT_LT(std::abs(c.misclosure_m), 1e-6);
    EXPECT_GT(*range, 300.0);  // 400-450 m altitude, 20 degree cone
    EXPECT_LT(*range, 600.0);
    // And back: the point it geolocates at gives the same range and angle (a guess 2 degrees off).
    const Eigen::Vector3d d_n = geo.offset(obs);
    const Eigen::Vector3d p_e = to_ecef(pose->position) + R_e_n(pose->position.latitude_rad, pose->position.longitude_rad) * d_n;
    const auto inv = invert_georeference(geo, *pose, from_ecef(p_e), az + 2.0 * kDeg, latency);
    ASSERT_TRUE(inv);
    EXPECT_NEAR(inv->range_m, *range, 1e-6);  // metres: the solve converges to 1e-7
    EXPECT_NEAR(wrap_pi(inv->scan_angle_rad - az), 0.0, 1e-9);
    EXPECT_LT(inv->miss_m, 1e-6);
  }
  EXPECT_EQ(tried, 300);
  // Pointing up: no surface.
  const auto pose = traj.pose_at(traj.start_ns() + 5'000'000'000);
  ASSERT_TRUE(pose);
  EXPECT_FALSE(range_to_level_surface(geo, *pose, 0.0, pose->position.height_m + 50.0, latency));
}

bool judged(ParamState s) { return s == ParamState::nominal || s == ParamState::warning || s == ParamState::drift; }

struct Actual {
  std::vector<std::int64_t> t;
  std::vector<ParamVector> sigma;
  std::vector<ParamMask> judged;
};

Actual run_monitor(const sim::Scenario& sc, const MonitorOptions& mo) {
  Monitor m(std::make_shared<PalmerScanner>(sc.nadir_angle_rad), mo);
  sim::SortieSimulator simu(sc);
  Actual a;
  auto take = [&](const std::vector<MonitorUpdate>& ups) {
    for (const auto& u : ups) {
      a.t.push_back(u.estimate.time_ns);
      a.sigma.push_back(u.estimate.sigma);
      ParamMask j{};
      for (int i = 0; i < kNumParams; ++i) j[static_cast<std::size_t>(i)] = judged(m.detector().status(static_cast<Param>(i)).state);
      a.judged.push_back(j);
    }
  };
  simu.play(1.0, [&](std::span<const InsSample> ins, std::span<const ReturnSample> ret, double) {
    for (const auto& x : ins) m.push_ins(x);
    for (const auto& x : ret) m.push_return(x);
    take(m.poll());
    return true;
  });
  take(m.finish());
  return a;
}

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v.empty() ? NAN : v[v.size() / 2];
}

// The check: the prediction within 20 % of the monitor's actual sigma, and the judged
// share of the sortie alike, on sorties over physics the prediction does not take from them:
// four sorties over a short-crested travelling wind sea (Hs 1 m, each its own waves) with
// time-correlated INS errors (the simulator's POS AV model, not the configuration's), against
// the prediction from the first sortie's trajectory with four realizations of a forecast of the
// same height and direction. One sea's yaw sigma differs from another's by up to 2x (measured),
// so the comparison is of the expectation: the sorties' mean against the realizations' median.
TEST(Assess, PredictsTheMonitorsSigmaWithinTwentyPercentOverATravellingSea) {
  const double rate = 2000.0;
  Config cfg = parse_config(default_config_text(), "<embedded default>");
  cfg.return_rate_hz = rate;
  const MonitorOptions mo = monitor_options(cfg);
  const std::vector<std::uint64_t> seeds = {5, 6, 7, 8};
  std::vector<Actual> actual;
  for (std::uint64_t seed : seeds) {
    sim::Scenario sc = two_lines(rate);
    sc.seed = seed;
    actual.push_back(run_monitor(sc, mo));
  }
  const sim::Scenario sc = two_lines(rate);
  const sim::SimulatedSortie s = sim::simulate(sc);
  const Trajectory traj(s.ins, mo.aligner.max_gap_ns);
  std::vector<AssessResult> runs;
  for (std::uint64_t r = 0; r < 4; ++r) {
    AssessOptions ao = assess_options(cfg);  // pulse rate, sensor noise and INS errors of calmond's defaults
    ASSERT_EQ(ao.pulse_rate_hz, rate);
    ao.scan_rate_hz = sc.scan_rate_hz;
    ao.surface_height_m = sc.sea_height_m;
    ao.roughness_m = 0.0;  // the wave field below carries the sea
    ao.seed = 100 + r;
    sim::SeaState forecast = sim::SeaState::wind_sea(1.0);
    forecast.direction_rad = sc.sea.direction_rad;
    const auto field = std::make_shared<sim::SeaSurface>(forecast, 1000 + r);
    ao.sea_elevation = [field](double n, double e, double t) { return field->elevation_m(n, e, t); };
    runs.push_back(assess_trajectory(traj, std::make_shared<PalmerScanner>(sc.nadir_angle_rad), mo, ao));
    EXPECT_EQ(runs.back().missed, 0u);
  }
  const AssessResult pred = combine_realizations(runs);
  ASSERT_EQ(pred.monitored.size(), 3u);
  ASSERT_GT(pred.rows.size(), 250u);
  for (Param p : pred.monitored) {
    const auto i = static_cast<std::size_t>(index(p));
    std::vector<double> pv;
    std::size_t pj = 0;
    for (const auto& row : pred.rows) {
      pj += row.judged[i];
      if (row.judged[i]) pv.push_back(row.sigma[index(p)]);
    }
    double a_sigma = 0.0, a_share = 0.0;
    for (const Actual& a : actual) {
      std::vector<double> av;
      std::size_t aj = 0;
      for (std::size_t k = 0; k < a.t.size(); ++k) {
        aj += a.judged[k][i];
        if (a.judged[k][i]) av.push_back(a.sigma[k][index(p)]);
      }
      ASSERT_GT(av.size(), 30u) << name(p);
      a_sigma += median(av) / double(actual.size());
      a_share += double(aj) / double(a.t.size()) / double(actual.size());
    }
    ASSERT_GT(pv.size(), 30u) << name(p);
    const double p_sigma = median(pv), p_share = double(pj) / double(pred.rows.size());
    std::printf("%-16s sigma when judged: predicted %.5f deg, sorties' mean %.5f deg (ratio %.3f); judged %.0f %% predicted, %.0f %% actual\n",
                std::string(name(p)).c_str(), p_sigma / kDeg, a_sigma / kDeg, p_sigma / a_sigma, 100 * p_share, 100 * a_share);
    EXPECT_NEAR(p_sigma / a_sigma, 1.0, 0.20) << name(p);  // the 20 %
    EXPECT_NEAR(p_share, a_share, 0.10) << name(p);        // the judged share within 10 points
  }
}

}  // namespace
}  // namespace calmon
