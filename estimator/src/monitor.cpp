#include "calmon/monitor.hpp"

#include <algorithm>
#include <atomic>
#include <condition_variable>
#include <cstdio>
#include <exception>
#include <mutex>
#include <thread>

namespace calmon {

namespace {
WindowOptions with_reference(WindowOptions w, const ParamVector& reference) {
  w.adjustment.initial = reference;
  return w;
}
}  // namespace

Monitor::Monitor(std::shared_ptr<const SensorModel> sensor, MonitorOptions options)
    : sensor_(std::move(sensor)),
      opt_(std::move(options)),
      aligner_(opt_.aligner),
      window_(*sensor_, with_reference(opt_.window, opt_.reference)),
      detector_(opt_.reference, opt_.reference_sigma, opt_.tolerance, opt_.drift) {
  latency_s_ = window_.linearisation_point()[index(Param::time_latency)];
  aligner_.set_latency(latency_s_);
  latency_estimated_ = opt_.window.adjustment.estimate[static_cast<std::size_t>(index(Param::time_latency))];
  if (latency_estimated_) {
    aligner_.set_block_latency([this](std::int64_t previous) { return block_latency(previous); });
  }
  if (opt_.threads > 1) start_worker();
}

// The window's thread and the batches queued for it. The caller's thread waits only when
// kMaxQueued batches are queued (memory stays bounded) and in collect(); the worker sleeps only
// when there is nothing queued, and is woken only then.
struct Monitor::Worker {
  static constexpr std::size_t kMaxQueued = 64;
  std::mutex m;
  std::condition_variable work, room;  // the worker waits on `work`, the caller on `room`
  std::deque<Batch> queued;
  // A batch the worker has read goes back to the aligner for reuse, oldest first, and only once
  // the batches handed back after it hold kReuseDistanceBytes: the worker has read that much
  // since, so the batch's lines have left its core's cache (1 MB of L2 a core on the 2-core
  // test machine), and the aligner's writes into it do not take each line back from the other
  // core. Reused at once (the last one handed back) without more, the two-thread monitor
  // measured x0.7-1.1 of one thread in half of its runs; with each batch's lines flushed
  // (clflush, the release before) the flush took a seventh of the window thread's time (perf)
  // and the monitor x1.62-1.69 (medians of 8-10 runs, bench_monitor --throughput), against
  // x1.81-1.87 reused at this distance, in turn with it (README, Speed of the monitor). Since
  // 2026-12-25 the observations are written with non-temporal stores (StreamedArray); reused at
  // once, the monitor then gave x1.38-1.42 on that day's host, and x1.44-1.50 at this distance.
  static constexpr std::size_t kReuseDistanceBytes = std::size_t{4} << 20;
  std::deque<Batch> spare;      // batches handed back, oldest first, reused for their capacity
  std::size_t spare_bytes = 0;  // their capacity
  static std::size_t bytes_of(const Batch& b) {
    return b.obs.capacity() * sizeof(Observation) + b.block.capacity() * sizeof(std::int64_t);
  }
  // The oldest batch handed back, emptied, if enough has been handed back after it (m held).
  void take_spare(Batch& out) {
    if (spare.empty() || spare_bytes - bytes_of(spare.front()) < kReuseDistanceBytes) return;
    spare_bytes -= bytes_of(spare.front());
    out = std::move(spare.front());
    spare.pop_front();
    out.clear();
  }
  bool busy = false, stop = false, worker_waiting = false, caller_waiting = false;
  std::vector<MonitorUpdate> results;
  std::exception_ptr error;
  // Whether results or error hold anything: poll() looks without taking the lock.
  std::atomic<bool> pending{false};
  std::thread thread;
  // The updates made so far, after those out holds, or the worker's error (m held).
  void take_results(std::vector<MonitorUpdate>& out) {
    if (out.empty()) {
      out.swap(results);
    } else {
      for (auto& u : results) out.push_back(std::move(u));
      results.clear();
    }
    pending.store(false, std::memory_order_relaxed);
    if (error) {
      const std::exception_ptr e = error;
      error = nullptr;
      std::rethrow_exception(e);
    }
  }
};

void Monitor::start_worker() {
  worker_ = std::make_unique<Worker>();
  worker_->thread = std::thread([this] {
    // Named for top -H and perf (the daemon's window thread), 15 characters at most.
    pthread_setname_np(pthread_self(), "calmon-window");
    Worker& w = *worker_;
    std::vector<MonitorUpdate> out;
    Batch job;
    for (;;) {
      {
        std::unique_lock lock(w.m);
        if (!job.empty()) {
          w.spare_bytes += Worker::bytes_of(job);
          w.spare.push_back(std::move(job));
          job = Batch{};
        }
        w.busy = false;
        if (w.caller_waiting) w.room.notify_all();
        w.worker_waiting = true;
        w.work.wait(lock, [&] { return !w.queued.empty() || w.stop; });
        w.worker_waiting = false;
        if (w.stop) return;
        job = std::move(w.queued.front());
        w.queued.pop_front();
        w.busy = true;
      }
      out.clear();
      std::exception_ptr e;
      try {
        estimate(job, out);
      } catch (...) {
        e = std::current_exception();
      }
      std::lock_guard lock(w.m);
      for (auto& u : out) w.results.push_back(std::move(u));
      if (e && !w.error) w.error = e;
      if (!w.results.empty() || w.error) w.pending.store(true, std::memory_order_release);
    }
  });
}

Monitor::~Monitor() {
  if (!worker_) return;
  {
    std::lock_guard lock(worker_->m);
    worker_->stop = true;
  }
  worker_->work.notify_all();
  worker_->thread.join();
}

void Monitor::wait() const {
  if (!worker_) return;
  hand_over();
  Worker& w = *worker_;
  std::unique_lock lock(w.m);
  w.caller_waiting = true;
  w.room.wait(lock, [&] { return w.queued.empty() && !w.busy; });
  w.caller_waiting = false;
}

void Monitor::push_return(const ReturnSample& r) {
  newest_return_ns_ = std::max(newest_return_ns_, r.time_ns);
  if (first_return_ns_ == std::numeric_limits<std::int64_t>::min()) first_return_ns_ = r.time_ns;
  aligner_.push_return(r);
}

DataProblem Monitor::data_problem(const WindowEstimate& e, const BlockReport& rep, const AlignerCounters& c) {
  DataProblem d;
  const AlignerCounters& p = at_last_block_;
  char buf[256] = "";
  if (rep.status == BlockStatus::no_returns) {
    const std::size_t ins = (c.dropped_outside_ins - p.dropped_outside_ins) + (c.dropped_ins_gap - p.dropped_ins_gap);
    const std::size_t flag = c.dropped_not_surface - p.dropped_not_surface;
    const std::size_t bad = (c.dropped_invalid - p.dropped_invalid) + (c.dropped_late - p.dropped_late) +
                            (c.dropped_duplicate - p.dropped_duplicate) + (c.dropped_overflow - p.dropped_overflow);
    if (ins >= flag && ins >= bad && ins > 0) {
      std::snprintf(buf, sizeof buf, "INS gap: %zu returns had no INS solution to georeference them", ins);
      d = {"ins_gap", buf, "check the INS stream (topic, dds.ins_id, its clock against the lidar's)"};
    } else if (flag >= bad && flag > 0) {
      std::snprintf(buf, sizeof buf, "too few surface returns: %zu returns were not flagged as water surface", flag);
      d = {"not_surface", buf, "check the lidar's surface classification (surface.require_surface_flag)"};
    } else if (bad > 0) {
      std::snprintf(buf, sizeof buf, "%zu returns were invalid, late, duplicated or overflowed the buffer", bad);
      d = {"bad_returns", buf, "check the lidar stream and its time stamps"};
    } else {
      d = {"no_returns", "no returns reached the estimator", "check the lidar stream"};
    }
    last_gap_ = d;
    return d;
  }
  // The window's own exclusions, when they leave too little to judge.
  const auto& x = e.excluded_by_reason;
  const std::size_t excluded = e.blocks_excluded, total = excluded + e.blocks_used;
  if (total == 0 || excluded * 2 < total) return d;
  const auto worst = static_cast<BlockStatus>(std::max_element(x.begin(), x.end()) - x.begin());
  switch (worst) {
    case BlockStatus::rough_surface:
      std::snprintf(buf, sizeof buf, "rough sea: %zu of the last %zu blocks excluded as rough (block roughness %.2f m, sea %.2f m)",
                    x[static_cast<std::size_t>(worst)], total, rep.roughness_m, e.roughness_m);
      d = {"rough_sea", buf, "fly where the sea is calmer; window.max_roughness_m sets the limit"};
      break;
    case BlockStatus::too_few_returns:
      std::snprintf(buf, sizeof buf, "too few surface returns: %zu of the last %zu blocks had under %zu",
                    x[static_cast<std::size_t>(worst)], total, opt_.window.min_returns_per_block);
      d = {"few_returns", buf, "check the lidar's surface returns and window.min_returns_per_block"};
      break;
    case BlockStatus::too_many_outliers:
      std::snprintf(buf, sizeof buf, "surface not the sea: %zu of the last %zu blocks mostly land, ships or glint",
                    x[static_cast<std::size_t>(worst)], total);
      d = {"not_sea", buf, "fly over open water"};
      break;
    case BlockStatus::surface_undetermined:
      std::snprintf(buf, sizeof buf, "surface undetermined in %zu of the last %zu blocks", x[static_cast<std::size_t>(worst)], total);
      d = {"surface_undetermined", buf, "check the scan geometry (returns spread over the scan)"};
      break;
    case BlockStatus::no_returns:
      // The stretches without returns were explained when they happened (INS gap, ...).
      std::snprintf(buf, sizeof buf, "%s (%zu of the last %zu blocks without returns)",
                    last_gap_.reason.empty() ? "no returns reached the estimator" : last_gap_.reason.c_str(),
                    x[static_cast<std::size_t>(worst)], total);
      d = {last_gap_.kind.empty() ? "no_returns" : last_gap_.kind, buf, last_gap_.advice};
      break;
    case BlockStatus::used:
      break;
  }
  return d;
}

void Monitor::note_block_position(std::int64_t block, const GeodeticPoint& origin) {
  if (!block_positions_.empty() && block_positions_.back().first == block) return;
  block_positions_.emplace_back(block, origin);
  const auto keep = opt_.window.window_ns / std::max<std::int64_t>(opt_.window.block_ns, 1) + 2;
  while (static_cast<std::int64_t>(block_positions_.size()) > keep) block_positions_.pop_front();
}

void Monitor::note_block_latency(std::int64_t block) {
  if (!latency_estimated_) return;
  std::unique_lock<std::mutex> lock;
  if (worker_) lock = std::unique_lock(worker_->m);
  if (!block_latencies_.empty() && block_latencies_.back().first == block) return;
  block_latencies_.emplace_back(block, window_.linearisation_point()[index(Param::time_latency)]);
  // The aligner asks for the block before the one it begins, at most a block ahead of the window.
  while (block_latencies_.size() > 8) block_latencies_.pop_front();
  if (worker_ && worker_->caller_waiting) worker_->room.notify_all();
}

std::optional<double> Monitor::noted_latency(std::int64_t block) const {
  for (auto it = block_latencies_.rbegin(); it != block_latencies_.rend(); ++it) {
    if (it->first == block) return it->second;
  }
  return std::nullopt;
}

std::optional<double> Monitor::block_latency(std::int64_t previous) const {
  std::unique_lock<std::mutex> lock;
  if (worker_) lock = std::unique_lock(worker_->m);
  if (const auto noted = noted_latency(previous)) return noted;
  // Not known. With two threads the block's first return is still to reach the window: in what
  // this thread has gathered (next_, this thread's own), queued, or being added. With neither
  // (one thread; or nothing gathered, queued or in hand) it never will be, and the latest is
  // taken.
  if (worker_ && (!next_.obs.empty() || worker_->busy || !worker_->queued.empty())) return std::nullopt;
  return block_latencies_.empty() ? latency_s_ : block_latencies_.back().second;
}

void Monitor::wait_for_latency(std::int64_t previous) const {
  Worker& w = *worker_;
  std::unique_lock lock(w.m);
  const auto known = [&] { return noted_latency(previous) || w.error || (w.queued.empty() && !w.busy); };
  // Waiting here, this thread is ahead of the window's by more than a block: the window's is the
  // slower stage, and this thread takes the scan trigonometry (hand_over).
  if (!known()) scan_trig_on_aligner_ = true;
  w.caller_waiting = true;
  w.room.wait(lock, known);
  w.caller_waiting = false;
}

void Monitor::on_block(const BlockReport& rep, std::vector<MonitorUpdate>& out, const AlignerCounters& counters) {
  MonitorUpdate u;
  u.block = rep;
  u.estimate = window_.solve();
  if (u.estimate.valid && !block_positions_.empty()) {
    // Mean of the window's block positions; longitudes about the first one (no jump at +-180).
    const std::int64_t last = block_of(u.estimate.newest_used_ns - 1, opt_.window.block_ns);
    const std::int64_t first = last - opt_.window.window_ns / std::max<std::int64_t>(opt_.window.block_ns, 1) + 1;
    double lat = 0.0, dlon = 0.0, h = 0.0;
    int n = 0;
    const double lon0 = block_positions_.front().second.longitude_rad;
    for (const auto& [b, p] : block_positions_) {
      if (b < first || b > last) continue;
      lat += p.latitude_rad;
      dlon += wrap_pi(p.longitude_rad - lon0);
      h += p.height_m;
      ++n;
    }
    if (n > 0) u.window_position = GeodeticPoint{lat / n, wrap_pi(lon0 + dlon / n), h / n};
  }
  u.data = data_problem(u.estimate, rep, counters);
  at_last_block_ = counters;
  const ParamVector vertical = vertical_sensitivity(*sensor_, u.estimate.estimate,
                                                    u.estimate.mean_range_m > 0 ? u.estimate.mean_range_m : 400.0);
  u.alerts = detector_.update(u.estimate, vertical, u.data);
  for (Param p : all_params()) u.status[static_cast<std::size_t>(index(p))] = detector_.status(p);
  u.joint = detector_.joint();
  u.reference = detector_.reference();
  u.reference_sigma = detector_.reference_sigma();
  u.tolerance = detector_.tolerance();
  // Later returns are interpolated at the latency the estimator now linearises at: at once with
  // one thread, from the next batch on with two (poll()). An estimated one follows the schedule
  // of note_block_latency() instead.
  latency_s_ = window_.linearisation_point()[index(Param::time_latency)];
  if (!worker_ && !latency_estimated_) aligner_.set_latency(latency_s_);
  out.push_back(std::move(u));
}

std::optional<std::int64_t> Monitor::blocks_done() const {
  // Returns older than the lag have all been decided: blocks before it are complete.
  if (newest_return_ns_ == std::numeric_limits<std::int64_t>::min()) return std::nullopt;
  const std::int64_t lag = opt_.aligner.max_lag_ns + opt_.aligner.rate_baseline_ns;
  const std::int64_t done = block_of(newest_return_ns_ - lag, opt_.window.block_ns);
  // Only blocks that returns can have reached: not those before the first return.
  if (done > block_of(first_return_ns_, opt_.window.block_ns) + 1) return done;
  return std::nullopt;
}

void Monitor::align(Batch& b) {
  aligner_.set_scan_trig(scan_trig_on_aligner_);
  aligner_.release([&](const Observation& o, std::int64_t block) {
    if (b.obs.empty() || b.block.back() != block) b.origins.emplace_back(block, aligner_.block_origin());
    b.obs.push_back(o);
    b.block.push_back(block);
  });
  Release r;
  r.end = b.obs.size();
  // Stopped at a block whose latency the window has yet to give: the rest of this poll's
  // releases, and its advance, follow once it has (poll()).
  if (!aligner_.waiting_for_latency()) r.advance_to = blocks_done();
  r.counters = aligner_.counters();
  // A release of nothing, not advancing, leaves the window as it is (one thread: poll() adds
  // nothing and calls no advance_to).
  const std::size_t begin = b.releases.empty() ? 0 : b.releases.back().end;
  if (r.end > begin || r.advance_to) b.releases.push_back(r);
}

void Monitor::estimate(const Batch& b, std::vector<MonitorUpdate>& out) {
  std::size_t origin = 0, i = 0;
  for (const Release& r : b.releases) {
    for (; i < r.end; ++i) {
      if (auto rep = window_.add(b.obs[i], b.block[i])) on_block(*rep, out, r.counters);
      if (i == 0 || b.block[i] != b.block[i - 1]) {
        note_block_position(b.block[i], b.origins[origin].second);
        note_block_latency(b.block[i]);
        ++origin;
      }
    }
    if (r.advance_to) {
      if (auto rep = window_.advance_to(*r.advance_to)) on_block(*rep, out, r.counters);
    }
  }
}

std::vector<MonitorUpdate> Monitor::poll() {
  std::vector<MonitorUpdate> out;
  if (!worker_) {
    aligner_.release([&](const Observation& o, std::int64_t block) {
      if (auto rep = window_.add(o, block)) on_block(*rep, out, aligner_.counters());
      note_block_position(block, aligner_.block_origin());
      note_block_latency(block);
    });
    if (const auto done = blocks_done()) {
      if (auto rep = window_.advance_to(*done)) on_block(*rep, out, aligner_.counters());
    }
    return out;
  }
  // Align on this thread into the releases gathered for the window's thread, hand them over once
  // they hold enough or advance the window past a block (so that without returns, in an INS
  // outage say, the empty blocks' updates do not wait for collect()), and hand back the updates
  // it has made so far.
  align(next_);
  // With the latency estimated the aligner stops at each block until the window has added the
  // first return of the block before: hand that over and wait for it (the window is then at most
  // a block behind, and the second core aligns the next block while the window estimates).
  while (aligner_.waiting_for_latency()) {
    hand_over(&out);
    wait_for_latency(aligner_.last_block());
    align(next_);
  }
  const auto& rel = next_.releases;
  const bool advances = !rel.empty() && rel.back().advance_to != rel.front().advance_to;
  if (next_.obs.size() >= kHandOverReturns || advances) {
    hand_over(&out);
  } else if (worker_->pending.load(std::memory_order_acquire)) {
    std::lock_guard lock(worker_->m);
    worker_->take_results(out);
  }
  return out;
}

void Monitor::hand_over(std::vector<MonitorUpdate>* results) const {
  if (!worker_ || next_.empty()) return;
  Worker& w = *worker_;
  std::unique_lock lock(w.m);
  if (w.queued.size() >= Worker::kMaxQueued) {
    w.caller_waiting = true;
    w.room.wait(lock, [&] { return w.queued.size() < Worker::kMaxQueued; });
    w.caller_waiting = false;
  }
  stream_fence();  // the batch's observations, written with non-temporal stores, before the hand-over
  w.queued.push_back(std::move(next_));
  next_ = Batch{};
  w.take_spare(next_);
  // Which thread takes the scan angle's cosine and sine for the next batch: the window's, while
  // it waits for work (this thread is the slower stage); this one, once batches queue up.
  if (w.worker_waiting) {
    scan_trig_on_aligner_ = false;
    w.work.notify_one();
  } else if (w.queued.size() > kTrigBackQueued) {
    scan_trig_on_aligner_ = true;
  }
  if (results != nullptr) w.take_results(*results);
}

std::vector<MonitorUpdate> Monitor::collect() {
  std::vector<MonitorUpdate> out;
  if (!worker_) return out;
  wait();
  Worker& w = *worker_;
  std::lock_guard lock(w.m);
  w.take_results(out);
  return out;
}

std::vector<MonitorUpdate> Monitor::finish() {
  std::vector<MonitorUpdate> out;
  if (worker_) {
    out = poll();  // aligns what is decidable and queues it
    for (auto& u : collect()) out.push_back(std::move(u));
  }
  // The rest on this thread (the worker is idle).
  auto direct = [&](const BlockReport& rep) {
    on_block(rep, out, aligner_.counters());
    if (!latency_estimated_) aligner_.set_latency(latency_s_);
  };
  aligner_.flush([&](const Observation& o, std::int64_t block) {
    if (auto rep = window_.add(o, block)) direct(*rep);
    note_block_position(block, aligner_.block_origin());
    note_block_latency(block);
  });
  if (auto rep = window_.close_block()) direct(*rep);
  return out;
}

void Monitor::set_reference(const ParamVector& value, const ParamVector& sigma, const ParamVector& tolerance) {
  wait();
  window_.set_reference(value, opt_.window.adjustment.prior_sigma);
  detector_.set_reference(value, sigma, tolerance);
  opt_.reference = value;
  opt_.reference_sigma = sigma;
  opt_.tolerance = tolerance;
}

MonitorOptions monitor_options(const AdjustmentOptions& adjustment, const ParamVector& reference_sigma,
                               const ParamVector& tolerance) {
  MonitorOptions m;
  m.window.adjustment = adjustment;
  m.window.adjustment.prior_sigma = default_prior_sigma();
  m.reference = adjustment.initial;
  m.reference_sigma = reference_sigma;
  m.tolerance = tolerance;
  return m;
}

}  // namespace calmon
