#include "pipeline/geometry.h"

#include <algorithm>
#include <cmath>
#include <string>

namespace lastcot {

Status CheckRigid(const Mat4& T, double tol) {
  for (double v : T) {
    if (!std::isfinite(v)) return InvalidData("is not a rigid transform: it has a non-finite entry");
  }
  if (T[12] != 0 || T[13] != 0 || T[14] != 0 || T[15] != 1) {
    return InvalidData("is not a rigid transform: last row is [" + std::to_string(T[12]) + " " +
                       std::to_string(T[13]) + " " + std::to_string(T[14]) + " " +
                       std::to_string(T[15]) + "], expected [0 0 0 1]");
  }
  // R^T R = I: column dot products.
  double worst = 0;
  for (int a = 0; a < 3; ++a) {
    for (int b = 0; b < 3; ++b) {
      double dot = 0;
      for (int r = 0; r < 3; ++r) dot += T[r * 4 + a] * T[r * 4 + b];
      worst = std::max(worst, std::abs(dot - (a == b ? 1.0 : 0.0)));
    }
  }
  if (worst > tol) {
    return InvalidData("is not a rigid transform: rotation is not orthonormal (|R^T R - I| = " +
                       std::to_string(worst) + ")");
  }
  const double det = T[0] * (T[5] * T[10] - T[6] * T[9]) - T[1] * (T[4] * T[10] - T[6] * T[8]) +
                     T[2] * (T[4] * T[9] - T[5] * T[8]);
  // With R^T R = I, |det R| = 1: only the sign is left to check.
  if (det < 0) {
    return InvalidData("is not a rigid transform: det R = " + std::to_string(det) +
                       " (a reflection)");
  }
  return Status::Ok();
}

}  // namespace lastcot
