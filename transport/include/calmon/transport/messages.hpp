// Plain C++ mirrors of the published topic types (idl/calmon.idl), so that code outside
// transport/ never sees Cyclone DDS. Units and frames as in the IDL: SI, radians, int64 ns.
#pragma once

#include "calmon/drift.hpp"
#include "calmon/params.hpp"

#include <array>
#include <cstdint>
#include <string>

namespace calmon::transport {

struct ParameterMessage {
  bool estimated = false;
  bool observable = false;
  double value = 0, sigma = 0, reference = 0, reference_sigma = 0, tolerance = 0, statistic = 0;
  ParamState state = ParamState::unobservable;
};

struct EstimateMessage {
  std::string sensor_id;
  std::int64_t time_ns = 0;
  double window_s = 0;
  std::uint32_t blocks_used = 0, blocks_excluded = 0;
  std::uint64_t returns_used = 0, returns_rejected = 0;
  double sigma0_squared = 0, tpu_horizontal_m = 0, tpu_vertical_m = 0;
  double joint_chi2 = 0, joint_threshold = 0;
  std::uint32_t joint_dof = 0;
  std::array<ParameterMessage, kNumParams> parameters{};
  std::string advice;
  bool valid = false, calibrated = false;
  double roughness_m = 0;
  std::array<std::uint32_t, 6> blocks_excluded_by_reason{};  // BlockStatus order without `used`
  std::uint32_t changes_detected = 0;
  std::string data_problem, data_advice;
  std::string writer;  // received: the DDS participant that wrote it (GUID, hex)
};

struct AlertMessage {
  std::string sensor_id;
  Alert alert;
  std::string writer;  // received: the DDS participant that wrote it (GUID, hex)
};

struct HealthMessage {
  std::string sensor_id;
  std::int64_t time_ns = 0;
  double uptime_s = 0, ins_rate_hz = 0, returns_rate_hz = 0;
  std::uint64_t ins_received = 0, returns_received = 0, returns_processed = 0;
  std::uint64_t dropped_invalid = 0, dropped_not_surface = 0, dropped_outside_ins = 0, dropped_ins_gap = 0;
  std::uint64_t dropped_late = 0, dropped_duplicate = 0, dropped_overflow = 0, dropped_decimated = 0;
  std::uint64_t samples_lost = 0, samples_rejected = 0;
  std::uint32_t queue_depth = 0, queue_capacity = 0, ins_publishers = 0, returns_publishers = 0;
  std::string sortie_id;
  std::uint64_t time_outliers = 0, other_sensor = 0, log_lines_lost = 0;
  double ins_silent_s = 0, returns_silent_s = 0;
  std::string problems;
  std::string writer;  // received: the DDS participant that wrote it (GUID, hex)
};

}  // namespace calmon::transport
