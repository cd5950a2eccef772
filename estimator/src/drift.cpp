#include "calmon/drift.hpp"

#include <Eigen/Cholesky>
#include <boost/math/distributions/chi_squared.hpp>
#include <boost/math/distributions/normal.hpp>

#include <algorithm>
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
    case ParamState::blind:
      return "blind";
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

ParamVector default_tolerance() {
  ParamVector t = by_kind(8.726646259971648e-5, 0.05, 0.001);
  t[index(Param::boresight_yaw)] = 8.726646259971648e-4;
  return t;
}

std::string alert_message(const Alert& a, double unjudged_s) {
  const Param p = a.param;
  const std::string u(display_unit(p));
  const double est = to_display(p, a.estimate), sig = to_display(p, a.sigma);
  const double ref = to_display(p, a.reference), tol = to_display(p, a.tolerance);
  char buf[640] = "";
  const std::string pn(name(p));
  switch (a.level) {
    case ParamState::drift:
      std::snprintf(buf, sizeof buf,
                    "%s DRIFT: %+.4f +/- %.4f %s against the installed %+.4f (tolerance +/-%.4f); beyond tolerance by "
                    "%.1f sigma, heights off by up to %.2f m. Recalibrate.",
                    pn.c_str(), est, sig, u.c_str(), ref, tol, a.statistic, a.vertical_effect_m);
      break;
    case ParamState::warning:
      std::snprintf(buf, sizeof buf,
                    "%s WARNING: %+.4f +/- %.4f %s against the installed %+.4f (tolerance +/-%.4f); probably beyond "
                    "tolerance (%.1f sigma), heights off by up to %.2f m.",
                    pn.c_str(), est, sig, u.c_str(), ref, tol, a.statistic, a.vertical_effect_m);
      break;
    case ParamState::nominal:
      std::snprintf(buf, sizeof buf, "%s %s: %+.4f +/- %.4f %s, within tolerance +/-%.4f of the installed %+.4f.",
                    pn.c_str(),
                    a.previous == ParamState::warning || a.previous == ParamState::drift ? "back to nominal"
                    : a.previous == ParamState::blind                                  ? "judged again, nominal"
                                                                                       : "nominal",
                    est, sig, u.c_str(), tol, ref);
      break;
    case ParamState::unobservable:
      std::snprintf(buf, sizeof buf, "%s not judged in this window: %s.%s%s", pn.c_str(), a.reason.c_str(),
                    a.advice.empty() ? "" : " Would help: ", a.advice.c_str());
      break;
    case ParamState::blind:
      std::snprintf(buf, sizeof buf, "%s BLIND: not judged for %.0f s: %s.%s%s", pn.c_str(), unjudged_s, a.reason.c_str(),
                    a.advice.empty() ? "" : " Would help: ", a.advice.c_str());
      break;
  }
  return buf;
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

std::vector<Alert> DriftDetector::update(const WindowEstimate& w, const ParamVector& vertical_per_unit,
                                         const DataProblem& data) {
  std::vector<Alert> alerts;
  // Joint test over the observable parameters.
  std::vector<int> obs_rows;
  for (std::size_t j = 0; j < w.estimated.size(); ++j) {
    const Param q = w.estimated[j];
    if (w.valid && w.calibrated && w.observable(q) && std::isfinite(w.sigma[index(q)])) obs_rows.push_back(static_cast<int>(j));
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
    const double s = w.sigma[index(p)];
    const double sc = std::sqrt(s * s + rs * rs);
    const auto unobs = std::find_if(w.unobservable.begin(), w.unobservable.end(),
                                    [p](const UnobservableParam& x) { return x.param == p; });
    const bool was_judged = st.state == ParamState::nominal || st.state == ParamState::warning || st.state == ParamState::drift;
    const bool observable = unobs == w.unobservable.end() ||
                            (was_judged && unobs->bound_ratio > 0 && unobs->bound_ratio <= opt_.observability_hysteresis);
    // Judgement is as fresh as the newest block it uses: a window holding only old blocks stops
    // judging after blind_after_s.
    const bool fresh = static_cast<double>(w.time_ns - w.newest_used_ns) * 1e-9 <= opt_.blind_after_s;
    const bool judged = w.valid && w.calibrated && observable && fresh && std::isfinite(s);
    const double T = judged && sc > 0 ? (std::abs(delta) - tolerance_[index(p)]) / sc : 0.0;
    if (!tr.seen) tr.unjudged_since_ns = w.time_ns;
    if (judged) tr.unjudged_since_ns = std::max(tr.unjudged_since_ns, w.newest_used_ns);
    tr.seen = true;
    const double unjudged_s = static_cast<double>(w.time_ns - tr.unjudged_since_ns) * 1e-9;
    ParamState cand;
    if (!judged) {
      cand = unjudged_s > opt_.blind_after_s ? ParamState::blind : ParamState::unobservable;
    } else if (st.state == ParamState::drift && T > std::max(0.0, opt_.k_drift - opt_.hysteresis)) {
      cand = ParamState::drift;  // hysteresis: stay until clearly back, never inside the tolerance
    } else if (st.state == ParamState::warning && T > std::max(0.0, opt_.k_warning - opt_.hysteresis) &&
               T <= opt_.k_drift) {
      cand = ParamState::warning;
    } else if (T > opt_.k_drift) {
      cand = ParamState::drift;
    } else if (T > opt_.k_warning) {
      cand = ParamState::warning;
    } else {
      cand = ParamState::nominal;
    }
    st.statistic = T;
    // A window that mixes two calibrations escalates nothing until the change is located.
    const auto rank = [](ParamState x) { return x == ParamState::drift ? 2 : x == ParamState::warning ? 1 : 0; };
    if (w.change_suspected && rank(cand) > rank(st.state)) cand = st.state;
    if (cand == st.state) {
      tr.count = 0;
      continue;
    }
    if (cand != tr.candidate) {
      tr.candidate = cand;
      tr.count = 0;
    }
    ++tr.count;
    // Escalating needs `persistence` evaluations, calming down `clear_persistence`; becoming
    // blind is itself the end of a long wait, and unobservable after blind changes nothing.
    const bool calming = (st.state == ParamState::drift || st.state == ParamState::warning) &&
                         (cand == ParamState::nominal || (st.state == ParamState::drift && cand == ParamState::warning));
    const int needed = cand == ParamState::blind ? 1 : calming ? opt_.clear_persistence : opt_.persistence;
    if (tr.count < needed) continue;
    if (st.state == ParamState::blind && cand == ParamState::unobservable) continue;

    Alert al;
    al.time_ns = w.time_ns;
    al.param = p;
    al.previous = st.state;
    al.level = cand;
    al.estimate = w.estimate[index(p)];
    al.sigma = s;
    al.reference = reference_[index(p)];
    al.reference_sigma = rs;
    al.tolerance = tolerance_[index(p)];
    al.bound = tolerance_[index(p)] + opt_.k_drift * sc;
    al.statistic = T;
    al.vertical_effect_m = std::abs(delta) * vertical_per_unit[index(p)];
    if (!judged) {
      const auto u = std::find_if(w.unobservable.begin(), w.unobservable.end(),
                                  [p](const UnobservableParam& x) { return x.param == p; });
      if (!data.reason.empty()) {
        al.reason = data.reason;
        al.advice = data.advice;
      } else if (!w.valid) {
        al.reason = "no usable block in the window";
      } else if (!w.calibrated) {
        al.reason = "the window is still calibrating its uncertainty";
        al.advice = "keep flying: judgement starts when the window holds enough blocks";
      } else if (u != w.unobservable.end()) {
        al.reason = "geometry: " + u->reason;
        al.advice = u->advice.empty() ? std::string(manoeuvre_advice(p)) : u->advice;
      } else {
        al.reason = "no finite uncertainty";
      }
    }
    al.message = alert_message(al, unjudged_s);
    st.state = cand;
    tr.count = 0;
    alerts.push_back(std::move(al));
  }
  return alerts;
}

}  // namespace calmon
