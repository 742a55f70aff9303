#include "stages/pointcloud/backproject.h"

#include <algorithm>
#include <cmath>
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
Result<std::vector<double>> BackProjectToWorld(const float* depth_m, int w, int h, const Mat3& K,
                                               const Mat4& world_from_camera) {
  if (w <= 0 || h <= 0) {
    return InvalidArgument("depth size " + std::to_string(w) + "x" + std::to_string(h) +
                           " is not positive");
  }
  Mat3 ki;
  if (!Invert3(K, &ki)) return InvalidData("intrinsics K is not invertible");
  LASTCOT_RETURN_IF_ERROR(CheckRigid(world_from_camera).WithContext("extrinsic"));
  const Mat4& T = world_from_camera;
  // M = R K^-1: maps [u d, v d, d] straight to the rotated camera ray.
  double m[9];
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) {
      m[r * 3 + c] = T[r * 4 + 0] * ki[0 * 3 + c] + T[r * 4 + 1] * ki[1 * 3 + c] +
                     T[r * 4 + 2] * ki[2 * 3 + c];
    }
  }
  const double tx = T[3], ty = T[7], tz = T[11];
  const double nan = std::numeric_limits<double>::quiet_NaN();
  std::vector<double> xyz(static_cast<size_t>(w) * h * 3);
  double* out = xyz.data();
  for (int v = 0; v < h; ++v) {
    const float* row = depth_m + static_cast<size_t>(v) * w;
    for (int u = 0; u < w; ++u, out += 3) {
      const double d = row[u];
      if (!(d > 0) || !std::isfinite(d)) {  // also catches NaN
        out[0] = out[1] = out[2] = nan;
        continue;
      }
      const double a = u * d, b = v * d;
      out[0] = m[0] * a + m[1] * b + m[2] * d + tx;
      out[1] = m[3] * a + m[4] * b + m[5] * d + ty;
      out[2] = m[6] * a + m[7] * b + m[8] * d + tz;
    }
  }
  return xyz;
}

}  // namespace lastcot::pointcloud
