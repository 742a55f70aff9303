#include "formats/webdataset/npy.h"

#include <bit>
#include <cctype>
#include <cstring>
#include <limits>
#include <optional>

namespace lastcot {
namespace {

constexpr char kMagic[] = "\x93NUMPY";
constexpr size_t kMagicLen = 6;
constexpr size_t kArrayAlign = 64;            // numpy.lib.format.ARRAY_ALIGN
constexpr size_t kGrowthAxisMaxDigits = 21;   // numpy.lib.format.GROWTH_AXIS_MAX_DIGITS

std::string ShapeRepr(const std::vector<int64_t>& shape) {
  // Python's repr of a tuple of ints: "()", "(3,)", "(3, 4)".
  std::string out = "(";
  for (size_t i = 0; i < shape.size(); ++i) {
    if (i > 0) out += ", ";
    out += std::to_string(shape[i]);
  }
  if (shape.size() == 1) out += ",";
  out += ")";
  return out;
}

// Appends `n` elements of `size` bytes each from `src` to `out` in little-endian order.
void AppendLittleEndian(std::string& out, const void* src, size_t n, size_t size) {
  const char* p = static_cast<const char*>(src);
  if constexpr (std::endian::native == std::endian::little) {
    out.append(p, n * size);
  } else {
    for (size_t i = 0; i < n; ++i) {
      for (size_t b = 0; b < size; ++b) out.push_back(p[i * size + (size - 1 - b)]);
    }
  }
}

template <typename T>
Result<std::string> EncodeTyped(std::string_view dtype, std::span<const T> values,
                                const std::vector<int64_t>& shape) {
  LASTCOT_ASSIGN_OR_RETURN(int64_t n, NpyNumElements(shape));
  if (static_cast<uint64_t>(n) != values.size()) {
    return InvalidArgument("npy " + std::string(dtype) + ": shape " + ShapeRepr(shape) +
                           " has " + std::to_string(n) + " elements but " +
                           std::to_string(values.size()) + " values were given");
  }
  LASTCOT_ASSIGN_OR_RETURN(std::string out, EncodeNpyHeader(dtype, shape));
  out.reserve(out.size() + values.size() * sizeof(T));
  AppendLittleEndian(out, values.data(), values.size(), sizeof(T));
  return out;
}

// ---- Minimal parser for the Python dict literal in a .npy header. ----

class HeaderParser {
 public:
  explicit HeaderParser(std::string_view s) : s_(s) {}

  Status Parse(NpyArray& out) {
    bool have_descr = false, have_fortran = false, have_shape = false;
    SkipSpace();
    if (!Consume('{')) return Error("expected '{'");
    while (true) {
      SkipSpace();
      if (Consume('}')) break;
      std::string key;
      LASTCOT_RETURN_IF_ERROR(ParseString(key));
      SkipSpace();
      if (!Consume(':')) return Error("expected ':' after key '" + key + "'");
      SkipSpace();
      if (key == "descr") {
        if (Peek() == '[') {
          return InvalidData("npy header: structured dtypes (descr is a list) are not supported");
        }
        LASTCOT_RETURN_IF_ERROR(ParseString(out.dtype));
        have_descr = true;
      } else if (key == "fortran_order") {
        if (ConsumeWord("True")) {
          out.fortran_order = true;
        } else if (ConsumeWord("False")) {
          out.fortran_order = false;
        } else {
          return Error("fortran_order must be True or False");
        }
        have_fortran = true;
      } else if (key == "shape") {
        LASTCOT_RETURN_IF_ERROR(ParseShape(out.shape));
        have_shape = true;
      } else {
        return Error("unexpected key '" + key + "'");
      }
      SkipSpace();
      if (Consume(',')) continue;
      SkipSpace();
      if (Consume('}')) break;
      return Error("expected ',' or '}'");
    }
    SkipSpace();
    if (pos_ != s_.size()) return Error("trailing characters after '}'");
    if (!have_descr) return InvalidData("npy header: missing 'descr'");
    if (!have_fortran) return InvalidData("npy header: missing 'fortran_order'");
    if (!have_shape) return InvalidData("npy header: missing 'shape'");
    return Status::Ok();
  }

 private:
  char Peek() const { return pos_ < s_.size() ? s_[pos_] : '\0'; }
  bool Consume(char c) {
    if (Peek() != c) return false;
    ++pos_;
    return true;
  }
  bool ConsumeWord(std::string_view w) {
    if (s_.substr(pos_, w.size()) != w) return false;
    pos_ += w.size();
    return true;
  }
  void SkipSpace() {
    while (pos_ < s_.size() && (s_[pos_] == ' ' || s_[pos_] == '\n' || s_[pos_] == '\t' ||
                                s_[pos_] == '\r')) {
      ++pos_;
    }
  }
  Status Error(const std::string& what) const {
    return InvalidData("npy header: " + what + " at offset " + std::to_string(pos_) +
                       " in \"" + std::string(s_) + "\"");
  }
  Status ParseString(std::string& out) {
    char q = Peek();
    if (q != '\'' && q != '"') return Error("expected a quoted string");
    ++pos_;
    out.clear();
    while (pos_ < s_.size() && s_[pos_] != q) {
      if (s_[pos_] == '\\') return Error("escapes in strings are not supported");
      out.push_back(s_[pos_++]);
    }
    if (!Consume(q)) return Error("unterminated string");
    return Status::Ok();
  }
  Status ParseShape(std::vector<int64_t>& shape) {
    shape.clear();
    if (!Consume('(')) return Error("shape must be a tuple");
    while (true) {
      SkipSpace();
      if (Consume(')')) break;
      if (!std::isdigit(static_cast<unsigned char>(Peek()))) {
        return Error("shape entries must be non-negative integers");
      }
      int64_t v = 0;
      while (std::isdigit(static_cast<unsigned char>(Peek()))) {
        int d = Peek() - '0';
        if (v > (std::numeric_limits<int64_t>::max() - d) / 10) return Error("shape entry overflows");
        v = v * 10 + d;
        ++pos_;
      }
      shape.push_back(v);
      SkipSpace();
      if (Consume(',')) continue;
      SkipSpace();
      if (Consume(')')) break;
      return Error("expected ',' or ')' in shape");
    }
    // Python requires "(3,)" for a 1-tuple; "(3)" would be an int, not a tuple.
    return Status::Ok();
  }

  std::string_view s_;
  size_t pos_ = 0;
};

}  // namespace

Result<size_t> NpyItemSize(std::string_view dtype) {
  auto bad = [&](const std::string& why) {
    return InvalidArgument("npy dtype '" + std::string(dtype) + "': " + why);
  };
  if (dtype.size() < 3) return bad("expected [<>|][biufc]<size>, e.g. '<f4'");
  char order = dtype[0], kind = dtype[1];
  if (order != '<' && order != '>' && order != '|') return bad("byte order must be '<', '>' or '|'");
  if (std::string_view("biufc").find(kind) == std::string_view::npos) {
    return bad("kind must be one of b, i, u, f, c");
  }
  size_t size = 0;
  for (size_t i = 2; i < dtype.size(); ++i) {
    if (!std::isdigit(static_cast<unsigned char>(dtype[i]))) return bad("size must be a number");
    size = size * 10 + static_cast<size_t>(dtype[i] - '0');
    if (size > 64) return bad("size too large");
  }
  if (dtype[2] == '0' || size == 0) return bad("size must be positive");
  bool valid_size = false;
  switch (kind) {
    case 'b': valid_size = size == 1; break;
    case 'i': case 'u': valid_size = size == 1 || size == 2 || size == 4 || size == 8; break;
    case 'f': valid_size = size == 2 || size == 4 || size == 8 || size == 16; break;
    case 'c': valid_size = size == 8 || size == 16 || size == 32; break;
  }
  if (!valid_size) return bad("no such numpy type");
  if (size == 1 && order != '|') return bad("1-byte types use byte order '|'");
  if (size > 1 && order == '|') return bad("multi-byte types need byte order '<' or '>'");
  return size;
}

Result<int64_t> NpyNumElements(const std::vector<int64_t>& shape) {
  int64_t n = 1;
  for (int64_t d : shape) {
    if (d < 0) return InvalidArgument("npy shape " + ShapeRepr(shape) + " has a negative dimension");
    if (d != 0 && n > std::numeric_limits<int64_t>::max() / d) {
      return InvalidArgument("npy shape " + ShapeRepr(shape) + ": element count overflows");
    }
    n *= d;
  }
  return n;
}

Result<std::string> EncodeNpyHeader(std::string_view dtype, const std::vector<int64_t>& shape) {
  LASTCOT_ASSIGN_OR_RETURN(size_t item, NpyItemSize(dtype));
  LASTCOT_ASSIGN_OR_RETURN(int64_t n, NpyNumElements(shape));
  if (n > 0 && static_cast<uint64_t>(n) > std::numeric_limits<uint64_t>::max() / item) {
    return InvalidArgument("npy shape " + ShapeRepr(shape) + ": byte size overflows");
  }
  std::string dict = "{'descr': '" + std::string(dtype) +
                     "', 'fortran_order': False, 'shape': " + ShapeRepr(shape) + ", }";
  if (!shape.empty()) {
    size_t digits = std::to_string(shape[0]).size();
    if (digits < kGrowthAxisMaxDigits) dict.append(kGrowthAxisMaxDigits - digits, ' ');
  }
  const size_t prefix = kMagicLen + 2 + 2;  // magic, version, uint16 header length
  const size_t hlen = dict.size() + 1;      // + '\n'
  const size_t padlen = kArrayAlign - ((prefix + hlen) % kArrayAlign);
  const size_t total_hlen = hlen + padlen;
  if (total_hlen > 0xffff) return InvalidArgument("npy header too long for format 1.0");
  std::string out;
  out.reserve(prefix + total_hlen);
  out.append(kMagic, kMagicLen);
  out.push_back('\x01');
  out.push_back('\x00');
  out.push_back(static_cast<char>(total_hlen & 0xff));
  out.push_back(static_cast<char>((total_hlen >> 8) & 0xff));
  out += dict;
  out.append(padlen, ' ');
  out.push_back('\n');
  return out;
}

Result<std::string> EncodeNpy(std::string_view dtype, const std::vector<int64_t>& shape,
                              const void* data, size_t nbytes) {
  LASTCOT_ASSIGN_OR_RETURN(std::string out, EncodeNpyHeader(dtype, shape));
  size_t item = NpyItemSize(dtype).value();
  uint64_t n = static_cast<uint64_t>(NpyNumElements(shape).value());
  if (n * item != nbytes) {
    return InvalidArgument("npy " + std::string(dtype) + " shape " + ShapeRepr(shape) + " needs " +
                           std::to_string(n * item) + " bytes but " + std::to_string(nbytes) +
                           " were given");
  }
  if (nbytes > 0 && data == nullptr) return InvalidArgument("npy: null data");
  out.reserve(out.size() + nbytes);
  out.append(static_cast<const char*>(data), nbytes);
  return out;
}

Result<std::string> EncodeNpyF32(std::span<const float> values, const std::vector<int64_t>& shape) {
  return EncodeTyped<float>("<f4", values, shape);
}
Result<std::string> EncodeNpyF64(std::span<const double> values,
                                 const std::vector<int64_t>& shape) {
  return EncodeTyped<double>("<f8", values, shape);
}
Result<std::string> EncodeNpyI32(std::span<const int32_t> values,
                                 const std::vector<int64_t>& shape) {
  return EncodeTyped<int32_t>("<i4", values, shape);
}
Result<std::string> EncodeNpyI64(std::span<const int64_t> values,
                                 const std::vector<int64_t>& shape) {
  return EncodeTyped<int64_t>("<i8", values, shape);
}
Result<std::string> EncodeNpyU8(std::span<const uint8_t> values, const std::vector<int64_t>& shape) {
  return EncodeTyped<uint8_t>("|u1", values, shape);
}
Result<std::string> EncodeNpyF16(std::span<const float> values, const std::vector<int64_t>& shape) {
  std::vector<uint16_t> half(values.size());
  for (size_t i = 0; i < values.size(); ++i) half[i] = FloatToHalfBits(values[i]);
  return EncodeTyped<uint16_t>("<f2", half, shape);
}
Result<std::string> EncodeNpyBool(const std::vector<bool>& values,
                                  const std::vector<int64_t>& shape) {
  std::vector<uint8_t> bytes(values.begin(), values.end());
  return EncodeTyped<uint8_t>("|b1", bytes, shape);
}

// A transcription of numpy's npy_floatbits_to_halfbits (numpy/core/src/npymath/halffloat.c),
// so results match arr.astype(np.float16) bit for bit.
uint16_t FloatToHalfBits(float value) {
  const uint32_t f = std::bit_cast<uint32_t>(value);
  const uint16_t h_sgn = static_cast<uint16_t>((f & 0x80000000u) >> 16);
  uint32_t f_exp = f & 0x7f800000u;
  uint32_t f_sig;

  // Exponent overflow / NaN -> signed inf / NaN.
  if (f_exp >= 0x47800000u) {
    if (f_exp == 0x7f800000u) {
      f_sig = f & 0x007fffffu;
      if (f_sig != 0) {
        // NaN: keep the top significand bits, but make sure it stays a NaN.
        uint16_t ret = static_cast<uint16_t>(0x7c00u + (f_sig >> 13));
        if (ret == 0x7c00u) ++ret;
        return static_cast<uint16_t>(h_sgn + ret);
      }
      return static_cast<uint16_t>(h_sgn + 0x7c00u);  // signed inf
    }
    return static_cast<uint16_t>(h_sgn + 0x7c00u);  // overflow -> signed inf
  }

  // Exponent underflow -> subnormal half or signed zero.
  if (f_exp <= 0x38000000u) {
    if (f_exp < 0x33000000u) return h_sgn;
    f_exp >>= 23;
    f_sig = 0x00800000u + (f & 0x007fffffu);
    f_sig >>= (113 - f_exp);
    // Round to nearest even; the shift may have dropped up to 11 low bits, so consult the original.
    if (((f_sig & 0x00003fffu) != 0x00001000u) || (f & 0x000007ffu)) f_sig += 0x00001000u;
    const uint16_t h_sig = static_cast<uint16_t>(f_sig >> 13);
    // A carry into the exponent gives the smallest normal, which is correct.
    return static_cast<uint16_t>(h_sgn + h_sig);
  }

  // Normal range.
  const uint16_t h_exp = static_cast<uint16_t>((f_exp - 0x38000000u) >> 13);
  f_sig = f & 0x007fffffu;
  if ((f_sig & 0x00003fffu) != 0x00001000u) f_sig += 0x00001000u;
  const uint16_t h_sig = static_cast<uint16_t>(f_sig >> 13);
  // A carry from the significand increments the exponent (possibly to inf), which is correct.
  return static_cast<uint16_t>(h_sgn + h_exp + h_sig);
}

float HalfBitsToFloat(uint16_t h) {
  const uint32_t sign = static_cast<uint32_t>(h & 0x8000u) << 16;
  const uint32_t exp = (h >> 10) & 0x1fu;
  uint32_t sig = h & 0x3ffu;
  uint32_t f;
  if (exp == 0) {
    if (sig == 0) {
      f = sign;
    } else {
      // Subnormal: normalise.
      int e = -1;
      do {
        ++e;
        sig <<= 1;
      } while ((sig & 0x400u) == 0);
      f = sign | (static_cast<uint32_t>(127 - 15 - e) << 23) | ((sig & 0x3ffu) << 13);
    }
  } else if (exp == 0x1f) {
    f = sign | 0x7f800000u | (sig << 13);
  } else {
    f = sign | ((exp + 127 - 15) << 23) | (sig << 13);
  }
  return std::bit_cast<float>(f);
}

Result<NpyArray> DecodeNpy(std::string_view bytes) {
  if (bytes.size() < kMagicLen + 2 || bytes.substr(0, kMagicLen) != std::string_view(kMagic, kMagicLen)) {
    return DataLoss("npy: missing \\x93NUMPY magic (not a .npy file, or truncated)");
  }
  const uint8_t major = static_cast<uint8_t>(bytes[6]);
  const uint8_t minor = static_cast<uint8_t>(bytes[7]);
  size_t len_size;
  if (major == 1 && minor == 0) {
    len_size = 2;
  } else if ((major == 2 || major == 3) && minor == 0) {
    len_size = 4;
  } else {
    return InvalidData("npy: unsupported format version " + std::to_string(major) + "." +
                       std::to_string(minor));
  }
  const size_t prefix = kMagicLen + 2 + len_size;
  if (bytes.size() < prefix) return DataLoss("npy: truncated before the header length");
  uint64_t hlen = 0;
  for (size_t i = 0; i < len_size; ++i) {
    hlen |= static_cast<uint64_t>(static_cast<uint8_t>(bytes[kMagicLen + 2 + i])) << (8 * i);
  }
  if (bytes.size() - prefix < hlen) {
    return DataLoss("npy: header says " + std::to_string(hlen) + " bytes but only " +
                    std::to_string(bytes.size() - prefix) + " follow");
  }
  std::string_view header = bytes.substr(prefix, hlen);
  if (header.empty() || header.back() != '\n') {
    return InvalidData("npy: header does not end with a newline");
  }
  NpyArray out;
  LASTCOT_RETURN_IF_ERROR(HeaderParser(header).Parse(out));
  Result<size_t> item = NpyItemSize(out.dtype);
  if (!item.ok()) return InvalidData(item.status().message());
  Result<int64_t> n = NpyNumElements(out.shape);
  if (!n.ok()) return InvalidData(n.status().message());
  const uint64_t count = static_cast<uint64_t>(*n);
  if (count > 0 && count > std::numeric_limits<uint64_t>::max() / *item) {
    return InvalidData("npy: data size overflows");
  }
  const uint64_t need = count * *item;
  const uint64_t have = bytes.size() - prefix - hlen;
  if (have != need) {
    std::string what = "dtype " + out.dtype + " shape " + ShapeRepr(out.shape) + " needs " +
                       std::to_string(need) + " data bytes but the file has " +
                       std::to_string(have);
    if (have < need) return DataLoss("npy: truncated data: " + what);
    return InvalidData("npy: trailing bytes after the data: " + what);
  }
  out.data.assign(bytes.substr(prefix + hlen));
  return out;
}

}  // namespace lastcot
