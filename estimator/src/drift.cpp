#include "calmon/drift.hpp"

#include <Eigen/Cholesky>
#include <boost/math/distributions/chi_squared.hpp>
#include <boost/math/distributions/normal.hpp>

#include <cmath>
#include <cstdio>
#include <numbers>

namespace calmon {

std::string_view to_string(ParamState s) {
  switch (s) {
    case ParamState::unobservable:
      return "unobservable";
    case ParamState::nominal:
      return "nominal";
    case ParamState::warning:
      return "warning";
    case ParamState::drift:
      return "drift";
  }
  return "unknown";
}

double normal_quantile(double p) {
  if (p <= 0.0) return -INFINITY;
  if (p >= 1.0) return INFINITY;
  return boost::math::quantile(boost::math::normal_distribution<double>(), p);
}

double chi2_quantile(double p, int dof) {
  return boost::math::quantile(boost::math::chi_squared_distribution<double>(dof), p);
}

ParamVector vertical_sensitivity(const SensorModel& sensor, const ParamVector& x, double range_m) {
  ParamVector out = ParamVector::Zero();
  Observation o;
  o.range_m = range_m;
  set_attitude(o, 0.0, 0.0, 0.0);
  o.latency_lin_s = x[index(Param::time_latency)];
  o.v_n_mps = {60.0, 0.0, 0.0};  // a typical ground speed; latency moves the footprint along track
  const Geolocator geo(sensor, x);
  GeolocationJacobians jac;
  constexpr int kSteps = 72;
  for (int k = 0; k < kSteps; ++k) {
    o.scan_angle_rad = 2.0 * std::numbers::pi * k / kSteps - std::numbers::pi;
    geo.offset(o, &jac);
    for (int i = 0; i < kNumParams; ++i) out[i] = std::max(out[i], std::abs(jac.d_dparams(2, i)));
  }
  return out;
}

DriftDetector::DriftDetector(const ParamVector& reference, const ParamVector& reference_sigma,
                             const ParamVector& tolerance, DriftOptions options)
    : reference_(reference), reference_sigma_(reference_sigma), tolerance_(tolerance), opt_(options) {}

void DriftDetector::set_reference(const ParamVector& reference, const ParamVector& reference_sigma,
                                  const ParamVector& tolerance) {
  reference_ = reference;
  reference_sigma_ = reference_sigma;
  tolerance_ = tolerance;
}

std::vector<Alert> DriftDetector::update(const WindowEstimate& w, const ParamVector& vertical_per_unit) {
  std::vector<Alert> alerts;
  // Joint test over the observable parameters.
  std::vector<int> obs_rows;
  for (std::size_t j = 0; j < w.estimated.size(); ++j) {
    if (w.valid && w.observable(w.estimated[j])) obs_rows.push_back(static_cast<int>(j));
  }
  joint_ = {};
  if (!obs_rows.empty()) {
    const int m = static_cast<int>(obs_rows.size());
    Eigen::MatrixXd C(m, m);
    Eigen::VectorXd d(m);
    for (int a = 0; a < m; ++a) {
      const Param pa = w.estimated[static_cast<std::size_t>(obs_rows[a])];
      d[a] = w.estimate[index(pa)] - reference_[index(pa)];
      for (int b = 0; b < m; ++b) C(a, b) = w.covariance(obs_rows[a], obs_rows[b]);
      const double rs = reference_sigma_[index(pa)];
      C(a, a) += std::isfinite(rs) ? rs * rs : 0.0;
    }
    joint_.dof = m;
    joint_.chi2 = d.dot(C.ldlt().solve(d));
    joint_.threshold = chi2_quantile(1.0 - opt_.chi2_alpha, m);
    joint_.exceeded = joint_.chi2 > joint_.threshold;
  }

  for (Param p : w.estimated) {
    const auto i = static_cast<std::size_t>(index(p));
    ParamStatus& st = status_[i];
    Track& tr = track_[i];
    const double delta = w.estimate[index(p)] - reference_[index(p)];
    const double rs = std::isfinite(reference_sigma_[index(p)]) ? reference_sigma_[index(p)] : 0.0;
    const double sc = std::sqrt(w.sigma[index(p)] * w.sigma[index(p)] + rs * rs);
    const double T = sc > 0 ? (std::abs(delta) - tolerance_[index(p)]) / sc : 0.0;
    ParamState cand;
    if (!w.valid || !w.observable(p)) {
      cand = ParamState::unobservable;
    } else if (st.state == ParamState::drift && T > opt_.k_drift - opt_.hysteresis) {
      cand = ParamState::drift;  // hysteresis: stay until clearly back
    } else if (st.state == ParamState::warning && T > opt_.k_warning - opt_.hysteresis && T <= opt_.k_drift) {
      cand = ParamState::warning;
    } else if (T > opt_.k_drift) {
      cand = ParamState::drift;
    } else if (T > opt_.k_warning) {
      cand = ParamState::warning;
    } else {
      cand = ParamState::nominal;
    }
    st.statistic = T;
    if (cand == st.state) {
      tr.count = 0;
      continue;
    }
    if (cand != tr.candidate) {
      tr.candidate = cand;
      tr.count = 0;
    }
    ++tr.count;
    // Escalating needs `persistence` evaluations, calming down `clear_persistence`.
    const bool calming = (st.state == ParamState::drift || st.state == ParamState::warning) &&
                         (cand == ParamState::nominal || (st.state == ParamState::drift && cand == ParamState::warning));
    const int needed = calming ? opt_.clear_persistence : opt_.persistence;
    if (tr.count < needed) continue;

    Alert al;
    al.time_ns = w.time_ns;
    al.param = p;
    al.previous = st.state;
    al.level = cand;
    al.estimate = w.estimate[index(p)];
    al.sigma = w.sigma[index(p)];
    al.reference = reference_[index(p)];
    al.reference_sigma = rs;
    al.tolerance = tolerance_[index(p)];
    al.bound = tolerance_[index(p)] + opt_.k_drift * sc;
    al.statistic = T;
    al.vertical_effect_m = std::abs(delta) * vertical_per_unit[index(p)];
    const std::string u(display_unit(p));
    char buf[512];
    const char* what = cand == ParamState::drift     ? "DRIFT: confidently outside its tolerance, recalibrate"
                       : cand == ParamState::warning ? "WARNING: beyond its tolerance, not yet confidently"
                       : cand == ParamState::nominal
                           ? (st.state == ParamState::unobservable ? "observable, nominal: within tolerance"
                                                                    : "back to nominal: within tolerance")
                                                     : "UNOBSERVABLE in this window";
    std::snprintf(buf, sizeof buf,
                  "%s %s: estimate %.4f +/- %.4f %s, reference %.4f %s, tolerance %.4f %s, deviation %.1f sigma "
                  "beyond tolerance; heights off by up to %.3f m",
                  std::string(name(p)).c_str(), what, to_display(p, al.estimate), to_display(p, al.sigma), u.c_str(),
                  to_display(p, al.reference), u.c_str(), to_display(p, al.tolerance), u.c_str(), T,
                  al.vertical_effect_m);
    al.message = buf;
    if (cand == ParamState::unobservable) al.message += std::string(" (") + std::string(manoeuvre_advice(p)) + ")";
    st.state = cand;
    tr.count = 0;
    alerts.push_back(std::move(al));
  }
  return alerts;
}

}  // namespace calmon
