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
#include "calmon/memory.hpp"
#include "calmon/stream.hpp"
#include "calmon/window.hpp"

#include <array>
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
  // 2: the window (linearisation, accumulation, solve, detection) runs on a second thread while
  // the caller's thread aligns the next returns (see Monitor). 1: all on the caller's thread.
  int threads = 1;
};

struct MonitorUpdate {
  BlockReport block;             // the block that closed
  WindowEstimate estimate;
  std::vector<Alert> alerts;     // state changes at this update
  DataProblem data;              // why the data cannot decide now (empty when they can)
  // Where the window's data were taken: the mean INS position of its blocks' first returns,
  // over the blocks since window_s before the newest used one (nothing before any return).
  std::optional<GeodeticPoint> window_position;
  // The detector as this update left it (its state may have moved on by the time the caller
  // reads the update, when the window runs on its own thread).
  std::array<ParamStatus, kNumParams> status{};
  JointTest joint;
  ParamVector reference = ParamVector::Zero(), reference_sigma = ParamVector::Zero(), tolerance = ParamVector::Zero();
};

/// With options.threads = 2 the monitor is a two-stage pipeline: poll() aligns the returns
/// received so far on the caller's thread (INS interpolation, georeferencing) and queues them for
/// a worker thread that feeds the window and solves, in batches of at least kHandOverReturns
/// returns or one block's advance; poll() returns the updates the worker has made by a batch's hand-over, so they can
/// come some polls later than with one thread (collect() hands over what is gathered and waits
/// for all).
/// The updates are the one-thread monitor's, bit for bit, in the same order (tested).
/// With time_latency estimated, a block's returns are interpolated at the latency the window
/// linearised at right after the first return of the block before was added, on one thread or
/// two: the aligner waits at each block for that, so it runs at most a block ahead.
/// window(), detector() and set_reference() wait for the worker; finish() drains the pipeline.
class Monitor {
 public:
  Monitor(std::shared_ptr<const SensorModel> sensor, MonitorOptions options);
  ~Monitor();
  Monitor(const Monitor&) = delete;
  Monitor& operator=(const Monitor&) = delete;

  void push_ins(const InsSample& s) { aligner_.push_ins(s); }
  void push_return(const ReturnSample& r);
  /// Processes what can be decided now; returns one update per block closed.
  std::vector<MonitorUpdate> poll();
  /// The updates of the batch the worker has (waiting for it), handing nothing new over: what a
  /// caller with nothing else to do calls so that no update waits for the next poll(). With one
  /// thread there is none.
  std::vector<MonitorUpdate> collect();
  /// End of data: decides every pending return and closes the last block.
  std::vector<MonitorUpdate> finish();
  /// New reference calibration and tolerances, keeping the window (SIGHUP).
  void set_reference(const ParamVector& value, const ParamVector& sigma, const ParamVector& tolerance);

  /// Whether the window runs on its own thread (options.threads = 2).
  bool pipelined() const { return worker_ != nullptr; }
  const AlignerCounters& counters() const { return aligner_.counters(); }
  const StreamAligner& aligner() const { return aligner_; }
  const WindowedEstimator& window() const {
    wait();
    return window_;
  }
  const DriftDetector& detector() const {
    wait();
    return detector_;
  }
  const SensorModel& sensor() const { return *sensor_; }
  const MonitorOptions& options() const { return opt_; }

 private:
  // What the aligner released in one or more polls, for the window's stage: the window is fed
  // each release's observations, then advanced as that poll would have advanced it.
  struct Release {
    std::size_t end = 0;  // its observations end here in obs
    std::optional<std::int64_t> advance_to;
    AlignerCounters counters;  // the aligner's, after the release
  };
  struct Batch {
    StreamedArray<Observation> obs;  // written with non-temporal stores (memory.hpp)
    std::vector<std::int64_t> block;
    std::vector<std::pair<std::int64_t, GeodeticPoint>> origins;  // a block's origin, as it began
    std::vector<Release> releases;
    bool empty() const { return releases.empty(); }
    void clear() {
      obs.clear();
      block.clear();
      origins.clear();
      releases.clear();
    }
  };
  void align(Batch& b);
  void estimate(const Batch& b, std::vector<MonitorUpdate>& out);
  std::optional<std::int64_t> blocks_done() const;
  // Queues the releases gathered in next_ for the worker, if any, taking the updates it has
  // made into *results.
  void hand_over(std::vector<MonitorUpdate>* results = nullptr) const;
  void wait() const;       // for the worker's batches (those gathered first handed over)
  // For the window's latency after the first return of block `previous` (or its thread idle).
  void wait_for_latency(std::int64_t previous) const;
  void start_worker();
  void on_block(const BlockReport& rep, std::vector<MonitorUpdate>& out, const AlignerCounters& counters);
  DataProblem data_problem(const WindowEstimate& e, const BlockReport& rep, const AlignerCounters& counters);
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
  void note_block_position(std::int64_t block, const GeodeticPoint& origin);
  std::deque<std::pair<std::int64_t, GeodeticPoint>> block_positions_;
  // With the latency estimated, the latency schedule: a block's returns are interpolated at the
  // latency the window linearised at right after the first return of the block before (the one
  // the last released return came from) was added, on one thread or two. The window's thread
  // is then at most a block behind the aligner, and both make the same updates to the bit. The
  // window's latency after each recent block's first return (block index, latency):
  void note_block_latency(std::int64_t block);
  std::optional<double> block_latency(std::int64_t previous_block) const;
  std::optional<double> noted_latency(std::int64_t block) const;  // (the worker's lock held, if any)
  bool latency_estimated_ = false;
  std::deque<std::pair<std::int64_t, double>> block_latencies_;
  // The pipeline (threads = 2).
  struct Worker;
  std::unique_ptr<Worker> worker_;
  // The releases gathered for the worker: handed over once they hold kHandOverReturns
  // observations or advance the window past a block, and by collect(), finish() and whatever
  // waits for the worker. Calmond polls
  // after every DDS sample, INS ones included: handed over at every poll, its batches held 47
  // returns on average (bench_dds), and each hand-over costs two locks and a wake-up.
  static constexpr std::size_t kHandOverReturns = 1000;
  // The scan trigonometry goes back to the aligner's thread once more batches than this wait for
  // the window's (scan_trig_on_aligner_). bench_monitor --throughput, two threads, four runs of
  // each in turn (2026-12-25): boresight 9.8-10.7 M returns/s with it always on the aligner's, and
  // 11.3-11.9, 11.9-12.3 and 11.8-12.3 at one, three and seven batches; 13 parameters, whose
  // window is the slower stage, 8.9-9.1 and 8.5-9.0 at three (unchanged within the runs' spread).
  static constexpr std::size_t kTrigBackQueued = 3;
  mutable Batch next_;
  // Whether this thread's aligner sets each observation's scan cosine and sine, or leaves them to
  // the window's thread (the geolocator then takes them, the same functions of the same angle,
  // so the same bits). Moved at each hand-over towards the stage that waits (hand_over): the
  // trigonometry is about 20 ns of a return's 60-90 on either thread.
  mutable bool scan_trig_on_aligner_ = true;
  double latency_s_ = 0.0;  // the window's linearisation latency after its last batch
};

/// Monitor options from the batch adjustment's noise and parameter settings; the reference is
/// adjustment.initial, the estimation prior is made weak.
MonitorOptions monitor_options(const AdjustmentOptions& adjustment, const ParamVector& reference_sigma,
                               const ParamVector& tolerance);

}  // namespace calmon
