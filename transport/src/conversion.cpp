#include "conversion.hpp"

#include <cstring>

namespace calmon::transport::detail {

std::string bounded(const char* s, std::size_t cap) { return std::string(s, strnlen(s, cap)); }

calmon_ParameterState to_idl(ParamState s) {
  switch (s) {
    case ParamState::unobservable:
      return calmon_STATE_UNOBSERVABLE;
    case ParamState::nominal:
      return calmon_STATE_NOMINAL;
    case ParamState::warning:
      return calmon_STATE_WARNING;
    case ParamState::drift:
      return calmon_STATE_DRIFT;
    case ParamState::blind:
      return calmon_STATE_BLIND;
  }
  return calmon_STATE_UNOBSERVABLE;
}

ParamState from_idl(calmon_ParameterState s) {
  switch (s) {
    case calmon_STATE_NOMINAL:
      return ParamState::nominal;
    case calmon_STATE_WARNING:
      return ParamState::warning;
    case calmon_STATE_DRIFT:
      return ParamState::drift;
    case calmon_STATE_BLIND:
      return ParamState::blind;
    default:
      return ParamState::unobservable;
  }
}

InsSample from_idl(const calmon_InsSolution& m) {
  InsSample s;
  s.time_ns = m.time_ns;
  s.position = {m.latitude_rad, m.longitude_rad, m.height_m};
  s.roll_rad = m.roll_rad;
  s.pitch_rad = m.pitch_rad;
  s.heading_rad = m.heading_rad;
  s.sigma_attitude_rad = {m.sigma_roll_rad, m.sigma_pitch_rad, m.sigma_heading_rad};
  s.sigma_position_m = {m.sigma_north_m, m.sigma_east_m, m.sigma_down_m};
  return s;
}

void to_idl(const std::string& sensor, const InsSample& s, calmon_InsSolution& m) {
  copy_to(m.sensor_id, sensor);
  m.time_ns = s.time_ns;
  m.latitude_rad = s.position.latitude_rad;
  m.longitude_rad = s.position.longitude_rad;
  m.height_m = s.position.height_m;
  m.roll_rad = s.roll_rad;
  m.pitch_rad = s.pitch_rad;
  m.heading_rad = s.heading_rad;
  m.sigma_roll_rad = s.sigma_attitude_rad[0];
  m.sigma_pitch_rad = s.sigma_attitude_rad[1];
  m.sigma_heading_rad = s.sigma_attitude_rad[2];
  m.sigma_north_m = s.sigma_position_m[0];
  m.sigma_east_m = s.sigma_position_m[1];
  m.sigma_down_m = s.sigma_position_m[2];
  m.status = 0;
}

BatchShape shape_of(const calmon_ReturnBatch& m) {
  return {m.time_base_ns, m.time_offset_ns._length, m.range_m._length, m.scan_angle_rad._length, m.flags._length};
}

std::vector<ReturnSample> returns_of(const calmon_ReturnBatch& m, double max_range_m, std::uint64_t& invalid) {
  const std::uint32_t n = m.range_m._length;
  std::vector<ReturnSample> out;
  out.reserve(n);
  for (std::uint32_t i = 0; i < n; ++i) {
    const ReturnSample r{m.time_base_ns + m.time_offset_ns._buffer[i], m.range_m._buffer[i], m.scan_angle_rad._buffer[i],
                         m.flags._buffer[i]};
    if (return_sample_problem(r, max_range_m) != nullptr) {
      ++invalid;
      continue;
    }
    out.push_back(r);
  }
  return out;
}

void to_idl(const EstimateMessage& e, calmon_CalibrationEstimate& m) {
  copy_to(m.sensor_id, e.sensor_id);
  m.time_ns = e.time_ns;
  m.window_s = e.window_s;
  m.blocks_used = e.blocks_used;
  m.blocks_excluded = e.blocks_excluded;
  m.returns_used = e.returns_used;
  m.returns_rejected = e.returns_rejected;
  m.sigma0_squared = e.sigma0_squared;
  m.tpu_horizontal_m = e.tpu_horizontal_m;
  m.tpu_vertical_m = e.tpu_vertical_m;
  m.joint_chi2 = e.joint_chi2;
  m.joint_dof = e.joint_dof;
  m.joint_threshold = e.joint_threshold;
  for (int i = 0; i < kNumParams; ++i) {
    const ParameterMessage& p = e.parameters[static_cast<std::size_t>(i)];
    calmon_ParameterEstimate& q = m.parameters[i];
    copy_to(q.name, std::string(name(param_at(i))));
    q.estimated = p.estimated;
    q.observable = p.observable;
    q.value = p.value;
    q.sigma = p.sigma;
    q.reference = p.reference;
    q.reference_sigma = p.reference_sigma;
    q.tolerance = p.tolerance;
    q.statistic = p.statistic;
    q.state = to_idl(p.state);
  }
  copy_to(m.advice, e.advice);
  m.valid = e.valid;
  m.calibrated = e.calibrated;
  m.roughness_m = e.roughness_m;
  for (std::size_t k = 0; k < e.blocks_excluded_by_reason.size(); ++k) m.blocks_excluded_by_reason[k] = e.blocks_excluded_by_reason[k];
  m.changes_detected = e.changes_detected;
  copy_to(m.data_problem, e.data_problem);
  copy_to(m.data_advice, e.data_advice);
}

EstimateMessage from_idl(const calmon_CalibrationEstimate& m) {
  EstimateMessage e;
  e.sensor_id = bounded(m.sensor_id, sizeof m.sensor_id);
  e.time_ns = m.time_ns;
  e.window_s = m.window_s;
  e.blocks_used = m.blocks_used;
  e.blocks_excluded = m.blocks_excluded;
  e.returns_used = m.returns_used;
  e.returns_rejected = m.returns_rejected;
  e.sigma0_squared = m.sigma0_squared;
  e.tpu_horizontal_m = m.tpu_horizontal_m;
  e.tpu_vertical_m = m.tpu_vertical_m;
  e.joint_chi2 = m.joint_chi2;
  e.joint_dof = m.joint_dof;
  e.joint_threshold = m.joint_threshold;
  for (int i = 0; i < kNumParams; ++i) {
    const calmon_ParameterEstimate& q = m.parameters[i];
    e.parameters[static_cast<std::size_t>(i)] = {q.estimated, q.observable, q.value, q.sigma, q.reference,
                                                 q.reference_sigma, q.tolerance, q.statistic, from_idl(q.state)};
  }
  e.advice = bounded(m.advice, sizeof m.advice);
  e.valid = m.valid;
  e.calibrated = m.calibrated;
  e.roughness_m = m.roughness_m;
  for (std::size_t k = 0; k < e.blocks_excluded_by_reason.size(); ++k) e.blocks_excluded_by_reason[k] = m.blocks_excluded_by_reason[k];
  e.changes_detected = m.changes_detected;
  e.data_problem = bounded(m.data_problem, sizeof m.data_problem);
  e.data_advice = bounded(m.data_advice, sizeof m.data_advice);
  return e;
}

void to_idl(const AlertMessage& a, calmon_DriftAlert& m) {
  copy_to(m.sensor_id, a.sensor_id);
  copy_to(m.parameter, std::string(name(a.alert.param)));
  m.time_ns = a.alert.time_ns;
  m.level = to_idl(a.alert.level);
  m.previous = to_idl(a.alert.previous);
  m.estimate = a.alert.estimate;
  m.sigma = a.alert.sigma;
  m.reference = a.alert.reference;
  m.reference_sigma = a.alert.reference_sigma;
  m.tolerance = a.alert.tolerance;
  m.bound = a.alert.bound;
  m.statistic = a.alert.statistic;
  m.vertical_effect_m = a.alert.vertical_effect_m;
  copy_to(m.message, a.alert.message);
}

bool from_idl(const calmon_DriftAlert& m, AlertMessage& a) {
  a.sensor_id = bounded(m.sensor_id, sizeof m.sensor_id);
  const auto p = param_from_name(bounded(m.parameter, sizeof m.parameter));
  if (!p) return false;
  a.alert.param = *p;
  a.alert.time_ns = m.time_ns;
  a.alert.level = from_idl(m.level);
  a.alert.previous = from_idl(m.previous);
  a.alert.estimate = m.estimate;
  a.alert.sigma = m.sigma;
  a.alert.reference = m.reference;
  a.alert.reference_sigma = m.reference_sigma;
  a.alert.tolerance = m.tolerance;
  a.alert.bound = m.bound;
  a.alert.statistic = m.statistic;
  a.alert.vertical_effect_m = m.vertical_effect_m;
  a.alert.message = bounded(m.message, sizeof m.message);
  return true;
}

void to_idl(const HealthMessage& h, calmon_DaemonHealth& m) {
  copy_to(m.sensor_id, h.sensor_id);
  m.time_ns = h.time_ns;
  m.uptime_s = h.uptime_s;
  m.ins_rate_hz = h.ins_rate_hz;
  m.returns_rate_hz = h.returns_rate_hz;
  m.ins_received = h.ins_received;
  m.returns_received = h.returns_received;
  m.returns_processed = h.returns_processed;
  m.dropped_invalid = h.dropped_invalid;
  m.dropped_not_surface = h.dropped_not_surface;
  m.dropped_outside_ins = h.dropped_outside_ins;
  m.dropped_ins_gap = h.dropped_ins_gap;
  m.dropped_late = h.dropped_late;
  m.dropped_duplicate = h.dropped_duplicate;
  m.dropped_overflow = h.dropped_overflow;
  m.dropped_decimated = h.dropped_decimated;
  m.samples_lost = h.samples_lost;
  m.samples_rejected = h.samples_rejected;
  m.queue_depth = h.queue_depth;
  m.queue_capacity = h.queue_capacity;
  m.ins_publishers = h.ins_publishers;
  m.returns_publishers = h.returns_publishers;
  copy_to(m.sortie_id, h.sortie_id);
  m.time_outliers = h.time_outliers;
  m.other_sensor = h.other_sensor;
  m.ins_silent_s = h.ins_silent_s;
  m.returns_silent_s = h.returns_silent_s;
  m.log_lines_lost = h.log_lines_lost;
  copy_to(m.problems, h.problems);
}

HealthMessage from_idl(const calmon_DaemonHealth& m) {
  HealthMessage h;
  h.sensor_id = bounded(m.sensor_id, sizeof m.sensor_id);
  h.time_ns = m.time_ns;
  h.uptime_s = m.uptime_s;
  h.ins_rate_hz = m.ins_rate_hz;
  h.returns_rate_hz = m.returns_rate_hz;
  h.ins_received = m.ins_received;
  h.returns_received = m.returns_received;
  h.returns_processed = m.returns_processed;
  h.dropped_invalid = m.dropped_invalid;
  h.dropped_not_surface = m.dropped_not_surface;
  h.dropped_outside_ins = m.dropped_outside_ins;
  h.dropped_ins_gap = m.dropped_ins_gap;
  h.dropped_late = m.dropped_late;
  h.dropped_duplicate = m.dropped_duplicate;
  h.dropped_overflow = m.dropped_overflow;
  h.dropped_decimated = m.dropped_decimated;
  h.samples_lost = m.samples_lost;
  h.samples_rejected = m.samples_rejected;
  h.queue_depth = m.queue_depth;
  h.queue_capacity = m.queue_capacity;
  h.ins_publishers = m.ins_publishers;
  h.returns_publishers = m.returns_publishers;
  h.sortie_id = bounded(m.sortie_id, sizeof m.sortie_id);
  h.time_outliers = m.time_outliers;
  h.other_sensor = m.other_sensor;
  h.ins_silent_s = m.ins_silent_s;
  h.returns_silent_s = m.returns_silent_s;
  h.log_lines_lost = m.log_lines_lost;
  h.problems = bounded(m.problems, sizeof m.problems);
  return h;
}

}  // namespace calmon::transport::detail
