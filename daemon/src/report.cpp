#include "calmon/report.hpp"

#include <cmath>
#include <cstdio>
#include <sstream>

namespace calmon {
namespace {
nlohmann::json finite_or_null(double v) { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(); }
}  // namespace

nlohmann::json to_json(const AdjustmentResult& r, const PreparationCounts& d) {
  nlohmann::json j;
  j["status"] = std::string(to_string(r.status));
  nlohmann::json params = nlohmann::json::object();
  for (Param p : r.estimated) {
    params[std::string(name(p))] = {
        {"value", to_display(p, r.estimate[index(p)])},
        {"sigma", finite_or_null(to_display(p, r.sigma[index(p)]))},
        {"sigma_formal", finite_or_null(to_display(p, r.sigma_formal[index(p)]))},
        {"sigma_ins_slow", finite_or_null(to_display(p, r.sigma_ins_slow[index(p)]))},
        {"unit", std::string(display_unit(p))},
        {"observable", r.observable(p)},
    };
  }
  j["parameters"] = params;
  {
    const NoiseModel& m = r.noise_model;
    const double deg = 180.0 / 3.14159265358979323846;
    nlohmann::json floor = nlohmann::json::object();
    for (std::size_t i = 0; i < r.estimated.size() && i < r.floor_factor.size(); ++i) {
      floor[std::string(name(r.estimated[i]))] = r.floor_factor[i];
    }
    j["noise_model"] = {
        {"sigma", "honest: the estimate's covariance under white range, scan-angle and sea errors, white INS errors "
                  "per INS solution shared by the returns interpolated from it, and slow (Gauss-Markov) INS errors; "
                  "raised to the scatter of segment scores (batch means) where that is larger"},
        {"sigma_formal", "least squares' own: the inverse normal matrix of the weights used, no slow INS errors, no floor"},
        {"sigma_range_m", m.sigma_range_m},
        {"sigma_scan_angle_deg", m.sigma_scan_angle_rad * deg},
        {"surface_roughness_m", m.surface_roughness_m},
        {"ins_weighting", m.ins_shared_weighting ? "shared per INS interval" : "independent"},
        {"ins_slow_sigma", {{"roll_deg", m.ins_slow_attitude_sigma_rad[0] * deg},
                            {"pitch_deg", m.ins_slow_attitude_sigma_rad[1] * deg},
                            {"heading_deg", m.ins_slow_attitude_sigma_rad[2] * deg},
                            {"north_m", m.ins_slow_position_sigma_m[0]},
                            {"east_m", m.ins_slow_position_sigma_m[1]},
                            {"down_m", m.ins_slow_position_sigma_m[2]}}},
        {"ins_attitude_correlation_s", m.ins_attitude_correlation_s},
        {"ins_position_correlation_s", m.ins_position_correlation_s},
        {"floor_batches", r.floor_batches},
        {"floor_factor", floor},
    };
  }
  j["sigma0_squared"] = r.sigma0_squared;
  j["residual_rms_m"] = r.residual_rms_m;
  j["returns_used"] = r.returns_used;
  j["returns_rejected"] = r.returns_rejected;
  j["returns_dropped"] = {{"not_surface", d.dropped_not_surface},
                          {"outside_ins", d.dropped_outside_ins},
                          {"ins_gap", d.dropped_ins_gap},
                          {"invalid", d.dropped_invalid}};
  j["segments_used"] = r.segments_used;
  j["iterations"] = r.iterations;  // accepted or rejected steps
  j["passes"] = r.passes;          // passes over every return: the initial surfaces', each linearisation and the honest covariance's
  j["seconds_per_pass"] = r.passes > 0 ? r.solve_seconds / r.passes : 0.0;
  j["pass_seconds"] = r.pass_seconds;  // each pass's wall time, in order (with the solve that follows it)
  j["covariance_gain_error"] = r.covariance_gain_error;  // bound on the honest sums' error from one-step-old gains
  nlohmann::json names = nlohmann::json::array();
  for (Param p : r.estimated) names.push_back(std::string(name(p)));
  nlohmann::json matrix = nlohmann::json::array();
  for (Eigen::Index i = 0; i < r.correlation.rows(); ++i) {
    nlohmann::json row = nlohmann::json::array();
    for (Eigen::Index k = 0; k < r.correlation.cols(); ++k) row.push_back(finite_or_null(r.correlation(i, k)));
    matrix.push_back(row);
  }
  j["correlation"] = {{"parameters", names}, {"matrix", matrix}};
  nlohmann::json un = nlohmann::json::array();
  for (const auto& u : r.unobservable) un.push_back({{"parameter", std::string(name(u.param))}, {"reason", u.reason}});
  j["unobservable"] = un;
  j["tpu_horizontal_m"] = finite_or_null(r.tpu_horizontal_m);
  j["tpu_vertical_m"] = finite_or_null(r.tpu_vertical_m);
  return j;
}

std::string format_table(const AdjustmentResult& r, const PreparationCounts& d, const ParamVector& reference) {
  std::ostringstream os;
  char buf[256];
  std::snprintf(buf, sizeof buf, "calibration: %s after %d iterations (%d passes over the returns, %.3f s each)\n",
                std::string(to_string(r.status)).c_str(), r.iterations, r.passes,
                r.passes > 0 ? r.solve_seconds / r.passes : 0.0);
  os << buf;
  std::snprintf(buf, sizeof buf, "returns: %zu used, %zu rejected, %zu dropped (%zu not surface, %zu outside INS, %zu in INS gaps, %zu invalid)\n",
                r.returns_used, r.returns_rejected, d.dropped(), d.dropped_not_surface, d.dropped_outside_ins,
                d.dropped_ins_gap, d.dropped_invalid);
  os << buf;
  std::snprintf(buf, sizeof buf, "sigma0^2 %.3f, residual RMS %.4f m, %zu surface segments\n\n", r.sigma0_squared,
                r.residual_rms_m, r.segments_used);
  os << buf;
  std::snprintf(buf, sizeof buf, "  %-20s %14s %12s %12s %12s %14s  %s\n", "parameter", "estimate", "1-sigma",
                "formal", "slow INS", "reference", "unit");
  os << buf;
  for (Param p : r.estimated) {
    const std::string unit(display_unit(p));
    if (r.observable(p)) {
      std::snprintf(buf, sizeof buf, "  %-20s %14.6f %12.6f %12.6f %12.6f %14.6f  %s\n", std::string(name(p)).c_str(),
                    to_display(p, r.estimate[index(p)]), to_display(p, r.sigma[index(p)]),
                    to_display(p, r.sigma_formal[index(p)]), to_display(p, r.sigma_ins_slow[index(p)]),
                    to_display(p, reference[index(p)]), unit.c_str());
    } else {
      std::snprintf(buf, sizeof buf, "  %-20s %14s %12s %12s %12s %14.6f  %s\n", std::string(name(p)).c_str(),
                    "UNOBSERVABLE", "-", "-", "-", to_display(p, reference[index(p)]), unit.c_str());
    }
    os << buf;
  }
  std::snprintf(buf, sizeof buf,
                "\n1-sigma: honest (white sensor and sea, INS errors shared per solution, slow INS errors%s); "
                "formal: least squares alone; slow INS: the slow INS errors' part of the honest sigma\n",
                r.floor_batches > 0 ? ", floored by the scatter of segments" : "");
  os << buf;
  if (!r.unobservable.empty()) {
    os << "\nunobservable:\n";
    for (const auto& u : r.unobservable) os << "  " << name(u.param) << ": " << u.reason << '\n';
  }
  std::snprintf(buf, sizeof buf, "\ncalibration TPU (max over the scan, 1 sigma): horizontal %.4f m, vertical %.4f m\n",
                r.tpu_horizontal_m, r.tpu_vertical_m);
  os << buf;
  return os.str();
}

}  // namespace calmon
