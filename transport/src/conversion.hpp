// Conversions between the generated IDL types (calmon.h) and calmon's own, field by field.
// Internal to transport/: nothing else sees the IDL types.
#pragma once

#include "calmon.h"

#include "calmon/transport/messages.hpp"
#include "calmon/transport/validation.hpp"

#include <string>
#include <vector>

namespace calmon::transport::detail {

/// A bounded C string of an IDL struct as a std::string (never reads past the array).
std::string bounded(const char* s, std::size_t cap);
template <std::size_t N>
void copy_to(char (&dst)[N], const std::string& s) {
  const std::size_t n = std::min(s.size(), N - 1);
  std::copy_n(s.data(), n, dst);
  dst[n] = '\0';
}

calmon_ParameterState to_idl(ParamState s);
ParamState from_idl(calmon_ParameterState s);

InsSample from_idl(const calmon_InsSolution& m);
void to_idl(const std::string& sensor, const InsSample& s, calmon_InsSolution& m);
BatchShape shape_of(const calmon_ReturnBatch& m);
/// The batch's returns; those failing return_sample_problem are left out and counted in `invalid`.
std::vector<ReturnSample> returns_of(const calmon_ReturnBatch& m, double max_range_m, std::uint64_t& invalid);

void to_idl(const EstimateMessage& e, calmon_CalibrationEstimate& m);
EstimateMessage from_idl(const calmon_CalibrationEstimate& m);
void to_idl(const AlertMessage& a, calmon_DriftAlert& m);
/// False when the parameter name is not one of the thirteen.
bool from_idl(const calmon_DriftAlert& m, AlertMessage& a);
void to_idl(const HealthMessage& h, calmon_DaemonHealth& m);
HealthMessage from_idl(const calmon_DaemonHealth& m);

}  // namespace calmon::transport::detail
