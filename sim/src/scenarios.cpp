#include "calmon/simulator.hpp"

#include <numbers>

namespace calmon::sim {
namespace {
constexpr double kDeg = std::numbers::pi / 180.0;

Scenario seed_base(double pulse_rate_hz) {
  Scenario sc;
  sc.pulse_rate_hz = pulse_rate_hz;
  // The seed's first trial: boresight misalignments of 10, 15 and 20 degrees.
  sc.truth[index(Param::boresight_roll)] = 10.0 * kDeg;
  sc.truth[index(Param::boresight_pitch)] = 15.0 * kDeg;
  sc.truth[index(Param::boresight_yaw)] = 20.0 * kDeg;
  sc.ins = InsErrors::pos_av_white();
  sc.sea = SeaState::calm();
  sc.surface_white_noise_m = 0.05;
  return sc;
}
}  // namespace

Scenario seed_two_opposite_lines(double pulse_rate_hz) {
  Scenario sc = seed_base(pulse_rate_hz);
  FlightLine a;
  a.start_s = 0.0;
  a.duration_s = 19.0;
  a.course_rad = 0.0;
  a.pitch_rad = 10.0 * kDeg;
  FlightLine b = a;
  b.start_s = 60.0;
  b.course_rad = std::numbers::pi;
  b.start_north_m = a.speed_mps * a.duration_s;
  b.start_east_m = 100.0;
  b.pitch_rad = -10.0 * kDeg;
  sc.lines = {a, b};
  return sc;
}

Scenario seed_one_dynamic_line(double pulse_rate_hz, double duration_s) {
  Scenario sc = seed_base(pulse_rate_hz);
  FlightLine a;
  a.duration_s = duration_s;
  // Roll 5 degrees to the right, then 5 to the left, then level; heading likewise.
  a.roll = {{5.0 * kDeg, duration_s, 0.0}};
  a.yaw = {{5.0 * kDeg, duration_s, 0.0}};
  sc.lines = {a};
  return sc;
}

Scenario seed_four_lines(double pulse_rate_hz) {
  Scenario sc = seed_base(pulse_rate_hz);
  // Small misalignments of every parameter kind, as a real installation has them.
  sc.truth[index(Param::boresight_roll)] = 0.30 * kDeg;
  sc.truth[index(Param::boresight_pitch)] = -0.20 * kDeg;
  sc.truth[index(Param::boresight_yaw)] = 0.50 * kDeg;
  sc.truth[index(Param::lever_arm_x)] = 1.20;
  sc.truth[index(Param::lever_arm_y)] = -0.30;
  sc.truth[index(Param::lever_arm_z)] = 0.80;
  sc.truth[index(Param::range_bias)] = 0.15;
  sc.truth[index(Param::scan_azimuth_offset)] = 0.10 * kDeg;
  sc.truth[index(Param::nadir_angle_offset)] = 0.05 * kDeg;
  sc.truth[index(Param::time_latency)] = 0.004;
  sc.truth[index(Param::ins_vessel_yaw)] = 0.2 * kDeg;
  const double T = 18.8;
  FlightLine roll_yaw;
  roll_yaw.duration_s = T;
  roll_yaw.roll = {{5.0 * kDeg, T, 0.0}};
  roll_yaw.yaw = {{5.0 * kDeg, T, 0.0}};
  FlightLine pitch_heave;
  pitch_heave.duration_s = T;
  pitch_heave.course_rad = 0.5 * std::numbers::pi;
  pitch_heave.start_north_m = 560.0;
  pitch_heave.start_east_m = -560.0;
  pitch_heave.pitch = {{5.0 * kDeg, T / 2.0, 0.0}};
  pitch_heave.heave = {{3.0, T / 3.0, 0.0}};
  FlightLine a = roll_yaw, b = pitch_heave, c = roll_yaw, d = pitch_heave;
  b.start_s = 40.0;
  c.start_s = 80.0;
  d.start_s = 120.0;
  c.altitude_m = d.altitude_m = 600.0;
  sc.lines = {a, b, c, d};
  return sc;
}

FlightLine production_line(double start_s, double duration_s, double course_rad) {
  FlightLine l;
  l.start_s = start_s;
  l.duration_s = duration_s;
  l.course_rad = course_rad;
  l.roll = {{2.0 * kDeg, 11.0, 0.3}, {0.7 * kDeg, 3.7, 1.1}};
  l.pitch = {{2.0 * kDeg, 13.0, 2.0}, {0.5 * kDeg, 4.3, 0.2}};
  l.yaw = {{1.0 * kDeg, 17.0, 0.7}};
  l.heave = {{1.5, 9.0, 0.4}};
  return l;
}

}  // namespace calmon::sim

namespace calmon::sim {

namespace {
Scenario sonar_base() {
  Scenario sc;
  sc.sonar.enabled = true;
  // POS MV-class INS as white noise; a sonar's range and beam-angle noise; a smooth seafloor.
  sc.ins = InsErrors{};
  sc.ins.white_attitude_rad = Eigen::Vector3d(0.01, 0.01, 0.02) * kDeg;
  sc.ins.white_position_m = {0.05, 0.05, 0.05};
  sc.ins_rate_hz = 100.0;
  sc.sigma_range_m = 0.05;
  sc.sigma_scan_angle_rad = 0.02 * kDeg;
  sc.sea = SeaState::calm();
  sc.surface_white_noise_m = 0.05;
  return sc;
}
}  // namespace

Scenario seed_multibeam() {
  Scenario sc = sonar_base();
  sc.truth[index(Param::boresight_roll)] = 5.0 * kDeg;
  sc.truth[index(Param::boresight_pitch)] = 10.0 * kDeg;
  sc.truth[index(Param::boresight_yaw)] = 15.0 * kDeg;
  FlightLine l;
  l.duration_s = 60.0;
  l.speed_mps = 2.5;
  l.altitude_m = 0.0;  // the INS at the water line
  l.roll = {{5.0 * kDeg, 10.0, 0.0}};
  l.pitch = {{10.0 * kDeg, 20.0, 0.0}};
  sc.lines = {l};
  return sc;
}

Scenario multibeam_transects() {
  Scenario sc = sonar_base();
  sc.sonar.ping_rate_hz = 5.0;
  sc.truth[index(Param::boresight_roll)] = 0.3 * kDeg;
  sc.truth[index(Param::boresight_pitch)] = -0.2 * kDeg;
  sc.truth[index(Param::boresight_yaw)] = 0.5 * kDeg;
  FlightLine a;
  a.duration_s = 300.0;
  a.speed_mps = 4.0;
  a.altitude_m = 0.0;
  a.course_rad = 0.3;
  a.roll = {{1.5 * kDeg, 7.0, 0.0}, {0.5 * kDeg, 3.1, 1.0}};
  a.pitch = {{0.7 * kDeg, 5.0, 0.4}};
  a.yaw = {{0.5 * kDeg, 30.0, 0.0}};
  a.heave = {{0.3, 6.0, 0.0}};
  FlightLine b = a;
  b.start_s = 360.0;
  b.course_rad = a.course_rad + std::numbers::pi;
  b.start_north_m = a.speed_mps * a.duration_s * std::cos(a.course_rad);
  b.start_east_m = a.speed_mps * a.duration_s * std::sin(a.course_rad) + 60.0;
  sc.lines = {a, b};
  return sc;
}

std::vector<SoundSpeedSample> summer_profile() {
  return {{0.0, 1520.0}, {8.0, 1519.0}, {20.0, 1495.0}, {45.0, 1486.0}, {120.0, 1484.5}};
}

Scenario multibeam_svp() {
  Scenario sc = seed_multibeam();
  sc.sonar.svp = summer_profile();
  sc.sonar.draft_m = 3.0;
  for (auto& l : sc.lines) l.altitude_m = -sc.sonar.draft_m;
  return sc;
}

}  // namespace calmon::sim
