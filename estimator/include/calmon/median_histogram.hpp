#pragma once
// The median of many non-negative values in one pass and bounded memory: the batch's robust
// scale (the median of its returns' squared normalised misclosures), the same in memory and
// streamed.
//
// Bins are the values' float bit patterns less their low kShift bits: 2^17 bins of 9 mantissa
// bits each (relative width 2^-9 = 2.0e-3), the median linear within its bin, so the robust
// scale (its square root) moves the 4-sigma gate by at most 1.0e-3 of itself, about a quarter
// of the scale's own sampling spread on 100,000 normal returns (1.2 / sqrt(n) of it). Each value is one
// random access: at 12 mantissa bits (the first form) the bins near the median spanned about
// 160 KB, which the observations streaming through the core's caches evicted between two visits,
// and the increment was two thirds of the summing side's samples in bench_ceres (perf annotate,
// 2026-12-24); at 9 bits they span a tenth of that, and adjust() on 0.6 M returns took 0.90 of
// its time.
//
// The bins are held in blocks of 512 (one binary order of magnitude, 4 KiB), made when a value
// first falls in them: the values of one pass fall in a few tens of orders of magnitude, so a
// pass touches tens of blocks, where a table of all the bins of the first form (8 MiB) had to be
// zeroed, and its pages faulted in, at every adjustment (11 ms of the 27 of bench_ceres' 0.12 M
// returns when run alone). The blocks change no value: a bin's count is the one a full table
// would hold (the tests hold it to one).
#include <algorithm>
#include <array>
#include <bit>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <vector>

namespace calmon {

class MedianHistogram {
 public:
  static constexpr int kShift = 14;  // of the 31 bits of a non-negative float: 9 mantissa bits kept
  static constexpr std::size_t kBins = std::size_t{1} << (31 - kShift);
  static constexpr int kBlockBits = 9;
  static constexpr std::size_t kBlockBins = std::size_t{1} << kBlockBits;

  MedianHistogram() : block_(kBins / kBlockBins) {}

  /// Forgets every value (the blocks made stay, zeroed).
  void clear() {
    for (auto& b : owned_) std::fill(b->begin(), b->end(), std::uint64_t{0});
    n_ = 0;
    lo_ = kBins - 1;
    hi_ = 0;
  }
  /// Adds |z|; NaN and infinity go to the top bins.
  void add(float z) {
    // Non-negative floats order as their bit patterns.
    const std::uint32_t bits = std::bit_cast<std::uint32_t>(std::abs(z));
    const std::size_t b = std::min<std::size_t>(bits >> kShift, kBins - 1);
    std::uint64_t* block = block_[b >> kBlockBits];
    if (block == nullptr) block = make_block(b >> kBlockBits);
    ++block[b & (kBlockBins - 1)];
    lo_ = std::min(lo_, b);
    hi_ = std::max(hi_, b);
    ++n_;
  }
  std::uint64_t size() const { return n_; }
  /// The value of rank n/2 (0-based), as nth_element's middle element of the same values, to
  /// within its bin; 0 without values.
  double median() const {
    const std::uint64_t k = n_ / 2;
    std::uint64_t below = 0;
    for (std::size_t b = lo_; b <= hi_;) {
      const std::uint64_t* block = block_[b >> kBlockBits];
      if (block == nullptr) {  // no value in this block: on to the next
        b = (b | (kBlockBins - 1)) + 1;
        continue;
      }
      const std::uint64_t count = block[b & (kBlockBins - 1)];
      if (below + count > k) {
        const double lo = std::bit_cast<float>(static_cast<std::uint32_t>(b << kShift));
        const double hi = std::bit_cast<float>(static_cast<std::uint32_t>((b + 1) << kShift));
        const double frac = (static_cast<double>(k - below) + 0.5) / static_cast<double>(count);
        return std::isfinite(hi) ? lo + (hi - lo) * frac : lo;
      }
      below += count;
      ++b;
    }
    return 0.0;
  }
  /// The bytes of bins made (for the tests: memory grows with the orders of magnitude seen).
  std::size_t block_bytes() const { return owned_.size() * sizeof(Block); }

 private:
  using Block = std::array<std::uint64_t, kBlockBins>;
  std::uint64_t* make_block(std::size_t i) {
    owned_.push_back(std::make_unique<Block>());  // value-initialised: zero counts
    block_[i] = owned_.back()->data();
    return block_[i];
  }

  std::vector<std::uint64_t*> block_;  // by block index; null: no value has fallen in it
  std::vector<std::unique_ptr<Block>> owned_;
  std::uint64_t n_ = 0;
  std::size_t lo_ = kBins - 1, hi_ = 0;
};

}  // namespace calmon
