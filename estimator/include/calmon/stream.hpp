// Time alignment of the INS and laser streams.
//
// INS solutions and returns arrive separately, each possibly late, duplicated, out of order
// within a lag, or with gaps. A return is released (georeferenced, as an Observation) once the
// INS covers its time plus the latency plus half the rate baseline; returns never get an
// extrapolated pose. A return that cannot be covered, comes after later returns were released,
// or overflows the bounded buffer is dropped and counted. Buffer sizes follow from the
// configured rates and lag; memory does not grow with the sortie.
#pragma once

#include "calmon/adjustment.hpp"
#include "calmon/geodesy.hpp"
#include "calmon/observation.hpp"
#include "calmon/trajectory.hpp"

#include <boost/circular_buffer.hpp>

#include <cstdint>
#include <functional>
#include <map>
#include <optional>

namespace calmon {

struct AlignerOptions {
  std::int64_t max_lag_ns = 500'000'000;        // how late or out of order a stream may be
  std::int64_t max_gap_ns = 50'000'000;         // longest INS gap interpolated across
  std::int64_t rate_baseline_ns = 200'000'000;  // INS velocity and rate differences
  std::int64_t block_ns = 1'000'000'000;        // time blocks of the window estimator
  double return_rate_hz = 10'000.0;             // sizes the return buffer
  bool surface_flag_required = true;
  double min_range_m = 1.0;
  double max_range_m = 10'000.0;
};

struct AlignerCounters {
  std::size_t ins_accepted = 0;
  std::size_t ins_duplicate = 0;
  std::size_t ins_late = 0;            // older than what was already forgotten
  std::size_t returns_released = 0;
  std::size_t dropped_not_surface = 0;
  std::size_t dropped_invalid = 0;
  std::size_t dropped_outside_ins = 0;
  std::size_t dropped_ins_gap = 0;
  std::size_t dropped_late = 0;        // arrived after later returns were released
  std::size_t dropped_duplicate = 0;   // a pending return again (same time, angle and range)
  std::size_t dropped_overflow = 0;    // buffer full: the INS stream is missing or far behind
  std::size_t dropped() const {
    return dropped_not_surface + dropped_invalid + dropped_outside_ins + dropped_ins_gap +
           dropped_late + dropped_duplicate + dropped_overflow;
  }
};

class StreamAligner {
 public:
  using Sink = std::function<void(const Observation&, std::int64_t block)>;

  explicit StreamAligner(AlignerOptions options);

  void push_ins(const InsSample& sample);
  void push_return(const ReturnSample& sample);
  /// Latency at which the INS is interpolated (the estimator's current value).
  void set_latency(double latency_s) { latency_ns_ = static_cast<std::int64_t>(latency_s * 1e9); latency_s_ = latency_s; }
  /// The latency a block's returns are interpolated at, asked for when the first return of a
  /// block is next to be decided, given the block the last released return came from (the
  /// latency schedule of an estimated latency, Monitor). nullopt: not known yet; the release
  /// stops there (waiting_for_latency()) until it is. Without one, set_latency() rules.
  using BlockLatency = std::function<std::optional<double>(std::int64_t previous_block)>;
  void set_block_latency(BlockLatency f) { block_latency_ = std::move(f); }
  /// Whether the last release() stopped at a block whose latency was not known yet.
  bool waiting_for_latency() const { return waiting_for_latency_; }
  /// The block of the last released return (min: none yet).
  std::int64_t last_block() const { return frame_block_; }
  void set_scan_trig(bool on) { scan_trig_ = on; }
  /// Releases every return that can be decided now, in time order.
  void release(const Sink& sink);
  /// End of stream: decides every pending return.
  void flush(const Sink& sink);

  const AlignerCounters& counters() const { return counters_; }
  std::size_t pending() const { return pending_.size(); }
  std::size_t ins_buffered() const { return trajectory_.size(); }
  std::size_t capacity() const { return capacity_; }
  /// The current block's origin: the INS position of its first return (where the aircraft was).
  const GeodeticPoint& block_origin() const { return frame_origin_; }

 private:
  void decide(const ReturnSample& r, const Sink& sink);
  // Sets the latency of the block of r, the front return, if it begins a block; false when
  // block_latency_ does not know it yet.
  bool latency_for(const ReturnSample& r);
  AlignerOptions opt_;
  bool scan_trig_ = true;
  Trajectory trajectory_;
  std::size_t capacity_;
  // Sorted by time. Room for capacity_ + 1, allocated once: a return beyond capacity_ drops the
  // oldest (counted), and no return is a heap allocation (a deque took one per 16 returns).
  boost::circular_buffer<ReturnSample> pending_;
  std::int64_t latency_ns_ = 0;
  double latency_s_ = 0.0;
  std::int64_t released_until_ns_ = std::numeric_limits<std::int64_t>::min();
  std::int64_t newest_return_ns_ = std::numeric_limits<std::int64_t>::min();
  std::int64_t frame_block_ = std::numeric_limits<std::int64_t>::min();
  BlockLatency block_latency_;
  std::int64_t latency_block_ = std::numeric_limits<std::int64_t>::min();  // the block it was set for
  bool waiting_for_latency_ = false;
  // Origin of the current block's north/east (its first return's INS position). The block's
  // coordinates only multiply the surface tilt (1e-5), so a first-order expansion about the
  // origin serves: its error, d^2 / 2R, is 8 cm at 1 km, under a micrometre of height.
  GeodeticPoint frame_origin_;
  LocalRadii frame_radii_;
  double frame_east_scale_ = 0.0;  // (N + h) cos(latitude) at the origin
  AlignerCounters counters_;
};

/// A stream's own consensus on time, so that one sample stamped far from it (a glitch, a hostile
/// peer) is rejected instead of making every later sample look late. A sample far ahead of the
/// newest accepted time (beyond max_jump_ns), or far behind it (beyond max_back_ns), is held as
/// the candidate of a clock jump; the jump is accepted only when `confirm` consecutive samples
/// agree with it (a recorder restarted, a GPS week rolled over), and any sample in line with the
/// consensus cancels it.
class TimeConsensus {
 public:
  enum class Verdict : std::uint8_t {
    accept,    // in line with the consensus
    behind,    // older than the consensus allows: rejected (it may yet confirm a backward jump)
    outlier,   // far ahead: rejected (it may yet confirm a forward jump)
    jump,      // the clock jumped and `confirm` samples agree: accepted, the consensus moved
    pending,   // the stream has not yet `confirm` samples that agree: rejected, not an outlier
  };
  TimeConsensus(std::int64_t max_back_ns, std::int64_t max_jump_ns, int confirm = 10);
  Verdict check(std::int64_t time_ns);
  /// Whether `confirm` consecutive samples have agreed (before that nothing is accepted, so
  /// that one sample stamped years away cannot become the stream's time).
  bool started() const { return started_; }
  std::int64_t newest_ns() const { return newest_; }
  /// The size of the last accepted jump (jump verdicts only).
  std::int64_t last_jump_ns() const { return last_jump_; }
  void reset() { *this = TimeConsensus(max_back_, max_jump_, confirm_); }

 private:
  std::int64_t max_back_, max_jump_;
  int confirm_;
  bool started_ = false;
  std::int64_t newest_ = 0;
  int candidate_count_ = 0;
  std::int64_t candidate_newest_ = 0;
  std::int64_t last_jump_ = 0;
};

/// The block a time belongs to (blocks are aligned to multiples of block_ns of sensor time).
std::int64_t block_of(std::int64_t time_ns, std::int64_t block_ns);

}  // namespace calmon
