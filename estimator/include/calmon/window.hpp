// Sliding-window least squares over time blocks of sea-surface returns.
//
// Per return, O(p^2): its weighted row of features goes into its block's accumulation
// (block_statistics.hpp), gated against the block's surface. When a block closes its surface is
// eliminated, leaving a quadratic form exact in the sensor rotation. The window is the blocks
// of the last window_ns; its estimate minimises their summed forms (Gauss-Newton, from any start).
//
// The window cannot collapse. A block leaves it only by age, or when a calibration change is
// detected before it (below); never because of where an estimate moved. The linearisation
// point of new blocks is the installed calibration, and moves only to a calibrated estimate
// that differs from it by more than relinearize_sigma_ratio sigma; old blocks keep their own
// point and are shifted exactly.
//
// Surface: each block has a height and a tilt (prior: a level sea). The roughness that weights
// the returns starts at the configured value and then follows the median of the recent blocks'
// own roughness (from their residuals after their own fit), so a sea rougher than configured
// is measured, not excluded. A block rougher than max_residual_scale times the recent sea, or
// than max_roughness_m, is excluded as rough_surface.
//
// Honest covariance: returns share INS solutions and waves, and nearby blocks see overlapping
// sea, so the least-squares covariance is too small. The window's is a sandwich of the blocks'
// scores (their gradients at the solution) with Bartlett weights over a third of the window (at
// least the footprint overlap), inside the directions the data determine, less the share the
// slow INS attitude error is expected to have in it (from its Gauss-Markov model); per parameter
// it scales the least-squares covariance by f = max(1, sigma_sandwich / sigma_ls), and the slow
// INS attitude error shared by all blocks is added as a consider covariance (S C_a S^T, its
// variance averaged over the window). The factors f are a property of sea and INS, and one
// window's sandwich has only a few effective degrees of freedom: the factors used are the root of
// the mean variance ratio (sandwich over least squares) of the calibrations of the last two
// windows, at least 1. They are calibrated whenever the window
// holds enough blocks (min_blocks_to_calibrate, and four footprints' worth) and carried over
// otherwise (after a change); until they have been calibrated once the estimate is not
// `calibrated` and must not be judged. A
// parameter outside the determined directions is reported as undetermined (sigma infinite).
//
// Change detection: after each solve the window is split at every block boundary with at
// least change_min_blocks on either side; the two parts' estimates are compared with a Wald
// statistic on their honest covariances (plus twice the slow INS floor), against the
// 1 - change_alpha chi-square quantile, and located where it peaks (not at the newest candidate,
// where it would still be growing). Its factors are the root of the two-window median variance
// ratio, the sea's baseline, which a window that mixes two calibrations for a minute (its
// sandwich rises) does not raise, so that the change it holds is not hidden. While the test sees a change it cannot yet place,
// the estimate is marked change_suspected. A change seen at the same boundary (+-2 blocks) in
// change_persistence consecutive solves restarts the window at it: the new calibration is then
// estimated from post-change blocks only, without the cross-talk of a mixed window.
#pragma once

#include "calmon/adjustment.hpp"
#include "calmon/block_statistics.hpp"
#include "calmon/normal_equations.hpp"
#include "calmon/observation.hpp"

#include <array>
#include <cstdint>
#include <deque>
#include <optional>
#include <string>
#include <vector>

namespace calmon {

struct WindowOptions {
  AdjustmentOptions adjustment;                // parameters, reference (initial), priors, noise, gate
  std::int64_t block_ns = 1'000'000'000;
  std::int64_t window_ns = 60'000'000'000;
  std::size_t provisional_returns = 1000;      // returns that set a block's surface where no previous block does
  std::size_t min_returns_per_block = 200;
  double max_outlier_fraction = 0.3;           // beyond: land, ships, glint
  double max_residual_scale = 3.0;             // a block this many times rougher than the recent sea: excluded
  double max_roughness_m = 1.0;                // surface RMS beyond which a block is excluded (Hs 4 m)
  bool estimate_roughness = true;              // false: the configured roughness throughout
  std::size_t roughness_history = 15;          // blocks in the running median of the roughness
  bool honest_covariance = true;               // false: least squares alone (tests, oracle)
  std::size_t min_blocks_to_calibrate = 10;
  double ins_attitude_correlation_s = 60.0;    // Gauss-Markov time of adjustment.ins_correlated_attitude_sigma_rad
  double relinearize_sigma_ratio = 3.0;
  bool detect_changes = true;
  double change_alpha = 1e-6;
  std::size_t change_min_blocks = 10;
  int change_persistence = 2;
  double max_suspicion_s = 30.0;
};

enum class BlockStatus : std::uint8_t {
  used,
  too_few_returns,
  too_many_outliers,
  rough_surface,
  surface_undetermined,
  no_returns,            // a stretch of sensor time in which no return reached the estimator
};
inline constexpr std::size_t kNumBlockStatus = 6;
std::string_view to_string(BlockStatus s);

struct BlockReport {
  std::int64_t block = 0;        // index (block_ns multiples of sensor time)
  std::int64_t start_ns = 0;     // first and last return
  std::int64_t end_ns = 0;
  std::size_t returns = 0;       // used
  std::size_t rejected = 0;      // gated
  double residual_scale = 0.0;   // RMS normalised misclosure after the block's own fit (0 when an
                                 // earlier check failed)
  double roughness_m = 0.0;      // the block's surface roughness from that fit
  BlockStatus status = BlockStatus::used;
};

struct WindowEstimate {
  bool valid = false;            // an estimate from at least one usable block
  bool calibrated = false;       // its covariance is calibrated: it may be judged
  std::int64_t time_ns = 0;      // end of the newest block closed (used or not)
  std::int64_t newest_used_ns = 0;  // end of the newest block the estimate uses
  double span_s = 0.0;           // first to last return of the used blocks
  std::vector<Param> estimated;
  ParamVector estimate = ParamVector::Zero();
  ParamVector sigma = ParamVector::Zero();          // honest; +infinity where undetermined
  ParamVector sigma_formal = ParamVector::Zero();   // least squares alone
  ParamVector inflation = ParamVector::Ones();      // sandwich factor per parameter
  ParamMask determined{};
  Eigen::MatrixXd covariance;                       // honest, of `estimated` (undetermined rows: prior)
  Eigen::MatrixXd correlation;
  double sigma0_squared = 0.0;
  std::size_t blocks_used = 0;
  std::size_t blocks_excluded = 0;                  // in the window's time span
  std::array<std::size_t, kNumBlockStatus> excluded_by_reason{};  // in the window's span
  std::size_t returns_used = 0;
  std::size_t returns_rejected = 0;
  double roughness_m = 0.0;                         // the sea's roughness the returns are weighted with
  int correlation_lag_blocks = 0;                   // of the sandwich
  std::size_t changes_detected = 0;                 // since the start
  std::optional<std::int64_t> change_at_ns;         // set when this solve restarted the window there
  // The change test sees two calibrations in the window but cannot place the boundary yet: the
  // estimate mixes them, and no parameter should be escalated on it (held at most
  // max_suspicion_s, so that a slow ramp is still judged).
  bool change_suspected = false;
  std::vector<UnobservableParam> unobservable;
  double tpu_horizontal_m = 0.0;                    // determined parameters only
  double tpu_vertical_m = 0.0;
  double mean_range_m = 0.0;
  bool observable(Param p) const;
};

/// Which manoeuvre would make an unobservable parameter observable.
/// What would make p observable, for the sensor model named (a lidar's aircraft manoeuvres, or a
/// multibeam's vessel motion and line plan).
std::string_view manoeuvre_advice(Param p, std::string_view sensor_model = "palmer");

class WindowedEstimator {
 public:
  WindowedEstimator(const SensorModel& sensor, WindowOptions options);

  /// Adds a return of the given block; a return of a later block closes the current one.
  /// Returns of a block already closed are not used (counted in late_returns()).
  std::optional<BlockReport> add(const Observation& obs, std::int64_t block);
  /// Closes the current block (end of data, or a pause).
  std::optional<BlockReport> close_block();
  /// Sensor time has reached `block` without returns for the blocks in between: closes the open
  /// block, or reports the empty stretch (status no_returns) once per call.
  std::optional<BlockReport> advance_to(std::int64_t block);
  /// Solves the window, detects changes and moves the linearisation point per the policy.
  WindowEstimate solve();

  const ParamVector& linearisation_point() const { return x_lin_; }
  const WindowOptions& options() const { return opt_; }
  /// Replaces the reference (prior mean and sigma) without losing the window (SIGHUP).
  void set_reference(const ParamVector& value, const ParamVector& sigma);
  std::size_t blocks_in_window() const { return blocks_.size(); }
  std::size_t stored_bytes() const;
  std::size_t late_returns() const { return late_returns_; }
  double roughness_m() const { return roughness_m_; }

 private:
  struct StoredBlock {
    BlockReport report;
    BlockQuadratic q;
    std::size_t tilt_equations = 0;
    double sum_range = 0.0;
    double footprint_m = 0.0;    // largest horizontal distance of a return from its INS point
    double speed_mps = 0.0;      // ground speed
  };
  struct OpenBlock {
    std::int64_t block = 0;
    bool open = false;
    bool surface_set = false;
    std::vector<Observation> provisional;
    SurfaceSegment surface;
    double gate_m = 0.0;         // returns with |misclosure| beyond are gated
    BlockAccumulator acc;
    std::size_t gated = 0;
    double sum_range = 0.0, sum_variance = 0.0, footprint_sq_m2 = 0.0, speed_mps = 0.0;
    std::int64_t start_ns = 0, end_ns = 0;
    ParamVector x_lin;
    double roughness_m = 0.0;    // weighting this block
    std::optional<Geolocator> geo;
    std::array<std::uint32_t, 64> histogram{};  // |misclosure| in gate_m / 16 bins
  };
  // What a closed block hands to the next contiguous one: its surface and misclosure scale.
  struct CarryOver {
    bool valid = false;
    std::int64_t block = 0;
    double height_m = 0.0;
    double scale_m = 0.0;
    ParamVector x_lin;
  };
  void open_block(const Observation& first, std::int64_t block);
  void set_provisional_surface();
  void accumulate(const Observation& o);
  // The return's variance from its observables (condition_variance, with the white INS parts).
  double weight_variance(const WindowRowExtras& x, const double* attitude_row, const Observation& o);
  BlockReport finish_block();
  void slide(std::int64_t newest_ns);
  WindowEstimate estimate_window(bool detect);
  // Root mean of the determined-only ratios (the reported sigma), or root median of all (the
  // change test's baseline).
  VecN history_inflation(bool change_test) const;
  // coupling[k]: block k's coupling to a constant INS attitude error at the solution (J^T Q_ze),
  // mid_s[k] its mid-time in seconds.
  // score[k], normal[k]: block k's gradient and normal matrix in the parameters at the solution.
  std::optional<std::size_t> detect_change(const std::vector<VecN>& score, const std::vector<MatN>& normal,
                                           const DeterminedSubspace& det, const VecN& f, double variance_factor,
                                           const MatN& consider_full, const std::vector<MatN3>& coupling,
                                           const std::vector<double>& mid_s, const ParamMask& determined);

  const SensorModel& sensor_;
  WindowOptions opt_;
  ParameterLayout layout_;
  ParamVector x_lin_;
  ParamVector last_estimate_;
  bool last_valid_ = false;
  OpenBlock cur_;
  CarryOver carry_;
  std::deque<StoredBlock> blocks_;
  std::deque<BlockReport> excluded_;
  std::int64_t last_closed_block_ = std::numeric_limits<std::int64_t>::min();
  std::int64_t last_closed_end_ns_ = 0;
  std::size_t late_returns_ = 0;
  // Roughness
  double roughness_m_ = 0.0;
  std::deque<double> roughness_recent_;
  // Sandwich factors per estimated parameter, calibrated once the window was full enough.
  bool calibrated_ = false;
  VecN inflation_;             // root mean variance ratio of the recent calibrations: the reported sigma
  VecN baseline_inflation_;    // root median: the sea's baseline, for the change test
  // Per calibration (time, sandwich / least-squares variance): of the parameters determined on
  // their own (1 for the others), for the reported sigma; and for the change test, also of those
  // determined only in a combination (boresight yaw with the scan azimuth offset of a conical
  // scan: the combination's ratio), whose ratio 1 had left the test that combination's
  // least-squares covariance (README, Known limitations).
  struct InflationRatios {
    std::int64_t t;
    VecN determined, all;
  };
  std::deque<InflationRatios> inflation_history_;
  // Change detection
  std::size_t changes_ = 0;
  int change_count_ = 0;
  std::int64_t change_candidate_ns_ = 0;
  bool suspected_ = false;                // set by detect_change
  std::int64_t suspected_since_ns_ = -1;
  std::array<double, kMaxAccumulation> row_{};  // the return being accumulated
};

}  // namespace calmon
