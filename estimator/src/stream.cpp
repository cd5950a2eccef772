#include "calmon/stream.hpp"

#include <algorithm>
#include <cmath>

#include "calmon/rotation.hpp"

namespace calmon {

TimeConsensus::TimeConsensus(std::int64_t max_back_ns, std::int64_t max_jump_ns, int confirm)
    : max_back_(max_back_ns), max_jump_(max_jump_ns), confirm_(std::max(1, confirm)) {}

TimeConsensus::Verdict TimeConsensus::check(std::int64_t t) {
  // Times are within kMaxAbsTimeNs (trajectory.hpp), so these differences cannot overflow.
  auto agrees = [this](std::int64_t ref, std::int64_t x) { return x - ref >= -max_back_ && x - ref <= max_jump_; };
  if (started_ && agrees(newest_, t)) {
    newest_ = std::max(newest_, t);
    candidate_count_ = 0;
    return Verdict::accept;
  }
  // Not (yet) in line with the consensus: the start or the continuation of a candidate.
  if (candidate_count_ > 0 && agrees(candidate_newest_, t)) {
    ++candidate_count_;
    candidate_newest_ = std::max(candidate_newest_, t);
  } else {
    candidate_count_ = 1;
    candidate_newest_ = t;
  }
  if (candidate_count_ >= confirm_) {
    const bool was_started = started_;
    last_jump_ = was_started ? candidate_newest_ - newest_ : 0;
    newest_ = candidate_newest_;
    started_ = true;
    candidate_count_ = 0;
    return was_started ? Verdict::jump : Verdict::accept;
  }
  if (!started_) return Verdict::pending;
  return t > newest_ ? Verdict::outlier : Verdict::behind;
}

std::int64_t block_of(std::int64_t t, std::int64_t block_ns) {
  return t >= 0 ? t / block_ns : -((-t + block_ns - 1) / block_ns);
}

StreamAligner::StreamAligner(AlignerOptions o)
    : opt_(o),
      trajectory_(o.max_gap_ns, o.rate_baseline_ns),
      // Returns may wait for the lag plus half the rate baseline; twice that, at the
      // configured rate, before the oldest are dropped.
      capacity_(static_cast<std::size_t>(
          std::ceil(2.0 * o.return_rate_hz * static_cast<double>(o.max_lag_ns + o.rate_baseline_ns) * 1e-9)) + 64),
      pending_(capacity_ + 1) {}

void StreamAligner::push_ins(const InsSample& s) {
  switch (trajectory_.insert(s)) {
    case InsertStatus::ok:
      ++counters_.ins_accepted;
      break;
    case InsertStatus::duplicate:
      ++counters_.ins_duplicate;
      break;
    case InsertStatus::too_old:
      ++counters_.ins_late;
      break;
  }
}

void StreamAligner::push_return(const ReturnSample& r) {
  if (!std::isfinite(r.range_m) || !std::isfinite(r.scan_angle_rad) || r.range_m < opt_.min_range_m ||
      r.range_m > opt_.max_range_m) {
    ++counters_.dropped_invalid;
    return;
  }
  if (opt_.surface_flag_required && (r.flags & kFlagWaterSurface) == 0) {
    ++counters_.dropped_not_surface;
    return;
  }
  if (r.time_ns <= released_until_ns_) {
    ++counters_.dropped_late;
    return;
  }
  if (pending_.empty() || r.time_ns > pending_.back().time_ns) {  // the common case: in order
    pending_.push_back(r);
  } else {
    // Returns of one time are a multibeam ping's beams; a duplicate repeats a beam (same time,
    // angle and range). New beams of a time go after those already there.
    auto it = std::lower_bound(pending_.begin(), pending_.end(), r.time_ns,
                               [](const ReturnSample& x, std::int64_t t) { return x.time_ns < t; });
    for (; it != pending_.end() && it->time_ns == r.time_ns; ++it) {
      if (it->scan_angle_rad == r.scan_angle_rad && it->range_m == r.range_m) {
        ++counters_.dropped_duplicate;
        return;
      }
    }
    pending_.insert(it, r);
  }
  newest_return_ns_ = std::max(newest_return_ns_, r.time_ns);
  while (pending_.size() > capacity_) {
    pending_.pop_front();
    ++counters_.dropped_overflow;
  }
}

void StreamAligner::decide(const ReturnSample& r, const Sink& sink) {
  released_until_ns_ = std::max(released_until_ns_, r.time_ns);
  InterpolatedPose pose;
  const PoseStatus st = trajectory_.pose_at(r.time_ns + latency_ns_, pose, false);
  if (st == PoseStatus::outside_coverage) {
    ++counters_.dropped_outside_ins;
    return;
  }
  if (st == PoseStatus::in_gap) {
    ++counters_.dropped_ins_gap;
    return;
  }
  const std::int64_t block = block_of(r.time_ns, opt_.block_ns);
  if (block != frame_block_) {
    frame_origin_ = pose.position;
    frame_radii_ = local_radii(pose.position.latitude_rad, pose.position.height_m);
    frame_east_scale_ = frame_radii_.prime_vertical_plus_h_m * std::cos(frame_origin_.latitude_rad);
    frame_block_ = block;
  }
  const double north = (pose.position.latitude_rad - frame_origin_.latitude_rad) * frame_radii_.meridian_plus_h_m;
  const double east = wrap_pi(pose.position.longitude_rad - frame_origin_.longitude_rad) * frame_east_scale_;
  const Observation o = make_observation(r, pose, latency_s_, north, east, 0, scan_trig_);
  ++counters_.returns_released;
  sink(o, block);
}

bool StreamAligner::latency_for(const ReturnSample& r) {
  if (!block_latency_ || frame_block_ == std::numeric_limits<std::int64_t>::min()) return true;
  const std::int64_t block = block_of(r.time_ns, opt_.block_ns);
  if (block == frame_block_ || block == latency_block_) return true;
  const std::optional<double> latency = block_latency_(frame_block_);
  if (!latency) return false;
  set_latency(*latency);
  latency_block_ = block;
  return true;
}

void StreamAligner::release(const Sink& sink) {
  const std::int64_t ins_end = trajectory_.empty() ? std::numeric_limits<std::int64_t>::min() : trajectory_.end_ns();
  waiting_for_latency_ = false;
  while (!pending_.empty()) {
    const ReturnSample& r = pending_.front();
    if (!latency_for(r)) {
      waiting_for_latency_ = true;
      break;
    }
    const std::int64_t needed = r.time_ns + latency_ns_ + trajectory_.rate_half_baseline_ns();
    const bool covered = !trajectory_.empty() && ins_end >= needed;
    const bool waited_long_enough = newest_return_ns_ - r.time_ns > opt_.max_lag_ns;
    if (!covered && !waited_long_enough) break;
    const ReturnSample next = r;
    pending_.pop_front();
    decide(next, sink);
  }
  // Keep the INS that pending and late-but-acceptable returns can still need, and never more
  // than two lags behind the newest solution, so memory is bounded even with no returns.
  if (!trajectory_.empty()) {
    std::int64_t horizon = trajectory_.end_ns() - 2 * opt_.max_lag_ns;
    if (released_until_ns_ > std::numeric_limits<std::int64_t>::min()) {
      horizon = std::max(horizon, released_until_ns_ + latency_ns_ - opt_.max_lag_ns);
    }
    if (!pending_.empty()) horizon = std::min(horizon, pending_.front().time_ns + latency_ns_);
    trajectory_.discard_before(horizon);
  }
}

void StreamAligner::flush(const Sink& sink) {
  waiting_for_latency_ = false;
  while (!pending_.empty()) {
    // At the end of data every block's latency is known (Monitor::finish() waits for the
    // window first); one that is not keeps the latency of the block before.
    (void)latency_for(pending_.front());
    const ReturnSample next = pending_.front();
    pending_.pop_front();
    decide(next, sink);
  }
}

}  // namespace calmon
