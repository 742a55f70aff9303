// The exact sum of floating-point values, as a fixed-point integer wide enough for every value the
// statistics add: the result does not depend on the order of the additions or on how the values
// were split into partial sums (shards, threads), so merged partial statistics are bit-identical to
// a single pass. (A Kulisch-style accumulator: 32-bit digits in 64-bit limbs, carries propagated
// only every 2^30 additions.)
//
//   ExactSum a, b;
//   a.Add(0.1); b.Add(0.2); a.Merge(b);
//   long double s = a.Value();       // the exact sum, rounded once to long double
//   std::string text = a.ToString(); // exact; ExactSum::Parse(text) gives it back
//
// Every bit from 2^kMinExponent up to 2^kMaxExponent is kept exactly (the range of doubles, of
// their squares and of the squared deviations the statistics add, with headroom for 2^63 terms).
// Bits of an added value below 2^kMinExponent are dropped from that value alone (towards zero):
// a value's contribution is a function of the value, so the sum stays order-independent.
#pragma once

#include <array>
#include <cstdint>
#include <string>
#include <string_view>

#include "pipeline/status.h"

namespace lastcot {

class ExactSum {
 public:
  static constexpr int kMinExponent = -2400;
  static constexpr int kMaxExponent = 2240;  // |added value| must stay below 2^kMaxExponent

  // `x` finite with |x| < 2^kMaxExponent (doubles always are); others make the sum invalid
  // (Value() is NaN) rather than wrong.
  void Add(long double x);
  void Add(double x);  // the same sum, faster (the bits are read directly)
  void Merge(const ExactSum& other);
  // The exact sum rounded to long double (its top 96 bits, then one rounding): a deterministic
  // function of the exact value.
  long double Value() const;
  bool valid() const { return valid_; }

  // Exact text form: "0", or "<sign><lowest digit index>:<hex digits, most significant first>".
  std::string ToString() const;
  static Result<ExactSum> Parse(std::string_view text);
  bool operator==(const ExactSum& other) const;

 private:
  static constexpr int kDigitBits = 32;
  // Digits for the value range plus 64 bits of headroom for the number of terms.
  static constexpr int kLimbs = (kMaxExponent - kMinExponent + 64) / kDigitBits + 2;
  static constexpr int64_t kNormalizeEvery = int64_t{1} << 30;

  // Adds (or subtracts) m * 2^lsb_exponent.
  void AddScaled(uint64_t m, int lsb_exponent, bool negative);
  // Carries propagated: every limb in [0, 2^32) except the top one, which holds the sign.
  void Normalize();
  // The magnitude's digits (all in [0, 2^32)) and whether the value is negative.
  std::array<int64_t, kLimbs> Magnitude(bool* negative) const;

  std::array<int64_t, kLimbs> limbs_{};
  int64_t pending_ = 0;  // additions since the last Normalize()
  bool valid_ = true;
};

}  // namespace lastcot
