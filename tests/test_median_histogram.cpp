// The batch's one-pass median (MedianHistogram, the robust scale's) against nth_element on the
// same values and against a plain table of every bin.
#include "calmon/median_histogram.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstdint>
#include <limits>
#include <random>
#include <vector>

namespace calmon {
namespace {

constexpr int kMantissaBits = 23 - MedianHistogram::kShift;  // a bin's relative width: 2^-9

// The plain reference: all 2^17 bins in one table, the median found as the histogram finds it.
double median_of_full_table(const std::vector<float>& values) {
  std::vector<std::uint64_t> counts(MedianHistogram::kBins, 0);
  for (const float z : values) {
    const std::uint32_t bits = std::bit_cast<std::uint32_t>(std::abs(z));
    ++counts[std::min<std::size_t>(bits >> MedianHistogram::kShift, MedianHistogram::kBins - 1)];
  }
  const std::uint64_t k = values.size() / 2;
  std::uint64_t below = 0;
  for (std::size_t b = 0; b < counts.size(); ++b) {
    if (below + counts[b] > k) {
      const double lo = std::bit_cast<float>(static_cast<std::uint32_t>(b << MedianHistogram::kShift));
      const double hi = std::bit_cast<float>(static_cast<std::uint32_t>((b + 1) << MedianHistogram::kShift));
      const double frac = (static_cast<double>(k - below) + 0.5) / static_cast<double>(counts[b]);
      return std::isfinite(hi) ? lo + (hi - lo) * frac : lo;
    }
    below += counts[b];
  }
  return 0.0;
}

double exact_median(std::vector<float> v) {
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(v.size() / 2), v.end());
  return v[v.size() / 2];
}

// Squared normalised misclosures as the batch makes them: z^2 of a normal z times a scale, with
// a tail of outliers and some exact zeros; 9 mantissa bits a bin, so the median is within
// 2^-9 of itself of nth_element's (its bin's width), and equal to the full table's to the bit.
TEST(MedianHistogram, EqualsTheFullTableAndNthElementToItsBin) {
  std::mt19937_64 rng(12);
  std::normal_distribution<double> z(0.0, 1.0);
  MedianHistogram h;
  for (const double scale : {1e-6, 1.0, 3e4}) {
    for (const std::size_t n : {std::size_t{1}, std::size_t{2}, std::size_t{1001}, std::size_t{200000}}) {
      std::vector<float> v;
      for (std::size_t i = 0; i < n; ++i) {
        const double zi = z(rng) * (i % 50 == 0 ? 100.0 : 1.0);
        v.push_back(i % 97 == 5 ? 0.0f : static_cast<float>(zi * zi * scale));
      }
      h.clear();  // the blocks of the values before stay, zeroed
      for (const float x : v) h.add(x);
      ASSERT_EQ(h.size(), n);
      const double m = h.median();
      EXPECT_EQ(m, median_of_full_table(v)) << "scale " << scale << " n " << n;
      const double e = exact_median(v);
      EXPECT_NEAR(m, e, std::ldexp(e, -kMantissaBits)) << "scale " << scale << " n " << n;
    }
  }
}

// A pass touches the blocks of the orders of magnitude its values span, not the whole table
// (1 MiB): 200,000 squares of normal values (from about 1e-11 to 30, 40 binary orders of
// magnitude of 4 KiB each at most) take under 256 KiB.
TEST(MedianHistogram, HoldsOnlyTheBlocksItsValuesFallIn) {
  std::mt19937_64 rng(13);
  std::normal_distribution<double> z(0.0, 1.0);
  MedianHistogram h;
  for (int i = 0; i < 200000; ++i) {
    const double zi = z(rng);
    h.add(static_cast<float>(zi * zi));
  }
  EXPECT_GT(h.block_bytes(), 0u);
  EXPECT_LT(h.block_bytes(), std::size_t{256} << 10);
}

TEST(MedianHistogram, EmptyNonFiniteAndReuse) {
  MedianHistogram h;
  EXPECT_EQ(h.median(), 0.0);
  EXPECT_EQ(h.block_bytes(), 0u);
  // NaN and infinity count, in the top bins: the median of {1, inf, NaN} is the top bin's floor.
  h.add(1.0f);
  h.add(std::numeric_limits<float>::infinity());
  h.add(std::numeric_limits<float>::quiet_NaN());
  EXPECT_EQ(h.size(), 3u);
  EXPECT_GE(h.median(), 1e38);
  // Cleared, it holds nothing of the values before.
  h.clear();
  EXPECT_EQ(h.size(), 0u);
  EXPECT_EQ(h.median(), 0.0);
  for (int i = 0; i < 5; ++i) h.add(static_cast<float>(i));
  EXPECT_NEAR(h.median(), 2.0, 2.0 * std::ldexp(1.0, -kMantissaBits));
  // Negative values count as their magnitude.
  h.clear();
  h.add(-4.0f);
  EXPECT_NEAR(h.median(), 4.0, 4.0 * std::ldexp(1.0, -kMantissaBits));
}

}  // namespace
}  // namespace calmon
