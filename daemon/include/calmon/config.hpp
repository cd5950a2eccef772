// calmon's configuration: one TOML file, read by the batch command and the daemon alike.
//
// Angles are in degrees in the file (keys end in _deg), lengths in metres (_m), times in seconds
// (_s); the Config holds SI units and radians. Unknown tables and keys are errors, so that a typo
// never passes silently; every error names the file, the line and the key.
// `calmon --print-default-config` prints the embedded default with every key documented.
#pragma once

#include "calmon/adjustment.hpp"
#include "calmon/assess.hpp"
#include "calmon/drift.hpp"
#include "calmon/monitor.hpp"
#include "calmon/params.hpp"
#include "calmon/sensor_model.hpp"

#include <Eigen/Core>

#include <filesystem>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

namespace calmon {

inline constexpr double kRadPerDeg = 0.017453292519943295;

class ConfigError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

struct Config {
  std::string source = "<embedded default>";

  // [sensor]
  std::string sensor_id = "lidar0";
  std::string sensor_model = "palmer";              // "palmer" or "multibeam_fan"
  double transducer_draft_m = 0.0;   // multibeam: transducer below the water line (svp.csv depth)
  // multibeam: how much faster than the profile at the transducer the sonar's steering speed was
  // (a probe found off against a cast); refract_beams undoes it for twtt_s pings.
  double steering_sound_speed_error_mps = 0.0;
  double sound_speed_mps = 1500.0;   // multibeam: uniform column for twtt_s without svp.csv
  double nadir_angle_rad = 20.0 * kRadPerDeg;
  double sigma_range_m = 0.02;
  double sigma_scan_angle_rad = 0.001 * kRadPerDeg;

  // [ins]: sigmas used where ins.csv has no sigma columns
  Eigen::Vector3d ins_sigma_attitude_rad{0.0025 * kRadPerDeg, 0.0025 * kRadPerDeg, 0.005 * kRadPerDeg};
  Eigen::Vector3d ins_sigma_position_m{0.05, 0.05, 0.10};
  double ins_max_gap_s = 0.05;
  double sbet_time_offset_s = 0.0;  // added to SBET time (seconds of GPS week) for sensor time
  // Slow parts of the INS errors (first-order Gauss-Markov), for the monitor's honest covariance.
  Eigen::Vector3d ins_correlated_attitude_rad{0.0024 * kRadPerDeg, 0.0024 * kRadPerDeg, 0.0048 * kRadPerDeg};
  Eigen::Vector3d ins_correlated_position_m{0.049, 0.049, 0.098};
  double ins_correlation_s = 60.0;            // of the attitude part
  double ins_position_correlation_s = 300.0;  // of the position part
  double ins_max_lag_s = 0.5;       // how late or out of order the streams may be
  double max_time_jump_s = 10.0;    // further ahead of a stream's consensus: an outlier (unless confirmed)

  // [surface]
  double segment_s = 10.0;
  double roughness_m = 0.05;
  double tilt_prior_sigma_rad = 0.0006 * kRadPerDeg;  // about 1e-5; kNoPrior when "free"
  bool require_surface_flag = true;

  // [adjustment]
  int max_iterations = 60;
  double gate_sigma = 4.0;
  bool shared_ins_weighting = false;          // returns of one INS interval weighted together
  std::size_t batch_means_min_segments = 6;   // the honest sigma's data floor needs this many
  std::size_t min_returns_per_segment = 20;

  // [observability]
  ObservabilityOptions observability;

  // [window]: the sliding-window monitor
  double window_s = 60.0;
  double block_s = 1.0;
  std::size_t min_returns_per_block = 200;
  std::size_t provisional_returns = 1000;
  double max_outlier_fraction = 0.3;
  double max_residual_scale = 3.0;
  double max_roughness_m = 1.0;
  bool estimate_roughness = true;
  bool honest_covariance = true;
  bool detect_changes = true;
  double change_alpha = 1e-6;

  // [detection]
  DriftOptions detection;

  // [dds]
  std::uint32_t dds_domain_id = 0;
  std::string dds_topic_prefix = "calmon";
  std::string dds_ins_id;            // accept INS from this id only ("" = any)

  // [daemon]
  std::string log_dir = "/var/log/calmon";
  double publish_rate_hz = 1.0;
  double health_rate_hz = 1.0;
  double sortie_idle_s = 120.0;
  double return_rate_hz = 10'000.0;  // sizes the buffers
  std::size_t queue_returns = 4'000'000;  // returns waiting for the estimator (beyond: DDS flow control)
  int estimator_threads = 1;  // 2: the window on a thread of its own (Monitor), 1: with the aligner
  double stream_silence_s = 2.0;           // one stream silent this long while the other flows: a warning

  // [history]: the database of sorties (calmon history). "" = history.sqlite in log_dir; a path
  // of an SQLite file; or a postgresql:// URL (a fleet server).
  std::string history_database;
  double history_series_interval_s = 10.0;  // the estimate series stored, thinned to this spacing
  /// The database calmond records in: history_database, or its default.
  std::string history_store() const;

  // [parameters.<name>]: reference value (start and prior mean), its sigma, the operational
  // tolerance (for drift detection), and whether it is estimated.
  ParamMask estimate = mask_of({Param::boresight_roll, Param::boresight_pitch, Param::boresight_yaw});
  ParamVector reference = ParamVector::Zero();
  // The installed calibration's own uncertainty: the prior of `calmon calibrate` and the
  // reference sigma of drift detection. Calibrating from scratch needs it wide (30 deg).
  ParamVector reference_sigma = by_kind(0.001 * kRadPerDeg, 0.01, 0.0005);
  ParamVector tolerance = default_tolerance();

  static ParamVector default_tolerance();
};

/// Reads and validates a configuration file; throws ConfigError naming file, line and key.
Config load_config(const std::filesystem::path& file);
/// Parses configuration text (`source` names it in errors).
Config parse_config(std::string_view text, const std::string& source);
/// The embedded default configuration, as TOML text with comments.
std::string_view default_config_text();
/// The effective configuration as TOML (what --check-config prints).
std::string to_toml(const Config& config);
/// What is allowed but probably not meant (a reference sigma above its tolerance: drift of that
/// parameter cannot be detected), one sentence each; calmond logs them at start-up and
/// --check-config prints them.
std::vector<std::string> config_warnings(const Config& config);

std::unique_ptr<SensorModel> make_sensor(const Config& config);
AdjustmentOptions adjustment_options(const Config& config);
PreparationOptions preparation_options(const Config& config);
MonitorOptions monitor_options(const Config& config);
/// The INS errors of [ins] as calmon assess draws them: the slow part correlated_sigma_*, the
/// white part what the total sigma_* leaves (sqrt(total^2 - slow^2)).
InsErrorModel ins_error_model(const Config& config);
/// calmon assess's options from the configuration: pulse rate daemon.return_rate_hz, the
/// sensor's noise, surface.roughness_m as white roughness, the INS errors above. The trajectory's
/// pattern (scan rate, sea height, the sea itself) is the caller's.
AssessOptions assess_options(const Config& config);

}  // namespace calmon
