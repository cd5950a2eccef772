// calmon-console: the operator's view. Subscribes to the estimates, alerts and health of every
// sensor on the domain and shows a live table and the recent alerts.
#include "calmon/transport/bus.hpp"

#include <CLI/CLI.hpp>

#include <chrono>
#include <cmath>
#include <csignal>
#include <cstdio>
#include <deque>
#include <map>
#include <mutex>
#include <thread>
#include <unistd.h>

using namespace calmon;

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
}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"calmon-console: live calibration table and alerts of every sensor on the domain"};
  app.option_defaults()->always_capture_default();
  std::uint32_t domain = 0;
  std::string prefix = "calmon";
  double duration = 0.0, refresh = 1.0;
  bool plain = !isatty(STDOUT_FILENO), once_per_alert = false;
  app.add_option("--domain", domain, "DDS domain id");
  app.add_option("--topic-prefix", prefix, "Topic prefix");
  app.add_option("--duration-s", duration, "Exit after this long (0: until Ctrl-C)");
  app.add_option("--refresh-s", refresh, "Table refresh period");
  app.add_flag("--plain", plain, "No colours or screen redraws (default when not a terminal)");
  app.add_flag("--alerts-only", once_per_alert, "Print alerts as they come, no table");
  CLI11_PARSE(app, argc, argv);
  std::signal(SIGINT, on_signal);
  std::signal(SIGTERM, on_signal);

  std::mutex mu;
  std::map<std::string, transport::EstimateMessage> est;
  std::map<std::string, transport::HealthMessage> health;
  std::deque<transport::AlertMessage> recent;
  transport::TransportOptions o;
  o.domain_id = domain;
  o.topics = transport::TopicNames::with_prefix(prefix);
  try {
    transport::Participant participant(domain);
    transport::CalibrationSubscriber sub(
        participant, o,
        {[&](transport::EstimateMessage&& e) {
           std::lock_guard lk(mu);
           est[e.sensor_id] = std::move(e);
         },
         [&](transport::AlertMessage&& a) {
           std::lock_guard lk(mu);
           if (once_per_alert) {
             std::printf("%s%s %s%s\n", colour(a.alert.level, !plain), a.sensor_id.c_str(), a.alert.message.c_str(),
                         plain ? "" : "\033[0m");
             std::fflush(stdout);
           }
           recent.push_back(std::move(a));
           if (recent.size() > 8) recent.pop_front();
         },
         [&](transport::HealthMessage&& h) {
           std::lock_guard lk(mu);
           health[h.sensor_id] = std::move(h);
         }});
    const auto start = std::chrono::steady_clock::now();
    while (!g_stop && (duration <= 0 || std::chrono::steady_clock::now() - start < std::chrono::duration<double>(duration))) {
      std::this_thread::sleep_for(std::chrono::duration<double>(refresh));
      if (once_per_alert) continue;
      std::lock_guard lk(mu);
      if (!plain) std::printf("\033[H\033[2J");
      std::printf("calmon console  (%zu sensor%s)\n", est.size(), est.size() == 1 ? "" : "s");
      for (const auto& [id, e] : est) {
        const auto h = health.find(id);
        std::printf("\n%s  window %.0f s, %u blocks (%u excluded), %llu returns, sea roughness %.2f m, TPU %.3f m h / "
                    "%.3f m v, chi2 %.1f/%.1f%s",
                    id.c_str(), e.window_s, e.blocks_used, e.blocks_excluded,
                    static_cast<unsigned long long>(e.returns_used), e.roughness_m, e.tpu_horizontal_m, e.tpu_vertical_m,
                    e.joint_chi2, e.joint_threshold, e.calibrated ? "" : " (calibrating)");
        static constexpr const char* kReasons[] = {"too few returns", "outliers", "rough", "surface undetermined", "no returns"};
        std::string excl;
        for (std::size_t k = 0; k < 5; ++k) {
          if (e.blocks_excluded_by_reason[k] == 0) continue;
          excl += (excl.empty() ? "" : ", ") + std::to_string(e.blocks_excluded_by_reason[k]) + " " + kReasons[k];
        }
        std::printf("\n  sortie blocks excluded: %s; calibration changes detected: %u", excl.empty() ? "none" : excl.c_str(),
                    e.changes_detected);
        if (!e.data_problem.empty()) {
          std::printf("\n  %sDATA: %s; %s%s", colour(ParamState::blind, !plain), e.data_problem.c_str(), e.data_advice.c_str(),
                      plain ? "" : "\033[0m");
        }
        if (h != health.end()) {
          std::printf("\n  in: %.0f INS/s, %.0f returns/s; dropped: %llu invalid, %llu outside INS, %llu decimated; queue %u/%u",
                      h->second.ins_rate_hz, h->second.returns_rate_hz,
                      static_cast<unsigned long long>(h->second.dropped_invalid),
                      static_cast<unsigned long long>(h->second.dropped_outside_ins),
                      static_cast<unsigned long long>(h->second.dropped_decimated), h->second.queue_depth,
                      h->second.queue_capacity);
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
                      sigma, to_display(q, p.reference), to_display(q, p.tolerance),
                      colour(p.state, !plain), std::string(to_string(p.state)).c_str(), plain ? "" : "\033[0m",
                      std::string(display_unit(q)).c_str());
        }
        if (!e.advice.empty()) std::printf("  advice: %s\n", e.advice.c_str());
      }
      std::printf("\nrecent alerts:\n");
      for (const auto& a : recent) {
        std::printf("  %s%s %s%s\n", colour(a.alert.level, !plain), a.sensor_id.c_str(), a.alert.message.c_str(),
                    plain ? "" : "\033[0m");
      }
      std::fflush(stdout);
    }
    return 0;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "calmon-console: %s\n", e.what());
    return 1;
  }
}
