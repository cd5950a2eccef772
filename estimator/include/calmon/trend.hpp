// Calibration health across sorties: one estimate per sortie from its sliding-window estimates,
// and a weighted linear trend over the sorties with a test for creep.
//
// A sortie's estimate is the inverse-variance weighted mean of judged window estimates taken at
// least one window length apart (their data do not overlap). Its sigma is the formal one,
// sqrt(1 / sum w), scaled up by the windows' own scatter about the mean when that is larger than
// their sigmas explain (Birge ratio; errors shared between windows, such as a slow INS error or
// one sea, show as scatter). A single window gives its own estimate and sigma.
//
// The trend is the weighted least-squares line value = a + b (t - t0) through the per-sortie
// estimates (weights 1 / sigma^2, t0 their weighted mean time). Its covariance is scaled by
// chi^2 / dof when that exceeds 1 (the sorties differ more than their sigmas say), and the creep
// test is then Student's t with n - 2 degrees of freedom; otherwise the normal distribution. Creep
// is flagged when |b| / sigma_b exceeds the two-sided critical value at level alpha.
#pragma once

#include <cstddef>
#include <optional>
#include <span>

namespace calmon {

struct TrendPoint {
  double t = 0;      // any time unit, the same for all points (the history uses days)
  double value = 0;
  double sigma = 0;  // > 0
};

/// One estimate from a sortie's judged window estimates (time order) taken at least `spacing`
/// apart, the first one included. Points with a non-positive or non-finite sigma are skipped.
/// Returns nullopt when none is left; `used` (if given) receives the number combined.
std::optional<TrendPoint> combine_window_estimates(std::span<const TrendPoint> windows, double spacing,
                                                   std::size_t* used = nullptr);

struct TrendOptions {
  double alpha = 0.01;  // false-alarm probability of the creep test per campaign (two-sided)
  double power = 0.9;   // the detection probability detectable_slope() is asked for
};

struct Trend {
  std::size_t n = 0;
  double t0 = 0;                 // the reference time of the intercept
  double intercept = 0, slope = 0;
  double sigma_intercept = 0, sigma_slope = 0;  // scaled (see above)
  double correlation = 0;        // of intercept and slope (zero at t0 by construction)
  double chi2 = 0;               // of the residuals with the sigmas as given
  int dof = 0;                   // n - 2
  double scale = 1;              // sqrt(max(1, chi2 / dof)): how much the sigmas were widened
  bool student = false;          // the test used Student's t (scale > 1)
  double statistic = 0;          // slope / sigma_slope
  double critical = 0;           // |statistic| beyond this: creep
  double p_value = 1;            // two-sided
  bool creep = false;

  double value_at(double t) const { return intercept + slope * (t - t0); }
  /// The line's standard error at t (scaled).
  double sigma_at(double t) const;
};

/// The trend of at least three points at two or more distinct times; nullopt otherwise.
std::optional<Trend> fit_trend(std::span<const TrendPoint> points, const TrendOptions& options = {});

/// The first time after `after` at which the trend line leaves reference +- tolerance; nullopt
/// when it is flat. When the line is already outside at `after`, `after`.
std::optional<double> tolerance_crossing(const Trend& trend, double reference, double tolerance, double after);

/// The probability that the creep test (fit_trend) flags n points of honest sigma whose slope is
/// delta times its formal sigma. Exact for normal errors (an integral over the residuals' chi2,
/// which decides whether the test is widened), not simulated.
double creep_test_power(std::size_t n, double delta, const TrendOptions& options = {});

/// The smallest |slope| the test detects with probability options.power over n equally spaced
/// sorties (spacing apart) of equal, honest sigma. Above the normal test's
/// (z_{1-alpha/2} + z_power) sigma / sqrt(sum (t_i - mean t)^2), since the test widens the sigmas
/// when the residuals scatter more than they say.
double detectable_slope(std::size_t n, double sigma, double spacing, const TrendOptions& options = {});

}  // namespace calmon
