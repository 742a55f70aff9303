#include "stages/pointcloud/backproject.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <string>

namespace lastcot::pointcloud {
namespace {

// Inverse of a row-major 3x3 by the adjugate; false when the determinant is (relatively) zero.
bool Invert3(const Mat3& m, Mat3* inv) {
  const double a = m[0], b = m[1], c = m[2], d = m[3], e = m[4], f = m[5], g = m[6], h = m[7],
               i = m[8];
  const double c00 = e * i - f * h, c01 = f * g - d * i, c02 = d * h - e * g;
  const double det = a * c00 + b * c01 + c * c02;
  double scale = 0;
  for (double v : m) scale = std::max(scale, std::abs(v));
  if (!std::isfinite(det) || scale == 0 || std::abs(det) <= 1e-12 * scale * scale * scale) {
    return false;
  }
  const double r = 1.0 / det;
  *inv = {c00 * r, (c * h - b * i) * r, (b * f - c * e) * r,
          c01 * r, (a * i - c * g) * r, (c * d - a * f) * r,
          c02 * r, (b * g - a * h) * r, (a * e - b * d) * r};
  return true;
}

}  // namespace


// PyRep builds P = [K [R^T | -R^T C]; 0 0 0 1] and applies inverse(P) to [u d, v d, d, 1]. For a
// rigid pose that inverse is exactly [R K^-1 | C; 0 0 0 1], so the world point is
// R (K^-1 [u d, v d, d]) + C. Computing it this way (instead of a numerical 4x4 inverse) is the
// same mapping with fewer roundings; the RLBench ground-truth test holds it to 1e-5 m.
Result<BackProjector> BackProjector::Make(const Mat3& K, const Mat4& world_from_camera) {
  Mat3 ki;
  if (!Invert3(K, &ki)) return InvalidData("intrinsics K is not invertible");
  LASTCOT_RETURN_IF_ERROR(CheckRigid(world_from_camera).WithContext("extrinsic"));
  const Mat4& T = world_from_camera;
  BackProjector bp;
  // M = R K^-1: maps [u d, v d, d] straight to the rotated camera ray.
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) {
      bp.m_[r * 3 + c] = T[r * 4 + 0] * ki[0 * 3 + c] + T[r * 4 + 1] * ki[1 * 3 + c] +
                         T[r * 4 + 2] * ki[2 * 3 + c];
    }
  }
  bp.t_[0] = T[3];
  bp.t_[1] = T[7];
  bp.t_[2] = T[11];
  return bp;
}

// One copy of a function per x86 vector instruction set, the best the CPU has chosen when the
// program loads (GCC's target_clones); a single portable copy elsewhere.
#if defined(__x86_64__)
#define LASTCOT_VECTOR_CLONES __attribute__((target_clones("avx512f", "avx2", "default")))
#else
#define LASTCOT_VECTOR_CLONES
#endif

namespace {

// Four pixels at a time, GCC vector extensions. Every lane computes exactly the scalar
// expression ((m0 a + m1 b) + m2 d) + t with a = u d, b = v d, in that order; this file is
// compiled with -ffp-contract=off, so no clone fuses a multiply-add.
typedef double RowD __attribute__((vector_size(4 * sizeof(double))));
typedef float RowF __attribute__((vector_size(4 * sizeof(float))));

LASTCOT_VECTOR_CLONES void ProjectRow(const double* matrix, const double* centre,
                                      const float* depth_row, int w, int v, double* x, double* y,
                                      double* z) {
  // Locals, not loads through `matrix`: the stores below could alias it as far as the compiler
  // knows, and it would reload all twelve values every iteration.
  const double m0 = matrix[0], m1 = matrix[1], m2 = matrix[2], m3 = matrix[3], m4 = matrix[4],
               m5 = matrix[5], m6 = matrix[6], m7 = matrix[7], m8 = matrix[8];
  const double tx = centre[0], ty = centre[1], tz = centre[2];
  const double nan = std::numeric_limits<double>::quiet_NaN();
  const double inf = std::numeric_limits<double>::infinity();
  const RowD vnan = {nan, nan, nan, nan};
  const double dv = v;
  int u = 0;
  for (; u + 4 <= w; u += 4) {
    RowF f;
    std::memcpy(&f, depth_row + u, sizeof f);
    const RowD d = __builtin_convertvector(f, RowD);
    const RowD du = RowD{0, 1, 2, 3} + static_cast<double>(u);  // exact: small integers
    const auto valid = (d > 0) & (d < inf);                     // NaN fails both
    const RowD a = du * d, b = dv * d;
    const RowD px = m0 * a + m1 * b + m2 * d + tx;
    const RowD py = m3 * a + m4 * b + m5 * d + ty;
    const RowD pz = m6 * a + m7 * b + m8 * d + tz;
    const RowD ox = valid ? px : vnan, oy = valid ? py : vnan, oz = valid ? pz : vnan;
    std::memcpy(x + u, &ox, sizeof ox);
    std::memcpy(y + u, &oy, sizeof oy);
    std::memcpy(z + u, &oz, sizeof oz);
  }
  for (; u < w; ++u) {  // the rest of the row, one pixel at a time (the same expressions)
    const double d = depth_row[u];
    if (!(d > 0) || !std::isfinite(d)) {  // also catches NaN
      x[u] = y[u] = z[u] = nan;
      continue;
    }
    const double a = u * d, b = dv * d;
    x[u] = m0 * a + m1 * b + m2 * d + tx;
    y[u] = m3 * a + m4 * b + m5 * d + ty;
    z[u] = m6 * a + m7 * b + m8 * d + tz;
  }
}

}  // namespace

void BackProjector::Row(const float* depth_row, int w, int v, double* x, double* y,
                        double* z) const {
  ProjectRow(m_, t_, depth_row, w, v, x, y, z);
}

Result<std::vector<double>> BackProjectToWorld(const float* depth_m, int w, int h, const Mat3& K,
                                               const Mat4& world_from_camera) {
  if (w <= 0 || h <= 0) {
    return InvalidArgument("depth size " + std::to_string(w) + "x" + std::to_string(h) +
                           " is not positive");
  }
  LASTCOT_ASSIGN_OR_RETURN(BackProjector bp, BackProjector::Make(K, world_from_camera));
  std::vector<double> xyz(static_cast<size_t>(w) * h * 3);
  std::vector<double> row(static_cast<size_t>(w) * 3);
  double *x = row.data(), *y = x + w, *z = y + w;
  for (int v = 0; v < h; ++v) {
    bp.Row(depth_m + static_cast<size_t>(v) * w, w, v, x, y, z);
    double* out = xyz.data() + static_cast<size_t>(v) * w * 3;
    for (int u = 0; u < w; ++u) {
      out[3 * u] = x[u];
      out[3 * u + 1] = y[u];
      out[3 * u + 2] = z[u];
    }
  }
  return xyz;
}

}  // namespace lastcot::pointcloud
