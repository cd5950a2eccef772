#include "calmon/trend.hpp"

#include "calmon/statistics.hpp"

#include <boost/math/distributions/chi_squared.hpp>
#include <boost/math/distributions/normal.hpp>
#include <boost/math/distributions/students_t.hpp>

#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

namespace calmon {

namespace {

bool usable(const TrendPoint& p) {
  return std::isfinite(p.t) && std::isfinite(p.value) && std::isfinite(p.sigma) && p.sigma > 0;
}

}  // namespace

std::optional<TrendPoint> combine_window_estimates(std::span<const TrendPoint> windows, double spacing,
                                                   std::size_t* used) {
  double sw = 0, swx = 0, swt = 0;
  std::size_t m = 0;
  std::optional<double> last_t;
  // First pass: the weighted mean of the windows taken, then their scatter about it.
  std::vector<const TrendPoint*> taken;
  for (const TrendPoint& p : windows) {
    if (!usable(p)) continue;
    if (last_t && p.t < *last_t + spacing) continue;
    last_t = p.t;
    taken.push_back(&p);
    const double w = 1.0 / (p.sigma * p.sigma);
    sw += w, swx += w * p.value, swt += w * p.t;
    ++m;
  }
  if (used) *used = m;
  if (m == 0) return std::nullopt;
  const double mean = swx / sw;
  double sigma = std::sqrt(1.0 / sw);
  if (m > 1) {
    double chi2 = 0;
    for (const TrendPoint* p : taken) chi2 += std::pow((p->value - mean) / p->sigma, 2);
    sigma *= std::sqrt(std::max(1.0, chi2 / static_cast<double>(m - 1)));
  }
  return TrendPoint{swt / sw, mean, sigma};
}

double Trend::sigma_at(double t) const {
  const double d = t - t0;
  return std::sqrt(sigma_intercept * sigma_intercept + d * d * sigma_slope * sigma_slope);
}

std::optional<Trend> fit_trend(std::span<const TrendPoint> points, const TrendOptions& options) {
  double sw = 0, swt = 0;
  std::size_t n = 0;
  for (const TrendPoint& p : points) {
    if (!usable(p)) continue;
    const double w = 1.0 / (p.sigma * p.sigma);
    sw += w, swt += w * p.t;
    ++n;
  }
  if (n < 3) return std::nullopt;
  Trend tr;
  tr.n = n;
  tr.t0 = swt / sw;
  // Centred at the weighted mean time, the normal equations are diagonal.
  double swx = 0, swdd = 0, swdx = 0;
  for (const TrendPoint& p : points) {
    if (!usable(p)) continue;
    const double w = 1.0 / (p.sigma * p.sigma), d = p.t - tr.t0;
    swx += w * p.value, swdd += w * d * d, swdx += w * d * p.value;
  }
  if (!(swdd > 0)) return std::nullopt;  // all at one time
  tr.intercept = swx / sw;
  tr.slope = swdx / swdd;
  for (const TrendPoint& p : points) {
    if (!usable(p)) continue;
    tr.chi2 += std::pow((p.value - tr.value_at(p.t)) / p.sigma, 2);
  }
  tr.dof = static_cast<int>(n) - 2;
  const double reduced = tr.chi2 / tr.dof;
  tr.student = reduced > 1.0;
  tr.scale = std::sqrt(std::max(1.0, reduced));
  tr.sigma_intercept = tr.scale / std::sqrt(sw);
  tr.sigma_slope = tr.scale / std::sqrt(swdd);
  tr.statistic = tr.slope / tr.sigma_slope;
  const double q = 1.0 - options.alpha / 2.0;
  if (tr.student) {
    const boost::math::students_t_distribution<double> t(tr.dof);
    tr.critical = boost::math::quantile(t, q);
    tr.p_value = 2.0 * boost::math::cdf(boost::math::complement(t, std::abs(tr.statistic)));
  } else {
    const boost::math::normal_distribution<double> z;
    tr.critical = boost::math::quantile(z, q);
    tr.p_value = 2.0 * boost::math::cdf(boost::math::complement(z, std::abs(tr.statistic)));
  }
  tr.creep = std::abs(tr.statistic) > tr.critical;
  return tr;
}

std::optional<double> tolerance_crossing(const Trend& trend, double reference, double tolerance, double after) {
  const double now = trend.value_at(after) - reference;
  if (std::abs(now) > tolerance) return after;
  if (trend.slope == 0) return std::nullopt;
  const double bound = trend.slope > 0 ? tolerance : -tolerance;
  return after + (bound - now) / trend.slope;
}

namespace {

// What the creep test's power at n sorties needs that does not depend on the slope: the two
// critical values and the midpoint rule's nodes over the chi2 tail. detectable_slope() asks for
// the power at some 55 slopes; the 400 chi2 quantiles (inverse incomplete gamma, 95 % of the
// time) are the same for all of them.
struct CreepPowerNodes {
  static constexpr int kNodes = 400;
  int dof = 0;
  double zc = 0.0, tc = 0.0, u0 = 0.0;
  std::vector<double> widen;  // t_c sqrt(x / dof) at the nodes x = F^-1(u)

  CreepPowerNodes(std::size_t n, const TrendOptions& options) : dof(static_cast<int>(n) - 2) {
    const boost::math::normal_distribution<double> normal;
    const boost::math::chi_squared_distribution<double> chi2(dof);
    const boost::math::students_t_distribution<double> student(dof);
    const double q = 1.0 - options.alpha / 2.0;
    zc = boost::math::quantile(normal, q);
    tc = boost::math::quantile(student, q);
    u0 = boost::math::cdf(chi2, static_cast<double>(dof));
    widen.reserve(kNodes);
    for (int i = 0; i < kNodes; ++i) {
      const double u = u0 + (1.0 - u0) * (i + 0.5) / kNodes;
      widen.push_back(tc * std::sqrt(boost::math::quantile(chi2, u) / dof));
    }
  }

  double power(double delta) const {
    const boost::math::normal_distribution<double> normal;
    const auto beyond = [&](double c) {
      return boost::math::cdf(boost::math::complement(normal, c - delta)) + boost::math::cdf(normal, -c - delta);
    };
    double widened = 0.0;
    for (const double c : widen) widened += beyond(c);
    return u0 * beyond(zc) + (1.0 - u0) * widened / kNodes;
  }
};

}  // namespace

double creep_test_power(std::size_t n, double delta, const TrendOptions& options) {
  if (n < 3) return 0.0;
  // Under a slope delta sigma_b, the estimated slope over its formal sigma is Z + delta (Z
  // standard normal), independent of the residuals' chi2 ~ chi2(dof) (a normal linear model). The
  // test compares |Z + delta| with z_c when chi2 <= dof, else with t_c sqrt(chi2 / dof). So the
  // power is an integral over chi2, done by the midpoint rule over its probability u = F(chi2).
  return CreepPowerNodes(n, options).power(delta);
}

double detectable_slope(std::size_t n, double sigma, double spacing, const TrendOptions& options) {
  if (n < 3 || !(sigma > 0) || !(spacing > 0)) return std::numeric_limits<double>::infinity();
  // delta (slope over its formal sigma) at which the power is options.power, by bisection.
  const CreepPowerNodes nodes(n, options);
  double lo = 0.0, hi = 1.0;
  while (nodes.power(hi) < options.power) hi *= 2.0;
  for (int it = 0; it < 50; ++it) {
    const double mid = 0.5 * (lo + hi);
    (nodes.power(mid) < options.power ? lo : hi) = mid;
  }
  const double nn = static_cast<double>(n);
  return hi * sigma / (spacing * std::sqrt(nn * (nn * nn - 1.0) / 12.0));
}

}  // namespace calmon
