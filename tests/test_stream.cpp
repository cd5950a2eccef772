// The time aligner against the batch preparation: same poses, in time order, whatever the
// streams' disorder; everything it cannot use is counted; its buffers stay bounded.
#include "calmon/stream.hpp"
#include "calmon/simulator.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <limits>
#include <random>

namespace calmon {
namespace {

struct Released {
  std::vector<Observation> obs;
  std::vector<std::int64_t> blocks;
  StreamAligner::Sink sink() {
    return [this](const Observation& o, std::int64_t b) {
      obs.push_back(o);
      blocks.push_back(b);
    };
  }
};

sim::SimulatedSortie sortie() {
  sim::Scenario sc = sim::seed_one_dynamic_line(500.0, 20.0);
  return sim::simulate(sc);
}

TEST(StreamAligner, InOrderStreamsGiveTheBatchObservations) {
  const auto s = sortie();
  AlignerOptions o;
  o.return_rate_hz = 500.0;
  StreamAligner al(o);
  Released out;
  std::size_t k = 0;
  for (const auto& ins : s.ins) {
    al.push_ins(ins);
    while (k < s.returns.size() && s.returns[k].time_ns <= ins.time_ns) al.push_return(s.returns[k++]);
    al.release(out.sink());
  }
  al.flush(out.sink());
  const Trajectory traj(s.ins, o.max_gap_ns);
  PreparationOptions prep;
  prep.segment_ns = o.block_ns;
  const PreparedData d = prepare_observations(traj, s.returns, prep);
  ASSERT_EQ(out.obs.size(), d.observations.size());
  for (std::size_t i = 0; i < out.obs.size(); i += 13) {
    EXPECT_EQ(out.obs[i].time_ns, d.observations[i].time_ns);
    // Same interpolation code on the same samples: equal to rounding.
    EXPECT_NEAR(out.obs[i].height_m, d.observations[i].height_m, 1e-9);
    EXPECT_TRUE(out.obs[i].R_n_b.isApprox(d.observations[i].R_n_b, 1e-12));
    EXPECT_EQ(out.blocks[i], block_of(out.obs[i].time_ns, o.block_ns));
  }
  EXPECT_EQ(al.counters().dropped(), 0u);
}

TEST(StreamAligner, DisorderDuplicatesLatenessAndGapsAreCountedNotFatal) {
  auto s = sortie();
  // INS: a 200 ms gap in the middle.
  const std::int64_t gap_start = s.ins[2000].time_ns;
  std::vector<InsSample> ins;
  for (const auto& x : s.ins) {
    if (x.time_ns < gap_start || x.time_ns > gap_start + 200'000'000) ins.push_back(x);
  }
  // Returns: shuffled within 100 ms windows, 1 % duplicated.
  std::vector<ReturnSample> ret = s.returns;
  std::mt19937_64 rng(9);
  for (std::size_t i = 0; i + 50 < ret.size(); i += 50) std::shuffle(ret.begin() + static_cast<long>(i), ret.begin() + static_cast<long>(i + 50), rng);
  std::vector<ReturnSample> with_dups;
  for (std::size_t i = 0; i < ret.size(); ++i) {
    with_dups.push_back(ret[i]);
    if (i % 100 == 7) with_dups.push_back(ret[i]);
  }
  AlignerOptions o;
  o.return_rate_hz = 500.0;
  StreamAligner al(o);
  Released out;
  std::size_t k = 0;
  for (std::size_t i = 0; i < ins.size(); ++i) {
    al.push_ins(ins[i]);
    if (i % 50 == 0) al.push_ins(ins[i]);  // duplicated INS solutions
    while (k < with_dups.size() && with_dups[k].time_ns <= ins[i].time_ns) al.push_return(with_dups[k++]);
    al.release(out.sink());
  }
  while (k < with_dups.size()) al.push_return(with_dups[k++]);
  al.flush(out.sink());
  const auto& c = al.counters();
  EXPECT_GT(c.ins_duplicate, 0u);
  EXPECT_GT(c.dropped_ins_gap, 0u);     // returns in the 200 ms INS gap
  EXPECT_GT(c.dropped_duplicate + c.dropped_late, 0u);  // duplicates, pending or already released
  EXPECT_EQ(c.returns_released + c.dropped_ins_gap + c.dropped_outside_ins, s.returns.size());
  EXPECT_EQ(c.returns_released + c.dropped(), with_dups.size());
  EXPECT_TRUE(std::is_sorted(out.obs.begin(), out.obs.end(),
                             [](const Observation& a, const Observation& b) { return a.time_ns < b.time_ns; }));
  // Nothing in the gap was given an extrapolated pose.
  for (const auto& x : out.obs) EXPECT_FALSE(x.time_ns > gap_start + 5'000'000 && x.time_ns < gap_start + 195'000'000);
}

TEST(StreamAligner, BuffersAreBoundedWhenAStreamIsMissing) {
  const auto s = sortie();
  AlignerOptions o;
  o.return_rate_hz = 500.0;
  StreamAligner no_ins(o);
  Released out;
  for (const auto& r : s.returns) {
    no_ins.push_return(r);
    no_ins.release(out.sink());
    ASSERT_LE(no_ins.pending(), no_ins.capacity());
  }
  // Without INS, returns wait out the lag and are dropped as outside INS coverage (or overflow).
  EXPECT_EQ(no_ins.counters().dropped_outside_ins + no_ins.counters().dropped_overflow + no_ins.pending(),
            s.returns.size());
  StreamAligner no_returns(o);
  for (const auto& x : s.ins) {
    no_returns.push_ins(x);
    no_returns.release(out.sink());
  }
  // Two lags (1 s) plus the rate baseline at 200 Hz, and a few samples of margin.
  EXPECT_LT(no_returns.ins_buffered(), 260u);
}

// The latency schedule of an estimated latency (Monitor): a block's returns are interpolated at
// the latency given for the block the last released return came from, and while it is not known
// the release stops at the block's first return, loses nothing and goes on once it is.
TEST(StreamAligner, ABlocksLatencyComesFromTheScheduleAndTheReleaseWaitsForIt) {
  const auto s = sortie();
  AlignerOptions o;
  o.return_rate_hz = 500.0;
  const std::int64_t first = block_of(s.returns.front().time_ns, o.block_ns);
  // Block b's successors take (b - first + 1) ms; the "window" knows blocks up to known_through.
  std::int64_t known_through = first - 1;
  int asked_unknown = 0;
  const auto latency_after = [&](std::int64_t b) { return 1e-3 * static_cast<double>(b - first + 1); };
  StreamAligner al(o);
  al.set_block_latency([&](std::int64_t previous) -> std::optional<double> {
    if (previous > known_through) {
      ++asked_unknown;
      return std::nullopt;
    }
    return latency_after(previous);
  });
  Released out;
  std::size_t k = 0, stalls = 0;
  const auto release = [&] {
    al.release(out.sink());
    while (al.waiting_for_latency()) {
      ++stalls;
      // Stopped at the first return of a block after the last released one, which is unknown.
      EXPECT_GT(al.last_block(), known_through);
      ASSERT_FALSE(out.blocks.empty());
      EXPECT_EQ(out.blocks.back(), al.last_block());
      known_through = al.last_block();  // the window reaches that block
      al.release(out.sink());
    }
  };
  for (const auto& ins : s.ins) {
    al.push_ins(ins);
    while (k < s.returns.size() && s.returns[k].time_ns <= ins.time_ns) al.push_return(s.returns[k++]);
    release();
  }
  known_through = std::numeric_limits<std::int64_t>::max();
  al.flush(out.sink());
  const std::int64_t last = out.blocks.back();
  ASSERT_GT(last - first, 10);  // a 20 s line of 1 s blocks
  // One stop at each block after the first, and nothing lost to them.
  EXPECT_EQ(stalls, static_cast<std::size_t>(last - first));
  EXPECT_EQ(asked_unknown, static_cast<int>(stalls));
  EXPECT_EQ(al.counters().dropped(), 0u);
  EXPECT_EQ(out.obs.size(), s.returns.size());
  const Trajectory traj(s.ins, o.max_gap_ns);
  for (std::size_t i = 0; i < out.obs.size(); ++i) {
    const Observation& x = out.obs[i];
    const std::int64_t b = out.blocks[i];
    const double expected = b == first ? 0.0 : latency_after(b - 1);
    ASSERT_EQ(x.latency_lin_s, expected) << "return " << i << " of block " << b - first;
    if (i % 97 == 0) {
      // Interpolated at that latency (as the aligner rounds it to nanoseconds).
      InterpolatedPose p;
      ASSERT_EQ(traj.pose_at(x.time_ns + static_cast<std::int64_t>(expected * 1e9), p, false), PoseStatus::ok);
      EXPECT_TRUE(x.R_n_b.isApprox(p.R_n_b, 1e-12)) << i;
      EXPECT_NEAR(x.height_m, p.position.height_m, 1e-9) << i;
    }
  }
}

// A stream's time: one sample stamped years away, first or in the middle, never becomes the
// stream's time and never blocks the samples that follow; a real clock jump is taken once
// `confirm` samples agree on it.
using V = TimeConsensus::Verdict;
constexpr std::int64_t kMs = 1'000'000;
constexpr std::int64_t kYear = 365LL * 86'400 * 1'000'000'000;

TEST(TimeConsensus, AFarFutureFirstSampleDoesNotBecomeTheStreamsTime) {
  TimeConsensus c(2000 * kMs, 10'000 * kMs, 5);
  EXPECT_EQ(c.check(kYear * 200), V::pending);  // 200 years ahead, alone
  // The real stream at 200 Hz: pending until five agree, then accepted, and it stays so.
  const std::int64_t t0 = 1'400'000'000'000'000'000;
  int pending = 0, accepted = 0;
  for (int k = 0; k < 100; ++k) {
    const V v = c.check(t0 + k * 5 * kMs);
    pending += v == V::pending;
    accepted += v == V::accept;
  }
  EXPECT_EQ(pending, 4);   // the first four of the real stream (five are needed)
  EXPECT_EQ(accepted, 96);
  EXPECT_EQ(c.newest_ns(), t0 + 99 * 5 * kMs);
}

TEST(TimeConsensus, OutliersAreRejectedAndTheStreamGoesOn) {
  TimeConsensus c(2000 * kMs, 10'000 * kMs, 5);
  const std::int64_t t0 = 1'400'000'000'000'000'000;
  for (int k = 0; k < 5; ++k) c.check(t0 + k * 5 * kMs);
  ASSERT_TRUE(c.started());
  std::int64_t t = t0 + 25 * kMs;
  EXPECT_EQ(c.check(t + kYear), V::outlier);         // one far ahead
  EXPECT_EQ(c.check(t - 3000 * kMs), V::behind);     // one beyond the allowed lag back
  EXPECT_EQ(c.check(t - 1000 * kMs), V::accept);     // late but within the lag: the aligner's business
  // Outliers interleaved with good samples never add up to a jump.
  for (int k = 0; k < 50; ++k) {
    t += 5 * kMs;
    EXPECT_EQ(c.check(t), V::accept) << k;
    EXPECT_EQ(c.check(t + kYear + k * kMs), V::outlier) << k;
  }
  EXPECT_EQ(c.newest_ns(), t);
}

TEST(TimeConsensus, AClockJumpIsTakenWhenConfirmed) {
  TimeConsensus c(2000 * kMs, 10'000 * kMs, 5);
  const std::int64_t t0 = 1'400'000'000'000'000'000;
  for (int k = 0; k < 5; ++k) c.check(t0 + k * 5 * kMs);
  const std::int64_t back = t0 - 3600'000 * kMs;  // the clock steps an hour back
  for (int k = 0; k < 4; ++k) EXPECT_EQ(c.check(back + k * 5 * kMs), V::behind) << k;
  EXPECT_EQ(c.check(back + 4 * 5 * kMs), V::jump);
  EXPECT_EQ(c.last_jump_ns(), back + 20 * kMs - (t0 + 20 * kMs));
  EXPECT_EQ(c.check(back + 25 * kMs), V::accept);
  c.reset();
  EXPECT_FALSE(c.started());
  EXPECT_EQ(c.check(t0), V::pending);
}

}  // namespace
}  // namespace calmon
