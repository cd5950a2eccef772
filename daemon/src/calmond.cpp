// calmond: the calibration monitor daemon. `calmond --help` lists every option.
#include "calmon/config.hpp"
#include "calmon/service.hpp"
#include "calmon/transport/bus.hpp"

#include <CLI/CLI.hpp>
#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/sinks/systemd_sink.h>
#include <spdlog/spdlog.h>
#include <sys/stat.h>
#include <unistd.h>

#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <iostream>
#include <memory>

namespace {
constexpr int kExitDds = 78;  // EX_CONFIG (sysexits.h): a configuration error of the DDS set-up

// systemd sets JOURNAL_STREAM to "device:inode" of the stream it connected stdout (or stderr) to
// the journal with; a redirected stdout keeps the variable but not the stream.
bool stdout_is_journal() {
  const char* js = std::getenv("JOURNAL_STREAM");
  unsigned long long dev = 0, ino = 0;
  if (js == nullptr || std::sscanf(js, "%llu:%llu", &dev, &ino) != 2) return false;
  struct stat st {};
  if (::fstat(STDOUT_FILENO, &st) != 0) return false;
  return static_cast<unsigned long long>(st.st_dev) == dev && static_cast<unsigned long long>(st.st_ino) == ino;
}
}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"calmond: background calibration monitor for airborne bathymetric lidar (DDS in, drift alerts out)"};
  app.set_version_flag("--version", std::string("calmond ") + CALMON_VERSION);
  app.option_defaults()->always_capture_default();
  std::string config_file;
  calmon::ServiceOptions opts;
  bool check = false, print_default = false, foreground = true;
  std::string log_dir;
  app.add_option("--config,-c", config_file, "Configuration file (TOML); empty: the embedded default")
      ->check(CLI::ExistingFile);
  app.add_flag("--check-config", check, "Validate the configuration, print the effective one, exit");
  app.add_flag("--print-default-config", print_default, "Print the embedded default configuration, exit");
  app.add_option("--sortie-id", opts.sortie_id, "Sortie id (default: continue the newest unfinished one, or the UTC time)");
  app.add_option("--log-dir", log_dir, "Override daemon.log_dir");
  app.add_option("--run-for-s", opts.run_for_s, "Stop after this many seconds (0: until signalled)");
  app.add_flag("--foreground,!--no-foreground", foreground, "Stay in the foreground (always; for systemd Type=notify)");
  CLI11_PARSE(app, argc, argv);
  // A write past a file-size limit or to a closed pipe is an error to count, not a reason to die.
  std::signal(SIGXFSZ, SIG_IGN);
  std::signal(SIGPIPE, SIG_IGN);

  // Under systemd, stdout is a stream to the journal (JOURNAL_STREAM names it): then every line
  // goes to the journal itself with its priority, so `journalctl -p warning` finds warnings and
  // drifts (critical). On a terminal or a file: timestamped lines, coloured on a terminal.
  if (stdout_is_journal()) {
    spdlog::set_default_logger(std::make_shared<spdlog::logger>(
        "calmond", std::make_shared<spdlog::sinks::systemd_sink_mt>("calmond")));
  } else {
    spdlog::set_default_logger(spdlog::stdout_color_mt("calmond"));
    spdlog::set_pattern("%Y-%m-%d %H:%M:%S.%e %^%-8l%$ %v");
  }
  spdlog::flush_on(spdlog::level::info);

  if (print_default) {
    std::cout << calmon::default_config_text();
    return 0;
  }
  try {
    calmon::Config cfg = config_file.empty() ? calmon::parse_config(calmon::default_config_text(), "<embedded default>")
                                             : calmon::load_config(config_file);
    if (!log_dir.empty()) cfg.log_dir = log_dir;
    if (check) {
      // The same warnings that start-up logs, on stderr, before the effective configuration.
      for (const std::string& w : calmon::config_warnings(cfg)) std::cerr << "warning: " << w << '\n';
      std::cout << calmon::to_toml(cfg);
      return 0;
    }
    opts.config_file = config_file;
    calmon::Service service(std::move(cfg), opts);
    return service.run();
  } catch (const calmon::ConfigError& e) {
    spdlog::error("configuration error: {}", e.what());
    return 2;
  } catch (const calmon::transport::TransportError& e) {
    // A DDS set-up that cannot work here (a missing interface, a bad Cyclone file): restarting
    // cannot help, so calmond.service does not restart on this status (RestartPreventExitStatus).
    spdlog::critical("DDS: {} calmond stops (exit {}) and is not restarted until this is fixed.", e.what(), kExitDds);
    return kExitDds;
  } catch (const std::exception& e) {
    spdlog::error("{}", e.what());
    return 1;
  }
}
