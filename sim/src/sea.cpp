#include "calmon/sea.hpp"

#include <algorithm>
#include <cmath>
#include <numbers>
#include <numeric>
#include <random>

namespace calmon::sim {
namespace {

constexpr double kGravity = 9.80665;
constexpr double kTwoPi = 2.0 * std::numbers::pi;

// cos(x) for any x: reduction to [-pi, pi] by rounding with the 1.5 * 2^52 trick (no library
// call, so the loop over components vectorises), then the Taylor series to x^22, whose
// truncation error at pi is below 1e-11.
inline double fast_cos(double x) {
  constexpr double kInv2Pi = 0.15915494309189535;
  constexpr double kRound = 6755399441055744.0;  // 1.5 * 2^52
  constexpr double k2PiHi = 6.283185307179586;
  constexpr double k2PiLo = 2.4492935982947064e-16;
  const double n = (x * kInv2Pi + kRound) - kRound;
  const double r = (x - n * k2PiHi) - n * k2PiLo;
  const double z = r * r;
  double p = -1.0 / 1124000727777607680000.0;            // -1/22!
  p = p * z + 1.0 / 2432902008176640000.0;               // 1/20!
  p = p * z - 1.0 / 6402373705728000.0;                  // -1/18!
  p = p * z + 1.0 / 20922789888000.0;                    // 1/16!
  p = p * z - 1.0 / 87178291200.0;                       // -1/14!
  p = p * z + 1.0 / 479001600.0;                         // 1/12!
  p = p * z - 1.0 / 3628800.0;                           // -1/10!
  p = p * z + 1.0 / 40320.0;                             // 1/8!
  p = p * z - 1.0 / 720.0;                               // -1/6!
  p = p * z + 1.0 / 24.0;                                // 1/4!
  p = p * z - 0.5;                                       // -1/2!
  return p * z + 1.0;
}

// Inverse of a tabulated cumulative distribution (x ascending, cdf from 0 to 1).
double inverse_cdf(const std::vector<double>& x, const std::vector<double>& cdf, double u) {
  const auto it = std::lower_bound(cdf.begin(), cdf.end(), u);
  if (it == cdf.begin()) return x.front();
  if (it == cdf.end()) return x.back();
  const auto i = static_cast<std::size_t>(it - cdf.begin());
  const double span = cdf[i] - cdf[i - 1];
  const double f = span > 0 ? (u - cdf[i - 1]) / span : 0.0;
  return x[i - 1] + f * (x[i] - x[i - 1]);
}

std::vector<double> cumulative(const std::vector<double>& x, const std::vector<double>& density) {
  std::vector<double> cdf(x.size(), 0.0);
  for (std::size_t i = 1; i < x.size(); ++i) cdf[i] = cdf[i - 1] + 0.5 * (density[i] + density[i - 1]) * (x[i] - x[i - 1]);
  for (double& c : cdf) c /= cdf.back();
  return cdf;
}

// JONSWAP spectral shape (unnormalised) at frequency f for peak frequency fp.
double jonswap(double f, double fp, double gamma) {
  const double sigma = f <= fp ? 0.07 : 0.09;
  const double r = std::exp(-(f - fp) * (f - fp) / (2.0 * sigma * sigma * fp * fp));
  return std::pow(f, -5.0) * std::exp(-1.25 * std::pow(fp / f, 4.0)) * std::pow(gamma, r);
}

}  // namespace

SeaState SeaState::wind_sea(double hs_m) {
  SeaState s;
  s.significant_height_m = hs_m;
  s.gamma = 1.0;
  return s;
}

SeaState SeaState::long_crested(double hs_m, double wavelength_m) {
  SeaState s;
  s.kind = SeaKind::long_crested;
  s.significant_height_m = hs_m;
  s.wavelength_m = wavelength_m;
  return s;
}

double SeaState::peak_period() const {
  return peak_period_s > 0 ? peak_period_s : 4.99 * std::sqrt(std::max(significant_height_m, 1e-6));
}

double deep_water_wavelength_m(double period_s) { return kGravity * period_s * period_s / kTwoPi; }

SeaSurface::SeaSurface(const SeaState& st, std::uint64_t seed) {
  if (st.kind == SeaKind::long_crested) {
    if (st.significant_height_m <= 0) return;
    constexpr int kComponents = 6;
    std::mt19937_64 rng(seed ^ 0x5851f42d4c957f2dULL);
    std::uniform_real_distribution<double> u(0.0, 1.0);
    const double rms = st.significant_height_m / 4.0;
    for (int i = 0; i < kComponents; ++i) {
      const double lambda = st.wavelength_m * (0.7 + 0.6 * u(rng));
      const double dir = st.direction_rad + 0.6 * (u(rng) - 0.5);
      const double k = kTwoPi / lambda;
      k_north_.push_back(k * std::cos(dir));
      k_east_.push_back(k * std::sin(dir));
      omega_.push_back(st.frozen ? 0.0 : std::sqrt(kGravity * k));
      amplitude_m_.push_back(rms * std::sqrt(2.0 / kComponents));
      phase_.push_back(kTwoPi * u(rng));
    }
  } else {
    if (st.significant_height_m > 0) {
      const double hs = st.significant_height_m;
      add_band(hs * hs / 16.0, st.peak_period(), st.gamma, st.direction_rad, st.spreading_s,
               std::max(8, st.components), st.frozen, seed ^ 0x5851f42d4c957f2dULL);
    }
    if (st.swell_height_m > 0) {
      const double hs = st.swell_height_m;
      add_band(hs * hs / 16.0, st.swell_period_s, 7.0, st.swell_direction_rad, st.swell_spreading_s,
               std::max(8, st.components / 4), st.frozen, seed ^ 0x2545f4914f6cdd1dULL);
    }
  }
  double var = 0.0;
  for (double a : amplitude_m_) var += 0.5 * a * a;
  rms_m_ = std::sqrt(var);
}

void SeaSurface::add_band(double m0, double tp, double gamma, double direction, double spreading_s, int count,
                          bool frozen, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  // Frequencies: the spectrum from a quarter of the peak frequency to eight times it (the
  // cut-off tails hold under 0.1 % of the energy), equal energy per component.
  const double fp = 1.0 / tp;
  constexpr int kGrid = 4000;
  std::vector<double> f(kGrid), s(kGrid);
  for (int i = 0; i < kGrid; ++i) {
    f[static_cast<std::size_t>(i)] = fp * (0.25 + 7.75 * i / (kGrid - 1));
    s[static_cast<std::size_t>(i)] = jonswap(f[static_cast<std::size_t>(i)], fp, gamma);
  }
  const std::vector<double> f_cdf = cumulative(f, s);
  // Directions: D(theta) ~ cos^2s((theta - mean) / 2) on (-pi, pi]; s = 0 is isotropic.
  std::vector<double> th(kGrid), d(kGrid);
  for (int i = 0; i < kGrid; ++i) {
    const double t = -std::numbers::pi + kTwoPi * i / (kGrid - 1);
    th[static_cast<std::size_t>(i)] = t;
    d[static_cast<std::size_t>(i)] = std::pow(std::abs(std::cos(0.5 * t)), 2.0 * spreading_s);
  }
  const std::vector<double> d_cdf = cumulative(th, d);
  // Stratified in both, the pairing of frequency and direction strata random.
  std::vector<int> perm(static_cast<std::size_t>(count));
  std::iota(perm.begin(), perm.end(), 0);
  std::shuffle(perm.begin(), perm.end(), rng);
  const double amplitude = std::sqrt(2.0 * m0 / count);
  for (int i = 0; i < count; ++i) {
    const double fi = inverse_cdf(f, f_cdf, (i + u(rng)) / count);
    const double ti = direction + inverse_cdf(th, d_cdf, (perm[static_cast<std::size_t>(i)] + u(rng)) / count);
    const double omega = kTwoPi * fi;
    const double k = omega * omega / kGravity;
    k_north_.push_back(k * std::cos(ti));
    k_east_.push_back(k * std::sin(ti));
    omega_.push_back(frozen ? 0.0 : omega);
    amplitude_m_.push_back(amplitude);
    phase_.push_back(kTwoPi * u(rng));
  }
}

double SeaSurface::elevation_m(double north_m, double east_m, double t_s) const {
  const std::size_t m = amplitude_m_.size();
  const double* kn = k_north_.data();
  const double* ke = k_east_.data();
  const double* om = omega_.data();
  const double* ph = phase_.data();
  const double* a = amplitude_m_.data();
  double h = 0.0;
#pragma omp simd reduction(+ : h)
  for (std::size_t i = 0; i < m; ++i) h += a[i] * fast_cos(kn[i] * north_m + ke[i] * east_m - om[i] * t_s + ph[i]);
  return h;
}

double SeaSurface::elevation_reference_m(double north_m, double east_m, double t_s) const {
  double h = 0.0;
  for (std::size_t i = 0; i < amplitude_m_.size(); ++i) {
    h += amplitude_m_[i] * std::cos(k_north_[i] * north_m + k_east_[i] * east_m - omega_[i] * t_s + phase_[i]);
  }
  return h;
}

double SeaSurface::wavenumber(std::size_t i) const { return std::hypot(k_north_[i], k_east_[i]); }

}  // namespace calmon::sim
