// The calibration monitor as one pure object: INS and returns in, per-block window estimates
// and drift alerts out. Composes StreamAligner -> WindowedEstimator -> DriftDetector; the
// daemon feeds it from DDS, tests and benchmarks from the simulator. Each closed block yields
// one update (solve + detection), so an estimate follows every block_ns of data.
#pragma once

#include "calmon/drift.hpp"
#include "calmon/stream.hpp"
#include "calmon/window.hpp"

#include <memory>
#include <vector>

namespace calmon {

struct MonitorOptions {
  AlignerOptions aligner;
  WindowOptions window;
  DriftOptions drift;
  ParamVector tolerance = by_kind(8.726646259971648e-5, 0.05, 0.001);  // 0.005 deg, 5 cm, 1 ms
};

struct MonitorUpdate {
  BlockReport block;             // the block that closed
  WindowEstimate estimate;
  std::vector<Alert> alerts;     // state changes at this update
};

class Monitor {
 public:
  Monitor(std::shared_ptr<const SensorModel> sensor, MonitorOptions options);

  void push_ins(const InsSample& s) { aligner_.push_ins(s); }
  void push_return(const ReturnSample& r) { aligner_.push_return(r); }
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
  std::shared_ptr<const SensorModel> sensor_;
  MonitorOptions opt_;
  StreamAligner aligner_;
  WindowedEstimator window_;
  DriftDetector detector_;
};

/// Monitor options from batch adjustment options plus the window and detection settings.
MonitorOptions monitor_options(const AdjustmentOptions& adjustment, const ParamVector& tolerance);

}  // namespace calmon
