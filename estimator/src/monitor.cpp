#include "calmon/monitor.hpp"

namespace calmon {

namespace {
WindowOptions with_reference(WindowOptions w, const ParamVector& reference) {
  w.adjustment.initial = reference;
  return w;
}
}  // namespace

Monitor::Monitor(std::shared_ptr<const SensorModel> sensor, MonitorOptions options)
    : sensor_(std::move(sensor)),
      opt_(std::move(options)),
      aligner_(opt_.aligner),
      window_(*sensor_, with_reference(opt_.window, opt_.reference)),
      detector_(opt_.reference, opt_.reference_sigma, opt_.tolerance, opt_.drift) {
  aligner_.set_latency(window_.linearisation_point()[index(Param::time_latency)]);
}

void Monitor::on_block(const BlockReport& rep, std::vector<MonitorUpdate>& out) {
  MonitorUpdate u;
  u.block = rep;
  u.estimate = window_.solve();
  const ParamVector vertical = vertical_sensitivity(*sensor_, u.estimate.estimate,
                                                    u.estimate.mean_range_m > 0 ? u.estimate.mean_range_m : 400.0);
  // Until the window holds enough blocks to calibrate its own covariance (batch means), its
  // sigma is not yet trustworthy: nothing is judged, every parameter stays unobservable.
  if (u.estimate.blocks_used < opt_.window.min_blocks_for_batch_means) {
    WindowEstimate young = u.estimate;
    young.valid = false;
    u.alerts = detector_.update(young, vertical);
  } else {
    u.alerts = detector_.update(u.estimate, vertical);
  }
  // Later returns are interpolated at the latency the estimator now linearises at.
  aligner_.set_latency(window_.linearisation_point()[index(Param::time_latency)]);
  out.push_back(std::move(u));
}

std::vector<MonitorUpdate> Monitor::poll() {
  std::vector<MonitorUpdate> out;
  aligner_.release([&](const Observation& o, std::int64_t block) {
    if (auto rep = window_.add(o, block)) on_block(*rep, out);
  });
  return out;
}

std::vector<MonitorUpdate> Monitor::finish() {
  std::vector<MonitorUpdate> out;
  aligner_.flush([&](const Observation& o, std::int64_t block) {
    if (auto rep = window_.add(o, block)) on_block(*rep, out);
  });
  if (auto rep = window_.close_block()) on_block(*rep, out);
  return out;
}

void Monitor::set_reference(const ParamVector& value, const ParamVector& sigma, const ParamVector& tolerance) {
  window_.set_reference(value, opt_.window.adjustment.prior_sigma);
  detector_.set_reference(value, sigma, tolerance);
  opt_.reference = value;
  opt_.reference_sigma = sigma;
  opt_.tolerance = tolerance;
}

MonitorOptions monitor_options(const AdjustmentOptions& adjustment, const ParamVector& reference_sigma,
                               const ParamVector& tolerance) {
  MonitorOptions m;
  m.window.adjustment = adjustment;
  m.window.adjustment.prior_sigma = default_prior_sigma();
  m.reference = adjustment.initial;
  m.reference_sigma = reference_sigma;
  m.tolerance = tolerance;
  return m;
}

}  // namespace calmon
