#include "calmon/params.hpp"

#include <numbers>

namespace calmon {
namespace {
constexpr std::array<std::string_view, kNumParams> kNames = {
    "boresight_roll",      "boresight_pitch",    "boresight_yaw",   "lever_arm_x",
    "lever_arm_y",         "lever_arm_z",        "range_bias",      "scan_azimuth_offset",
    "nadir_angle_offset",  "ins_vessel_roll",    "ins_vessel_pitch", "ins_vessel_yaw",
    "time_latency",
};
constexpr double kDegPerRad = 180.0 / std::numbers::pi;
}  // namespace

std::string_view name(Param p) { return kNames[static_cast<std::size_t>(index(p))]; }

std::optional<Param> param_from_name(std::string_view n) {
  for (int i = 0; i < kNumParams; ++i) {
    if (kNames[static_cast<std::size_t>(i)] == n) return param_at(i);
  }
  return std::nullopt;
}

ParamKind kind(Param p) {
  switch (p) {
    case Param::lever_arm_x:
    case Param::lever_arm_y:
    case Param::lever_arm_z:
    case Param::range_bias:
      return ParamKind::length;
    case Param::time_latency:
      return ParamKind::time;
    default:
      return ParamKind::angle;
  }
}

std::string_view display_unit(Param p) {
  switch (kind(p)) {
    case ParamKind::angle:
      return "deg";
    case ParamKind::length:
      return "m";
    case ParamKind::time:
      return "s";
  }
  return "";
}

double to_display(Param p, double si_value) {
  return kind(p) == ParamKind::angle ? si_value * kDegPerRad : si_value;
}

double from_display(Param p, double display_value) {
  return kind(p) == ParamKind::angle ? display_value / kDegPerRad : display_value;
}

const std::array<Param, kNumParams>& all_params() {
  static const std::array<Param, kNumParams> all = [] {
    std::array<Param, kNumParams> a{};
    for (int i = 0; i < kNumParams; ++i) a[static_cast<std::size_t>(i)] = param_at(i);
    return a;
  }();
  return all;
}

ParamVector by_kind(double angle, double length, double time) {
  ParamVector v;
  for (int i = 0; i < kNumParams; ++i) {
    switch (kind(param_at(i))) {
      case ParamKind::angle:
        v[i] = angle;
        break;
      case ParamKind::length:
        v[i] = length;
        break;
      case ParamKind::time:
        v[i] = time;
        break;
    }
  }
  return v;
}

ParamMask mask_of(std::initializer_list<Param> params) {
  ParamMask m{};
  for (Param p : params) m[static_cast<std::size_t>(index(p))] = true;
  return m;
}

int count(const ParamMask& mask) {
  int n = 0;
  for (bool b : mask) n += b ? 1 : 0;
  return n;
}

}  // namespace calmon
