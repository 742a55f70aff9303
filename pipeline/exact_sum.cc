#include "pipeline/exact_sum.h"

#include <bit>
#include <cmath>
#include <cstdio>
#include <limits>

namespace lastcot {

void ExactSum::Add(long double x) {
  if (!std::isfinite(x)) {
    valid_ = false;
    return;
  }
  if (x == 0.0L) return;
  int e = 0;
  const long double f = std::frexp(std::fabs(x), &e);  // |x| = f * 2^e, f in [0.5, 1)
  if (e > kMaxExponent) {
    valid_ = false;
    return;
  }
  // |x| = m * 2^(e - 64): f has at most 64 significant bits, so m is exact.
  AddScaled(static_cast<uint64_t>(std::ldexp(f, 64)), e - 64, x < 0);
}

void ExactSum::Add(double x) {
  const uint64_t bits = std::bit_cast<uint64_t>(x);
  const int biased = static_cast<int>((bits >> 52) & 0x7FF);
  if (biased == 0x7FF) {
    valid_ = false;
    return;
  }
  uint64_t m = bits & ((uint64_t{1} << 52) - 1);
  int lsb = -1074;  // subnormals
  if (biased != 0) {
    m |= uint64_t{1} << 52;
    lsb = biased - 1075;
  }
  if (m != 0) AddScaled(m, lsb, (bits >> 63) != 0);
}

void ExactSum::AddScaled(uint64_t m, int lsb_exponent, bool negative) {
  int p = lsb_exponent - kMinExponent;  // the bit position of m's lowest bit
  if (p < 0) {
    if (-p >= 64) return;
    m >>= -p;
    p = 0;
  }
  const int i = p / kDigitBits;
  const unsigned __int128 v = static_cast<unsigned __int128>(m) << (p % kDigitBits);
  const int64_t sign = negative ? -1 : 1;
  limbs_[i] += sign * static_cast<int64_t>(static_cast<uint32_t>(v));
  limbs_[i + 1] += sign * static_cast<int64_t>(static_cast<uint32_t>(v >> 32));
  limbs_[i + 2] += sign * static_cast<int64_t>(static_cast<uint32_t>(v >> 64));
  if (++pending_ >= kNormalizeEvery) Normalize();
}

void ExactSum::Normalize() {
  int64_t carry = 0;
  for (int i = 0; i + 1 < kLimbs; ++i) {
    const int64_t v = limbs_[i] + carry;
    carry = v >> kDigitBits;  // floor division (C++20 arithmetic shift)
    limbs_[i] = v & 0xFFFFFFFF;
  }
  limbs_[kLimbs - 1] += carry;
  pending_ = 0;
}

void ExactSum::Merge(const ExactSum& other) {
  ExactSum o = other;
  o.Normalize();
  Normalize();
  for (int i = 0; i < kLimbs; ++i) limbs_[i] += o.limbs_[i];
  pending_ = 1;  // limbs may now be up to 2^33: well inside the budget of one more normalisation
  valid_ = valid_ && other.valid_;
}

std::array<int64_t, ExactSum::kLimbs> ExactSum::Magnitude(bool* negative) const {
  ExactSum c = *this;
  c.Normalize();
  *negative = c.limbs_[kLimbs - 1] < 0;
  if (*negative) {
    for (int64_t& l : c.limbs_) l = -l;
    c.Normalize();
  }
  return c.limbs_;
}

long double ExactSum::Value() const {
  if (!valid_) return std::numeric_limits<long double>::quiet_NaN();
  bool neg = false;
  const std::array<int64_t, kLimbs> d = Magnitude(&neg);
  int top = kLimbs - 1;
  while (top >= 0 && d[top] == 0) --top;
  if (top < 0) return 0.0L;
  // The top three digits as one 96-bit integer, with a sticky bit for anything below, converted
  // with a single rounding and scaled exactly.
  const int low = std::max(top - 2, 0);
  unsigned __int128 v = 0;
  for (int i = top; i >= low; --i) v = (v << kDigitBits) | static_cast<uint64_t>(d[i]);
  bool sticky = false;
  for (int i = 0; i < low; ++i) sticky = sticky || d[i] != 0;
  // The sticky bit sits below the 96 bits kept, so it only ever breaks a tie.
  v <<= 8;
  if (sticky) v |= 1;
  const long double r =
      std::ldexp(static_cast<long double>(v), low * kDigitBits + kMinExponent - 8);
  return neg ? -r : r;
}

std::string ExactSum::ToString() const {
  if (!valid_) return "invalid";
  bool neg = false;
  const std::array<int64_t, kLimbs> d = Magnitude(&neg);
  int lo = 0, hi = kLimbs - 1;
  while (hi >= 0 && d[hi] == 0) --hi;
  if (hi < 0) return "0";
  while (d[lo] == 0) ++lo;
  std::string s = (neg ? "-" : "+") + std::to_string(lo) + ":";
  char buf[17];
  for (int i = hi; i >= lo; --i) {
    std::snprintf(buf, sizeof(buf), "%08llx", static_cast<unsigned long long>(d[i]));
    s += buf;
  }
  return s;
}

Result<ExactSum> ExactSum::Parse(std::string_view text) {
  ExactSum s;
  if (text == "0") return s;
  const auto bad = [&](const std::string& why) {
    return InvalidData("exact sum '" + std::string(text.substr(0, 40)) + "': " + why);
  };
  if (text.size() < 4 || (text[0] != '+' && text[0] != '-')) return bad("no sign");
  const size_t colon = text.find(':');
  if (colon == std::string_view::npos || colon < 2 || colon > 5) return bad("no digit index");
  int lo = 0;
  for (size_t i = 1; i < colon; ++i) {
    if (text[i] < '0' || text[i] > '9') return bad("digit index is not a number");
    lo = lo * 10 + (text[i] - '0');
  }
  const std::string_view hex = text.substr(colon + 1);
  if (hex.empty() || hex.size() % 8 != 0) return bad("digits are not whole 32-bit words");
  const int n = static_cast<int>(hex.size() / 8);
  if (lo >= kLimbs || n > kLimbs - lo) return bad("outside the exact range");
  for (int k = 0; k < n; ++k) {
    int64_t digit = 0;
    for (char c : hex.substr(static_cast<size_t>(k) * 8, 8)) {
      int v = c >= '0' && c <= '9' ? c - '0' : c >= 'a' && c <= 'f' ? c - 'a' + 10 : -1;
      if (v < 0) return bad("not lowercase hex");
      digit = digit * 16 + v;
    }
    s.limbs_[lo + n - 1 - k] = text[0] == '-' ? -digit : digit;
  }
  s.pending_ = 1;
  return s;
}

bool ExactSum::operator==(const ExactSum& other) const {
  if (valid_ != other.valid_) return false;
  bool na = false, nb = false;
  const auto a = Magnitude(&na), b = Magnitude(&nb);
  return a == b && (na == nb || a == std::array<int64_t, kLimbs>{});
}

}  // namespace lastcot
