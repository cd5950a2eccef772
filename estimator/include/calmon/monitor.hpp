// The calibration monitor as one pure object: INS and returns in, per-block window estimates
// and drift alerts out. Composes StreamAligner -> WindowedEstimator -> DriftDetector; the
// daemon feeds it from DDS, tests and benchmarks from the simulator. Each closed block yields
// one update (solve + detection), so an estimate follows every block_ns of data.
//
// Blocks close when a return of a later block arrives, and also when sensor time (the newest
// return received, valid or not) has moved a lag past them: returns that all fall outside the
// INS, or none flagged as surface, still produce updates, so that a parameter that cannot be
// judged goes blind with the reason instead of silently waiting.
#pragma once

#include "calmon/drift.hpp"
#include "calmon/stream.hpp"
#include "calmon/window.hpp"

#include <deque>
#include <memory>
#include <optional>
#include <vector>

namespace calmon {

// The reference calibration is the installed one: the window starts (and linearises) there, and
// the detector compares against it with its own sigma. The window's estimation prior stays
// weak (window.adjustment.prior_sigma, default 30 deg / 10 m / 1 s): a prior as tight as the
// reference would pull the estimate towards the reference and be counted twice in the test.
struct MonitorOptions {
  AlignerOptions aligner;
  WindowOptions window;   // window.adjustment.initial is set to `reference` by the Monitor
  DriftOptions drift;
  ParamVector reference = ParamVector::Zero();
  ParamVector reference_sigma = by_kind(1.7453292519943296e-5, 0.01, 0.0005);  // 0.001 deg, 1 cm, 0.5 ms
  ParamVector tolerance = default_tolerance();
};

struct MonitorUpdate {
  BlockReport block;             // the block that closed
  WindowEstimate estimate;
  std::vector<Alert> alerts;     // state changes at this update
  DataProblem data;              // why the data cannot decide now (empty when they can)
  // Where the window's data were taken: the mean INS position of its blocks' first returns,
  // over the blocks since window_s before the newest used one (nothing before any return).
  std::optional<GeodeticPoint> window_position;
};

class Monitor {
 public:
  Monitor(std::shared_ptr<const SensorModel> sensor, MonitorOptions options);

  void push_ins(const InsSample& s) { aligner_.push_ins(s); }
  void push_return(const ReturnSample& r);
  /// Processes what can be decided now; returns one update per block closed.
  std::vector<MonitorUpdate> poll();
  /// End of data: decides every pending return and closes the last block.
  std::vector<MonitorUpdate> finish();
  /// New reference calibration and tolerances, keeping the window (SIGHUP).
  void set_reference(const ParamVector& value, const ParamVector& sigma, const ParamVector& tolerance);

  const AlignerCounters& counters() const { return aligner_.counters(); }
  const StreamAligner& aligner() const { return aligner_; }
  const WindowedEstimator& window() const { return window_; }
  const DriftDetector& detector() const { return detector_; }
  const SensorModel& sensor() const { return *sensor_; }
  const MonitorOptions& options() const { return opt_; }

 private:
  void on_block(const BlockReport& rep, std::vector<MonitorUpdate>& out);
  DataProblem data_problem(const WindowEstimate& e, const BlockReport& rep);
  std::shared_ptr<const SensorModel> sensor_;
  MonitorOptions opt_;
  StreamAligner aligner_;
  WindowedEstimator window_;
  DriftDetector detector_;
  std::int64_t newest_return_ns_ = std::numeric_limits<std::int64_t>::min();
  std::int64_t first_return_ns_ = std::numeric_limits<std::int64_t>::min();
  DataProblem last_gap_;           // the cause of the last stretch without returns
  AlignerCounters at_last_block_;  // the aligner's counters when the previous block closed
  // The INS position at each recent block's first return (block index, position), for
  // window_position; as long as the window at most.
  void note_block_position(std::int64_t block);
  std::deque<std::pair<std::int64_t, GeodeticPoint>> block_positions_;
};

/// Monitor options from the batch adjustment's noise and parameter settings; the reference is
/// adjustment.initial, the estimation prior is made weak.
MonitorOptions monitor_options(const AdjustmentOptions& adjustment, const ParamVector& reference_sigma,
                               const ParamVector& tolerance);

}  // namespace calmon
