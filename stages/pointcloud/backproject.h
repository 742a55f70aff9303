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

// The rigid-transform check lives in pipeline/geometry.h (shared with the readers).
using ::lastcot::CheckRigid;

}  // namespace lastcot::pointcloud
