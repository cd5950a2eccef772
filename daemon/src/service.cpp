#include <utility>  // before Asio: Boost 1.74's Asio needs std::exchange under C++20

#include "calmon/service.hpp"

#include "calmon/monitor.hpp"
#include "calmon/sortie_log.hpp"
#include "calmon/transport/bus.hpp"

#include <boost/asio.hpp>
#include <spdlog/spdlog.h>
#include <systemd/sd-daemon.h>

#include <atomic>
#include <chrono>
#include <deque>
#include <map>
#include <mutex>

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
  return t;
}

std::chrono::nanoseconds period(double hz) {
  return std::chrono::nanoseconds(static_cast<std::int64_t>(1e9 / hz));
}

}  // namespace

struct Service::Impl {
  Config cfg;
  ServiceOptions opts;
  asio::io_context io;
  asio::signal_set signals{io, SIGINT, SIGTERM, SIGHUP};
  asio::steady_timer health_timer{io}, idle_timer{io}, watchdog_timer{io}, stop_timer{io};
  std::shared_ptr<const SensorModel> sensor;
  transport::TransportOptions topts;
  std::unique_ptr<transport::Participant> participant;
  std::unique_ptr<transport::CalibrationPublisher> publisher;
  std::unique_ptr<transport::SensorSubscriber> subscriber;

  // Hand-over from the DDS threads.
  struct Item {
    bool is_ins = false;
    InsSample ins;
    std::vector<ReturnSample> returns;
  };
  std::mutex qmu;
  std::deque<Item> queue;
  std::size_t queued_batches = 0;
  std::atomic<bool> drain_posted{false};
  std::atomic<std::uint64_t> decimated{0};

  // Estimation and the sortie (io thread only).
  std::unique_ptr<Monitor> monitor;
  std::unique_ptr<SortieLog> sortie;
  std::optional<WindowEstimate> latest;
  Clock::time_point started = Clock::now(), last_data = Clock::now();
  std::int64_t first_data_ns = 0, last_data_ns = 0, last_published_ns = 0;
  std::array<std::size_t, kNumBlockStatus> blocks_by_status{};
  DataProblem data_problem;
  std::vector<Alert> alerts;
  std::array<double, kNumParams> worst_stat{};
  std::array<std::int64_t, kNumParams> worst_time{};
  std::uint64_t ins_in = 0, returns_in = 0, last_ins_in = 0, last_returns_in = 0;
  Clock::time_point last_rate = Clock::now();
  bool stopping = false;
  std::uint32_t last_ins_pubs = 0, last_ret_pubs = 0;
  std::uint64_t last_lost = 0, last_rejected = 0;

  Impl(Config c, ServiceOptions o) : cfg(std::move(c)), opts(std::move(o)), sensor(make_sensor(cfg)), topts(transport_options(cfg)) {
    worst_stat.fill(-1e300);
  }

  // --- DDS side -------------------------------------------------------------------------
  void enqueue(Item&& it) {
    {
      std::lock_guard lk(qmu);
      if (queue.size() >= cfg.queue_capacity) {
        // Falling behind: thin the returns, keep every INS solution.
        if (!it.is_ins) {
          decimated += it.returns.size();
          return;
        }
        for (auto q = queue.begin(); q != queue.end(); ++q) {
          if (!q->is_ins) {
            decimated += q->returns.size();
            queue.erase(q);
            --queued_batches;
            break;
          }
        }
      }
      if (!it.is_ins) ++queued_batches;
      queue.push_back(std::move(it));
    }
    if (!drain_posted.exchange(true)) asio::post(io, [this] { drain(); });
  }

  void start_dds() {
    participant = std::make_unique<transport::Participant>(topts.domain_id);
    publisher = std::make_unique<transport::CalibrationPublisher>(*participant, topts);
    const Eigen::Vector3d def_att = cfg.ins_sigma_attitude_rad, def_pos = cfg.ins_sigma_position_m;
    subscriber = std::make_unique<transport::SensorSubscriber>(
        *participant, topts,
        transport::SensorSubscriber::Callbacks{
            [this, def_att, def_pos](const std::string&, const InsSample& s) {
              Item it;
              it.is_ins = true;
              it.ins = s;
              for (int k = 0; k < 3; ++k) {
                if (it.ins.sigma_attitude_rad[k] <= 0) it.ins.sigma_attitude_rad[k] = def_att[k];
                if (it.ins.sigma_position_m[k] <= 0) it.ins.sigma_position_m[k] = def_pos[k];
              }
              enqueue(std::move(it));
            },
            [this](const std::string&, std::vector<ReturnSample>&& r) {
              Item it;
              it.returns = std::move(r);
              enqueue(std::move(it));
            }});
  }

  // --- io thread ------------------------------------------------------------------------
  void open_sortie() {
    sortie = std::make_unique<SortieLog>(cfg.log_dir, cfg.sensor_id, opts.sortie_id, cfg.sortie_idle_s);
    monitor = std::make_unique<Monitor>(sensor, monitor_options(cfg));
    spdlog::info("sortie {} {} in {}", sortie->id(), sortie->continued() ? "continued" : "started", sortie->dir().string());
    blocks_by_status.fill(0);
    data_problem = {};
    alerts.clear();
    worst_stat.fill(-1e300);
    first_data_ns = 0;
  }

  void drain() {
    std::deque<Item> items;
    {
      std::lock_guard lk(qmu);
      items.swap(queue);
      queued_batches = 0;
      drain_posted = false;
    }
    if (items.empty() || stopping) return;
    if (!sortie) open_sortie();
    last_data = Clock::now();
    for (auto& it : items) {
      if (it.is_ins) {
        ++ins_in;
        monitor->push_ins(it.ins);
        if (first_data_ns == 0) first_data_ns = it.ins.time_ns;
        last_data_ns = std::max(last_data_ns, it.ins.time_ns);
      } else {
        returns_in += it.returns.size();
        for (const auto& r : it.returns) monitor->push_return(r);
      }
      // Release after every item: the aligner's buffer is sized for the lag, not for a backlog.
      handle(monitor->poll());
    }
  }

  // Alerts proper (drift, warning, blind) are marked ALERT; other state changes are plain.
  void log_alert(const Alert& a) {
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

  HealthContext health_context() const { return {blocks_by_status, decimated.load(), data_problem}; }

  void handle(const std::vector<MonitorUpdate>& ups) {
    for (const auto& u : ups) {
      ++blocks_by_status[static_cast<std::size_t>(u.block.status)];
      if (u.data.kind != data_problem.kind) {
        if (!u.data.reason.empty()) spdlog::warn("data: {}; {}", u.data.reason, u.data.advice);
        else if (!data_problem.reason.empty()) spdlog::info("data: usable again");
      }
      data_problem = u.data;
      if (u.estimate.change_at_ns) {
        spdlog::warn("calibration change detected: the window restarts at {:.1f} s of sensor time",
                     static_cast<double>(*u.estimate.change_at_ns) * 1e-9);
      }
      latest = u.estimate;
      for (Param p : u.estimate.estimated) {
        const auto& st = monitor->detector().status(p);
        if (judged(st.state) && st.statistic > worst_stat[static_cast<std::size_t>(index(p))]) {
          worst_stat[static_cast<std::size_t>(index(p))] = st.statistic;
          worst_time[static_cast<std::size_t>(index(p))] = u.estimate.time_ns;
        }
      }
      for (const auto& a : u.alerts) {
        alerts.push_back(a);
        log_alert(a);
        sortie->alert(alert_json(a));
        publisher->publish(transport::AlertMessage{cfg.sensor_id, a});
      }
      maybe_publish_estimate();
    }
  }

  transport::EstimateMessage estimate_message(const WindowEstimate& e) const {
    const DriftDetector& d = monitor->detector();
    transport::EstimateMessage m;
    m.sensor_id = cfg.sensor_id;
    m.time_ns = e.time_ns;
    m.window_s = e.span_s;
    m.blocks_used = static_cast<std::uint32_t>(e.blocks_used);
    m.blocks_excluded = static_cast<std::uint32_t>(e.blocks_excluded);
    m.returns_used = e.returns_used;
    m.returns_rejected = e.returns_rejected;
    m.sigma0_squared = e.sigma0_squared;
    m.tpu_horizontal_m = e.tpu_horizontal_m;
    m.tpu_vertical_m = e.tpu_vertical_m;
    m.joint_chi2 = d.joint().chi2;
    m.joint_dof = static_cast<std::uint32_t>(d.joint().dof);
    m.joint_threshold = d.joint().threshold;
    for (int i = 0; i < kNumParams; ++i) {
      const Param p = param_at(i);
      auto& q = m.parameters[static_cast<std::size_t>(i)];
      q.estimated = std::find(e.estimated.begin(), e.estimated.end(), p) != e.estimated.end();
      q.observable = q.estimated && judged(d.status(p).state);
      q.value = e.estimate[i];
      q.sigma = e.sigma[i];
      q.reference = d.reference()[i];
      q.reference_sigma = d.reference_sigma()[i];
      q.tolerance = d.tolerance()[i];
      q.statistic = d.status(p).statistic;
      q.state = d.status(p).state;
    }
    for (const auto& u : e.unobservable) {
      if (!m.advice.empty()) m.advice += "; ";
      m.advice += std::string(name(u.param)) + ": " + std::string(manoeuvre_advice(u.param));
    }
    m.valid = e.valid;
    m.calibrated = e.calibrated;
    m.roughness_m = e.roughness_m;
    for (std::size_t k = 1; k < blocks_by_status.size(); ++k) {
      m.blocks_excluded_by_reason[k - 1] = static_cast<std::uint32_t>(blocks_by_status[k]);
    }
    m.changes_detected = static_cast<std::uint32_t>(e.changes_detected);
    m.data_problem = data_problem.reason;
    m.data_advice = data_problem.advice;
    return m;
  }

  // Estimates go out at publish_rate_hz of sensor time: the same as wall time in flight, and
  // a line per sensor second in health.jsonl when a recording is replayed faster.
  void maybe_publish_estimate() {
    if (!latest || !monitor) return;
    const auto every = static_cast<std::int64_t>(1e9 / cfg.publish_rate_hz);
    if (last_published_ns != 0 && latest->time_ns - last_published_ns < every) return;
    last_published_ns = latest->time_ns;
    publisher->publish(estimate_message(*latest));
    sortie->health(health_json(*latest, monitor->detector(), monitor->counters(), health_context()));
  }

  void publish_health() {
    subscriber->poll_status();
    const auto& sc = subscriber->counters();
    transport::HealthMessage h;
    h.sensor_id = cfg.sensor_id;
    h.time_ns = std::chrono::duration_cast<std::chrono::nanoseconds>(std::chrono::system_clock::now().time_since_epoch()).count();
    h.uptime_s = std::chrono::duration<double>(Clock::now() - started).count();
    const double dt = std::chrono::duration<double>(Clock::now() - last_rate).count();
    h.ins_rate_hz = dt > 0 ? static_cast<double>(ins_in - last_ins_in) / dt : 0.0;
    h.returns_rate_hz = dt > 0 ? static_cast<double>(returns_in - last_returns_in) / dt : 0.0;
    last_ins_in = ins_in;
    last_returns_in = returns_in;
    last_rate = Clock::now();
    h.ins_received = sc.ins_received;
    h.returns_received = sc.returns_received;
    h.returns_processed = returns_in;
    h.dropped_invalid = sc.invalid_ins + sc.invalid_returns + sc.invalid_batches + sc.time_backwards;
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
    h.dropped_decimated = decimated;
    h.samples_lost = sc.samples_lost;
    h.samples_rejected = sc.samples_rejected;
    {
      std::lock_guard lk(qmu);
      h.queue_depth = static_cast<std::uint32_t>(queue.size());
    }
    h.queue_capacity = static_cast<std::uint32_t>(cfg.queue_capacity);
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
    h.sortie_id = sortie ? sortie->id() : "";
    publisher->publish(h);
    health_timer.expires_after(period(cfg.health_rate_hz));
    health_timer.async_wait([this](boost::system::error_code ec) {
      if (!ec) publish_health();
    });
  }

  nlohmann::json summary() const {
    nlohmann::json s;
    s["sortie_id"] = sortie->id();
    s["sensor_id"] = cfg.sensor_id;
    s["start_time_s"] = static_cast<double>(first_data_ns) * 1e-9;
    s["end_time_s"] = static_cast<double>(last_data_ns) * 1e-9;
    s["duration_s"] = static_cast<double>(last_data_ns - first_data_ns) * 1e-9;
    std::size_t excluded = 0;
    for (std::size_t k = 1; k < blocks_by_status.size(); ++k) excluded += blocks_by_status[k];
    const AlignerCounters& c = monitor->counters();
    s["coverage"] = {{"blocks_used", blocks_by_status[0]},
                     {"blocks_excluded", excluded},
                     {"excluded_by_reason", excluded_json(blocks_by_status)},
                     {"returns_received", returns_in},
                     {"returns_released", c.returns_released},
                     {"returns_dropped", c.dropped()},
                     {"returns_decimated", decimated.load()}};
    const auto& sc = subscriber->counters();
    s["transport"] = {{"ins_received", sc.ins_received.load()},         {"returns_received", sc.returns_received.load()},
                      {"invalid_ins", sc.invalid_ins.load()},           {"invalid_returns", sc.invalid_returns.load()},
                      {"invalid_batches", sc.invalid_batches.load()},   {"time_backwards", sc.time_backwards.load()},
                      {"batch_sequence_gaps", sc.batch_sequence_gaps.load()}, {"samples_lost", sc.samples_lost.load()}};
    nlohmann::json fin = nlohmann::json::object(), worst = nlohmann::json::object();
    if (latest) {
      for (Param p : latest->estimated) {
        const auto i = static_cast<std::size_t>(index(p));
        const double sg = to_display(p, latest->sigma[index(p)]);
        const ParamState st = monitor->detector().status(p).state;
        fin[std::string(name(p))] = {{"value", to_display(p, latest->estimate[index(p)])},
                                     {"sigma", std::isfinite(sg) ? nlohmann::json(sg) : nlohmann::json()},
                                     {"unit", std::string(display_unit(p))},
                                     {"state", std::string(to_string(st))},
                                     {"observable", judged(st)}};
        if (worst_stat[i] > -1e299) {
          worst[std::string(name(p))] = {{"statistic", worst_stat[i]}, {"time_s", static_cast<double>(worst_time[i]) * 1e-9}};
        }
      }
    }
    s["final_estimate"] = fin;
    s["worst_deviation"] = worst;
    nlohmann::json list = nlohmann::json::array();
    int drift = 0, warning = 0, blind = 0;
    for (const auto& a : alerts) {
      list.push_back(alert_json(a));
      drift += a.level == ParamState::drift;
      warning += a.level == ParamState::warning;
      blind += a.level == ParamState::blind;
    }
    s["alerts"] = {{"count", alerts.size()}, {"drift", drift}, {"warning", warning}, {"blind", blind}, {"list", list}};
    s["changes_detected"] = latest ? latest->changes_detected : 0;
    return s;
  }

  void end_sortie(const char* why) {
    if (!sortie) return;
    drain();
    handle(monitor->finish());
    if (latest) sortie->health(health_json(*latest, monitor->detector(), monitor->counters(), health_context()));
    sortie->close(summary());
    std::size_t excluded = 0;
    for (std::size_t k = 1; k < blocks_by_status.size(); ++k) excluded += blocks_by_status[k];
    spdlog::info("sortie {} closed ({}): {} blocks used, {} excluded, {} alerts; summary in {}", sortie->id(), why,
                 blocks_by_status[0], excluded, alerts.size(), (sortie->dir() / "summary.json").string());
    sortie.reset();
    monitor.reset();
    latest.reset();
    last_published_ns = 0;
  }

  void check_idle() {
    if (sortie && Clock::now() - last_data > std::chrono::duration<double>(cfg.sortie_idle_s)) end_sortie("idle");
    idle_timer.expires_after(std::chrono::seconds(1));
    idle_timer.async_wait([this](boost::system::error_code ec) {
      if (!ec) check_idle();
    });
  }

  void reload() {
    if (opts.config_file.empty()) {
      spdlog::warn("SIGHUP: no configuration file to reload (running on the embedded default)");
      return;
    }
    try {
      const Config c = load_config(opts.config_file);
      cfg.reference = c.reference;
      cfg.reference_sigma = c.reference_sigma;
      cfg.tolerance = c.tolerance;
      if (monitor) monitor->set_reference(c.reference, c.reference_sigma, c.tolerance);
      spdlog::info("SIGHUP: reference calibration and tolerances reloaded from {} (window kept)", opts.config_file.string());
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
    for (auto* t : {&health_timer, &idle_timer, &watchdog_timer, &stop_timer}) t->cancel();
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
    for (Param p : all_params()) {
      const auto i = static_cast<std::size_t>(index(p));
      if (cfg.estimate[i] && cfg.reference_sigma[index(p)] > cfg.tolerance[index(p)]) {
        spdlog::warn("{}: reference sigma {} {} exceeds its tolerance {} {}: drift of it cannot be detected; "
                     "give the installed calibration's own uncertainty",
                     name(p), to_display(p, cfg.reference_sigma[index(p)]), display_unit(p),
                     to_display(p, cfg.tolerance[index(p)]), display_unit(p));
      }
    }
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
