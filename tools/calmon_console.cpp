// calmon-console: the operator's view. Subscribes to the estimates, alerts and health of every
// sensor on the domain and shows a live table and the recent alerts.
//
// What it shows can be trusted only as far as the domain can: without DDS Security any peer may
// publish on calmon's topics. The console therefore takes, for each sensor, the participant that
// publishes its health as that sensor's daemon, and marks every estimate or alert written by
// another participant UNVERIFIED (the daemon's own table is never overwritten by it). A daemon
// that has not been heard for --stale-s is shown STALE, and a domain with no daemon says so.
// Every received string is made printable before it reaches the terminal.
#include "calmon/transport/bus.hpp"
#include "calmon/transport/validation.hpp"

#include <CLI/CLI.hpp>

#include <chrono>
#include <cmath>
#include <csignal>
#include <cstdio>
#include <deque>
#include <map>
#include <mutex>
#include <set>
#include <thread>
#include <unistd.h>

using namespace calmon;
using Clock = std::chrono::steady_clock;

namespace {
volatile std::sig_atomic_t g_stop = 0;
void on_signal(int) { g_stop = 1; }

const char* colour(ParamState s, bool ansi) {
  if (!ansi) return "";
  switch (s) {
    case ParamState::drift:
    case ParamState::blind:
      return "\033[1;31m";
    case ParamState::warning:
      return "\033[1;33m";
    case ParamState::nominal:
      return "\033[32m";
    default:
      return "\033[2m";
  }
}

double seconds_since(Clock::time_point t) { return std::chrono::duration<double>(Clock::now() - t).count(); }

std::string short_guid(const std::string& w) { return w.size() > 12 ? w.substr(0, 12) + "..." : w; }

// What the console knows of one sensor.
struct Sensor {
  std::string daemon;                 // the participant publishing its health ("" until heard)
  Clock::time_point health_at{}, estimate_at{};
  bool has_health = false, has_estimate = false;
  transport::HealthMessage health;
  transport::EstimateMessage estimate;
  std::set<std::string> impostors;    // other participants writing for this sensor
  std::uint64_t unverified = 0;       // their messages
};

struct PendingAlert {
  transport::AlertMessage alert;
  Clock::time_point at;
};

// What to look at when no daemon is heard: it runs, on this domain and prefix, on this network.
std::string how_to_check(std::uint32_t domain, const std::string& prefix) {
  return "Check: is calmond running (systemctl status calmond; journalctl -u calmond), is its [dds] domain_id " +
         std::to_string(domain) + " and topic_prefix '" + prefix +
         "' (calmond --check-config -c /etc/calmon/calmon.toml), and do both use the same network interface "
         "(CYCLONEDDS_URI)?";
}

class Console {
 public:
  Console(double stale_s, bool plain) : stale_s_(stale_s), plain_(plain) {}

  void on_health(transport::HealthMessage&& h) {
    std::lock_guard lk(mu_);
    Sensor& s = sensors_[h.sensor_id];
    // A daemon replaced after it fell silent (a restart) is adopted; a second live one is not.
    if (s.daemon.empty() || (s.daemon != h.writer && seconds_since(s.health_at) > stale_s_)) {
      s.daemon = h.writer;
      s.impostors.erase(h.writer);
    }
    if (h.writer != s.daemon) {
      s.impostors.insert(h.writer);
      ++s.unverified;
      return;
    }
    s.health = std::move(h);
    s.health_at = Clock::now();
    s.has_health = true;
    ever_heard_ = true;
  }
  void on_estimate(transport::EstimateMessage&& e) {
    std::lock_guard lk(mu_);
    Sensor& s = sensors_[e.sensor_id];
    if (s.daemon.empty() || e.writer != s.daemon) {
      // Without a daemon heard the estimate cannot be attributed: it waits for the next one.
      if (!s.daemon.empty()) {
        s.impostors.insert(e.writer);
        ++s.unverified;
      }
      return;
    }
    s.estimate = std::move(e);
    s.estimate_at = Clock::now();
    s.has_estimate = true;
  }
  void on_alert(transport::AlertMessage&& a) {
    std::lock_guard lk(mu_);
    pending_.push_back({std::move(a), Clock::now()});
  }

  // Alerts are shown once their writer can be judged: when the sensor's daemon has been heard,
  // or after stale_s without one (then they are unverified).
  std::vector<std::string> settle_alerts() {
    std::lock_guard lk(mu_);
    std::vector<std::string> out;
    while (!pending_.empty()) {
      PendingAlert& p = pending_.front();
      auto it = sensors_.find(p.alert.sensor_id);
      const bool known = it != sensors_.end() && !it->second.daemon.empty();
      if (!known && seconds_since(p.at) < stale_s_) break;
      std::string tag;
      if (!known) {
        tag = " [UNVERIFIED: no daemon heard for this sensor]";
      } else if (p.alert.writer != it->second.daemon) {
        tag = " [UNVERIFIED: written by " + short_guid(p.alert.writer) + ", not the sensor's daemon " +
              short_guid(it->second.daemon) + "]";
        it->second.impostors.insert(p.alert.writer);
        ++it->second.unverified;
      }
      const bool ansi = !plain_ && tag.empty();
      std::string line = std::string(colour(p.alert.alert.level, ansi)) + transport::printable(p.alert.sensor_id) + " " +
                         transport::printable(p.alert.alert.message) + (ansi ? "\033[0m" : "") + tag;
      out.push_back(line);
      recent_.push_back(line);
      if (recent_.size() > 8) recent_.pop_front();
      pending_.pop_front();
    }
    return out;
  }

  void draw(std::uint32_t domain, const std::string& prefix, double running_s) {
    std::lock_guard lk(mu_);
    const bool ansi = !plain_;
    if (ansi) std::printf("\033[H\033[2J");
    std::printf("calmon console, domain %u, topics %s/*  (%zu sensor%s)\n", domain, prefix.c_str(), sensors_.size(),
                sensors_.size() == 1 ? "" : "s");
    if (!ever_heard_ && running_s >= stale_s_) {
      std::printf("\n%sno calmon daemon heard on domain %u (topic prefix '%s') for %.0f s: nothing is being monitored%s\n"
                  "  %s\n",
                  colour(ParamState::blind, ansi), domain, prefix.c_str(), running_s, ansi ? "\033[0m" : "",
                  how_to_check(domain, prefix).c_str());
    }
    for (const auto& [raw_id, s] : sensors_) {
      const std::string id = transport::printable(raw_id);
      if (!s.has_health) {
        std::printf("\n%s  no daemon heard (only %llu message%s from participants that are not its daemon)\n", id.c_str(),
                    static_cast<unsigned long long>(s.unverified), s.unverified == 1 ? "" : "s");
        continue;
      }
      const double age = seconds_since(s.health_at);
      if (age > stale_s_) {
        std::printf("\n%s%s  STALE: no health from its daemon for %.0f s; what follows is old%s", colour(ParamState::blind, ansi),
                    id.c_str(), age, ansi ? "\033[0m" : "");
      }
      if (!s.impostors.empty()) {
        std::printf("\n%s%s  %zu other participant%s wrote %llu message%s for this sensor (shown UNVERIFIED, not used)%s",
                    colour(ParamState::warning, ansi), id.c_str(), s.impostors.size(), s.impostors.size() == 1 ? "" : "s",
                    static_cast<unsigned long long>(s.unverified), s.unverified == 1 ? "" : "s", ansi ? "\033[0m" : "");
      }
      const auto& h = s.health;
      std::printf("\n%s  daemon %s, sortie %s, up %.0f s", id.c_str(), short_guid(s.daemon).c_str(),
                  transport::printable(h.sortie_id).c_str(), h.uptime_s);
      std::printf("\n  in: %.0f INS/s, %.0f returns/s; dropped: %llu invalid, %llu outside INS, %llu decimated; "
                  "%llu time outliers, %llu from other sensors, %llu log lines lost",
                  h.ins_rate_hz, h.returns_rate_hz, static_cast<unsigned long long>(h.dropped_invalid),
                  static_cast<unsigned long long>(h.dropped_outside_ins), static_cast<unsigned long long>(h.dropped_decimated),
                  static_cast<unsigned long long>(h.time_outliers), static_cast<unsigned long long>(h.other_sensor),
                  static_cast<unsigned long long>(h.log_lines_lost));
      if (!h.problems.empty()) {
        std::printf("\n  %sDAEMON: %s%s", colour(ParamState::blind, ansi), transport::printable(h.problems).c_str(),
                    ansi ? "\033[0m" : "");
      }
      if (!s.has_estimate) {
        std::printf("\n  no estimate yet\n");
        continue;
      }
      const auto& e = s.estimate;
      std::printf("\n  window %.0f s, %u blocks (%u excluded), %llu returns, sea roughness %.2f m, TPU %.3f m h / "
                  "%.3f m v, chi2 %.1f/%.1f%s",
                  e.window_s, e.blocks_used, e.blocks_excluded, static_cast<unsigned long long>(e.returns_used),
                  e.roughness_m, e.tpu_horizontal_m, e.tpu_vertical_m, e.joint_chi2, e.joint_threshold,
                  e.calibrated ? "" : " (calibrating)");
      static constexpr const char* kReasons[] = {"too few returns", "outliers", "rough", "surface undetermined",
                                                 "no returns"};
      std::string excl;
      for (std::size_t k = 0; k < std::size(kReasons); ++k) {
        if (e.blocks_excluded_by_reason[k] == 0) continue;
        excl += (excl.empty() ? "" : ", ") + std::to_string(e.blocks_excluded_by_reason[k]) + " " + kReasons[k];
      }
      std::printf("\n  sortie blocks excluded: %s; calibration changes detected: %u", excl.empty() ? "none" : excl.c_str(),
                  e.changes_detected);
      if (!e.data_problem.empty()) {
        std::printf("\n  %sDATA: %s; %s%s", colour(ParamState::blind, ansi), transport::printable(e.data_problem).c_str(),
                    transport::printable(e.data_advice).c_str(), ansi ? "\033[0m" : "");
      }
      std::printf("\n  %-20s %12s %10s %12s %10s  %s\n", "parameter", "estimate", "1-sigma", "reference", "tolerance", "state");
      for (int i = 0; i < kNumParams; ++i) {
        const auto& p = e.parameters[static_cast<std::size_t>(i)];
        if (!p.estimated) continue;
        const Param q = param_at(i);
        char sigma[32];
        if (std::isfinite(p.sigma)) {
          std::snprintf(sigma, sizeof sigma, "%10.5f", to_display(q, p.sigma));
        } else {
          std::snprintf(sigma, sizeof sigma, "%10s", "--");
        }
        std::printf("  %-20s %12.5f %s %12.5f %10.5f  %s%s%s %s\n", std::string(name(q)).c_str(), to_display(q, p.value),
                    sigma, to_display(q, p.reference), to_display(q, p.tolerance), colour(p.state, ansi),
                    std::string(to_string(p.state)).c_str(), ansi ? "\033[0m" : "", std::string(display_unit(q)).c_str());
      }
      if (!e.advice.empty()) std::printf("  advice: %s\n", transport::printable(e.advice).c_str());
    }
    std::printf("\nrecent alerts:\n");
    for (const auto& line : recent_) std::printf("  %s\n", line.c_str());
    std::fflush(stdout);
  }

  // For --alerts-only: a line when the domain has no daemon, or one falls silent (once each).
  std::vector<std::string> liveness_lines(std::uint32_t domain, const std::string& prefix, double running_s) {
    std::lock_guard lk(mu_);
    std::vector<std::string> out;
    if (!ever_heard_ && running_s >= stale_s_ && !said_no_daemon_) {
      said_no_daemon_ = true;
      out.push_back("no calmon daemon heard on domain " + std::to_string(domain) + " for " +
                    std::to_string(static_cast<int>(running_s)) + " s: nothing is being monitored. " +
                    how_to_check(domain, prefix));
    }
    for (auto& [id, s] : sensors_) {
      const bool stale = s.has_health && seconds_since(s.health_at) > stale_s_;
      if (stale && !stale_said_.contains(id)) {
        stale_said_.insert(id);
        out.push_back(transport::printable(id) + " STALE: no health from its daemon for " +
                      std::to_string(static_cast<int>(seconds_since(s.health_at))) + " s");
      } else if (!stale && stale_said_.erase(id) > 0) {
        out.push_back(transport::printable(id) + " daemon heard again");
      }
    }
    return out;
  }

 private:
  const double stale_s_;
  const bool plain_;
  std::mutex mu_;
  std::map<std::string, Sensor> sensors_;
  std::deque<PendingAlert> pending_;
  std::deque<std::string> recent_;
  bool ever_heard_ = false, said_no_daemon_ = false;
  std::set<std::string> stale_said_;
};
}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"calmon-console: live calibration table and alerts of every sensor on the domain"};
  app.set_version_flag("--version", std::string("calmon-console ") + CALMON_VERSION);
  app.option_defaults()->always_capture_default();
  std::uint32_t domain = 0;
  std::string prefix = "calmon";
  double duration = 0.0, refresh = 1.0, stale_s = 5.0;
  bool plain = !isatty(STDOUT_FILENO), alerts_only = false;
  app.add_option("--domain", domain, "DDS domain id")->check(CLI::Range(0, 232));
  app.add_option("--topic-prefix", prefix, "Topic prefix");
  app.add_option("--duration-s", duration, "Exit after this long (0: until Ctrl-C)")->check(CLI::NonNegativeNumber);
  app.add_option("--refresh-s", refresh, "Table refresh period")->check(CLI::Range(0.05, 60.0));
  app.add_option("--stale-s", stale_s, "A daemon not heard this long is shown STALE")->check(CLI::Range(0.5, 3600.0));
  app.add_flag("--plain", plain, "No colours or screen redraws (default when not a terminal)");
  app.add_flag("--alerts-only", alerts_only, "Print alerts as they come, no table");
  CLI11_PARSE(app, argc, argv);
  std::signal(SIGINT, on_signal);
  std::signal(SIGTERM, on_signal);

  Console console(stale_s, plain);
  transport::TransportOptions o;
  o.domain_id = domain;
  o.topics = transport::TopicNames::with_prefix(prefix);
  try {
    transport::Participant participant(domain);
    transport::CalibrationSubscriber sub(participant, o,
                                         {[&](transport::EstimateMessage&& e) { console.on_estimate(std::move(e)); },
                                          [&](transport::AlertMessage&& a) { console.on_alert(std::move(a)); },
                                          [&](transport::HealthMessage&& h) { console.on_health(std::move(h)); }});
    const auto start = Clock::now();
    auto last_draw = start - std::chrono::hours(1);
    const auto tick = std::chrono::duration<double>(std::min(0.1, refresh));
    for (;;) {
      const bool end = g_stop || (duration > 0 && seconds_since(start) >= duration);
      const auto lines = console.settle_alerts();
      if (alerts_only) {
        for (const auto& l : lines) std::printf("%s\n", l.c_str());
        for (const auto& l : console.liveness_lines(domain, prefix, seconds_since(start))) std::printf("%s\n", l.c_str());
        std::fflush(stdout);
      } else if (end || seconds_since(last_draw) >= refresh) {
        console.draw(domain, prefix, seconds_since(start));
        last_draw = Clock::now();
      }
      if (end) break;
      std::this_thread::sleep_for(tick);
    }
    return 0;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "calmon-console: %s\n", e.what());
    return 1;
  }
}
