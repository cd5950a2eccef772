// calmon: batch calibration and simulation.
//   calmon calibrate --config calmon.toml --ins ins.csv --returns returns.csv [--json]
//   calmon simulate --scenario seed-two-lines --out DIR
#include "calmon/config.hpp"
#include "calmon/replay.hpp"
#include "history_cli.hpp"

#include "calmon/assess_report.hpp"
#include "calmon/history.hpp"
#include "calmon/atomic_file.hpp"
#include "calmon/las.hpp"
#include "calmon/report.hpp"
#include "calmon/sortie_report.hpp"
#include "calmon/sea.hpp"
#include "calmon/simulator.hpp"
#include "calmon/track.hpp"
#include "progress.hpp"
#include "sea_options.hpp"

#include <CLI/CLI.hpp>

#include <algorithm>
#include <atomic>
#include <mutex>
#include <thread>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <cstdio>
#include <iostream>
#include <optional>
#include <numbers>

namespace fs = std::filesystem;
using namespace calmon;

namespace {

struct CalibrateArgs {
  fs::path config, ins, sbet, returns, pings, svp, las, smrmsg;
  int svp_cast = 0;  // a CARIS SVP file's cast, from 1 (0: each ping takes its cast by time)
  std::string svp_select = "previous";  // previous (CARIS HIPS's default) or nearest in time
  std::optional<int> las_epsg;
  double las_height_offset_m = 0.0;
  bool json = false;
  bool fit_sound_speed = false;
  std::optional<int> gps_week;
  std::string from_s, to_s;  // sensor time, decimal seconds (parsed exactly)
  std::uint32_t keep_every = 1;
  std::string streaming = "auto";  // auto, on, off
  int threads = 2;                 // streamed: 2 parses on a second thread
  fs::path scratch_dir;            // streamed: where the first pass's binary copy goes ("" = TMPDIR)
  bool no_scratch = false;
};

// --from-s / --to-s / --keep-every as a selection of the replay files.
TimeSelection selection_of(const CalibrateArgs& a) {
  TimeSelection sel;
  auto parse = [](const std::string& text, const char* option) {
    const auto t = parse_time_ns(text);
    if (!t) throw CLI::ValidationError(option, "expected decimal seconds of the sensor time base, got '" + text + "'");
    return *t;
  };
  if (!a.from_s.empty()) sel.from_ns = parse(a.from_s, "--from-s");
  if (!a.to_s.empty()) sel.to_ns = parse(a.to_s, "--to-s");
  if (sel.from_ns > sel.to_ns) throw CLI::ValidationError("--from-s", "is after --to-s");
  sel.keep_every = std::max<std::uint32_t>(a.keep_every, 1);
  return sel;
}

struct AssessArgs {
  fs::path config, ins, sbet, html, smrmsg;
  std::optional<int> gps_week;
  std::string from_s, to_s;
  double pulse_rate_hz = 0.0;  // 0: daemon.return_rate_hz
  double scan_rate_hz = 20.0;
  double sea_height_m = 0.0;
  double sea_hs_m = 1.0;
  std::optional<double> sea_direction_deg;
  int realizations = 4;
  std::uint64_t seed = 1;
  bool json = false;
};

int assess(const AssessArgs& a) {
  const Config cfg = a.config.empty() ? parse_config(default_config_text(), "<embedded default>") : load_config(a.config);
  if (cfg.sensor_model != "palmer") {
    std::cerr << "calmon assess: predicts for the Palmer lidar scanner (sensor.model = \"palmer\"); the configuration names \""
              << cfg.sensor_model << "\"\n";
    return 2;
  }
  CalibrateArgs sel_args;
  sel_args.from_s = a.from_s, sel_args.to_s = a.to_s;
  const TimeSelection sel = selection_of(sel_args);
  const InsDefaults defaults{cfg.ins_sigma_attitude_rad, cfg.ins_sigma_position_m};
  std::vector<InsSample> ins = a.sbet.empty() ? read_ins_csv(a.ins, defaults, sel.widened(2'000'000'000))
                                              : read_sbet(a.sbet, sbet_offset_ns(cfg.sbet_time_offset_s, a.gps_week), defaults,
                                                          sel.widened(2'000'000'000));
  if (!a.smrmsg.empty()) {
    const std::size_t outside = apply_ins_sigmas(ins, read_smrmsg(a.smrmsg, sbet_offset_ns(cfg.sbet_time_offset_s, a.gps_week)));
    if (outside > 0) std::cerr << "calmon assess: " << outside << " INS solutions lie more than 10 s outside " << a.smrmsg.string() << "\n";
  }
  if (ins.size() < 2) {
    std::cerr << "calmon assess: fewer than two INS solutions in the trajectory (or its selected stretch)\n";
    return 3;
  }
  const Trajectory traj(std::move(ins), static_cast<std::int64_t>(std::llround(cfg.ins_max_gap_s * 1e9)));
  Config run = cfg;
  const double rate = a.pulse_rate_hz > 0 ? a.pulse_rate_hz : cfg.return_rate_hz;
  run.return_rate_hz = rate;
  const MonitorOptions mo = monitor_options(run);
  AssessInfo info;
  info.trajectory_file = (a.sbet.empty() ? a.ins : a.sbet).string();
  info.sensor_model = cfg.sensor_model;
  info.sea_hs_m = a.sea_hs_m;
  info.sea_direction_deg = a.sea_direction_deg;
  info.realizations = a.realizations;
  info.block_s = cfg.block_s;
  info.window_s = cfg.window_s;
  info.tolerance = cfg.tolerance;
  info.options = assess_options(run);
  AssessOptions& o = info.options;
  o.scan_rate_hz = a.scan_rate_hz;
  o.surface_height_m = a.sea_height_m;
  // A wave field of the forecast height carries the sea; a flat forecast keeps the configured
  // roughness as white noise.
  if (a.sea_hs_m > 0) o.roughness_m = 0.0;
  o.from_ns = sel.from_ns, o.to_ns = sel.to_ns;
  const std::shared_ptr<const SensorModel> sensor = make_sensor(cfg);
  // Realizations on both cores; each its own waves (and direction, when it is not forecast) and INS errors.
  std::vector<AssessResult> runs(static_cast<std::size_t>(a.realizations));
  std::atomic<int> done_runs{0};
  std::vector<double> progress_of(runs.size(), 0.0);
  std::mutex progress_mutex;
  tools::Progress progress("assessing " + std::to_string(a.realizations) + " realizations", "%", 100.0);
  auto one = [&](std::size_t r) {
    AssessOptions ro = o;
    ro.seed = a.seed * 1000 + r;
    std::shared_ptr<sim::SeaSurface> field;
    if (a.sea_hs_m > 0) {
      sim::SeaState st = sim::SeaState::wind_sea(a.sea_hs_m);
      st.direction_rad = (a.sea_direction_deg ? *a.sea_direction_deg : 360.0 * double(r) / double(a.realizations)) / 180.0 *
                         std::numbers::pi;
      field = std::make_shared<sim::SeaSurface>(st, ro.seed + 77);
      ro.sea_elevation = [field](double n, double e, double t) { return field->elevation_m(n, e, t); };
    }
    const Trajectory mine = traj;  // a Trajectory caches its interval: one per thread
    runs[r] = assess_trajectory(mine, sensor, mo, ro, [&](double f) {
      std::lock_guard<std::mutex> lock(progress_mutex);
      progress_of[r] = f;
      double sum = 0.0;
      for (double x : progress_of) sum += x;
      progress.update(100.0 * sum / double(progress_of.size()));
    });
    ++done_runs;
  };
  {
    std::vector<std::thread> workers;
    const std::size_t threads = std::max<std::size_t>(1, std::min<std::size_t>(runs.size(), std::thread::hardware_concurrency()));
    std::atomic<std::size_t> next{0};
    for (std::size_t w = 0; w < threads; ++w) {
      workers.emplace_back([&] {
        for (std::size_t r; (r = next++) < runs.size();) one(r);
      });
    }
    for (auto& w : workers) w.join();
  }
  progress.finish();
  const AssessResult result = combine_realizations(runs);
  const nlohmann::json j = assess_json(result, info);
  if (!a.html.empty()) {
    write_file_atomically(a.html, assess_html(j));
  }
  if (a.json) {
    std::cout << j.dump(1) << '\n';
  } else {
    std::cout << assess_table(j);
    if (!a.html.empty()) std::cout << "\nreport: " << a.html.string() << '\n';
  }
  bool any = false;
  for (const auto& [name, p] : j["parameters"].items()) any = any || p.value("judged_share", 0.0) > 0.0;
  return any ? 0 : 3;
}

// Estimated rows of a CSV file, from its size and its first 64 kB (0 when it cannot tell).
double estimated_rows(const fs::path& f) {
  std::ifstream in(f, std::ios::binary);
  std::string head(65536, '\0');
  in.read(head.data(), static_cast<std::streamsize>(head.size()));
  const auto got = static_cast<std::size_t>(in.gcount());
  const auto lines = static_cast<double>(std::count(head.begin(), head.begin() + static_cast<std::ptrdiff_t>(got), '\n'));
  return lines > 1 ? static_cast<double>(fs::file_size(f)) * lines / static_cast<double>(got) : 0.0;
}

// Whether `calmon calibrate` streams returns.csv: "auto" streams when the selected returns would
// take more than about 1 GB as observations (328 bytes each) in memory.
bool streams(const CalibrateArgs& a) {
  if (a.returns.empty()) return false;  // pings and LAS are adjusted in memory
  if (a.streaming != "auto") return a.streaming == "on";
  constexpr double kObservationBytes = 370.0;  // an observation and its share of the containers (10 min: 2.1 GB)
  return estimated_rows(a.returns) / std::max<std::uint32_t>(a.keep_every, 1) * kObservationBytes > 1e9;
}

int report_calibration(const CalibrateArgs& a, const Config& cfg, const AdjustmentResult& r, const PreparationCounts& data,
                       const std::optional<SteeringFit>& steering, const nlohmann::json& streamed,
                       const nlohmann::json& casts = nullptr);

// The casts a run's pings refract through, and how many beams took each, for the report; a
// file of several casts whose times no ping comes near (the pings' times are then not GPS
// seconds since 1980-01-06: seconds of a week, or a relative clock) is refused (nullopt).
std::optional<nlohmann::json> cast_usage(const SoundSpeedCasts& casts, std::span<const ReturnSample> beams,
                                         const fs::path& file) {
  nlohmann::json j = nullptr;
  if (casts.size() < 2 || beams.empty()) return j;
  std::vector<std::size_t> used(casts.size(), 0);
  std::size_t before_first = 0;
  for (const ReturnSample& b : beams) {
    ++used[casts.index_at(b.time_ns)];
    if (b.time_ns < casts.casts().front().time_ns) ++before_first;
  }
  const auto [lo, hi] = std::minmax_element(beams.begin(), beams.end(),
                                            [](const auto& x, const auto& y) { return x.time_ns < y.time_ns; });
  constexpr std::int64_t kWeekNs = 7LL * 86400 * 1'000'000'000;
  const std::int64_t first = casts.casts().front().time_ns, last = casts.casts().back().time_ns;
  if (hi->time_ns < first - kWeekNs || lo->time_ns > last + kWeekNs) {
    std::cerr << "calmon calibrate: " << file.string() << ": its " << casts.size() << " casts are dated (GPS "
              << format_time_s(first) << " to " << format_time_s(last) << " s), and the pings (time_s "
              << format_time_s(lo->time_ns) << " to " << format_time_s(hi->time_ns)
              << ") are more than a week from all of them: are their times GPS seconds since 1980-01-06? Choose the cast "
                 "with --svp-cast K\n";
    return std::nullopt;
  }
  const std::string how(to_string(casts.selection()));  // previous, nearest
  j = {{"file", file.string()}, {"selection", how + "_in_time"}, {"beams_before_first_cast", before_first},
       {"casts", nlohmann::json::array()}};
  std::cerr << "calmon calibrate: " << file.string() << ": " << casts.size() << " casts, each ping refracted through the "
            << how << " in time:";
  for (std::size_t k = 0; k < casts.size(); ++k) {
    const SoundSpeedCast& c = casts.casts()[k];
    j["casts"].push_back({{"label", c.label}, {"time_s", format_time_s(c.time_ns)}, {"beams", used[k]}});
    std::cerr << "\n  " << c.label << ": " << used[k] << " beams";
  }
  if (before_first > 0) std::cerr << "\n  (" << before_first << " beams before the first cast took it)";
  std::cerr << '\n';
  return j;
}

// The batch over streams: returns and INS read again on every pass, in bounded memory.
int calibrate_streaming(const CalibrateArgs& a, const Config& cfg, const TimeSelection& sel, const TimeSelection& ins_sel) {
  const InsDefaults defaults{cfg.ins_sigma_attitude_rad, cfg.ins_sigma_position_m};
  std::unique_ptr<InsStream> ins_file;
  if (a.sbet.empty()) {
    ins_file = std::make_unique<InsCsvStream>(a.ins, defaults, ins_sel);
  } else {
    ins_file = std::make_unique<SbetStream>(a.sbet, sbet_offset_ns(cfg.sbet_time_offset_s, a.gps_week), defaults, ins_sel);
  }
  std::optional<InsSigmaStream> with_sigmas;
  if (!a.smrmsg.empty()) with_sigmas.emplace(*ins_file, read_smrmsg(a.smrmsg, sbet_offset_ns(cfg.sbet_time_offset_s, a.gps_week)));
  InsStream& ins_source = with_sigmas ? static_cast<InsStream&>(*with_sigmas) : *ins_file;
  // Asked only when a copy is made. Where TMPDIR is not a directory, the copies are given up
  // with that reason (creating them there fails) and every pass parses the CSV: as for a full
  // disk, never a failed calibration.
  auto scratch_dir = [&]() -> fs::path {
    if (!a.scratch_dir.empty()) return a.scratch_dir;
    std::error_code ec;
    fs::path dir = fs::temp_directory_path(ec);
    if (!ec) return dir;
    const char* tmpdir = std::getenv("TMPDIR");
    return tmpdir != nullptr && *tmpdir != '\0' ? fs::path(tmpdir) : fs::path("/tmp");
  };
  // ins.csv too is parsed once (an SBET is binary already: read again as it is).
  std::optional<ScratchInsStream> ins_scratch;
  if (!a.no_scratch && a.sbet.empty()) ins_scratch.emplace(ins_source, scratch_dir());
  InsStream& ins = ins_scratch ? static_cast<InsStream&>(*ins_scratch) : ins_source;
  TimeSelection rsel = sel;
  rsel.on_rows = nullptr;
  ReturnsCsvStream file(a.returns, rsel);
  // The first pass parses returns.csv and keeps a binary copy; the later ones read the copy.
  std::optional<ScratchReturnStream> scratch;
  if (!a.no_scratch) scratch.emplace(file, scratch_dir());
  ReturnStream& source = scratch ? static_cast<ReturnStream&>(*scratch) : file;
  std::optional<PrefetchingReturnStream> prefetch;
  if (a.threads > 1) prefetch.emplace(source);
  ReturnStream& returns = prefetch ? static_cast<ReturnStream&>(*prefetch) : source;
  const auto sensor = make_sensor(cfg);
  AdjustmentOptions options = adjustment_options(cfg);
  tools::Progress passes("adjusting " + a.returns.filename().string() + " streamed (each pass reads it again)", "passes");
  options.on_pass = [&](int n) { passes.update(n); };
  PreparationCounts counts;
  const AdjustmentResult r = calibrate_batch(*sensor, returns, ins, static_cast<std::int64_t>(std::llround(cfg.ins_max_gap_s * 1e9)),
                                             preparation_options(cfg), options, &counts, a.threads);
  passes.finish();
  if (with_sigmas && with_sigmas->outside() > 0) {
    std::cerr << "calmon calibrate: " << with_sigmas->outside() << " INS solutions lie more than 10 s outside " << a.smrmsg.string() << "\n";
  }
  // Each scratch copy as the JSON reports it, and said once on stderr when it was given up.
  auto copy_info = [](const auto& copy, const char* label, const char* why_none) -> nlohmann::json {
    if (!copy) return {{"used", false}, {"bytes", 0}, {"problem", why_none}};
    if (!copy->problem().empty()) std::cerr << "calmon calibrate: " << label << " not used: " << copy->problem() << "\n";
    return {{"used", copy->complete()}, {"bytes", copy->bytes()}, {"problem", copy->problem()}};
  };
  nlohmann::json info = {{"threads", a.threads}};
  info["scratch"] = copy_info(scratch, "scratch file", "--no-scratch");
  info["ins_scratch"] = copy_info(ins_scratch, "INS scratch file", a.no_scratch ? "--no-scratch" : "an SBET is read as it is");
  return report_calibration(a, cfg, r, counts, std::nullopt, info);
}

int calibrate(const CalibrateArgs& a) {
  const Config cfg = a.config.empty() ? parse_config(default_config_text(), "<embedded default>")
                                      : load_config(a.config);
  const InsDefaults defaults{cfg.ins_sigma_attitude_rad, cfg.ins_sigma_position_m};
  // Only the selected stretch is kept in memory: returns or pings in the window (decimated), the
  // INS over it and a margin for interpolation and latency.
  TimeSelection sel = selection_of(a);
  const TimeSelection ins_sel = sel.widened(10'000'000'000);
  if (a.streaming == "on" && a.returns.empty()) {
    std::cerr << "calmon calibrate: --streaming on reads returns.csv (--returns); pings and LAS are adjusted in memory\n";
    return 2;
  }
  if (streams(a)) return calibrate_streaming(a, cfg, sel, ins_sel);
  std::vector<InsSample> ins = a.sbet.empty()
                                   ? read_ins_csv(a.ins, defaults, ins_sel)
                                   : read_sbet(a.sbet, sbet_offset_ns(cfg.sbet_time_offset_s, a.gps_week), defaults, ins_sel);
  if (!a.smrmsg.empty()) {
    const std::size_t outside = apply_ins_sigmas(ins, read_smrmsg(a.smrmsg, sbet_offset_ns(cfg.sbet_time_offset_s, a.gps_week)));
    if (outside > 0) std::cerr << "calmon calibrate: " << outside << " INS solutions lie more than 10 s outside " << a.smrmsg.string() << "\n";
  }
  if (!a.pings.empty() && cfg.sensor_model != "multibeam_fan") {
    std::cerr << "calmon calibrate: --pings needs sensor.model = \"multibeam_fan\" in the configuration\n";
    return 2;
  }
  PingsFile pings;
  {
    // Rows of the file, estimated from its size and its first 64 kB, for the time left.
    const fs::path& f = !a.las.empty() ? a.las : a.pings.empty() ? a.returns : a.pings;
    const double rows = a.las.empty() ? estimated_rows(f) : 0.0;
    tools::Progress progress("reading " + f.filename().string(), "rows", rows);
    sel.on_rows = [&](std::uint64_t n) { progress.update(static_cast<double>(n)); };
    if (!a.las.empty()) {
      LasOptions lo;
      lo.gps_week = a.gps_week;
      lo.epsg = a.las_epsg;
      lo.height_offset_m = a.las_height_offset_m;
      lo.select = sel;
      const Trajectory las_traj(ins, static_cast<std::int64_t>(std::llround(cfg.ins_max_gap_s * 1e9)));
      const LasConversion c = las_returns(a.las, las_traj, cfg, lo);
      if (c.outside_trajectory + c.not_inverted > 0) {
        std::cerr << "calmon calibrate: " << a.las.string() << ": " << c.outside_trajectory << " points outside the trajectory and "
                  << c.not_inverted << " not reproduced by the installed calibration were left out\n";
      }
      pings.beams = c.returns;
    } else if (a.pings.empty()) {
      pings.beams = read_returns_csv(a.returns, sel);
    } else {
      pings = read_pings_csv(a.pings, sel);
    }
    progress.update(rows > 0 ? rows : static_cast<double>(pings.beams.size()));
  }
  if (!a.svp.empty() && pings.twtt_s.empty()) {
    std::cerr << "calmon calibrate: --svp refracts two-way travel times; " << a.pings.string() << " gives ranges (range_m)\n";
    return 2;
  }
  if (a.fit_sound_speed && pings.twtt_s.empty()) {
    std::cerr << "calmon calibrate: --fit-sound-speed needs two-way travel times (twtt_s) in the pings\n";
    return 2;
  }
  const Trajectory traj(std::move(ins), static_cast<std::int64_t>(std::llround(cfg.ins_max_gap_s * 1e9)));
  const auto sensor = make_sensor(cfg);
  PreparedData data;
  AdjustmentOptions options = adjustment_options(cfg);
  tools::Progress passes("adjusting " + std::to_string(pings.beams.size()) + " returns", "passes");
  options.on_pass = [&](int n) { passes.update(n); };
  AdjustmentResult r;
  std::optional<SteeringFit> steering;
  nlohmann::json casts_used = nullptr;
  if (pings.twtt_s.empty()) {
    r = calibrate_batch(*sensor, traj, pings.beams, preparation_options(cfg), options, &data);
  } else {
    const SoundSpeedCasts svp = a.svp.empty()   ? SoundSpeedCasts(SoundSpeedProfile::uniform(cfg.sound_speed_mps))
                                : a.svp_cast > 0 ? SoundSpeedCasts(read_svp(a.svp, a.svp_cast))
                                                 : read_svp_casts(a.svp, *cast_selection_from(a.svp_select));
    const auto usage = cast_usage(svp, pings.beams, a.svp);
    if (!usage) return 2;
    casts_used = *usage;
    if (a.fit_sound_speed) {
      steering = fit_steering_error(*sensor, traj, pings.beams, pings.twtt_s, svp, cfg.transducer_draft_m,
                                    preparation_options(cfg), options, cfg.steering_sound_speed_error_mps, 1.0,
                                    &data);
      r = steering->result;
    } else {
      r = calibrate_refracted(*sensor, traj, pings.beams, pings.twtt_s, svp, cfg.transducer_draft_m,
                              preparation_options(cfg), options, cfg.steering_sound_speed_error_mps, &data);
    }
  }
  passes.finish();
  return report_calibration(a, cfg, r, data, steering, nullptr, casts_used);
}

// Prints a batch result (table or JSON) and gives the exit status.
int report_calibration(const CalibrateArgs& a, const Config& cfg, const AdjustmentResult& r, const PreparationCounts& data,
                       const std::optional<SteeringFit>& steering, const nlohmann::json& streamed,
                       const nlohmann::json& casts) {
  if (a.json) {
    nlohmann::json j = to_json(r, data);
    j["streamed"] = !streamed.is_null();
    if (!streamed.is_null()) j["streaming"] = streamed;
    if (!casts.is_null()) j["sound_speed_casts"] = casts;
    if (steering) {
      j["steering_sound_speed"] = {{"observable", steering->observable},
                                   {"error_mps", steering->error_mps},
                                   {"sigma_mps", steering->sigma_mps},
                                   {"adjustments", steering->adjustments}};
    }
    std::cout << j.dump(2) << '\n';
  } else {
    std::cout << format_table(r, data, cfg.reference);
    if (!streamed.is_null()) {
      std::cout << a.returns.string() << " was streamed, never held in memory: "
                << (streamed["scratch"]["used"].get<bool>() ? "parsed once into a binary scratch file that the other passes read ("
                                                                : "parsed again on each pass (")
                << r.passes << " passes)\n";
    }
    if (steering) {
      char line[256];
      if (steering->observable) {
        std::snprintf(line, sizeof line,
                      "steering sound speed: %+.2f m/s faster than the profile at the transducer (sigma %.2f m/s; "
                      "its share is in the sigmas above) [%d adjustments]\n",
                      steering->error_mps, steering->sigma_mps, steering->adjustments);
      } else {
        std::snprintf(line, sizeof line,
                      "steering sound speed: not decided by these pings (sigma %.2f m/s); the calibration above "
                      "assumes %+.2f m/s [%d adjustments]\n",
                      steering->sigma_mps, steering->error_mps, steering->adjustments);
      }
      std::cout << line;
    }
  }
  // Exit 3 when nothing could be estimated: no solution, or one in which no parameter is
  // observable (the values are the prior's, not the data's).
  if (r.status != AdjustmentStatus::ok && r.status != AdjustmentStatus::not_converged) {
    std::cerr << "calmon calibrate: nothing could be estimated (" << to_string(r.status) << ")\n";
    return 3;
  }
  const bool any_observable =
      std::any_of(r.estimated.begin(), r.estimated.end(), [&](Param p) { return r.observable(p); });
  if (!any_observable) {
    std::cerr << "calmon calibrate: nothing could be estimated: no parameter is observable from these data "
                 "(see the reasons under unobservable)\n";
    return 3;
  }
  if (r.status == AdjustmentStatus::not_converged) {
    std::cerr << "calmon calibrate: warning: the adjustment did not converge in " << r.iterations
              << " iterations; the estimate is the last accepted step\n";
  }
  return 0;
}

struct SimulateArgs {
  std::string scenario = "seed-two-lines";
  double pulse_rate_hz = 0.0;  // 0: the scenario's own
  double duration_s = 0.0;
  std::uint64_t seed = 1;
  double outlier_fraction = 0.0;
  tools::SeaArgs sea;
  bool correlated_ins = false;
  bool sbet = false;
  bool las = false;
  std::vector<std::string> truth, steps;
  fs::path out = "sim-out";
};

// "name=value" in display units.
std::pair<Param, double> param_value(const std::string& s, const std::string& option) {
  const auto eq = s.find('=');
  const auto p = param_from_name(s.substr(0, eq));
  if (eq == std::string::npos || !p) throw CLI::ValidationError(option, "expected PARAMETER=VALUE, got '" + s + "'");
  return {*p, from_display(*p, std::stod(s.substr(eq + 1)))};
}

sim::Scenario make_scenario(const SimulateArgs& a) {
  sim::Scenario sc;
  const double rate = a.pulse_rate_hz > 0 ? a.pulse_rate_hz : 10'000.0;
  if (a.scenario == "seed-two-lines") {
    sc = sim::seed_two_opposite_lines(a.pulse_rate_hz > 0 ? a.pulse_rate_hz : 50.0);
  } else if (a.scenario == "seed-one-line") {
    sc = sim::seed_one_dynamic_line(a.pulse_rate_hz > 0 ? a.pulse_rate_hz : 50.0, a.duration_s > 0 ? a.duration_s : 38.0);
  } else if (a.scenario == "seed-four-lines") {
    sc = sim::seed_four_lines(rate);
  } else if (a.scenario == "seed-multibeam") {
    sc = sim::seed_multibeam();
  } else if (a.scenario == "multibeam-transects") {
    sc = sim::multibeam_transects();
  } else if (a.scenario == "multibeam-svp") {
    sc = sim::multibeam_svp();
  } else {  // production
    sc.pulse_rate_hz = rate;
    sc.lines = {sim::production_line(0.0, a.duration_s > 0 ? a.duration_s : 120.0, 0.3)};
  }
  sc.seed = a.seed;
  sc.outlier_fraction = a.outlier_fraction;
  if (a.scenario == "production") sc.sea = tools::sea_state(a.sea);
  if (a.correlated_ins) sc.ins = sim::InsErrors::pos_av_class();
  for (const auto& t : a.truth) {
    const auto [p, v] = param_value(t, "--truth");
    sc.truth[index(p)] = v;
  }
  for (const auto& s : a.steps) {
    const auto at = s.find('@');
    if (at == std::string::npos) throw CLI::ValidationError("--step", "expected PARAMETER=AMOUNT@TIME_S, got '" + s + "'");
    const auto [p, v] = param_value(s.substr(0, at), "--step");
    sc.changes.push_back({p, std::stod(s.substr(at + 1)), v, 0.0});
  }
  return sc;
}

// A configuration matching the simulated sensors, for `calmon calibrate` on the output.
std::string matching_config(const sim::Scenario& sc) {
  Config c = parse_config(default_config_text(), "<embedded default>");
  c.source = "calmon simulate";
  c.nadir_angle_rad = sc.nadir_angle_rad;
  if (sc.sonar.enabled) {
    c.sensor_model = "multibeam_fan";
    c.sensor_id = "sonar0";
    c.transducer_draft_m = sc.sonar.draft_m;
  }
  c.sigma_range_m = sc.sigma_range_m;
  c.sigma_scan_angle_rad = sc.sigma_scan_angle_rad;
  c.ins_sigma_attitude_rad = sc.ins.total_attitude_rad();
  c.ins_sigma_position_m = sc.ins.total_position_m();
  // Its slow part as simulated (none for a white INS), so that the honest sigma models it.
  c.ins_correlated_attitude_rad = sc.ins.markov_attitude_rad;
  c.ins_correlated_position_m = sc.ins.markov_position_m;
  c.ins_correlation_s = sc.ins.markov_attitude_tau_s;
  c.ins_position_correlation_s = sc.ins.markov_position_tau_s;
  c.roughness_m = std::max({sc.surface_white_noise_m, sc.sea.significant_height_m / 4.0, 0.01});
  c.reference_sigma = default_prior_sigma();  // a calibration from scratch: wide priors
  return to_toml(c);
}

int simulate(const SimulateArgs& a) {
  const sim::Scenario sc = make_scenario(a);
  sim::SortieSimulator simulator(sc);
  std::vector<InsSample> ins;
  std::vector<ReturnSample> returns;
  std::vector<double> twtt;
  {
    tools::Progress progress("simulating", "s of sortie", simulator.duration_s());
    for (double t = 10.0;; t += 10.0) {  // ten seconds at a time (appended), for the progress line
      const bool more = simulator.advance(std::min(t, simulator.duration_s() + 1.0), ins, returns, nullptr, &twtt);
      progress.update(std::min(t, simulator.duration_s()));
      if (!more || t >= simulator.duration_s() + 1.0) break;
    }
  }
  fs::create_directories(a.out);
  write_ins_csv(a.out / "ins.csv", ins);
  const bool sonar = sc.sonar.enabled;
  if (sonar) {
    write_pings_csv(a.out / "pings.csv", returns, twtt);
    if (!sc.sonar.svp.empty()) write_svp_csv(a.out / "svp.csv", SoundSpeedProfile(sc.sonar.svp));
  } else {
    write_returns_csv(a.out / "returns.csv", returns);
  }
  if (a.sbet) write_sbet(a.out / "ins.sbet", ins, 0);
  if (a.las && !sonar) {
    // As the lidar's software would deliver them: georeferenced with the installed calibration
    // (calmon.toml's reference values, zero) and the INS solution; LAS 1.4, format 6, UTM (WKT).
    const Trajectory traj(ins, 50'000'000);
    const auto pts = georeference_returns(returns, traj, PalmerScanner(sc.nadir_angle_rad), ParamVector::Zero(), 6);
    if (!pts.empty()) write_las(a.out / "returns.las", pts, 4, 6, utm_epsg_of(pts.front().position), true);
  }
  std::vector<TruthRow> truth;
  for (double t = 0.0; t <= simulator.duration_s(); t += 1.0) {
    truth.push_back({sc.start_time_ns + static_cast<std::int64_t>(std::llround(t * 1e9)), simulator.truth_at(t)});
  }
  write_truth_csv(a.out / "truth.csv", truth);
  std::ofstream(a.out / "calmon.toml") << matching_config(sc);
  std::cout << "wrote " << ins.size() << " INS solutions and " << returns.size() << (sonar ? " beams" : " returns") << " to "
            << a.out.string() << " (ins.csv, " << (sonar ? "pings.csv" : "returns.csv") << ", truth.csv, calmon.toml"
            << (a.sbet ? ", ins.sbet" : "") << (a.las && !sonar ? ", returns.las" : "") << ")\n";
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"calmon: background boresight calibration for airborne bathymetric lidar"};
  app.set_version_flag("--version", std::string("calmon ") + CALMON_VERSION);
  app.option_defaults()->always_capture_default();
  bool print_default = false;
  app.add_flag("--print-default-config", print_default, "Print the embedded default configuration");
  app.require_subcommand(0, 1);

  CalibrateArgs ca;
  CLI::App* cal = app.add_subcommand("calibrate", "Batch calibration from replay files");
  cal->add_option("--config,-c", ca.config, "Configuration file (default: the embedded default)")->check(CLI::ExistingFile);
  cal->add_option("--ins", ca.ins, "INS solutions, ins.csv")->check(CLI::ExistingFile);
  cal->add_option("--sbet", ca.sbet, "INS solutions as an Applanix SBET instead of ins.csv")->check(CLI::ExistingFile);
  cal->add_option("--returns", ca.returns, "Laser returns, returns.csv")->check(CLI::ExistingFile);
  cal->add_option("--pings", ca.pings, "Multibeam beams, pings.csv (sensor.model = multibeam_fan)")->check(CLI::ExistingFile);
  cal->add_option("--smrmsg", ca.smrmsg, "The SBET's smrmsg: per-epoch INS sigmas instead of [ins] sigma_*")
      ->check(CLI::ExistingFile);
  cal->add_option("--las", ca.las,
                  "Georeferenced points, LAS 1.2-1.4 formats 1/3/6: inverted to returns with [parameters] and the trajectory")
      ->check(CLI::ExistingFile);
  cal->add_option("--las-epsg", ca.las_epsg, "The LAS file's CRS as an EPSG code, when it names none (4326, 4979, 326zz, 327zz)");
  cal->add_option("--las-height-offset-m", ca.las_height_offset_m,
                  "Added to the LAS heights to make them ellipsoidal (the geoid height for an orthometric file)");
  auto* svp_option =
      cal->add_option("--svp", ca.svp, "Sound-velocity profile (svp.csv, or a CARIS .svp) to refract the pings' twtt_s")->check(CLI::ExistingFile);
  auto* svp_cast = cal->add_option("--svp-cast", ca.svp_cast,
                                   "One cast of a CARIS .svp of several for every ping (from 1); without it each ping "
                                   "takes its cast by time")
                       ->check(CLI::PositiveNumber)
                       ->needs(svp_option);
  cal->add_option("--svp-select", ca.svp_select,
                  "How a ping takes its cast from a CARIS .svp of several, by the casts' times: previous (the newest at or "
                  "before the ping, as CARIS HIPS by default) or nearest")
      ->check(CLI::IsMember({"previous", "nearest"}))
      ->capture_default_str()
      ->needs(svp_option)
      ->excludes(svp_cast);
  cal->add_option("--gps-week", ca.gps_week,
                  "GPS week of the SBET's time of week (added to ins.sbet_time_offset_s, exactly)")
      ->check(CLI::Range(0, 14000));
  cal->add_option("--from-s", ca.from_s, "Use only data from this sensor time on (decimal seconds)");
  cal->add_option("--to-s", ca.to_s, "Use only data up to this sensor time (decimal seconds)");
  cal->add_option("--keep-every", ca.keep_every, "Keep every N-th return (or ping) of the time window")
      ->check(CLI::Range(1u, 1'000'000u));
  cal->add_flag("--fit-sound-speed", ca.fit_sound_speed,
                "With twtt_s pings: also estimate the error of the sound speed the sonar steered with");
  cal->add_option("--streaming", ca.streaming,
                  "Read returns.csv again on every pass instead of holding it in memory: on, off, or auto (on when the "
                  "selected returns would take over 1 GB in memory)")
      ->check(CLI::IsMember({"auto", "on", "off"}));
  cal->add_option("--scratch-dir", ca.scratch_dir,
                  "Streamed: directory of the first pass's binary copies of the returns (32 bytes each) and of ins.csv (104 bytes "
                  "a solution; default: TMPDIR or /tmp)")
      ->check(CLI::ExistingDirectory);
  cal->add_flag("--no-scratch", ca.no_scratch, "Streamed: no binary copies; every pass parses returns.csv and ins.csv again");
  cal->add_option("--threads", ca.threads, "Streamed: 2 parses returns.csv on a second thread while the first adjusts; 1 does both in turn")
      ->check(CLI::Range(1, 2));
  cal->add_flag("--json", ca.json, "Print one JSON object instead of a table");

  AssessArgs aa;
  CLI::App* ass = app.add_subcommand(
      "assess", "Before a survey: from a trajectory alone, predict each monitored parameter's sigma per window and where it is judged");
  ass->add_option("--config,-c", aa.config, "calmon.toml (default: the embedded default)")->check(CLI::ExistingFile);
  ass->add_option("--ins", aa.ins, "The trajectory, ins.csv")->check(CLI::ExistingFile);
  ass->add_option("--sbet", aa.sbet, "The trajectory as an Applanix SBET")->check(CLI::ExistingFile);
  ass->add_option("--smrmsg", aa.smrmsg, "The SBET's smrmsg: per-epoch INS sigmas")->check(CLI::ExistingFile);
  ass->add_option("--gps-week", aa.gps_week, "GPS week of the SBET's time of week")->check(CLI::Range(0, 14000));
  ass->add_option("--from-s", aa.from_s, "Only from this sensor time on (decimal seconds)");
  ass->add_option("--to-s", aa.to_s, "Only up to this sensor time (decimal seconds)");
  ass->add_option("--pulse-rate-hz", aa.pulse_rate_hz, "Laser pulse rate (0: daemon.return_rate_hz)")->check(CLI::NonNegativeNumber);
  ass->add_option("--scan-rate-hz", aa.scan_rate_hz, "Scanner revolutions per second")->check(CLI::PositiveNumber)->capture_default_str();
  ass->add_option("--sea-height-m", aa.sea_height_m, "Ellipsoidal height of the sea surface (geoid + tide)")->capture_default_str();
  ass->add_option("--sea-hs-m", aa.sea_hs_m, "Forecast significant wave height of the wind sea (0: flat, white roughness)")
      ->check(CLI::Range(0.0, 8.0))
      ->capture_default_str();
  ass->add_option("--sea-direction-deg", aa.sea_direction_deg,
                  "Direction the waves travel towards, clockwise from north (unset: realizations spread over directions)");
  ass->add_option("--realizations", aa.realizations, "Seas and INS errors drawn; the prediction is their median")
      ->check(CLI::Range(1, 64))
      ->capture_default_str();
  ass->add_option("--seed", aa.seed, "Random seed")->capture_default_str();
  ass->add_option("-o,--output", aa.html, "Also write the prediction as an HTML page");
  ass->add_flag("--json", aa.json, "Print one JSON object instead of a table");

  const std::function<int()> history_command = add_history_command(app);

  SimulateArgs sa;
  CLI::App* rep = app.add_subcommand(
      "report", "What a sortie's logs show: an HTML report with plots (report.html) and the track as GeoJSON (track.geojson)");
  fs::path report_dir, track_file, html_file;
  rep->add_option("sortie_dir", report_dir, "A sortie's log directory (health.jsonl, alerts.jsonl)")
      ->required()
      ->check(CLI::ExistingDirectory);
  rep->add_option("--track", track_file, "Where to write the track (default: SORTIE_DIR/track.geojson)");
  rep->add_option("-o,--output", html_file, "Where to write the HTML report (default: SORTIE_DIR/report.html)");
  std::string report_db;
  rep->add_option("--db", report_db,
                  "History database for the report's section across sorties (default: history.sqlite of the log "
                  "directory, two levels up, when there is one)");
  CLI::App* simc = app.add_subcommand("simulate", "Write a simulated sortie as replay files");
  simc->add_option("--scenario", sa.scenario, "seed-two-lines, seed-one-line, seed-four-lines or production")
      ->check(CLI::IsMember({"seed-two-lines", "seed-one-line", "seed-four-lines", "production", "seed-multibeam",
                             "multibeam-transects", "multibeam-svp"}));
  simc->add_option("--pulse-rate-hz", sa.pulse_rate_hz, "Laser pulse rate (0: the scenario's)")->check(CLI::NonNegativeNumber);
  simc->add_option("--duration-s", sa.duration_s, "Line duration (0: the scenario's)")->check(CLI::NonNegativeNumber);
  simc->add_option("--seed", sa.seed, "Random seed");
  simc->add_option("--outliers", sa.outlier_fraction, "Fraction of non-surface returns")->check(CLI::Range(0.0, 0.9));
  tools::add_sea_options(*simc, sa.sea);
  simc->add_flag("--correlated-ins", sa.correlated_ins, "POS AV-class time-correlated INS errors instead of white");
  simc->add_flag("--sbet", sa.sbet, "Also write the trajectory as ins.sbet");
  simc->add_flag("--las", sa.las, "Also write the returns as georeferenced points, returns.las (LAS 1.4, format 6, UTM)");
  simc->add_option("--truth", sa.truth, "True calibration, PARAMETER=VALUE in degrees, metres or seconds");
  simc->add_option("--step", sa.steps, "Calibration step in flight, PARAMETER=AMOUNT@TIME_S");
  simc->add_option("--out,-o", sa.out, "Output directory");

  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e);
  }
  try {
    if (print_default) {
      std::cout << default_config_text();
      return 0;
    }
    if (*cal) {
      if (ca.ins.empty() == ca.sbet.empty()) {
        std::cerr << "calmon calibrate: give exactly one of --ins and --sbet\n";
        return 2;
      }
      if (int(!ca.returns.empty()) + int(!ca.pings.empty()) + int(!ca.las.empty()) != 1) {
        std::cerr << "calmon calibrate: give exactly one of --returns, --pings and --las\n";
        return 2;
      }
      return calibrate(ca);
    }
    if (*simc) return simulate(sa);
    if (app.got_subcommand("history")) return history_command();
    if (*ass) {
      if (aa.ins.empty() == aa.sbet.empty()) {
        std::cerr << "calmon assess: give exactly one of --ins and --sbet\n";
        return 2;
      }
      return assess(aa);
    }
    if (*rep) {
      const fs::path out = track_file.empty() ? report_dir / "track.geojson" : track_file;
      const SortieLogs logs = read_sortie_logs(report_dir);  // once, for the track and the report
      const TrackSummary t = write_sortie_track(logs, out);
      std::cout << out.string() << ": " << t.stretches << " stretches of track over " << t.positions << " estimates, "
                << t.alerts << " alerts";
      if (t.unreadable_lines > 0) std::cout << " (" << t.unreadable_lines << " unreadable log lines skipped)";
      std::cout << '\n';
      const fs::path html = html_file.empty() ? report_dir / "report.html" : html_file;
      std::string db = report_db;
      if (db.empty()) {
        fs::path sortie = fs::absolute(report_dir).lexically_normal();
        if (sortie.filename().empty()) sortie = sortie.parent_path();
        const fs::path candidate = sortie.parent_path().parent_path() / "history.sqlite";
        if (fs::exists(candidate)) db = candidate.string();
      }
      std::optional<HistoryView> hv;
      if (!db.empty()) hv = history::history_for_report(db, report_dir, logs);
      const SortieReportSummary r = write_sortie_report(report_dir, logs, html, hv ? &*hv : nullptr);
      std::cout << html.string() << ": " << r.parameters << " parameters over " << r.estimates << " estimates, "
                << r.alerts << " alerts" << (r.closed ? "" : " (no summary.json: the sortie was not closed)") << '\n';
      return t.positions > 0 && r.estimates > 0 ? 0 : 3;
    }
    std::cout << app.help();
    return 0;
  } catch (const ConfigError& e) {
    std::cerr << "calmon: configuration error: " << e.what() << '\n';
    return 2;
  } catch (const ReplayError& e) {
    std::cerr << "calmon: input error: " << e.what() << '\n';
    return 2;
  } catch (const CLI::ValidationError& e) {
    std::cerr << "calmon: " << e.what() << '\n';
    return 2;
  } catch (const std::exception& e) {
    std::cerr << "calmon: " << e.what() << '\n';
    return 1;
  }
}
