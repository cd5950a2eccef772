// calmon-publish: INS solutions and return batches over DDS, from the simulator or from replay
// files, in real time or faster.
//   calmon-publish sim --scenario production --duration-s 300 --step boresight_roll=0.05@150 --speed 5
//   calmon-publish replay --ins ins.csv --returns returns.csv --speed 1
#include "calmon/config.hpp"
#include "calmon/las.hpp"
#include "calmon/replay.hpp"
#include "calmon/simulator.hpp"
#include "progress.hpp"
#include "calmon/transport/bus.hpp"
#include "sea_options.hpp"

#include <CLI/CLI.hpp>

#include <chrono>
#include <cmath>
#include <iostream>
#include <optional>
#include <numbers>
#include <random>
#include <thread>

using namespace calmon;

namespace {

struct Args {
  double hostile_fraction = 0.0;  // samples replaced by invalid ones (NaN, out of range, time backwards)
  std::uint32_t domain = 0;
  std::string prefix = "calmon";
  std::string sensor = "lidar0";
  std::string ins_id = "ins0";
  double speed = 1.0;  // 0: as fast as the transport takes it
  double batch_s = 0.01;
  double wait_s = 10.0;
};

// Publishes time-ordered streams, pacing sensor time against the wall clock.
class Pacer {
 public:
  Pacer(const Args& a, transport::Participant& p, const transport::TransportOptions& o)
      : a_(a), pub_(p, o, a.sensor, transport::Stream::returns), ins_pub_(p, o, a.ins_id, transport::Stream::ins) {}
  bool wait() { return pub_.wait_for_subscriber(a_.wait_s) && ins_pub_.wait_for_subscriber(a_.wait_s); }
  void feed(const std::vector<InsSample>& ins, const std::vector<ReturnSample>& ret, tools::Progress* progress = nullptr) {
    std::size_t i = 0, r = 0;
    std::vector<ReturnSample> batch;
    while (i < ins.size() || r < ret.size()) {
      const std::int64_t t_ins = i < ins.size() ? ins[i].time_ns : INT64_MAX;
      const std::int64_t t_ret = r < ret.size() ? ret[r].time_ns : INT64_MAX;
      const std::int64_t t = std::min(t_ins, t_ret);
      pace(t);
      if (t_ins <= t_ret) {
        publish_ins(ins[i++]);
      } else {
        batch.clear();
        const std::int64_t end = t + static_cast<std::int64_t>(a_.batch_s * 1e9);
        while (r < ret.size() && ret[r].time_ns < end && batch.size() < 50'000) batch.push_back(ret[r++]);
        // INS up to the batch's end goes first, as a real INS stream runs ahead of the laser.
        while (i < ins.size() && ins[i].time_ns < end) publish_ins(ins[i++]);
        if (a_.hostile_fraction > 0) {
          for (auto& x : batch) {
            if (u_(rng_) < a_.hostile_fraction) x.range_m = u_(rng_) < 0.5 ? std::nan("") : -5.0;
          }
        }
        pub_.publish(batch.front().time_ns, batch);
        sent_ += batch.size();
        if (progress != nullptr) progress->update(static_cast<double>(r));
      }
    }
  }
  std::size_t sent() const { return sent_; }

 private:
  void publish_ins(InsSample s) {
    if (a_.hostile_fraction > 0 && u_(rng_) < a_.hostile_fraction) {
      if (u_(rng_) < 0.5) {
        s.position.latitude_rad = std::nan("");
      } else {
        s.time_ns -= 10'000'000'000;  // ten seconds back in time
      }
      ++hostile_;
    }
    ins_pub_.publish(s);
  }
  void pace(std::int64_t t) {
    if (a_.speed <= 0) return;
    if (!started_) {
      started_ = true;
      t0_ = t;
      wall0_ = std::chrono::steady_clock::now();
      return;
    }
    const auto due = wall0_ + std::chrono::nanoseconds(static_cast<std::int64_t>(static_cast<double>(t - t0_) / a_.speed));
    std::this_thread::sleep_until(due);
  }
  const Args& a_;
  transport::SensorPublisher pub_, ins_pub_;
  bool started_ = false;
  std::int64_t t0_ = 0;
  std::chrono::steady_clock::time_point wall0_;
  std::size_t sent_ = 0;
  std::size_t hostile_ = 0;
  std::mt19937_64 rng_{42};
  std::uniform_real_distribution<double> u_{0.0, 1.0};
};

transport::TransportOptions topts(const Args& a) {
  transport::TransportOptions o;
  o.domain_id = a.domain;
  o.topics = transport::TopicNames::with_prefix(a.prefix);
  return o;
}

std::pair<Param, double> param_value(const std::string& s) {
  const auto eq = s.find('=');
  const auto p = param_from_name(s.substr(0, eq));
  if (eq == std::string::npos || !p) throw CLI::ValidationError("--step", "expected PARAMETER=AMOUNT@TIME_S, got '" + s + "'");
  return {*p, from_display(*p, std::stod(s.substr(eq + 1)))};
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"calmon-publish: INS and laser returns over DDS, simulated or replayed"};
  app.set_version_flag("--version", std::string("calmon-publish ") + CALMON_VERSION);
  app.option_defaults()->always_capture_default();
  Args a;
  app.add_option("--domain", a.domain, "DDS domain id");
  app.add_option("--topic-prefix", a.prefix, "Topic prefix");
  app.add_option("--sensor-id", a.sensor, "Lidar sensor id (key of the returns)");
  app.add_option("--ins-id", a.ins_id, "INS id");
  app.add_option("--speed", a.speed, "Sensor seconds per wall second (0: as fast as possible)");
  app.add_option("--batch-s", a.batch_s, "Returns per batch, in seconds of data");
  app.add_option("--wait-s", a.wait_s, "How long to wait for a subscriber before giving up");
  app.add_option("--hostile-fraction", a.hostile_fraction, "Fraction of samples replaced by invalid ones (tests)")
      ->check(CLI::Range(0.0, 1.0));
  app.require_subcommand(1);

  CLI::App* sim = app.add_subcommand("sim", "A simulated sortie");
  std::string scenario = "production";
  double duration = 300.0, rate = 10'000.0;
  tools::SeaArgs sea;
  std::uint64_t seed = 1;
  std::vector<std::string> steps;
  sim->add_option("--scenario", scenario,
                  "production (reciprocal lines), seed-four-lines, or a multibeam sonar: multibeam-transects, seed-multibeam")
      ->check(CLI::IsMember({"production", "seed-four-lines", "multibeam-transects", "seed-multibeam"}));
  sim->add_option("--duration-s", duration, "Sortie length");
  sim->add_option("--pulse-rate-hz", rate, "Laser pulse rate");
  tools::add_sea_options(*sim, sea);
  sim->add_option("--seed", seed, "Random seed");
  sim->add_option("--step", steps, "Calibration step in flight, PARAMETER=AMOUNT@TIME_S (degrees, metres, seconds)");
  double from_s = 0.0, to_s = 1e12;
  std::vector<double> outage;
  sim->add_option("--ins-outage-s", outage, "The INS falls silent between these two sortie times (tests)")
      ->expected(2);
  sim->add_option("--from-s", from_s, "Publish the sortie from this time on (a restarted publisher)");
  sim->add_option("--to-s", to_s, "Stop publishing at this sortie time");

  CLI::App* rep = app.add_subcommand("replay", "Replay files (CONVENTIONS.md)");
  std::string ins_file, sbet_file, ret_file, config_file;
  rep->add_option("--ins", ins_file, "ins.csv")->check(CLI::ExistingFile);
  rep->add_option("--sbet", sbet_file, "SBET trajectory instead of ins.csv")->check(CLI::ExistingFile);
  std::optional<int> gps_week;
  rep->add_option("--gps-week", gps_week, "GPS week of the SBET's time of week (added to ins.sbet_time_offset_s)")
      ->check(CLI::Range(0, 14000));
  std::string pings_file, las_file, smrmsg_file;
  rep->add_option("--smrmsg", smrmsg_file, "The SBET's smrmsg: per-epoch INS sigmas")->check(CLI::ExistingFile);
  std::optional<int> las_epsg;
  double las_height_offset_m = 0.0;
  rep->add_option("--returns", ret_file, "returns.csv")->check(CLI::ExistingFile);
  rep->add_option("--las", las_file, "Georeferenced points (LAS 1.2-1.4, formats 1/3/6) instead of returns.csv")
      ->check(CLI::ExistingFile);
  rep->add_option("--las-epsg", las_epsg, "The LAS file's CRS as an EPSG code, when it names none");
  rep->add_option("--las-height-offset-m", las_height_offset_m, "Added to the LAS heights to make them ellipsoidal");
  rep->add_option("--pings", pings_file, "pings.csv (multibeam, one-way ranges) instead of returns.csv")
      ->check(CLI::ExistingFile);
  rep->add_option("--config", config_file, "calmon.toml for INS sigma defaults and the SBET time offset")
      ->check(CLI::ExistingFile);
  CLI11_PARSE(app, argc, argv);

  try {
    transport::Participant participant(a.domain);
    const auto o = topts(a);
    Pacer pacer(a, participant, o);
    std::vector<InsSample> ins;
    std::vector<ReturnSample> ret;
    if (*sim) {
      sim::Scenario sc;
      if (scenario == "seed-four-lines") {
        sc = sim::seed_four_lines(rate);
      } else if (scenario == "multibeam-transects") {
        sc = sim::multibeam_transects();
      } else if (scenario == "seed-multibeam") {
        sc = sim::seed_multibeam();
      } else {
        sc.pulse_rate_hz = rate;
        sc.ins = sim::InsErrors::pos_av_class();
        sc.sea = tools::sea_state(sea);
        sc.lines = {sim::production_line(0.0, duration, 0.3)};
      }
      sc.seed = seed;
      for (const auto& s : steps) {
        const auto at = s.find('@');
        if (at == std::string::npos) throw CLI::ValidationError("--step", "expected PARAMETER=AMOUNT@TIME_S");
        const auto [p, v] = param_value(s.substr(0, at));
        sc.changes.push_back({p, std::stod(s.substr(at + 1)), v, 0.0});
      }
      if (!pacer.wait()) {
        std::cerr << "calmon-publish: no subscriber within " << a.wait_s << " s\n";
        return 3;
      }
      sim::SortieSimulator simulator(sc);
      std::cout << "calmon-publish: simulated sortie of " << simulator.duration_s() << " s at " << rate << " Hz, speed "
                << a.speed << "x" << std::endl;
      const std::int64_t from_ns = sc.start_time_ns + static_cast<std::int64_t>(from_s * 1e9);
      for (double t = 1.0; t <= to_s + 1.0; t += 1.0) {  // one second of data at a time: memory stays flat
        ins.clear();
        ret.clear();
        const bool more = simulator.advance(std::min(t, to_s), ins, ret);
        std::erase_if(ins, [&](const InsSample& x) {
          const double ts = sim::sortie_time_s(sc, x.time_ns);
          return x.time_ns < from_ns || (outage.size() == 2 && ts >= outage[0] && ts < outage[1]);
        });
        std::erase_if(ret, [&](const ReturnSample& x) { return x.time_ns < from_ns; });
        pacer.feed(ins, ret);
        if (!more || t >= to_s) break;
      }
    } else {
      const Config cfg = config_file.empty() ? parse_config(default_config_text(), "<embedded default>") : load_config(config_file);
      const InsDefaults d{cfg.ins_sigma_attitude_rad, cfg.ins_sigma_position_m};
      ins = sbet_file.empty() ? read_ins_csv(ins_file, d) : read_sbet(sbet_file, sbet_offset_ns(cfg.sbet_time_offset_s, gps_week), d);
      if (!smrmsg_file.empty()) apply_ins_sigmas(ins, read_smrmsg(smrmsg_file, sbet_offset_ns(cfg.sbet_time_offset_s, gps_week)));
      if (int(!ret_file.empty()) + int(!pings_file.empty()) + int(!las_file.empty()) != 1) {
        std::cerr << "calmon-publish replay: give exactly one of --returns, --pings and --las\n";
        return 2;
      }
      if (!las_file.empty()) {
        LasOptions lo;
        lo.gps_week = gps_week;
        lo.epsg = las_epsg;
        lo.height_offset_m = las_height_offset_m;
        const Trajectory traj(ins, static_cast<std::int64_t>(std::llround(cfg.ins_max_gap_s * 1e9)));
        LasConversion c = las_returns(las_file, traj, cfg, lo);
        if (c.outside_trajectory + c.not_inverted > 0) {
          std::cerr << "calmon-publish replay: " << las_file << ": " << c.outside_trajectory << " points outside the trajectory and "
                    << c.not_inverted << " not reproduced by the installed calibration were left out\n";
        }
        ret = std::move(c.returns);
      } else if (pings_file.empty()) {
        ret = read_returns_csv(ret_file);
      } else {
        PingsFile pf = read_pings_csv(pings_file);
        if (!pf.twtt_s.empty()) {
          std::cerr << "calmon-publish replay: " << pings_file
                    << " gives two-way travel times; the daemon takes one-way ranges (refract them with calmon calibrate --svp)\n";
          return 2;
        }
        ret = std::move(pf.beams);
      }
      std::sort(ins.begin(), ins.end(), [](const InsSample& x, const InsSample& y) { return x.time_ns < y.time_ns; });
      std::sort(ret.begin(), ret.end(), [](const ReturnSample& x, const ReturnSample& y) { return x.time_ns < y.time_ns; });
      if (!pacer.wait()) {
        std::cerr << "calmon-publish: no subscriber within " << a.wait_s << " s\n";
        return 3;
      }
      tools::Progress progress("calmon-publish replay", "returns", static_cast<double>(ret.size()));
      pacer.feed(ins, ret, &progress);
      progress.update(static_cast<double>(ret.size()));
    }
    std::cout << "calmon-publish: sent " << pacer.sent() << " returns" << std::endl;
    std::this_thread::sleep_for(std::chrono::milliseconds(500));  // let reliable writers drain
    return 0;
  } catch (const std::exception& e) {
    std::cerr << "calmon-publish: " << e.what() << '\n';
    return 1;
  }
}
