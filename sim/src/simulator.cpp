#include "calmon/simulator.hpp"

#include "calmon/geodesy.hpp"
#include "calmon/rotation.hpp"
#include "calmon/sensor_model.hpp"

#include <algorithm>
#include <cmath>
#include <numbers>

namespace calmon::sim {
namespace {

constexpr double kGravity = 9.80665;
constexpr double kTwoPi = 2.0 * std::numbers::pi;

double sum(const std::vector<Oscillation>& o, double t) {
  double v = 0.0;
  for (const auto& c : o) v += c.amplitude * std::sin(kTwoPi * t / c.period_s + c.phase_rad);
  return v;
}

struct TruePose {
  Eigen::Vector3d ned;  // north, east in the sortie tangent frame; down = -height above sea
  double height_m;      // ellipsoidal
  double roll, pitch, heading;
};

TruePose true_pose(const Scenario& sc, const FlightLine& l, double t) {
  const double tau = t - l.start_s;
  const double chi = l.course_rad + l.turn_rate_radps * tau;
  TruePose p{};
  double n = l.start_north_m, e = l.start_east_m;
  if (std::abs(l.turn_rate_radps) < 1e-12) {
    n += l.speed_mps * tau * std::cos(l.course_rad);
    e += l.speed_mps * tau * std::sin(l.course_rad);
  } else {
    const double r = l.speed_mps / l.turn_rate_radps;
    n += r * (std::sin(chi) - std::sin(l.course_rad));
    e -= r * (std::cos(chi) - std::cos(l.course_rad));
  }
  p.height_m = sc.sea_height_m + l.altitude_m + sum(l.heave, t);
  p.ned = {n, e, -(p.height_m - sc.sea_height_m)};
  p.roll = l.roll_rad + std::atan(l.speed_mps * l.turn_rate_radps / kGravity) + sum(l.roll, t);
  p.pitch = l.pitch_rad + sum(l.pitch, t);
  p.heading = wrap_pi(chi + sum(l.yaw, t));
  return p;
}

// First-order Gauss-Markov process per axis, stationary from the start, advanced over the real
// time between samples (between flight lines too: the INS keeps running while no line is flown).
struct Markov3 {
  Eigen::Vector3d state = Eigen::Vector3d::Zero();
  Eigen::Vector3d sigma = Eigen::Vector3d::Zero();
  double tau_s = 1.0;
  double last_t = 0.0;
  bool started = false;
  void init(const Eigen::Vector3d& s, double tau, std::mt19937_64& rng) {
    sigma = s;
    tau_s = tau;
    std::normal_distribution<double> n01;
    for (int i = 0; i < 3; ++i) state[i] = sigma[i] * n01(rng);
  }
  const Eigen::Vector3d& step(double t, std::mt19937_64& rng) {
    std::normal_distribution<double> n01;
    const double phi = started ? std::exp(-std::abs(t - last_t) / tau_s) : 1.0;
    started = true;
    last_t = t;
    const double q = std::sqrt(std::max(1.0 - phi * phi, 0.0));
    for (int i = 0; i < 3; ++i) state[i] = phi * state[i] + q * sigma[i] * n01(rng);
    return state;
  }
};

}  // namespace

InsErrors InsErrors::pos_av_class() {
  InsErrors e;
  const double deg = std::numbers::pi / 180.0;
  // Most of an integrated solution's error is slow; a small white part remains.
  e.white_attitude_rad = Eigen::Vector3d(0.0008, 0.0008, 0.0015) * deg;
  e.markov_attitude_rad = Eigen::Vector3d(0.0024, 0.0024, 0.0048) * deg;
  e.markov_attitude_tau_s = 60.0;
  e.white_position_m = {0.01, 0.01, 0.02};
  e.markov_position_m = {0.049, 0.049, 0.098};
  e.markov_position_tau_s = 300.0;
  return e;
}

InsErrors InsErrors::pos_av_white() {
  const InsErrors c = pos_av_class();
  InsErrors e;
  e.white_attitude_rad = c.total_attitude_rad();
  e.white_position_m = c.total_position_m();
  return e;
}

Eigen::Vector3d InsErrors::total_attitude_rad() const {
  return (white_attitude_rad.array().square() + markov_attitude_rad.array().square()).sqrt();
}
Eigen::Vector3d InsErrors::total_position_m() const {
  return (white_position_m.array().square() + markov_position_m.array().square()).sqrt();
}

struct SortieSimulator::Impl {
  Scenario sc;
  LocalTangentFrame frame;
  PalmerScanner scanner;
  MultibeamFan fan;
  // One random stream per sensor, so that the data do not depend on how a sortie is chunked.
  std::mt19937_64 ins_rng;
  std::mt19937_64 laser_rng;
  Markov3 att_markov, pos_markov;
  std::size_t line = 0;
  std::int64_t ins_index = 0;    // next INS epoch of the current line
  std::int64_t pulse_index = 0;  // next pulse of the current line
  bool line_started = false;
  SeaSurface sea;
  std::optional<SoundSpeedProfile> svp;  // a sonar's layered water column
  std::vector<std::pair<double, SoundSpeedProfile>> later_svp;  // and its later ones, by start time
  const SoundSpeedProfile& column_at(double t) const {
    const SoundSpeedProfile* c = &*svp;
    for (const auto& [from_s, p] : later_svp) {
      if (t >= from_s) c = &p;
    }
    return *c;
  }

  explicit Impl(Scenario s)
      : sc(std::move(s)),
        frame(sc.origin),
        scanner(sc.nadir_angle_rad),
        ins_rng(sc.seed),
        laser_rng(sc.seed ^ 0x9e3779b97f4a7c15ULL),
        sea(sc.sea, sc.seed) {
    if (sc.sonar.enabled && !sc.sonar.svp.empty()) {
      svp.emplace(sc.sonar.svp);
      for (const auto& l : sc.sonar.later_svp) later_svp.emplace_back(l.from_s, SoundSpeedProfile(l.svp));
      std::sort(later_svp.begin(), later_svp.end(), [](const auto& a, const auto& b) { return a.first < b.first; });
    }
    att_markov.init(sc.ins.markov_attitude_rad, sc.ins.markov_attitude_tau_s, ins_rng);
    pos_markov.init(sc.ins.markov_position_m, sc.ins.markov_position_tau_s, ins_rng);
  }

  double wave(double n, double e, double t) const { return sea.elevation_m(n, e, t); }

  ParamVector truth_at(double t) const {
    ParamVector x = sc.truth;
    for (const auto& c : sc.changes) {
      if (t < c.start_s) continue;
      const double f = c.ramp_s > 0 ? std::min(1.0, (t - c.start_s) / c.ramp_s) : 1.0;
      x[index(c.param)] += f * c.amount;
    }
    return x;
  }

  std::int64_t to_ns(double t) const {
    return sc.start_time_ns + static_cast<std::int64_t>(std::llround(t * 1e9));
  }

  GeodeticPoint geodetic(const TruePose& p) const {
    GeodeticPoint g = frame.geodetic_of({p.ned.x(), p.ned.y(), 0.0});
    g.height_m = p.height_m;
    return g;
  }

  InsSample ins_sample(const FlightLine& l, double t) {
    const TruePose p = true_pose(sc, l, t);
    std::normal_distribution<double> n01;
    std::mt19937_64& rng = ins_rng;
    const Eigen::Vector3d& am = att_markov.step(t, rng);
    const Eigen::Vector3d& pm = pos_markov.step(t, rng);
    InsSample s;
    s.time_ns = to_ns(t);
    Eigen::Vector3d dpos;
    for (int i = 0; i < 3; ++i) dpos[i] = pm[i] + sc.ins.white_position_m[i] * n01(rng);
    TruePose m = p;
    m.ned.x() += dpos.x();
    m.ned.y() += dpos.y();
    m.height_m -= dpos.z();
    s.position = geodetic(m);
    s.roll_rad = p.roll + am[0] + sc.ins.white_attitude_rad[0] * n01(rng);
    s.pitch_rad = p.pitch + am[1] + sc.ins.white_attitude_rad[1] * n01(rng);
    s.heading_rad = wrap_pi(p.heading + am[2] + sc.ins.white_attitude_rad[2] * n01(rng));
    s.sigma_attitude_rad = sc.ins.total_attitude_rad();
    s.sigma_position_m = sc.ins.total_position_m();
    return s;
  }

  // One laser pulse at reported time t; false if the beam misses the surface.
  bool pulse(const FlightLine& l, double t, std::int64_t k, ReturnSample& out, bool& is_outlier, double& twtt_out) {
    const ParamVector x = truth_at(t);
    const double t_true = t + x[index(Param::time_latency)];
    const TruePose p = true_pose(sc, l, t_true);
    const Eigen::Matrix3d R_n_b = euler_zyx(p.roll, p.pitch, p.heading);
    const Eigen::Matrix3d R_b_s = euler_zyx(x[index(Param::boresight_roll)],
                                            x[index(Param::boresight_pitch)],
                                            x[index(Param::boresight_yaw)]);
    const Eigen::Matrix3d R_b_v = euler_zyx(x[index(Param::ins_vessel_roll)],
                                            x[index(Param::ins_vessel_pitch)],
                                            x[index(Param::ins_vessel_yaw)]);
    const Eigen::Vector3d lever_v(x[index(Param::lever_arm_x)], x[index(Param::lever_arm_y)],
                                  x[index(Param::lever_arm_z)]);
    const bool sonar = sc.sonar.enabled;
    double az_true = 0.0;
    Beam b;
    if (sonar) {
      const int beam = static_cast<int>(k % sc.sonar.beams);
      az_true = sc.sonar.beams > 1 ? -sc.sonar.swath_half_angle_rad +
                                         2.0 * sc.sonar.swath_half_angle_rad * beam / (sc.sonar.beams - 1)
                                   : 0.0;
      b = fan.beam(az_true, 0.0, 0.0);
    } else {
      az_true = wrap_pi(kTwoPi * sc.scan_rate_hz * static_cast<double>(k) / sc.pulse_rate_hz);
      b = scanner.beam(az_true, 0.0, x[index(Param::nadir_angle_offset)]);
    }
    const double floor_h = sc.sea_height_m - sc.sonar.water_depth_m;
    const GeodeticPoint g = geodetic(p);
    const Eigen::Matrix3d Ren = R_e_n(g.latitude_rad, g.longitude_rad);
    const Eigen::Vector3d origin_n = R_n_b * (R_b_v * lever_v);
    const Eigen::Vector3d dir_n = R_n_b * (R_b_s * b.u_s);
    if (dir_n.z() <= 0.05) return false;
    const Eigen::Vector3d origin_e = to_ecef(g) + Ren * origin_n;
    const Eigen::Vector3d dir_e = Ren * dir_n;
    // Newton on h(origin + s dir) = sea + wave, with dh/ds ~ -dir_D.
    double s = (g.height_m - origin_n.z() - (sonar ? floor_h : sc.sea_height_m)) / dir_n.z();
    for (int it = 0; it < 6; ++it) {
      const GeodeticPoint q = from_ecef(origin_e + s * dir_e);
      const double n = p.ned.x() + origin_n.x() + s * dir_n.x();
      const double e = p.ned.y() + origin_n.y() + s * dir_n.y();
      const double f = q.height_m - (sonar ? floor_h : sc.sea_height_m + wave(n, e, t_true));
      s += f / dir_n.z();
      if (std::abs(f) < 1e-6) break;
    }
    std::mt19937_64& rng = laser_rng;
    std::normal_distribution<double> n01;
    std::uniform_real_distribution<double> u01(0.0, 1.0);
    if (sonar && svp) {
      // Refracted: the ray from the transducer through the layered column to the floor (its
      // depth below the water line found so that the end point's ellipsoidal height is the
      // floor's, curvature included), its one-way time doubled.
      const double roughness = sc.surface_white_noise_m * n01(rng);
      const double z_t = (sc.sea_height_m - g.height_m) + origin_n.z();
      const double launch = std::acos(std::clamp(dir_n.z(), -1.0, 1.0));
      Eigen::Vector2d horiz(dir_n.x(), dir_n.y());
      horiz = horiz.norm() > 1e-12 ? Eigen::Vector2d(horiz.normalized()) : Eigen::Vector2d(1.0, 0.0);
      double depth = sc.sonar.water_depth_m + roughness;
      const SoundSpeedProfile& column = column_at(t);
      std::optional<RayPoint> ray;
      for (int it = 0; it < 4; ++it) {
        ray = column.trace_to_depth(z_t, launch, depth);
        if (!ray) return false;
        const Eigen::Vector3d end_n = origin_n + Eigen::Vector3d(ray->horizontal_m * horiz.x(), ray->horizontal_m * horiz.y(),
                                                                 depth - z_t);
        const double h = from_ecef(to_ecef(g) + Ren * end_n).height_m;
        depth += h - (floor_h - roughness);
      }
      out.time_ns = to_ns(t);
      out.range_m = 0.0;
      twtt_out = 2.0 * ray->time_s + 2.0 * sc.sigma_range_m / column.speed_at(z_t) * n01(rng);
      out.scan_angle_rad = az_true - x[index(Param::scan_azimuth_offset)] + sc.sigma_scan_angle_rad * n01(rng);
      out.flags = kFlagWaterSurface;
      is_outlier = false;
      return true;
    }
    double range = s + sc.surface_white_noise_m * n01(rng) / dir_n.z();
    out.flags = kFlagWaterSurface;
    is_outlier = sc.outlier_fraction > 0 && u01(rng) < sc.outlier_fraction;
    if (is_outlier) {
      // Birds, spray, fog and ships return above the surface; volume backscatter below.
      range = u01(rng) < 0.7 ? range - (5.0 + 95.0 * u01(rng)) : range + 0.5 + 4.5 * u01(rng);
      range = std::max(range, 1.0);
      if (u01(rng) < 0.2) out.flags = 0;
    }
    out.time_ns = to_ns(t);
    out.range_m = range - x[index(Param::range_bias)] + sc.sigma_range_m * n01(rng);
    out.scan_angle_rad = wrap_pi(az_true - x[index(Param::scan_azimuth_offset)] +
                                 sc.sigma_scan_angle_rad * n01(rng));
    return true;
  }

  // Reported time of pulse k of a line (a sonar's beams share their ping's time).
  double pulse_time(const FlightLine& l, std::int64_t k) const {
    if (sc.sonar.enabled) {
      return l.start_s + static_cast<double>(k / sc.sonar.beams) / sc.sonar.ping_rate_hz;
    }
    return l.start_s + static_cast<double>(k) / sc.pulse_rate_hz;
  }

  bool advance(double until, std::vector<InsSample>& ins, std::vector<ReturnSample>& returns,
               std::vector<bool>* outlier, std::vector<double>* twtt_s) {
    while (line < sc.lines.size()) {
      const FlightLine& l = sc.lines[line];
      const double ins_t0 = l.start_s - sc.ins_margin_s;
      const double ins_t1 = l.start_s + l.duration_s + sc.ins_margin_s;
      const double dt_ins = 1.0 / sc.ins_rate_hz;
      // Pulses are produced only once the INS is ahead of them by the margin, so that each
      // stream comes out in time order.
      for (;;) {
        const double t = ins_t0 + static_cast<double>(ins_index) * dt_ins;
        if (t > ins_t1 || t >= until) break;
        ins.push_back(ins_sample(l, t));
        ++ins_index;
      }
      const double ins_done = std::min(until, ins_t1);
      for (;;) {
        const double t = pulse_time(l, pulse_index);
        if (t >= l.start_s + l.duration_s || t >= ins_done - 0.5 * sc.ins_margin_s) break;
        ReturnSample r;
        bool is_outlier = false;
        double twtt = 0.0;
        if (pulse(l, t, pulse_index, r, is_outlier, twtt)) {
          returns.push_back(r);
          if (outlier) outlier->push_back(is_outlier);
          if (twtt_s && svp) twtt_s->push_back(twtt);
        }
        ++pulse_index;
      }
      const double t_next_ins = ins_t0 + static_cast<double>(ins_index) * dt_ins;
      if (t_next_ins > ins_t1 && pulse_time(l, pulse_index) >= l.start_s + l.duration_s) {
        ++line;
        ins_index = pulse_index = 0;
        continue;
      }
      return true;
    }
    return false;
  }

  double duration() const {
    double d = 0.0;
    for (const auto& l : sc.lines) d = std::max(d, l.start_s + l.duration_s + sc.ins_margin_s);
    return d;
  }
};

SortieSimulator::SortieSimulator(Scenario scenario)
    : impl_(std::make_unique<Impl>(std::move(scenario))) {}
SortieSimulator::~SortieSimulator() = default;

void SortieSimulator::play(
    double step_s, const std::function<bool(std::span<const InsSample>, std::span<const ReturnSample>, double)>& step) {
  std::vector<InsSample> ins;
  std::vector<ReturnSample> ret;
  for (double t = step_s;; t += step_s) {
    ins.clear();
    ret.clear();
    const bool more = advance(t, ins, ret);
    if (!step(ins, ret, t) || !more) return;
  }
}

bool SortieSimulator::advance(double until_s, std::vector<InsSample>& ins,
                              std::vector<ReturnSample>& returns, std::vector<bool>* outlier,
                              std::vector<double>* twtt_s) {
  return impl_->advance(until_s, ins, returns, outlier, twtt_s);
}
double SortieSimulator::duration_s() const { return impl_->duration(); }
const Scenario& SortieSimulator::scenario() const { return impl_->sc; }
ParamVector SortieSimulator::truth_at(double t_s) const { return impl_->truth_at(t_s); }

SimulatedSortie simulate(const Scenario& scenario) {
  SortieSimulator sim(scenario);
  SimulatedSortie out;
  sim.advance(sim.duration_s() + 1.0, out.ins, out.returns, &out.outlier, &out.twtt_s);
  return out;
}

double sortie_time_s(const Scenario& scenario, std::int64_t time_ns) {
  return static_cast<double>(time_ns - scenario.start_time_ns) * 1e-9;
}

}  // namespace calmon::sim
