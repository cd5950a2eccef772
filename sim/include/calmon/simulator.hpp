// Simulated sorties with known truth: flight lines over a WGS84 sea surface, a circular scanner,
// INS and laser errors as real sensors make them, and calibration that may change in flight.
//
// The true trajectory is analytic (straight or constant-turn track, attitude and heave
// oscillations), so a sortie of any length streams with constant memory (SortieSimulator).
// Each return is the exact intersection of the true beam with the sea surface (GeographicLib's
// geodetic inverse inside a Newton iteration), never the estimator's own height expansion.
#pragma once

#include "calmon/adjustment.hpp"
#include "calmon/params.hpp"
#include "calmon/sea.hpp"
#include "calmon/sound_speed.hpp"
#include "calmon/trajectory.hpp"

#include <cstdint>
#include <functional>
#include <memory>
#include <span>
#include <random>
#include <vector>

namespace calmon::sim {

struct Oscillation {
  double amplitude = 0.0;  // radians, or metres for heave
  double period_s = 10.0;
  double phase_rad = 0.0;
};

struct FlightLine {
  double start_s = 0.0;           // from sortie start
  double duration_s = 20.0;
  double start_north_m = 0.0;     // in the tangent frame of Scenario::origin
  double start_east_m = 0.0;
  double course_rad = 0.0;        // track direction, clockwise from north
  double speed_mps = 60.0;
  double turn_rate_radps = 0.0;   // constant turn; bank follows (coordinated turn)
  double altitude_m = 400.0;      // INS height above the mean sea surface
  double roll_rad = 0.0;          // constant attitude offsets
  double pitch_rad = 0.0;
  std::vector<Oscillation> roll, pitch, yaw, heave;  // yaw: heading about the track
};

/// INS error model. Attitude errors in roll, pitch, heading; position in north, east, down.
struct InsErrors {
  Eigen::Vector3d white_attitude_rad = Eigen::Vector3d::Zero();
  Eigen::Vector3d markov_attitude_rad = Eigen::Vector3d::Zero();  // first-order Gauss-Markov
  double markov_attitude_tau_s = 60.0;
  Eigen::Vector3d white_position_m = Eigen::Vector3d::Zero();
  Eigen::Vector3d markov_position_m = Eigen::Vector3d::Zero();
  double markov_position_tau_s = 300.0;
  /// POS AV 610-class post-processed solution: roll/pitch 0.0025 deg, heading 0.005 deg,
  /// position 0.05 m horizontal, 0.10 m vertical (RMS), mostly time-correlated.
  static InsErrors pos_av_class();
  /// The same total RMS, all white (the case where least squares' sigma is exact).
  static InsErrors pos_av_white();
  Eigen::Vector3d total_attitude_rad() const;
  Eigen::Vector3d total_position_m() const;
};

struct CalibrationChange {
  Param param = Param::boresight_roll;
  double start_s = 0.0;
  double amount = 0.0;       // SI/radians, added to the truth
  double ramp_s = 0.0;       // 0: a step; otherwise reached linearly over ramp_s
};

/// A multibeam echosounder in place of the lidar: a fan of beams across track (MultibeamFan),
/// all beams of a ping at one time, over a flat seafloor level in ellipsoidal height; the
/// water column of uniform sound speed (ranges are one-way ranges), as in the seed's section IV.A.
struct MultibeamSonar {
  bool enabled = false;
  int beams = 101;
  double swath_half_angle_rad = 1.0471975511965976;  // 60 degrees either side
  double ping_rate_hz = 1.0;
  double water_depth_m = 50.0;    // seafloor below mean sea level
  // A layered water column: empty for the seed's uniform column (one-way ranges reported);
  // otherwise each beam is refracted through it and its two-way travel time reported.
  std::vector<SoundSpeedSample> svp;
  double draft_m = 0.0;           // the INS reference point below the water line (with svp)
  // The water column changing during the sortie: from from_s (seconds after the start) on, the
  // pings are refracted through svp instead (a front, a tide's water: what a new cast records).
  struct LaterColumn {
    double from_s = 0.0;
    std::vector<SoundSpeedSample> svp;
  };
  std::vector<LaterColumn> later_svp;
};

struct Scenario {
  GeodeticPoint origin{0.5 * 0.5235987755982988, -1.4, 0.0};  // lat 15 deg, lon -80.2 deg
  double sea_height_m = -25.0;             // ellipsoidal height of mean sea level
  SeaState sea;                            // waves (sea.hpp); calm by default
  double surface_white_noise_m = 0.0;      // independent per-return surface noise
  std::vector<FlightLine> lines;
  double ins_rate_hz = 200.0;
  double pulse_rate_hz = 10'000.0;
  double scan_rate_hz = 20.0;
  double nadir_angle_rad = 0.3490658503988659;  // 20 degrees
  ParamVector truth = ParamVector::Zero();
  std::vector<CalibrationChange> changes;
  InsErrors ins = InsErrors::pos_av_class();
  double sigma_range_m = 0.02;
  double sigma_scan_angle_rad = 1.745329251994e-5;  // 0.001 degree
  double outlier_fraction = 0.0;
  std::int64_t start_time_ns = 1'400'000'000'000'000'000;  // GPS time of sortie start
  double ins_margin_s = 1.0;               // INS runs this long before and after each line
  std::uint64_t seed = 1;
  MultibeamSonar sonar;                    // enabled: a sonar sortie (ReturnSample = one beam)
};

/// A whole sortie in memory.
struct SimulatedSortie {
  std::vector<InsSample> ins;
  std::vector<ReturnSample> returns;
  std::vector<bool> outlier;  // per return: injected non-surface return
  std::vector<double> twtt_s; // per return, sonar with a profile: two-way travel time (range_m 0)
};

class SortieSimulator {
 public:
  explicit SortieSimulator(Scenario scenario);
  ~SortieSimulator();
  SortieSimulator(const SortieSimulator&) = delete;
  SortieSimulator& operator=(const SortieSimulator&) = delete;

  /// Appends all INS solutions and returns with time before until_s (sortie seconds), in time
  /// order per stream. Returns false once the sortie has ended.
  bool advance(double until_s, std::vector<InsSample>& ins, std::vector<ReturnSample>& returns,
               std::vector<bool>* outlier = nullptr, std::vector<double>* twtt_s = nullptr);
  /// Plays the whole sortie in steps of step_s sortie seconds: step(ins, returns, until_s) gets
  /// each step's INS solutions and returns (those before until_s not given yet), until the
  /// sortie has ended or step returns false. The loop tests and benchmarks drive a monitor with.
  void play(double step_s,
            const std::function<bool(std::span<const InsSample>, std::span<const ReturnSample>, double until_s)>& step);
  double duration_s() const;
  const Scenario& scenario() const;
  /// True calibration at sortie time t_s.
  ParamVector truth_at(double t_s) const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

SimulatedSortie simulate(const Scenario& scenario);

/// Sortie time (seconds) of a sensor time stamp.
double sortie_time_s(const Scenario& scenario, std::int64_t time_ns);

// Scenarios of the seed paper's Table 1 (pulse rate as given), with POS AV-class noise.
Scenario seed_two_opposite_lines(double pulse_rate_hz);   // +10/-10 degree pitch, 2 x 19 s
Scenario seed_one_dynamic_line(double pulse_rate_hz, double duration_s);  // slow roll + heading
Scenario seed_four_lines(double pulse_rate_hz);
/// The seed's multibeam proof of concept (section IV.A): one minute, +-5 deg roll every 10 s,
/// +-10 deg pitch every 20 s, 1 Hz pings of 101 beams over +-60 deg, no roll stabilisation,
/// boresight 5/10/15 deg; POS MV-class INS as white noise (roll/pitch 0.01 deg, heading 0.02 deg,
/// position 0.05 m), range 0.05 m, beam angle 0.02 deg, 50 m of water.
Scenario seed_multibeam();
/// Production transects for a sonar: two opposite 300 s lines at 4 m/s, small motion (roll
/// +-1.5 deg, pitch +-0.7 deg), 5 Hz pings, boresight a few tenths of a degree.
Scenario multibeam_transects();
/// The seed's multibeam case in a layered summer water column (thermocline 8-20 m, 1520 to
/// 1486 m/s), transducer 3 m below the water line: two-way travel times, refraction.
Scenario multibeam_svp();
/// That profile.
std::vector<SoundSpeedSample> summer_profile();           // roll/yaw and pitch/heave, 2 heights
/// A production line: straight, +-2 degree roll and pitch, gentle heading oscillation.
FlightLine production_line(double start_s, double duration_s, double course_rad);

}  // namespace calmon::sim
