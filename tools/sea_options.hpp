// The sea-state options shared by `calmon simulate` and `calmon-publish sim`.
#pragma once

#include "calmon/sea.hpp"

#include <CLI/CLI.hpp>

#include <numbers>
#include <string>

namespace calmon::tools {

struct SeaArgs {
  std::string kind = "directional";
  double height_m = 1.0;
  double peak_period_s = 0.0;
  double direction_deg = 28.6;
  double spreading_s = 5.0;
  double swell_height_m = 0.0;
  double swell_period_s = 12.0;
  double swell_direction_deg = 114.6;
  double wavelength_m = 40.0;
  bool frozen = false;
};

inline void add_sea_options(CLI::App& app, SeaArgs& a) {
  app.add_option("--wave-height-m", a.height_m, "Significant wave height of the wind sea (0: calm)")
      ->check(CLI::Range(0.0, 15.0));
  app.add_option("--sea", a.kind, "directional (JONSWAP/Pierson-Moskowitz, cos-2s spreading) or long-crested")
      ->check(CLI::IsMember({"directional", "long-crested"}));
  app.add_option("--peak-period-s", a.peak_period_s, "Peak period (0: fully developed for the height)")
      ->check(CLI::Range(0.0, 30.0));
  app.add_option("--wave-direction-deg", a.direction_deg, "Direction the waves travel towards, from north");
  app.add_option("--spreading-s", a.spreading_s, "cos-2s spreading exponent (0: waves from all directions)")
      ->check(CLI::Range(0.0, 200.0));
  app.add_option("--swell-height-m", a.swell_height_m, "Significant height of a swell (0: none)")->check(CLI::Range(0.0, 15.0));
  app.add_option("--swell-period-s", a.swell_period_s, "Swell peak period")->check(CLI::Range(1.0, 30.0));
  app.add_option("--swell-direction-deg", a.swell_direction_deg, "Direction the swell travels towards");
  app.add_option("--wavelength-m", a.wavelength_m, "Dominant wavelength of the long-crested sea")->check(CLI::Range(1.0, 1000.0));
  app.add_flag("--frozen-sea", a.frozen, "A sea that does not evolve in time");
}

inline sim::SeaState sea_state(const SeaArgs& a) {
  constexpr double kDeg = std::numbers::pi / 180.0;
  sim::SeaState s = a.kind == "long-crested" ? sim::SeaState::long_crested(a.height_m, a.wavelength_m)
                                             : sim::SeaState::wind_sea(a.height_m);
  s.peak_period_s = a.peak_period_s;
  s.direction_rad = a.direction_deg * kDeg;
  s.spreading_s = a.spreading_s;
  s.swell_height_m = a.swell_height_m;
  s.swell_period_s = a.swell_period_s;
  s.swell_direction_rad = a.swell_direction_deg * kDeg;
  s.frozen = a.frozen;
  return s;
}

}  // namespace calmon::tools
