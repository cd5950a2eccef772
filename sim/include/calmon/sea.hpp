// Sea surfaces for the simulator: elevation above mean sea level as a function of position
// (north, east in metres in the sortie's tangent frame) and time.
//
// The default is a short-crested wind sea: a JONSWAP spectrum (gamma = 1 gives Pierson-Moskowitz)
// with cos-2s directional spreading, optionally with a swell, as a sum of components of equal
// energy whose frequencies and directions are drawn (stratified) from the spectrum, with random
// phases. Components travel with deep-water dispersion, omega^2 = g k, unless the sea is frozen
// (no time evolution: the same surface at every time, for deterministic tests). The first
// release's long-crested model (six components around one wavelength, one direction +-17
// degrees) remains as SeaKind::long_crested.
//
// Typical figures (Pierson-Moskowitz, fully developed): Hs 1 m has its peak at 5.0 s (39 m
// wavelength), Hs 2 m at 7.1 s (78 m), Hs 3 m at 8.6 s (117 m).
#pragma once

#include <cstdint>
#include <vector>

namespace calmon::sim {

enum class SeaKind : std::uint8_t { directional, long_crested };

struct SeaState {
  SeaKind kind = SeaKind::directional;
  double significant_height_m = 0.0;  // Hs = 4 sqrt(m0) of the wind sea (0: calm)
  double peak_period_s = 0.0;         // 0: fully developed for Hs, Tp = 4.99 sqrt(Hs / 1 m) s
  double gamma = 3.3;                 // JONSWAP peak enhancement; 1: Pierson-Moskowitz
  double direction_rad = 0.5;         // mean direction the waves travel towards, clockwise from north
  double spreading_s = 5.0;           // cos-2s exponent; 0: isotropic (waves from all directions)
  double swell_height_m = 0.0;        // a narrow-band swell beside the wind sea (0: none)
  double swell_period_s = 12.0;
  double swell_direction_rad = 2.0;
  double swell_spreading_s = 60.0;
  bool frozen = false;                // no time evolution
  int components = 192;               // wind-sea components (the swell adds a quarter as many)
  double wavelength_m = 40.0;         // SeaKind::long_crested only: dominant wavelength

  /// A flat sea.
  static SeaState calm() { return {}; }
  /// Fully developed short-crested wind sea (Pierson-Moskowitz, cos-2s with s = 5).
  static SeaState wind_sea(double hs_m);
  /// The first release's model: long-crested waves of one dominant wavelength.
  static SeaState long_crested(double hs_m, double wavelength_m);
  /// Peak period used for this state (peak_period_s, or the fully developed one).
  double peak_period() const;
};

/// Deep-water wavelength of a period: g T^2 / (2 pi).
double deep_water_wavelength_m(double period_s);

class SeaSurface {
 public:
  SeaSurface() = default;  // flat
  SeaSurface(const SeaState& state, std::uint64_t seed);
  /// Elevation above mean sea level at (north, east) at time t_s (seconds of the sortie).
  double elevation_m(double north_m, double east_m, double t_s) const;
  /// The same sum with std::cos, one component at a time: the reference the tests hold the
  /// vectorised elevation_m to.
  double elevation_reference_m(double north_m, double east_m, double t_s) const;
  /// Wavenumber (rad/m) and angular frequency (rad/s) of component i.
  double wavenumber(std::size_t i) const;
  double angular_frequency(std::size_t i) const { return omega_[i]; }
  /// Standard deviation of the elevation (the sum of the components' variances).
  double rms_m() const { return rms_m_; }
  std::size_t components() const { return amplitude_m_.size(); }
  bool flat() const { return amplitude_m_.empty(); }

 private:
  void add_band(double m0, double peak_period_s, double gamma, double direction_rad, double spreading_s,
                int count, bool frozen, std::uint64_t seed);
  // Structure of arrays, so that the sum over components vectorises.
  std::vector<double> k_north_, k_east_, omega_, phase_, amplitude_m_;
  double rms_m_ = 0.0;
};

}  // namespace calmon::sim
