#include <utility>  // before Asio: Boost 1.74's Asio needs std::exchange under C++20

#include "calmon/service.hpp"

#include "calmon/history.hpp"
#include "calmon/ingest_queue.hpp"
#include "calmon/monitor.hpp"
#include "calmon/sortie_log.hpp"
#include "calmon/sortie_record.hpp"
#include "calmon/sortie_report.hpp"
#include "calmon/track.hpp"
#include "calmon/transport/bus.hpp"
#include "calmon/transport/validation.hpp"

#include <boost/asio.hpp>
#include <spdlog/spdlog.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <systemd/sd-daemon.h>
#include <unistd.h>

#include <chrono>
#include <optional>
#include <cstring>
#include <ctime>
#include <sstream>

namespace calmon {
namespace {

using Clock = std::chrono::steady_clock;
namespace asio = boost::asio;

transport::TransportOptions transport_options(const Config& c) {
  transport::TransportOptions t;
  t.domain_id = c.dds_domain_id;
  t.topics = transport::TopicNames::with_prefix(c.dds_topic_prefix);
  t.ins_filter = c.dds_ins_id;
  t.returns_filter = c.sensor_id;
  t.max_time_backwards_ns = static_cast<std::int64_t>(c.ins_max_lag_s * 2e9);
  t.max_time_jump_ns = static_cast<std::int64_t>(c.max_time_jump_s * 1e9);
  return t;
}

std::chrono::nanoseconds period(double hz) { return std::chrono::nanoseconds(static_cast<std::int64_t>(1e9 / hz)); }
double seconds_since(Clock::time_point t) { return std::chrono::duration<double>(Clock::now() - t).count(); }

// One calmond per sensor and DDS domain on a machine: an abstract UNIX socket named after them
// is held for the process's life (released by the kernel however it ends, even kill -9).
class InstanceLock {
 public:
  InstanceLock(std::uint32_t domain, const std::string& sensor) {
    fd_ = ::socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
    if (fd_ < 0) throw std::runtime_error(std::string("instance lock: socket: ") + std::strerror(errno));
    sockaddr_un a{};
    a.sun_family = AF_UNIX;
    const std::string name = "calmond/" + std::to_string(domain) + "/" + sensor;
    std::memcpy(a.sun_path + 1, name.data(), std::min(name.size(), sizeof a.sun_path - 2));
    const auto len = static_cast<socklen_t>(offsetof(sockaddr_un, sun_path) + 1 + std::min(name.size(), sizeof a.sun_path - 2));
    if (::bind(fd_, reinterpret_cast<sockaddr*>(&a), len) != 0) {
      const int e = errno;
      ::close(fd_);
      fd_ = -1;
      if (e == EADDRINUSE) {
        throw std::runtime_error("another calmond already monitors sensor '" + sensor + "' on DDS domain " +
                                 std::to_string(domain) + " on this machine");
      }
      throw std::runtime_error(std::string("instance lock: bind: ") + std::strerror(e));
    }
  }
  ~InstanceLock() {
    if (fd_ >= 0) ::close(fd_);
  }
  InstanceLock(const InstanceLock&) = delete;
  InstanceLock& operator=(const InstanceLock&) = delete;

 private:
  int fd_ = -1;
};

// A condition the operator is told about once when it starts and once when it ends.
class Notice {
 public:
  explicit Notice(std::string what) : what_(std::move(what)) {}
  void set(bool on, const std::string& detail = {}) {
    if (on && !on_) spdlog::warn("{}: {}", what_, detail);
    if (!on && on_) spdlog::info("{}: over", what_);
    on_ = on;
    if (on) detail_ = detail;
  }
  bool on() const { return on_; }
  const std::string& detail() const { return detail_; }
  const std::string& what() const { return what_; }

 private:
  std::string what_, detail_;
  bool on_ = false;
};

// The lines of the effective configuration that differ, by table and key ("sensor.id").
std::vector<std::string> changed_keys(const std::string& a, const std::string& b) {
  auto keys = [](const std::string& text) {
    std::map<std::string, std::string> out;
    std::istringstream in(text);
    std::string line, table;
    while (std::getline(in, line)) {
      if (line.empty() || line[0] == '#') continue;
      if (line[0] == '[') {
        table = line.substr(1, line.find(']') - 1);
        continue;
      }
      const auto eq = line.find(" = ");
      if (eq != std::string::npos) out[table + "." + line.substr(0, eq)] = line.substr(eq + 3);
    }
    return out;
  };
  const auto ka = keys(a), kb = keys(b);
  std::vector<std::string> diff;
  for (const auto& [k, v] : kb) {
    const auto it = ka.find(k);
    if (it == ka.end() || it->second != v) diff.push_back(k);
  }
  return diff;
}

}  // namespace

struct Service::Impl {
  Config cfg;
  ServiceOptions opts;
  // What the DDS threads touch is declared first and so destroyed last: the queue, and the
  // io_context they post to. The DDS endpoints are declared last and destroyed first (and
  // explicitly in ~Impl), so that no listener can run into a consumer that is gone.
  IngestQueue queue;
  asio::io_context io;
  asio::signal_set signals{io, SIGINT, SIGTERM, SIGHUP};
  asio::steady_timer health_timer{io}, idle_timer{io}, watchdog_timer{io}, stop_timer{io}, log_retry_timer{io};
  std::shared_ptr<const SensorModel> sensor;
  transport::TransportOptions topts;
  std::unique_ptr<InstanceLock> lock;

  // Estimation and the sortie (io thread only).
  std::unique_ptr<Monitor> monitor;
  std::unique_ptr<SortieRecord> record;
  std::unique_ptr<SortieLog> log;  // null while the sortie's files cannot be written
  std::string sortie_id;
  Clock::time_point started = Clock::now(), last_data = Clock::now();
  Clock::time_point last_ins = Clock::time_point::min(), last_returns = Clock::time_point::min();
  std::int64_t last_published_ns = 0, last_health_written_ns = 0;
  std::uint64_t ins_in = 0, returns_in = 0, last_ins_in = 0, last_returns_in = 0;
  std::uint64_t lines_lost_without_log = 0;
  Clock::time_point last_rate = Clock::now();
  bool stopping = false;
  int sorties_opened = 0;
  std::uint32_t last_ins_pubs = 0, last_ret_pubs = 0;
  std::uint64_t last_lost = 0, last_rejected = 0, last_outliers = 0, last_jumps = 0, last_jumps_back = 0;
  Clock::time_point last_outlier_at = Clock::now();
  Notice ins_silent{"INS stream silent"}, lidar_silent{"lidar stream silent"}, nothing_heard{"no sensor data"};
  Notice other_sensor{"data of another sensor ignored"}, log_failing{"sortie files not written"};
  Notice time_outliers{"samples far from their stream's time rejected"};
  Notice dds_failing{"DDS write failed"}, handler_failing{"internal error, recovered"};
  Notice history_failing{"history database not written"};

  std::unique_ptr<transport::Participant> participant;
  std::unique_ptr<transport::CalibrationPublisher> publisher;
  std::unique_ptr<transport::SensorSubscriber> subscriber;

  Impl(Config c, ServiceOptions o)
      : cfg(std::move(c)),
        opts(std::move(o)),
        queue(IngestQueue::Limits{cfg.queue_returns, std::max<std::size_t>(256u << 20, cfg.queue_returns * 48)}),
        sensor(make_sensor(cfg)),
        topts(transport_options(cfg)) {}

  ~Impl() {
    subscriber.reset();
    publisher.reset();
    participant.reset();
  }

  // Runs a handler; an exception is logged (once per kind) and the daemon goes on.
  template <class F>
  void guarded(const char* where, F&& f) {
    try {
      f();
      if (handler_failing.on() && std::string(where) == "drain") handler_failing.set(false);
    } catch (const std::exception& e) {
      handler_failing.set(true, std::string(where) + ": " + e.what());
    }
  }

  // --- DDS side (Cyclone threads) ---------------------------------------------------------
  void wake() { asio::post(io, [this] { guarded("drain", [this] { drain(); }); }); }

  void start_dds() {
    participant = std::make_unique<transport::Participant>(topts.domain_id);
    publisher = std::make_unique<transport::CalibrationPublisher>(*participant, topts);
    const Eigen::Vector3d def_att = cfg.ins_sigma_attitude_rad, def_pos = cfg.ins_sigma_position_m;
    subscriber = std::make_unique<transport::SensorSubscriber>(
        *participant, topts,
        transport::SensorSubscriber::Callbacks{
            [this, def_att, def_pos](const std::string&, const InsSample& s) {
              InsSample x = s;
              for (int k = 0; k < 3; ++k) {
                if (x.sigma_attitude_rad[k] <= 0) x.sigma_attitude_rad[k] = def_att[k];
                if (x.sigma_position_m[k] <= 0) x.sigma_position_m[k] = def_pos[k];
              }
              if (queue.push_ins(x)) wake();
            },
            [this](const std::string&, std::vector<ReturnSample>& batch) {
              switch (queue.push_returns(std::move(batch))) {
                case IngestQueue::Push::queued_first:
                  wake();
                  return true;
                case IngestQueue::Push::queued:
                case IngestQueue::Push::refused:
                  return true;
                case IngestQueue::Push::full:
                  return false;
              }
              return true;
            }});
  }

  // --- io thread --------------------------------------------------------------------------
  void open_sortie() {
    monitor = std::make_unique<Monitor>(sensor, monitor_options(cfg));
    // An explicit --sortie-id names the first sortie of this run; later ones (after an idle gap
    // or a clock jump) get a suffix, so that none continues a sortie that was closed.
    ++sorties_opened;
    const std::string wanted =
        opts.sortie_id.empty() || sorties_opened == 1 ? opts.sortie_id : opts.sortie_id + "-" + std::to_string(sorties_opened);
    try {
      log = std::make_unique<SortieLog>(cfg.log_dir, cfg.sensor_id, wanted, cfg.sortie_idle_s);
      sortie_id = log->id();
      log_failing.set(false);
    } catch (const std::exception& e) {
      // No files: estimating and alerting over DDS and the journal go on; the files are retried.
      log.reset();
      if (sortie_id.empty()) sortie_id = wanted.empty() ? utc_sortie_id() : wanted;
      log_failing.set(true, std::string(e.what()) + "; estimating and alerting go on over DDS and the journal");
      schedule_log_retry();
    }
    record = std::make_unique<SortieRecord>(cfg.sensor_id, sortie_id);
    record->set_thresholds(cfg.detection.k_warning, cfg.detection.k_drift);
    record->set_window_s(cfg.window_s, history::estimate_spacing_s(cfg));
    if (log && log->continued()) {
      record->restore(log->previous().first_health, log->previous().last_health, log->previous().alerts);
    }
    spdlog::info("sortie {} {}{}", sortie_id, log && log->continued() ? "continued" : "started",
                 log ? " in " + log->dir().string() : " (not written to files)");
  }

  void schedule_log_retry() {
    log_retry_timer.expires_after(std::chrono::seconds(10));
    log_retry_timer.async_wait([this](boost::system::error_code ec) {
      if (ec || log || !record || stopping) return;
      guarded("log retry", [this] {
        try {
          log = std::make_unique<SortieLog>(cfg.log_dir, cfg.sensor_id, sortie_id, cfg.sortie_idle_s);
          log_failing.set(false);
        } catch (const std::exception&) {
          schedule_log_retry();
        }
      });
    });
  }

  DaemonCounts daemon_counts() const {
    return {queue.counters().refused_returns + subscriber->counters().refused_returns.load(),
            lines_lost_without_log + (log ? log->lines_lost() : 0)};
  }

  bool write_line(bool health_line, const nlohmann::json& j) {
    if (!log) {
      ++lines_lost_without_log;
      return false;
    }
    const bool ok = health_line ? log->health(j) : log->alert(j);
    if (ok != !log_failing.on()) {
      log_failing.set(!ok, log->dir().string() + ": " + log->last_error() + " (" + std::to_string(log->lines_lost()) +
                               " lines lost so far); estimating and alerting go on over DDS and the journal");
    }
    return ok;
  }

  void drain() {
    std::deque<IngestQueue::Item> items = queue.take_all();
    if (!items.empty() && !stopping) {
      if (!monitor) open_sortie();
      last_data = Clock::now();
      for (auto& it : items) {
        if (it.is_ins) {
          ++ins_in;
          last_ins = Clock::now();
          monitor->push_ins(it.ins);
          record->note_data(it.ins.time_ns);
        } else {
          returns_in += it.returns.size();
          last_returns = Clock::now();
          for (const auto& r : it.returns) monitor->push_return(r);
        }
        // Release after every item: the aligner's buffer is sized for the lag, not for a backlog.
        handle(monitor->poll());
      }
      // Nothing more to align: the updates of the batch the estimator's thread has come now,
      // not with the next data.
      handle(monitor->collect());
    }
    // Room again: what waits in the DDS reader comes in now.
    if (subscriber && subscriber->backlogged()) subscriber->resume();
  }

  // Alerts proper (drift, warning, blind) are marked ALERT; other state changes are plain.
  static void log_alert(const Alert& a) {
    switch (a.level) {
      case ParamState::drift:
        spdlog::critical("ALERT {}", a.message);
        break;
      case ParamState::warning:
      case ParamState::blind:
        spdlog::warn("ALERT {}", a.message);
        break;
      default:
        spdlog::info("state: {}", a.message);
    }
  }

  void publish(const auto& message) {
    try {
      publisher->publish(message);
      dds_failing.set(false);
    } catch (const std::exception& e) {
      dds_failing.set(true, e.what());
    }
  }

  void handle(const std::vector<MonitorUpdate>& ups) {
    for (const auto& u : ups) {
      const DataProblem previous = record->has_report() ? record->latest().data : DataProblem{};
      const UpdateReport& r = record->add(u, *monitor, daemon_counts());
      if (u.data.kind != previous.kind) {
        if (!u.data.reason.empty()) {
          spdlog::warn("data: {}; {}", u.data.reason, u.data.advice);
        } else {
          spdlog::info("data: usable again");
        }
      }
      if (u.estimate.change_at_ns) {
        spdlog::warn("calibration change detected: the window restarts at {:.1f} s of sensor time",
                     static_cast<double>(*u.estimate.change_at_ns) * 1e-9);
      }
      for (const auto& a : u.alerts) {
        log_alert(a);
        write_line(false, alert_json(a));
        publish(transport::AlertMessage{cfg.sensor_id, a, {}});
      }
      maybe_publish_estimate(r);
    }
  }

  // Estimates go out at publish_rate_hz of sensor time: the same as wall time in flight, and
  // a line per sensor second in health.jsonl when a recording is replayed faster.
  void maybe_publish_estimate(const UpdateReport& r) {
    const auto every = static_cast<std::int64_t>(1e9 / cfg.publish_rate_hz);
    if (last_published_ns != 0 && r.estimate.time_ns - last_published_ns < every) return;
    last_published_ns = r.estimate.time_ns;
    publish(estimate_message(r));
    if (write_line(true, health_json(r))) last_health_written_ns = r.estimate.time_ns;
  }

  // What is wrong now, once per condition, for the journal and the health topic.
  std::string check_liveness(const transport::SubscriberCounters& sc) {
    const bool sortie = monitor != nullptr;
    const double silence = cfg.stream_silence_s;
    const double ins_quiet = last_ins == Clock::time_point::min() ? seconds_since(started) : seconds_since(last_ins);
    const double ret_quiet = last_returns == Clock::time_point::min() ? seconds_since(started) : seconds_since(last_returns);
    char b[256];
    std::snprintf(b, sizeof b, "no INS solution for %.0f s while lidar returns arrive (topic %s, dds.ins_id '%s')", ins_quiet,
                  topts.topics.ins.c_str(), cfg.dds_ins_id.c_str());
    ins_silent.set(sortie && ins_quiet > silence && ret_quiet < silence, b);
    std::snprintf(b, sizeof b, "no lidar returns for %.0f s while INS solutions arrive (topic %s, sensor.id '%s')", ret_quiet,
                  topts.topics.returns.c_str(), cfg.sensor_id.c_str());
    lidar_silent.set(sortie && ret_quiet > silence && ins_quiet < silence, b);
    std::snprintf(b, sizeof b,
                  "nothing received for %.0f s on DDS domain %u (topics %s and %s; %u INS and %u lidar publishers matched)",
                  std::min(ins_quiet, ret_quiet), cfg.dds_domain_id, topts.topics.ins.c_str(), topts.topics.returns.c_str(),
                  sc.ins_publishers.load(), sc.returns_publishers.load());
    nothing_heard.set(ins_quiet > 30.0 && ret_quiet > 30.0 && !stopping, b);
    const std::string other = subscriber->last_other_sensor();
    other_sensor.set(!other.empty() && sc.other_sensor > 0,
                     "samples of sensor '" + other + "' ignored: this daemon monitors '" + cfg.sensor_id +
                         "' (sensor.id) and INS '" + (cfg.dds_ins_id.empty() ? "any" : cfg.dds_ins_id) + "' (dds.ins_id)");
    // Outliers: said when they start, over once none has come for 30 s (not at every second).
    const std::uint64_t outliers = sc.time_outliers + sc.time_backwards;
    if (outliers > last_outliers) {
      std::snprintf(b, sizeof b, "%llu samples rejected so far (%llu far ahead, %llu behind)",
                    static_cast<unsigned long long>(outliers), static_cast<unsigned long long>(sc.time_outliers.load()),
                    static_cast<unsigned long long>(sc.time_backwards.load()));
      time_outliers.set(true, b);
      last_outliers = outliers;
      last_outlier_at = Clock::now();
    } else if (seconds_since(last_outlier_at) > 30.0) {
      time_outliers.set(false);
    }
    // A stream that resumes ahead after a silence is a gap, which the estimator handles. A
    // confirmed jump back in time is not: data either side of it cannot share a window (all
    // that follows would be "late"), so the sortie ends here and the next data open a new one.
    if (sc.time_jumps > last_jumps) {
      const bool back = sc.time_jumps_back > last_jumps_back;
      last_jumps = sc.time_jumps;
      last_jumps_back = sc.time_jumps_back;
      if (back) {
        spdlog::warn("a sensor clock jumped back ({} such jumps so far: samples far behind the stream agreed with each other)",
                     sc.time_jumps_back.load());
        end_sortie("a sensor clock jumped back");
      } else {
        spdlog::info("a sensor stream resumed more than {:.0f} s of its own time after it stopped", cfg.max_time_jump_s);
      }
    }
    std::string problems;
    for (const Notice* n : {&nothing_heard, &ins_silent, &lidar_silent, &other_sensor, &log_failing, &time_outliers, &dds_failing,
                            &history_failing}) {
      if (n->on()) problems += (problems.empty() ? "" : "; ") + n->what() + ": " + n->detail();
    }
    return problems;
  }

  void publish_health() {
    guarded("health", [this] {
      subscriber->poll_status();
      const auto& sc = subscriber->counters();
      transport::HealthMessage h;
      h.sensor_id = cfg.sensor_id;
      h.time_ns =
          std::chrono::duration_cast<std::chrono::nanoseconds>(std::chrono::system_clock::now().time_since_epoch()).count();
      h.uptime_s = seconds_since(started);
      const double dt = seconds_since(last_rate);
      h.ins_rate_hz = dt > 0 ? static_cast<double>(ins_in - last_ins_in) / dt : 0.0;
      h.returns_rate_hz = dt > 0 ? static_cast<double>(returns_in - last_returns_in) / dt : 0.0;
      last_ins_in = ins_in;
      last_returns_in = returns_in;
      last_rate = Clock::now();
      h.ins_received = sc.ins_received;
      h.returns_received = sc.returns_received;
      h.returns_processed = returns_in;
      h.dropped_invalid = sc.invalid_ins + sc.invalid_returns + sc.invalid_batches + sc.time_backwards + sc.time_outliers;
      if (monitor) {
        const auto& c = monitor->counters();
        h.dropped_invalid += c.dropped_invalid;
        h.dropped_not_surface = c.dropped_not_surface;
        h.dropped_outside_ins = c.dropped_outside_ins;
        h.dropped_ins_gap = c.dropped_ins_gap;
        h.dropped_late = c.dropped_late;
        h.dropped_duplicate = c.dropped_duplicate;
        h.dropped_overflow = c.dropped_overflow;
      }
      h.dropped_decimated = daemon_counts().refused_returns;
      h.samples_lost = sc.samples_lost;
      h.samples_rejected = sc.samples_rejected;
      h.queue_depth = static_cast<std::uint32_t>(std::min<std::size_t>(queue.queued_returns(), UINT32_MAX));
      h.queue_capacity = static_cast<std::uint32_t>(std::min<std::size_t>(cfg.queue_returns, UINT32_MAX));
      h.ins_publishers = sc.ins_publishers;
      h.returns_publishers = sc.returns_publishers;
      if (h.ins_publishers != last_ins_pubs || h.returns_publishers != last_ret_pubs) {
        spdlog::info("publishers matched: {} INS, {} lidar (were {} and {})", h.ins_publishers, h.returns_publishers,
                     last_ins_pubs, last_ret_pubs);
        last_ins_pubs = h.ins_publishers;
        last_ret_pubs = h.returns_publishers;
      }
      if (h.samples_lost > last_lost || h.samples_rejected > last_rejected) {
        spdlog::warn("DDS samples lost {} and rejected {} so far", h.samples_lost, h.samples_rejected);
        last_lost = h.samples_lost;
        last_rejected = h.samples_rejected;
      }
      h.sortie_id = monitor ? sortie_id : "";
      h.time_outliers = sc.time_outliers;
      h.other_sensor = sc.other_sensor;
      h.ins_silent_s = last_ins == Clock::time_point::min() ? -1.0 : seconds_since(last_ins);
      h.returns_silent_s = last_returns == Clock::time_point::min() ? -1.0 : seconds_since(last_returns);
      h.log_lines_lost = daemon_counts().log_lines_lost;
      h.problems = check_liveness(sc);
      publish(h);
    });
    health_timer.expires_after(period(cfg.health_rate_hz));
    health_timer.async_wait([this](boost::system::error_code ec) {
      if (!ec) publish_health();
    });
  }

  nlohmann::json transport_summary() const {
    const auto& sc = subscriber->counters();
    return {{"ins_received", sc.ins_received.load()},       {"returns_received", sc.returns_received.load()},
            {"invalid_ins", sc.invalid_ins.load()},         {"invalid_returns", sc.invalid_returns.load()},
            {"invalid_batches", sc.invalid_batches.load()}, {"time_backwards", sc.time_backwards.load()},
            {"time_outliers", sc.time_outliers.load()},     {"time_jumps", sc.time_jumps.load()},
            {"time_unconfirmed", sc.time_unconfirmed.load()}, {"time_jumps_back", sc.time_jumps_back.load()},
            {"other_sensor", sc.other_sensor.load()},       {"batch_sequence_gaps", sc.batch_sequence_gaps.load()},
            {"samples_lost", sc.samples_lost.load()},       {"returns_processed", returns_in}};
  }

  void end_sortie(const char* why) {
    if (!monitor) return;
    guarded("end of sortie", [this, why] {
      drain();
      handle(monitor->finish());
      // The last estimate, unless it is already the last line written.
      if (record->has_report() && record->latest().estimate.time_ns != last_health_written_ns) {
        write_line(true, health_json(record->latest()));
      }
      const nlohmann::json summary = record->summary(transport_summary());
      const bool written = log && log->close(summary);
      spdlog::info("sortie {} closed ({}): {} blocks used, {} excluded, {} alerts; {}", sortie_id, why, record->blocks_used(),
                   record->blocks_excluded(), record->alert_count(),
                   written ? "summary in " + (log->dir() / "summary.json").string()
                           : std::string("summary NOT written: ") + (log ? log->last_error() : "no sortie files"));
      // The track for QGIS / Google Earth beside the summary; the logs stay the source of truth
      // (`calmon report` writes it again from them).
      if (written) {
        // The logs read once for both (a 5-hour sortie's health.jsonl is about 30 MB).
        std::optional<SortieLogs> logs;
        try {
          logs = read_sortie_logs(log->dir());
          const TrackSummary t = write_sortie_track(*logs, log->dir() / "track.geojson");
          spdlog::info("sortie {}: track in {} ({} stretches, {} alerts)", sortie_id, (log->dir() / "track.geojson").string(),
                       t.stretches, t.alerts);
        } catch (const std::exception& e) {
          spdlog::warn("sortie {}: track.geojson not written ({}); `calmon report {}` writes it from the logs", sortie_id,
                       e.what(), log->dir().string());
        }
        const std::optional<history::Sortie> recorded = record_history(logs ? &*logs : nullptr);
        try {
          if (!logs) logs = read_sortie_logs(log->dir());
          // The report shows the parameters across this sensor's sorties from the database (the
          // sortie as just read for it, not read again).
          const HistoryView hv = recorded ? history::history_for_report(cfg.history_store(), *recorded)
                                          : history::history_for_report(cfg.history_store(), log->dir(), *logs);
          const SortieReportSummary r = write_sortie_report(log->dir(), *logs, log->dir() / "report.html", &hv);
          spdlog::info("sortie {}: report in {} ({} estimates, {} parameters, {} alerts)", sortie_id,
                       (log->dir() / "report.html").string(), r.estimates, r.parameters, r.alerts);
        } catch (const std::exception& e) {
          spdlog::warn("sortie {}: report.html not written ({}); `calmon report {}` writes it from the logs", sortie_id,
                       e.what(), log->dir().string());
        }
      }
    });
    log.reset();
    record.reset();
    monitor.reset();
    last_published_ns = last_health_written_ns = 0;
    sortie_id.clear();
    // The next sortie's streams establish their time afresh (a clock that jumped back, a new
    // recording).
    if (subscriber) subscriber->reset_times();
  }

  history::ReadOptions history_read_options() const {
    history::ReadOptions ro;
    ro.series_interval_s = cfg.history_series_interval_s;
    ro.estimate_spacing_s = history::estimate_spacing_s(cfg);
    return ro;
  }

  // The closed sortie into the history database. If it cannot be written the sortie's files stay
  // the record (the next start, or the next sortie written, imports it); said once, and in the
  // health status until it works.
  // Returns the sortie as read from its files (nullopt when they could not be read).
  std::optional<history::Sortie> record_history(const SortieLogs* logs) {
    const std::string store_name = cfg.history_store();
    std::optional<history::Sortie> read;
    try {
      read = logs ? history::sortie_from_logs(log->dir(), *logs, history_read_options())
                  : history::sortie_from_dir(log->dir(), history_read_options());
      const history::Sortie& s = *read;
      const auto store = history::Store::open(store_name);
      const history::PutResult r = store->put(s);
      spdlog::info("sortie {}: {} in the history {}", sortie_id, history::to_string(r), store->name());
      if (history_failing.on()) {
        // The database is back: the sorties it missed meanwhile, now rather than at the next start.
        const history::ImportResult caught_up =
            history::import_log_dir(*store, cfg.log_dir, cfg.sensor_id, "", history_read_options());
        if (caught_up.stored + caught_up.replaced > 0) {
          spdlog::info("history {}: {} sorties it had missed imported", store->name(), caught_up.stored + caught_up.replaced);
        }
      }
      history_failing.set(false);
    } catch (const std::exception& e) {
      history_failing.set(true, std::string(e.what()) + "; the sortie's files stay its record and the next start imports it");
    }
    return read;
  }

  // At start: the sorties of this sensor the database missed (it was down, the disk full, or the
  // daemon stopped between summary.json and the database).
  void import_history() {
    std::error_code ec;
    if (!std::filesystem::is_directory(std::filesystem::path(cfg.log_dir) / cfg.sensor_id, ec)) return;
    try {
      const auto store = history::Store::open(cfg.history_store());
      const history::ImportResult r =
          history::import_log_dir(*store, cfg.log_dir, cfg.sensor_id, "", history_read_options());
      if (r.stored + r.replaced > 0) {
        spdlog::info("history {}: {} sorties imported from {}, {} updated, {} already stored", store->name(), r.stored,
                     cfg.log_dir, r.replaced, r.already_stored);
      }
      // Each sortie named, up to a few (a database refusing them all would repeat one reason).
      for (std::size_t i = 0; i < r.problems.size() && i < 3; ++i) spdlog::warn("history: sortie not imported: {}", r.problems[i]);
      if (r.problems.size() > 3) spdlog::warn("history: {} more sorties not imported", r.problems.size() - 3);
      history_failing.set(false);
    } catch (const std::exception& e) {
      history_failing.set(true, std::string(e.what()) + "; the sortie files stay the record and the next start imports them");
    }
  }

  void check_idle() {
    if (monitor && seconds_since(last_data) > cfg.sortie_idle_s) end_sortie("idle");
    idle_timer.expires_after(std::chrono::seconds(1));
    idle_timer.async_wait([this](boost::system::error_code ec) {
      if (!ec) check_idle();
    });
  }

  // SIGHUP: the reference calibration, its sigmas and the tolerances are applied without losing
  // the window; everything else needs a restart and is said so, not pretended.
  void reload() {
    if (opts.config_file.empty()) {
      spdlog::warn("SIGHUP: no configuration file to reload (running on the embedded default)");
      return;
    }
    try {
      const Config c = load_config(opts.config_file);
      Config applied = cfg;
      applied.reference = c.reference;
      applied.reference_sigma = c.reference_sigma;
      applied.tolerance = c.tolerance;
      const std::vector<std::string> other = changed_keys(to_toml(applied), to_toml(c));
      cfg = applied;
      if (monitor) monitor->set_reference(c.reference, c.reference_sigma, c.tolerance);
      spdlog::info("SIGHUP: reference calibration and tolerances reloaded from {} (window kept)", opts.config_file.string());
      if (!other.empty()) {
        std::string list;
        for (const auto& k : other) list += (list.empty() ? "" : ", ") + k;
        spdlog::warn("SIGHUP: {} changed too; these need a restart and were NOT applied", list);
      }
    } catch (const std::exception& e) {
      spdlog::error("SIGHUP: {}; keeping the previous reference", e.what());
    }
  }

  void shutdown(const char* why) {
    if (stopping) return;
    sd_notify(0, "STOPPING=1");
    spdlog::info("stopping ({})", why);
    end_sortie(why);
    stopping = true;
    // Reverse order of start: readers, then writers.
    subscriber.reset();
    publisher.reset();
    participant.reset();
    for (auto* t : {&health_timer, &idle_timer, &watchdog_timer, &stop_timer, &log_retry_timer}) t->cancel();
    signals.cancel();
    io.stop();
  }

  void wait_signal() {
    signals.async_wait([this](boost::system::error_code ec, int sig) {
      if (ec) return;
      if (sig == SIGHUP) {
        reload();
        wait_signal();
      } else {
        shutdown(sig == SIGTERM ? "SIGTERM" : "SIGINT");
      }
    });
  }

  void watchdog(std::chrono::microseconds every) {
    sd_notify(0, "WATCHDOG=1");
    watchdog_timer.expires_after(every);
    watchdog_timer.async_wait([this, every](boost::system::error_code ec) {
      if (!ec) watchdog(every);
    });
  }

  int run() {
    for (const std::string& w : config_warnings(cfg)) spdlog::warn("{}", w);
    lock = std::make_unique<InstanceLock>(cfg.dds_domain_id, cfg.sensor_id);
    import_history();
    start_dds();
    wait_signal();
    health_timer.expires_after(period(cfg.health_rate_hz));
    health_timer.async_wait([this](boost::system::error_code ec) {
      if (!ec) publish_health();
    });
    check_idle();
    std::uint64_t usec = 0;
    if (sd_watchdog_enabled(0, &usec) > 0) watchdog(std::chrono::microseconds(usec / 2));
    if (opts.run_for_s > 0) {
      stop_timer.expires_after(std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(opts.run_for_s)));
      stop_timer.async_wait([this](boost::system::error_code ec) {
        if (!ec) shutdown("run time elapsed");
      });
    }
    sd_notify(0, "READY=1");
    spdlog::info("calmond ready: sensor {} on DDS domain {}, topics {}/*, logs in {}", cfg.sensor_id, cfg.dds_domain_id,
                 cfg.dds_topic_prefix, cfg.log_dir);
    io.run();
    return 0;
  }
};

Service::Service(Config config, ServiceOptions options) : impl_(std::make_unique<Impl>(std::move(config), std::move(options))) {}
Service::~Service() = default;
int Service::run() { return impl_->run(); }

}  // namespace calmon
