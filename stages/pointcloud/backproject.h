// Back-projection of metric depth into the world (robot base) frame.
//
// Convention (RLBench/PyRep `VisionSensor.pointcloud_from_depth_and_camera_params`, used for every
// source): pixel (u, v) is (column, row) of the depth image, integer, no +0.5 offset; the pixel's
// homogeneous image point is [u d, v d, d, 1] and the world point is
//   inverse([K [R^T | -R^T C]; 0 0 0 1]) [u d, v d, d, 1]^T
// where world_from_camera = [R C; 0 1]. K is taken as stored (RLBench's negative focal length
// included), so the same code serves RLBench and ordinary pinhole cameras.
//
// Usage:
//   std::vector<double> xyz = BackProjectToWorld(depth.data(), w, h, K, world_from_camera);
//   // xyz[(v * w + u) * 3 + c], NaN where the depth is not a positive finite number
//
//   // Row by row into three buffers of w doubles (what the stage does: no image-sized buffer):
//   LASTCOT_ASSIGN_OR_RETURN(BackProjector bp, BackProjector::Make(K, world_from_camera));
//   for (int v = 0; v < h; ++v) bp.Row(depth.data() + v * w, w, v, x.data(), y.data(), z.data());
#pragma once

#include <vector>

#include "pipeline/episode.h"
#include "pipeline/geometry.h"
#include "pipeline/status.h"

namespace lastcot::pointcloud {

// Organised H x W x 3 world points (double), NaN for pixels whose depth is <= 0 or not finite.
// Errors: w or h <= 0, K not invertible, world_from_camera not a rigid transform (rotation not
// orthonormal within 1e-6, or last row not 0 0 0 1).
Result<std::vector<double>> BackProjectToWorld(const float* depth_m, int w, int h, const Mat3& K,
                                               const Mat4& world_from_camera);

// BackProjectToWorld one image row at a time (the same arithmetic, bit for bit: BackProjectToWorld
// is built on it). Make fails as BackProjectToWorld does for K and world_from_camera.
class BackProjector {
 public:
  static Result<BackProjector> Make(const Mat3& K, const Mat4& world_from_camera);
  // Row v of a depth image of width w: (x[u], y[u], z[u]) = world point of pixel (u, v), NaN
  // where depth_row[u] is not a positive finite number. Vectorised (AVX-512 / AVX2 / SSE2,
  // chosen at run time; the same values whatever the choice).
  void Row(const float* depth_row, int w, int v, double* x, double* y, double* z) const;

 private:
  BackProjector() = default;
  double m_[9] = {};  // R K^-1
  double t_[3] = {};  // camera centre
};

// The rigid-transform check lives in pipeline/geometry.h (shared with the readers).
using ::lastcot::CheckRigid;

}  // namespace lastcot::pointcloud
