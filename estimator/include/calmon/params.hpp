// The thirteen calibration parameters of ../shared/CONVENTIONS.md, their names, kinds and units.
//
// Inside the code every parameter is in SI units and radians. Degrees appear only at the edges
// (config, console, JSON), converted with to_display() / from_display().
#pragma once

#include <Eigen/Core>

#include <array>
#include <cstdint>
#include <optional>
#include <string_view>

namespace calmon {

enum class Param : std::uint8_t {
  boresight_roll,
  boresight_pitch,
  boresight_yaw,
  lever_arm_x,
  lever_arm_y,
  lever_arm_z,
  range_bias,
  scan_azimuth_offset,
  nadir_angle_offset,
  ins_vessel_roll,
  ins_vessel_pitch,
  ins_vessel_yaw,
  time_latency,
};

inline constexpr int kNumParams = 13;

/// Values of all thirteen parameters, indexed by Param, SI units and radians.
using ParamVector = Eigen::Matrix<double, kNumParams, 1>;

/// A set of parameters (which ones to estimate), indexed by Param.
using ParamMask = std::array<bool, kNumParams>;

enum class ParamKind : std::uint8_t { angle, length, time };

constexpr int index(Param p) { return static_cast<int>(p); }
constexpr Param param_at(int i) { return static_cast<Param>(i); }

std::string_view name(Param p);
std::optional<Param> param_from_name(std::string_view name);
ParamKind kind(Param p);

/// Unit a person reads: "deg", "m" or "s".
std::string_view display_unit(Param p);
/// SI/radian value to the unit a person reads (degrees for angles).
double to_display(Param p, double si_value);
/// Value in display units (degrees for angles) to SI/radians.
double from_display(Param p, double display_value);

/// Every parameter: all thirteen in order, for range-for loops.
const std::array<Param, kNumParams>& all_params();

/// A vector with one value per parameter kind: angle (rad), length (m), time (s).
ParamVector by_kind(double angle, double length, double time);

/// Mask with the given parameters set.
ParamMask mask_of(std::initializer_list<Param> params);
int count(const ParamMask& mask);

}  // namespace calmon
