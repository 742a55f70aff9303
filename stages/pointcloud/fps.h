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

// Indices into the n points xyz[3 i .. 3 i + 2] (finite; n < 2^32). k is clamped to n; k <= 0
// or n == 0 gives an empty result; `start` must be in [0, n). The result is exactly the plain
// O(n k) loop's, whatever the CPU; bounding boxes of small blocks of points prune the distance
// updates and the work is vectorised (fps.cc; measured on one core: 1,024 of the ~3,000 points
// of a cropped 128x128 depth frame in ~0.2 ms, of ~75,000 points in ~2 ms, of a full 640x480
// image in ~13 ms). O(n) memory, kept per thread between calls (about 80 bytes per point of the
// largest cloud the thread has sampled).
std::vector<int64_t> FarthestPointSample(const double* xyz, int64_t n, int64_t k,
                                         int64_t start = 0);

// For tests: FarthestPointSample with a given instruction set (each gives the same result).
// An instruction set the CPU lacks gives an empty result (Supported says which).
namespace fps_internal {
enum class Isa { kAvx512, kAvx2, kPortable };
bool Supported(Isa isa);
std::vector<int64_t> FarthestPointSampleWith(Isa isa, const double* xyz, int64_t n, int64_t k,
                                             int64_t start = 0);
}  // namespace fps_internal

// Coverage of a subset: the largest distance from any of the n points to its nearest chosen point
// (what FPS greedily minimises; 2-approximation of the optimum). Brute force, for tests and reports.
double CoverageRadius(const double* xyz, int64_t n, const std::vector<int64_t>& chosen);

}  // namespace lastcot::pointcloud
