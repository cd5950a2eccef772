// Distribution quantiles (Boost.Math) for the statistical tests.
#pragma once

namespace calmon {

/// Quantile of the chi-square distribution with dof degrees of freedom.
double chi2_quantile(double p, int dof);
/// Quantile of the standard normal distribution.
double normal_quantile(double p);

}  // namespace calmon
