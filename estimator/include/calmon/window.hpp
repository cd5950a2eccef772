// Sliding-window recursive least squares over time blocks of sea-surface returns.
//
// Per return, O(n^2): its weighted A row goes into the normal equations of the current block
// (gated against a provisional surface from the block's first returns). When a block closes,
// its surface height and tilt are eliminated (Schur complement), so it keeps only an n x n
// information matrix, its vector, its linearisation point and statistics. The window is the
// last W blocks; its solution sums the stored blocks (never subtracts expired ones, so no
// precision is lost over a long sortie), each shifted to first order from its own
// linearisation point.
//
// Relinearisation policy: new blocks are linearised at the current linearisation point, which
// moves to the latest estimate once that differs from it by more than relinearize_sigma_ratio
// sigma in any parameter. A stored block whose linearisation point lies more than
// relinearize_max_angle_rad (any angle) from the estimate is dropped from the window, because
// its second-order error (range * angle^2 / 2: 0.4 mm at 0.1 degree, 6 cm at 1 degree for
// 425 m) would then matter; this happens only while converging from a large misalignment.
//
// Honest covariance: the least-squares covariance assumes independent returns. Returns share
// INS solutions and waves, so it is scaled per parameter by a batch-means factor (the scatter
// of the block-wise solutions about the window solution against their own covariances, never
// below 1), and the slow INS attitude error that all blocks of a window share is added as a
// consider covariance: S C_a S^T with S the sensitivity of the estimate to a constant attitude
// error and C_a its variance averaged over the window (a first-order Gauss-Markov process).
#pragma once

#include "calmon/adjustment.hpp"
#include "calmon/normal_equations.hpp"
#include "calmon/observation.hpp"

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
  std::size_t provisional_returns = 1000;      // returns that set a block's surface before gating
  std::size_t min_returns_per_block = 200;
  double max_outlier_fraction = 0.3;           // beyond: land, ships, glint
  double max_residual_scale = 3.0;             // RMS normalised misclosure after the block's own fit: broken sea
  double relinearize_sigma_ratio = 0.5;
  double relinearize_max_angle_rad = 0.0034906585039886592;  // 0.2 degree
  bool batch_means = true;
  std::size_t min_blocks_for_batch_means = 10;
  // The slow INS attitude error (adjustment.ins_correlated_attitude_sigma_rad) is a first-order
  // Gauss-Markov process of this correlation time.
  double ins_attitude_correlation_s = 60.0;
};

enum class BlockStatus : std::uint8_t {
  used,
  too_few_returns,
  too_many_outliers,
  rough_surface,
  surface_undetermined,
};
std::string_view to_string(BlockStatus s);

struct BlockReport {
  std::int64_t block = 0;        // index (block_ns multiples of sensor time)
  std::int64_t start_ns = 0;     // first and last return
  std::int64_t end_ns = 0;
  std::size_t returns = 0;       // used
  std::size_t rejected = 0;      // gated
  double residual_scale = 0.0;   // RMS normalised misclosure after the block's own parameter fit
                                 // (0 when the block failed an earlier check)
  BlockStatus status = BlockStatus::used;
};

struct WindowEstimate {
  bool valid = false;            // false: no usable block in the window
  std::int64_t time_ns = 0;      // end of the newest block
  double span_s = 0.0;           // first to last return of the window
  std::vector<Param> estimated;
  ParamVector estimate = ParamVector::Zero();
  ParamVector sigma = ParamVector::Zero();          // honest: inflated plus consider floor
  ParamVector sigma_formal = ParamVector::Zero();   // least squares alone
  ParamVector inflation = ParamVector::Ones();      // batch-means factor per parameter
  Eigen::MatrixXd covariance;                       // honest, of `estimated`
  Eigen::MatrixXd correlation;
  double sigma0_squared = 0.0;
  std::size_t blocks_used = 0;
  std::size_t blocks_excluded = 0;                  // in the window's time span
  std::size_t blocks_relinearized_away = 0;         // dropped as stale since the start (see policy)
  std::size_t returns_used = 0;
  std::size_t returns_rejected = 0;
  std::vector<UnobservableParam> unobservable;
  double tpu_horizontal_m = 0.0;
  double tpu_vertical_m = 0.0;
  double mean_range_m = 0.0;
  bool observable(Param p) const;
};

/// Which manoeuvre would make an unobservable parameter observable.
std::string_view manoeuvre_advice(Param p);

class WindowedEstimator {
 public:
  WindowedEstimator(const SensorModel& sensor, WindowOptions options);

  /// Adds a return of the given block; a return of a later block closes the current one.
  /// Returns the report of a block that this closed.
  std::optional<BlockReport> add(const Observation& obs, std::int64_t block);
  /// Closes the current block (end of data, or a pause).
  std::optional<BlockReport> close_block();
  /// Solves the window and moves the linearisation point per the policy.
  WindowEstimate solve();

  const ParamVector& linearisation_point() const { return x_lin_; }
  const WindowOptions& options() const { return opt_; }
  /// Replaces the reference (prior mean and sigma) without losing the window (SIGHUP).
  void set_reference(const ParamVector& value, const ParamVector& sigma);
  std::size_t blocks_in_window() const { return blocks_.size(); }
  std::size_t stored_bytes() const;

 private:
  struct StoredBlock {
    BlockReport report;
    MatN N;           // reduced information
    VecN b;           // reduced gradient at x_lin
    MatN3 H;          // reduced sensitivity to a constant INS attitude error
    ParamVector x_lin;
    double omega = 0.0;  // reduced weighted SSR at x_lin
    double sum_range = 0.0;
    std::size_t tilt_equations = 0;
  };
  struct OpenBlock {
    std::int64_t block = 0;
    bool open = false;
    bool surface_set = false;
    std::vector<Observation> provisional;
    SurfaceSegment surface;
    double scale = 1.0;
    SegmentNormals normals;  // with the consider columns of the INS attitude
    double sum_range = 0.0;
    std::int64_t start_ns = 0, end_ns = 0;
    ParamVector x_lin;     // the block's linearisation point
    std::optional<Geolocator> geo;
  };
  void set_provisional_surface();
  void accumulate(const Observation& o);
  BlockReport finish_block();

  const SensorModel& sensor_;
  WindowOptions opt_;
  Selection sel_;
  ParamVector x_lin_;
  ParamVector last_estimate_;
  OpenBlock cur_;
  std::deque<StoredBlock> blocks_;
  std::deque<BlockReport> excluded_;
  std::size_t stale_dropped_ = 0;
  LinearisedReturn lr_;
};

}  // namespace calmon
