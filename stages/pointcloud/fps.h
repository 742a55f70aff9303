// Farthest point sampling (FPS), deterministic.
//
// Start at index `start` of the input; each next point is the one whose squared distance (float64)
// to the chosen set is largest; ties go to the lowest index. This is pytorch3d's
// sample_farthest_points with random_start_point=False (LIFT3D / LaST0 call it with a random
// start; a fixed start makes the output a pure function of the input, and the start is recorded).
//
//   std::vector<int64_t> idx = FarthestPointSample(xyz.data(), n, 1024);
//   // idx.size() == 1024, idx[0] == 0, all distinct
#pragma once

#include <cstdint>
#include <vector>

namespace lastcot::pointcloud {

// Indices into the n points xyz[3 i .. 3 i + 2] (finite). k is clamped to n; k <= 0 or n == 0
// gives an empty result; `start` must be in [0, n). The result is exactly the plain O(n k)
// loop's; a kd-tree prunes the distance updates (measured: 1,024 of 307,200 depth-image points in
// ~30-40 ms on one core, about 10x the plain loop). O(n) memory.
std::vector<int64_t> FarthestPointSample(const double* xyz, int64_t n, int64_t k,
                                         int64_t start = 0);

// Coverage of a subset: the largest distance from any of the n points to its nearest chosen point
// (what FPS greedily minimises; 2-approximation of the optimum). Brute force, for tests and reports.
double CoverageRadius(const double* xyz, int64_t n, const std::vector<int64_t>& chosen);

}  // namespace lastcot::pointcloud
