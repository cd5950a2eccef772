// calmond's service: DDS in, the Monitor, estimates and alerts out, health logged per sortie.
//
// One Boost.Asio io_context runs everything but the DDS listeners, which only validate, convert
// and enqueue (bounded: when the estimator falls behind, return batches are thinned and counted;
// INS solutions are never dropped for space). Modules start in dependency order (logs, DDS
// writers, then readers) and stop in reverse. SIGTERM/SIGINT close the sortie and stop;
// SIGHUP reloads the reference calibration and tolerances without losing the window.
#pragma once

#include "calmon/config.hpp"

#include <filesystem>
#include <memory>
#include <string>

namespace calmon {

struct ServiceOptions {
  std::filesystem::path config_file;   // empty: the embedded default (SIGHUP then reloads nothing)
  std::string sortie_id;               // empty: continue or start by time
  double run_for_s = 0.0;              // > 0: stop after this long (tests, demo)
};

class Service {
 public:
  Service(Config config, ServiceOptions options);
  ~Service();
  /// Runs until stopped; returns the process exit code.
  int run();

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace calmon
