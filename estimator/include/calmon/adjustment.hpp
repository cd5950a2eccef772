// The general least-squares (Gauss-Helmert) adjustment of the seed paper's equation (4):
//   delta = (C_x0^-1 + A^T W A)^-1 A^T W g,   W = diag(1 / (D C_l D^T + roughness^2))
// over every return's surface condition g (observation.hpp), with per-segment surface height
// and tilt as nuisance parameters eliminated by Schur complement. Iterated from the initial values
// with Levenberg-Marquardt damping, so that misalignments of tens of degrees converge.
//
// Robustness: each pass gates returns whose normalised misclosure |g| sqrt(w) exceeds
// gate_sigma times a robust scale (1.4826 MAD of the previous pass); gated returns are counted as
// rejected and carry no weight. Segments with too few surviving returns are dropped whole.
//
// Weights: returns interpolated between the same two INS solutions share those solutions' white
// errors, so each such group (an INS interval; a multibeam ping) is weighted with its full
// misclosure covariance diag(sensor, roughness) + D S D^T, exactly and in linear time by the
// Woodbury identity: the group's reduced normal equations are sum w v v^T - B Q B^T with
// B = sum w v d^T, Q = (S^-1 + sum w d d^T)^-1 (v: the return's parameter, surface and misclosure
// row; d: its partials by the six INS observables; S: the INS solution's white covariance).
//
// Formal covariance: (A^T W A + C_x0^-1)^-1 scaled by max(1, sigma0^2), so an optimistic noise
// model never makes the reported sigma smaller than the data support.
//
// Honest covariance (the reported sigma): the estimate is linear in the misclosures at the
// solution, x - x_true = P sum_i h_i g_i (h_i: the return's influence after its segment's surface
// and its group's INS share are eliminated), so its covariance is P Cov(sum h g) P under the full
// noise model, computed in one streaming pass in linear time:
//   - white sensor and sea errors:        sum h h^T / w
//   - white INS errors per INS solution:  sum_k T_k S_k T_k^T, T_k = sum (interpolation weight) h d^T,
//     so returns of neighbouring intervals that share a solution are correlated as they are
//   - slow INS errors (first-order Gauss-Markov, ins_correlated_*, correlation times): the double
//     sum over all returns with the exponential kernel, by a forward recursion (linear time)
// plus the priors' share, all scaled by max(1, sigma0^2). A floor from the data: the scatter of
// the segments' scores (batch means) gives a second covariance with no noise model; where it is
// larger for a parameter, that parameter's sigma is raised to it (correlations kept).
//
// Observability: a parameter is reported unobservable (never with a confident value) when
//   - the data carry no information on it, or it lies in a near-null direction of the data's own
//     information matrix (rank), or
//   - its correlation with another estimated parameter exceeds max_correlation, or
//   - its sigma exceeds the bound for its kind, or
//   - its posterior sigma is more than prior_ratio of its prior sigma (the prior decided it).
#pragma once

#include "calmon/observation.hpp"
#include "calmon/params.hpp"
#include "calmon/sensor_model.hpp"
#include "calmon/trajectory.hpp"

#include <Eigen/Core>

#include <cstdint>
#include <functional>
#include <limits>
#include <span>
#include <string>
#include <vector>

namespace calmon {

inline constexpr double kNoPrior = std::numeric_limits<double>::infinity();

struct ObservabilityOptions {
  double max_sigma_angle_rad = 8.726646259971648e-4;  // 0.05 degree
  double max_sigma_length_m = 0.10;
  double max_sigma_time_s = 0.005;
  double max_correlation = 0.999;
  double prior_ratio = 0.5;
  double rank_tolerance = 1e-7;  // eigenvalue of the data's correlation-normalised information
  // A direction whose data-sigma exceeds this many times the bound is not estimated at all: it
  // keeps its start value and prior sigma (see adjustment.cpp, DeterminedSubspace).
  double freeze_sigma_ratio = 10.0;
};

/// Weak priors that keep the normal matrix regular without deciding anything the data can:
/// 30 degrees, 10 m, 1 s. In a direction the data cannot see, the reported sigma is then this
/// prior's (large and honest), never the small sigma of a pseudo-inverse that hides it.
ParamVector default_prior_sigma();

struct AdjustmentOptions {
  ParamMask estimate{};                         // which parameters are adjusted
  ParamVector initial = ParamVector::Zero();    // start values, prior mean, and fixed values
  ParamVector prior_sigma = default_prior_sigma();  // of estimated ones; kNoPrior = none
  double sigma_range_m = 0.02;
  double sigma_scan_angle_rad = 1.745329251994e-5;  // 0.001 degree
  double surface_roughness_m = 0.05;            // sea: about significant wave height / 4
  // Slow (time-correlated) parts of the INS errors that the reported INS sigmas include. They
  // are taken out of each return's weight, which must describe independent errors only: the
  // vertical position part is absorbed by each segment's surface height, the attitude part is
  // carried by the window estimator's consider covariance. Zero: all reported error is white.
  Eigen::Vector3d ins_correlated_attitude_sigma_rad = Eigen::Vector3d::Zero();
  Eigen::Vector3d ins_correlated_position_sigma_m = Eigen::Vector3d::Zero();
  double ins_attitude_correlation_s = 60.0;     // first-order Gauss-Markov correlation times
  double ins_position_correlation_s = 300.0;
  // Returns interpolated between the same two INS solutions share those solutions' white errors:
  // weight each such group with its full misclosure covariance (Woodbury), not as independent.
  // Off by default: the honest covariance models the sharing either way, and the shared
  // weighting was measured to bias weakly determined directions (README, Known limitations).
  bool ins_shared_weighting = false;
  // The honest covariance's floor from the scatter of segment scores (batch means) needs at
  // least this many usable segments; with fewer it is not applied (and the result says so).
  std::size_t batch_means_min_segments = 6;
  double tilt_prior_sigma_rad = 1e-5;           // sea: level up to geoid slope; kNoPrior: runway
  int max_iterations = 60;
  double convergence_sigma_ratio = 1e-4;        // stop when every |delta| < ratio * sigma
  double gate_sigma = 4.0;
  std::size_t min_returns_per_segment = 20;
  // Make the first linearisation in the pass that finds the start surfaces, and the honest
  // covariance's sums in the pass that linearises the expected solution, and take a last step
  // below 0.1 sigma without the pass that would confirm it (the default: two or three passes
  // fewer), instead of each in a pass of its own; the estimates agree to rounding (or within that
  // last step's successor), the sigmas to the effect of one step on the surface gains, which is
  // bounded as the sums are kept (AdjustmentResult::covariance_gain_error, at most 5e-3; see
  // Adjuster::run and initial_surfaces).
  bool fuse_passes = true;
  // The honest covariance's white INS columns of returns weighted as independent, summed per
  // INS interval before they meet the two solutions' records (the default: once an interval),
  // or added to the records return by return (the plain form the tests hold the first to; the
  // same products, summed in another order).
  bool sum_ins_intervals = true;
  ObservabilityOptions observability;
  // Called after every pass over the returns with the passes made so far (progress on a
  // terminal); nothing is done with its result.
  std::function<void(int passes)> on_pass;
};

enum class AdjustmentStatus : std::uint8_t {
  ok,
  not_converged,        // estimate from the last accepted iteration; treat with care
  not_enough_returns,
  nothing_to_estimate,
};
std::string_view to_string(AdjustmentStatus s);

struct UnobservableParam {
  Param param;
  std::string reason;
  // The only reason is a sigma beyond the bound, by this factor (0 when there are others): a
  // monitor may keep judging a parameter just across its bound (hysteresis).
  double bound_ratio = 0.0;
  // What would help, in the words of the sensor's platform (set by the monitor's window).
  std::string advice;
};

/// The noise model a result's sigmas were computed with (from AdjustmentOptions).
struct NoiseModel {
  double sigma_range_m = 0.0;
  double sigma_scan_angle_rad = 0.0;
  double surface_roughness_m = 0.0;
  bool ins_shared_weighting = true;
  Eigen::Vector3d ins_slow_attitude_sigma_rad = Eigen::Vector3d::Zero();
  Eigen::Vector3d ins_slow_position_sigma_m = Eigen::Vector3d::Zero();
  double ins_attitude_correlation_s = 0.0;
  double ins_position_correlation_s = 0.0;
};

struct AdjustmentResult {
  AdjustmentStatus status = AdjustmentStatus::not_enough_returns;
  ParamVector estimate = ParamVector::Zero();   // all thirteen; fixed ones at their initial value
  // The honest sigma (see "Honest covariance" above); zero for fixed parameters.
  ParamVector sigma = ParamVector::Zero();
  // What least squares alone says: the inverse normal matrix of the weights used (white sensor
  // errors, INS errors shared within an interval), scaled by max(1, sigma0^2).
  ParamVector sigma_formal = ParamVector::Zero();
  // The part of the honest sigma that the slow (Gauss-Markov) INS errors alone make: it bounds
  // what a longer flight of the same kind can buy.
  ParamVector sigma_ins_slow = ParamVector::Zero();
  std::vector<Param> estimated;                 // order of covariance rows
  Eigen::MatrixXd covariance;                   // honest, of the estimated parameters, SI/radians
  Eigen::MatrixXd covariance_formal;
  Eigen::MatrixXd correlation;
  // The batch-means floor: how many segment scores it was computed from (0: not applied, too
  // few segments) and the factor it raised each estimated parameter's sigma by (1: the model's
  // sigma stood).
  std::size_t floor_batches = 0;
  std::vector<double> floor_factor;             // per estimated parameter, covariance row order
  NoiseModel noise_model;
  double sigma0_squared = 0.0;                  // a-posteriori variance factor
  double weighted_cost = 0.0;                   // its numerator: weighted squared misclosures and priors
  double residual_rms_m = 0.0;
  std::size_t returns_used = 0;
  std::size_t returns_rejected = 0;             // gated as outliers, or in an unusable segment
  std::size_t segments_used = 0;
  int iterations = 0;
  int passes = 0;                               // linearisation passes over all returns
  double solve_seconds = 0.0;                   // wall time of the adjustment (all its passes)
  std::vector<double> pass_seconds;             // each pass's wall time, in order (with the solve after it)
  // A bound on the relative error of the honest covariance's sums where they were made in the
  // pass that linearised the solution, with the surface gains of the point one step before
  // (AdjustmentOptions::fuse_passes); 0 where they were made with the solution's own gains.
  double covariance_gain_error = 0.0;
  std::vector<UnobservableParam> unobservable;
  double tpu_horizontal_m = 0.0;                // max over the scan of the calibration's 1-sigma
  double tpu_vertical_m = 0.0;
  std::vector<SurfaceSegment> surfaces;         // per segment index
  bool observable(Param p) const;
};

/// Observations that adjust() walks once per pass, in time order, in consecutive chunks. They
/// are held in memory (a span), or made again on every pass from streams of returns and INS
/// solutions (StreamingPreparation below), so that a whole sortie fits in bounded memory: the
/// adjustment keeps nothing per return between passes.
class ObservationSource {
 public:
  virtual ~ObservationSource() = default;
  /// Calls `chunk` with every observation, in time order, in consecutive spans.
  virtual void for_each(const std::function<void(std::span<const Observation>)>& chunk) = 0;
  /// Calls `consume` with every observation, in time order, in consecutive runs, each given
  /// either as the `stride` doubles of each of its observations that `map` wrote (given the run
  /// and room for its records), or as the observations themselves (the other span empty). A
  /// source that prepares its observations on a thread of its own may map runs there as it
  /// prepares them (StreamingPreparation with two threads: as many as keep the caller's thread
  /// as busy as its own), so that the work `map` does moves off the caller's thread and those
  /// observations need not cross between the threads. Runs are mapped one at a time, in order.
  /// By default none is: for_each's chunks are given as they are. An exception from either
  /// ends the pass and is rethrown here.
  using MapRun = std::function<void(std::span<const Observation> run, double* records)>;
  using ConsumeRun = std::function<void(std::span<const double> records, std::span<const Observation> observations)>;
  virtual void for_each_mapped(std::size_t stride, const MapRun& map, const ConsumeRun& consume);
  /// Segment indices are in [0, num_segments()); valid once a pass has been made.
  virtual int num_segments() const = 0;
  /// Every segment's observations follow one another (a segment never comes back once another
  /// has begun): a segment's initial surface is then found as soon as it ends.
  virtual bool segments_contiguous() const = 0;
};

/// Adjusts the estimated parameters to fit every observation to its segment's level surface.
/// Iterations start from `start` (default: options.initial, which is also the prior mean and
/// the value of every parameter that is not estimated).
AdjustmentResult adjust(const SensorModel& sensor, std::span<const Observation> observations,
                        int num_segments, const AdjustmentOptions& options,
                        const ParamVector* start = nullptr);
/// The same over a source of observations in time order (std::invalid_argument if they are not).
/// On the same observations the result is the span form's, bit for bit.
AdjustmentResult adjust(const SensorModel& sensor, ObservationSource& observations,
                        const AdjustmentOptions& options, const ParamVector* start = nullptr);

/// Maximum horizontal (semi-major axis) and vertical 1-sigma that the calibration covariance adds
/// to a return, over a full scan at level attitude and the given range.
void propagate_tpu(const SensorModel& sensor, const ParamVector& x, std::span<const Param> estimated,
                   const Eigen::MatrixXd& covariance, double range_m, double& horizontal_m,
                   double& vertical_m);

/// A reported laser return (replay files, DDS).
struct ReturnSample {
  std::int64_t time_ns = 0;
  double range_m = 0.0;
  double scan_angle_rad = 0.0;
  std::uint32_t flags = 0;  // bit 0: the sensor classified the return as water surface
};
inline constexpr std::uint32_t kFlagWaterSurface = 1u;

/// What is impossible about a return, or nullptr: range finite, positive and at most
/// max_range_m, scan angle finite within +-720 degrees, time within kMaxAbsTimeNs.
const char* return_sample_problem(const ReturnSample& r, double max_range_m);

struct PreparationOptions {
  std::int64_t segment_ns = 10'000'000'000;  // surface nuisance segment length
  double latency_s = 0.0;                    // latency to interpolate the INS at
  bool surface_flag_required = true;
  double min_range_m = 1.0;
  double max_range_m = 10'000.0;
};

/// What preparing returns made of them: the segments, and the returns left out and why.
struct PreparationCounts {
  int num_segments = 0;
  std::size_t kept = 0;  // observations made
  std::size_t dropped_not_surface = 0;
  std::size_t dropped_outside_ins = 0;
  std::size_t dropped_ins_gap = 0;
  std::size_t dropped_invalid = 0;
  std::size_t dropped() const {
    return dropped_not_surface + dropped_outside_ins + dropped_ins_gap + dropped_invalid;
  }
};

struct PreparedData : PreparationCounts {
  std::vector<Observation> observations;
};

/// One return with the INS pose it was interpolated at (t + latency_lin_s), its segment and
/// its INS point's coordinates in the segment's frame; without with_scan_trig its scan cosine
/// and sine are left for the geolocator to take (the two-thread monitor, Monitor::hand_over).
Observation make_observation(const ReturnSample& r, const InterpolatedPose& pose, double latency_lin_s,
                             double north_m, double east_m, std::int32_t segment, bool with_scan_trig = true);

/// Georeferences returns with the trajectory and assigns surface segments (by time).
PreparedData prepare_observations(const Trajectory& trajectory, std::span<const ReturnSample> returns,
                                  const PreparationOptions& options);

/// prepare_observations + adjust, re-interpolating the INS while the latency estimate moves by
/// more than a millisecond.
AdjustmentResult calibrate_batch(const SensorModel& sensor, const Trajectory& trajectory,
                                 std::span<const ReturnSample> returns,
                                 const PreparationOptions& preparation,
                                 const AdjustmentOptions& options, PreparedData* prepared = nullptr);

/// Returns and INS solutions read again from their start on every pass (replay files: replay.hpp).
/// read() fills up to out.size() items and returns how many; 0 at the end.
class ReturnStream {
 public:
  virtual ~ReturnStream() = default;
  virtual void rewind() = 0;
  virtual std::size_t read(std::span<ReturnSample> out) = 0;
};
class InsStream {
 public:
  virtual ~InsStream() = default;
  virtual void rewind() = 0;
  virtual std::size_t read(std::span<InsSample> out) = 0;
};

/// A chunk's observations: the first `used` of `room`, whose elements are made once per buffer
/// and written over from chunk to chunk (on two threads with non-temporal stores).
struct ObservationChunk {
  std::vector<Observation> room;
  std::size_t used = 0;
  std::span<const Observation> observations() const { return {room.data(), used}; }
};
/// A chunk of a mapped pass (StreamingPreparation::for_each_mapped): its runs in order, each
/// either records (stride doubles an observation) or observations.
struct MappedChunk {
  struct Run {
    bool mapped = false;
    std::size_t count = 0;
  };
  std::vector<double> records;    // the first records_used hold records; the rest is room
  std::size_t records_used = 0;   // (kept from chunk to chunk, never zeroed again)
  ObservationChunk observations;
  std::vector<Run> runs;
};

/// prepare_observations on every pass, chunk by chunk, from streams: memory holds one chunk of
/// returns and observations, the INS solutions the chunk needs, and per segment its tangent
/// frame, whatever the length of the sortie. Returns must come in time order (std::runtime_error
/// naming the return otherwise); the INS in any order Trajectory::insert accepts. The first pass
/// assigns segments and counts what is dropped; later passes repeat it exactly. The observations
/// equal prepare_observations' on the same data bit for bit (tested). With threads = 2 the
/// chunks are prepared (streams read, INS interpolated) on a second thread while the caller's
/// works on the last one; the same observations in the same order. A mapped pass
/// (for_each_mapped) also runs part of the caller's per-observation work on that thread.
class StreamingPreparation final : public ObservationSource {
 public:
  /// Observations a chunk holds by default (1.4 MB of them). On two threads up to five chunks
  /// are in flight, each written by the preparing thread and read by the caller's: at 4,096 all
  /// five fit in the test machine's 32 MB L3 cache, where the first pass handed them over (it
  /// does not evict them, run_pass) until 753228e wrote them with non-temporal stores. On the
  /// 10-minute sortie, two threads, against 16,384 (6 MB a chunk) with that eviction: on a quiet host the first pass took 0.69-0.84 s against
  /// 0.80-0.84 and the batch 0.90 of its time (six runs each in turn); on a busier one 0.99
  /// (one thread 0.94), peak RSS 106 MB against 133. At 65,536 (25 MB) zeroing their fresh
  /// pages cost 0.1-0.2 s of the first two passes (perf). The chunk does not change what is
  /// computed.
  static constexpr std::size_t kDefaultChunk = 4'096;
  StreamingPreparation(ReturnStream& returns, InsStream& ins, std::int64_t ins_max_gap_ns,
                       const PreparationOptions& options, std::size_t chunk = kDefaultChunk, int threads = 1);
  void for_each(const std::function<void(std::span<const Observation>)>& chunk) override;
  /// With threads = 2, runs of 256 observations mapped on the preparing thread as soon as they
  /// are prepared (the run's observations never written into the chunk), as many of them as
  /// keep the caller's thread as busy as the preparing one (a level moved by a sixteenth at each
  /// chunk toward the thread that waited); the rest as they are. One thread: none mapped.
  void for_each_mapped(std::size_t stride, const MapRun& map, const ConsumeRun& consume) override;
  /// Runs mapped and runs in all, over the mapped passes so far (threads = 2).
  std::size_t mapped_runs() const { return mapped_runs_; }
  std::size_t runs() const { return runs_; }
  int num_segments() const override { return static_cast<int>(frames_.size()); }
  bool segments_contiguous() const override { return true; }  // time bins of returns in time order
  /// What the first pass made (num_segments, kept, dropped).
  const PreparationCounts& counts() const { return counts_; }
  int passes() const { return passes_; }

 private:
  // One pass: with `map`, records in chunks instead of observations.
  void run_pass(const std::function<void(std::span<const Observation>)>* chunk, std::size_t stride,
                const MapRun* map, const ConsumeRun* consume);
  ReturnStream& returns_;
  InsStream& ins_;
  std::int64_t max_gap_ns_;
  PreparationOptions opt_;
  std::size_t chunk_;
  int threads_ = 1;
  int passes_ = 0;
  PreparationCounts counts_;
  std::vector<std::int64_t> bins_;            // segment k's time bin
  std::vector<LocalTangentFrame> frames_;     // segment k's tangent frame, at its first return
  // Chunk buffers, kept from pass to pass: a new pass reuses their memory instead of mapping
  // and zeroing 25 MB a chunk again.
  std::vector<ObservationChunk> spare_;
  std::vector<MappedChunk> spare_mapped_;
  int map_level_ = 8;  // of every 16 runs, how many the last mapped pass ended mapping
  std::size_t mapped_runs_ = 0, runs_ = 0;
};

/// calibrate_batch over streams, in memory bounded by the chunk, not the sortie (the same
/// latency rounds; each round prepares anew at its latency). threads = 2: StreamingPreparation's
/// second thread.
AdjustmentResult calibrate_batch(const SensorModel& sensor, ReturnStream& returns, InsStream& ins,
                                 std::int64_t ins_max_gap_ns, const PreparationOptions& preparation,
                                 const AdjustmentOptions& options, PreparationCounts* counts = nullptr,
                                 int threads = 1);

}  // namespace calmon
