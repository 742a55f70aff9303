#include "pipeline/exact_sum.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <random>
#include <vector>

namespace lastcot {
namespace {

// Values that make floating-point summation order-dependent: magnitudes from 1e-300 to 1e300,
// both signs, subnormals, and exact cancellations.
std::vector<double> HardValues(uint64_t seed, int n) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> exp10(-300, 300), unit(-1, 1);
  std::vector<double> v;
  for (int i = 0; i < n; ++i) {
    const double x = unit(rng) * std::pow(10.0, exp10(rng));
    v.push_back(x);
    if (i % 7 == 0) v.push_back(-x);  // cancels exactly
    if (i % 11 == 0) v.push_back(std::numeric_limits<double>::denorm_min() * (i + 1));
  }
  v.push_back(std::numeric_limits<double>::max());
  v.push_back(std::numeric_limits<double>::max());  // the sum exceeds the double range
  v.push_back(-std::numeric_limits<double>::max());
  return v;
}

TEST(ExactSum, IndependentOfOrderAndSplit) {
  std::vector<double> v = HardValues(1, 5000);
  ExactSum whole;
  for (double x : v) whole.Add(x);
  std::mt19937_64 rng(2);
  for (int trial = 0; trial < 20; ++trial) {
    std::shuffle(v.begin(), v.end(), rng);
    // Split into random partials, summed separately and merged in a random order.
    const int parts = 1 + trial % 9;
    std::vector<ExactSum> p(parts);
    std::uniform_int_distribution<int> pick(0, parts - 1);
    for (double x : v) p[pick(rng)].Add(x);
    ExactSum merged;
    for (int i = parts - 1; i >= 0; --i) merged.Merge(p[i]);
    EXPECT_TRUE(merged == whole) << trial;
    EXPECT_EQ(merged.ToString(), whole.ToString()) << trial;
    EXPECT_EQ(merged.Value(), whole.Value()) << trial;
  }
  // The text form is exact: parsing it gives the same sum back.
  auto parsed = ExactSum::Parse(whole.ToString());
  ASSERT_TRUE(parsed.ok()) << parsed.status().ToString();
  EXPECT_TRUE(*parsed == whole);
  EXPECT_EQ(parsed->Value(), whole.Value());
}

TEST(ExactSum, ExactWhereFloatingPointIsNot) {
  ExactSum s;
  s.Add(1e300);
  s.Add(1.0);
  s.Add(-1e300);
  EXPECT_EQ(s.Value(), 1.0L);  // a double sum gives 0
  ExactSum t;
  for (int i = 0; i < 10; ++i) t.Add(0.1);
  // Ten copies of the double nearest 0.1, exactly: 10 * 0.1000000000000000055511151231257827...
  EXPECT_EQ(t.Value(), 10.0L * static_cast<long double>(0.1));
  ExactSum neg;
  neg.Add(-2.5);
  neg.Add(0.5);
  EXPECT_EQ(neg.Value(), -2.0L);
  EXPECT_EQ(neg.ToString()[0], '-');
  ExactSum zero;
  zero.Add(3.0);
  zero.Add(-3.0);
  EXPECT_EQ(zero.Value(), 0.0L);
  EXPECT_EQ(zero.ToString(), "0");
  EXPECT_TRUE(zero == ExactSum());
  // long double terms (the squared deviations) beyond the double range are kept exactly too.
  ExactSum big;
  big.Add(std::ldexp(1.0L, 2100));
  big.Add(std::ldexp(1.0L, -2200));
  big.Add(-std::ldexp(1.0L, 2100));
  EXPECT_EQ(big.Value(), std::ldexp(1.0L, -2200));
  // Many terms: the carries are propagated before a limb can overflow.
  ExactSum many;
  for (int i = 0; i < 3000000; ++i) many.Add(std::numeric_limits<double>::max() / 2);
  EXPECT_EQ(many.Value(), 3000000.0L * (std::numeric_limits<double>::max() / 2));
}

TEST(ExactSum, RoundsLikeLongDoubleOfTheExactValue) {
  // 2^64 + 1 + 2^-100: the exact value rounds to 2^64 in long double (64-bit significand) only
  // when the tiny term is ignored; with it, the tie is broken upwards.
  ExactSum s;
  s.Add(std::ldexp(1.0, 64));
  s.Add(1.0);
  s.Add(std::ldexp(1.0, -100));
  EXPECT_EQ(s.Value(), std::ldexp(1.0L, 64) + 2.0L);
  ExactSum exact_tie;
  exact_tie.Add(std::ldexp(1.0, 64));
  exact_tie.Add(1.0);
  EXPECT_EQ(exact_tie.Value(), std::ldexp(1.0L, 64));  // ties to even
}

TEST(ExactSum, NonFiniteAndBadTextAreErrors) {
  ExactSum s;
  s.Add(1.0);
  s.Add(std::numeric_limits<double>::infinity());
  EXPECT_FALSE(s.valid());
  EXPECT_TRUE(std::isnan(s.Value()));
  ExactSum huge;
  huge.Add(std::ldexp(1.0L, 3000));
  EXPECT_FALSE(huge.valid());
  for (const char* bad : {"", "1", "+", "+12", "+x:00000001", "+1:0000001", "+1:0000000g",
                          "+9999:00000001", "+140:0000000100000001000000010000000100000001000000010000000100000001000000010000000100000001"}) {
    EXPECT_FALSE(ExactSum::Parse(bad).ok()) << bad;
  }
  EXPECT_TRUE(ExactSum::Parse("0").ok());
}

}  // namespace
}  // namespace lastcot
