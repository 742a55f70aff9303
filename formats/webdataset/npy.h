// NumPy .npy (format version 1.0) encoding, byte-identical to what Debian 12's numpy (1.24)
// writes with np.save, plus a minimal decoder (used by tests and for sanity checks).
//
// Header layout (as numpy.lib.format writes it):
//   "\x93NUMPY" 0x01 0x00 <uint16 LE header_len> "{'descr': '<f4', 'fortran_order': False,
//   'shape': (3, 4), }" + growth padding + spaces + "\n"
// where the growth padding is (21 - len(str(shape[0]))) spaces for non-scalars (numpy reserves
// room to grow axis 0 in place) and the total of magic+version+len+header is a multiple of 64.
//
// Usage:
//   Result<std::string> npy = EncodeNpyF32(values, {num_steps, 7});
//   if (!npy.ok()) return npy.status().WithContext("actions");
//   files.emplace_back("actions.npy", std::move(npy).value());
//
// Shapes use C (row-major) order; fortran_order is always False. Data handed to EncodeNpy must
// already be in the byte order the dtype names; the typed helpers write little-endian on any host.
#pragma once

#include <cstddef>
#include <cstdint>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "pipeline/status.h"

namespace lastcot {

// Size in bytes of one element of `dtype`, or an error if `dtype` is not a simple NumPy type
// string of the form [<>|][biufc]<size> ("<f4", "<f2", "<i4", "|u1", "|b1", "<f8", "<i8", ...).
// '|' is required for 1-byte types and rejected for wider ones (numpy's own canonical spelling).
Result<size_t> NpyItemSize(std::string_view dtype);

// Product of `shape` (1 for a scalar, shape {}), or kInvalidArgument on negative dims / overflow.
Result<int64_t> NpyNumElements(const std::vector<int64_t>& shape);

// The header exactly as np.save writes it (magic through the final '\n'); its size is a multiple
// of 64. Fails on a bad dtype, negative dims, or an element count that overflows.
Result<std::string> EncodeNpyHeader(std::string_view dtype, const std::vector<int64_t>& shape);

// A complete .npy file. Fails with kInvalidArgument if nbytes != prod(shape) * itemsize(dtype).
Result<std::string> EncodeNpy(std::string_view dtype, const std::vector<int64_t>& shape,
                              const void* data, size_t nbytes);

// Typed helpers; values are in C order and values.size() must equal prod(shape).
Result<std::string> EncodeNpyF32(std::span<const float> values, const std::vector<int64_t>& shape);
Result<std::string> EncodeNpyF64(std::span<const double> values,
                                 const std::vector<int64_t>& shape);
// float32 -> IEEE binary16 with round-to-nearest-even, bit-identical to numpy's
// arr.astype(np.float16) (overflow -> inf, subnormals rounded, NaN payload kept as numpy does).
Result<std::string> EncodeNpyF16(std::span<const float> values, const std::vector<int64_t>& shape);
Result<std::string> EncodeNpyI32(std::span<const int32_t> values,
                                 const std::vector<int64_t>& shape);
Result<std::string> EncodeNpyI64(std::span<const int64_t> values,
                                 const std::vector<int64_t>& shape);
Result<std::string> EncodeNpyU8(std::span<const uint8_t> values, const std::vector<int64_t>& shape);
Result<std::string> EncodeNpyBool(const std::vector<bool>& values,
                                  const std::vector<int64_t>& shape);

// The float16 conversion used by EncodeNpyF16 (numpy's npy_floatbits_to_halfbits), and its
// exact inverse for decoding.
uint16_t FloatToHalfBits(float value);
float HalfBitsToFloat(uint16_t bits);

struct NpyArray {
  std::string dtype;           // as stored, e.g. "<f4"
  std::vector<int64_t> shape;  // {} for a scalar
  bool fortran_order = false;
  std::string data;            // raw element bytes, prod(shape) * itemsize of them
};

// Parses a .npy file (versions 1.0, 2.0 and 3.0; simple dtypes only, no structured or object
// arrays). Errors: kDataLoss for truncated data / bad magic, kInvalidData for a malformed or
// unsupported header; the message says which field is wrong.
Result<NpyArray> DecodeNpy(std::string_view bytes);

}  // namespace lastcot
