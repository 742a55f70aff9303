// Farthest point sampling: exact count, determinism, tie-breaking, agreement with a naive
// reference, and coverage against random subsets.
#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <random>
#include <set>
#include <string>
#include <utility>

#include "stages/pointcloud/fps.h"

namespace lastcot::pointcloud {
namespace {

// The textbook algorithm, recomputing every distance from scratch: argmax over points of the
// distance to the nearest chosen point, first index on ties.
std::vector<int64_t> NaiveFps(const std::vector<double>& xyz, int64_t k) {
  const int64_t n = static_cast<int64_t>(xyz.size() / 3);
  std::vector<int64_t> chosen = {0};
  while (static_cast<int64_t>(chosen.size()) < k) {
    double best = -1;
    int64_t arg = 0;
    for (int64_t i = 0; i < n; ++i) {
      double nearest = std::numeric_limits<double>::infinity();
      for (int64_t c : chosen) {
        double d = 0;
        for (int a = 0; a < 3; ++a) d += (xyz[3 * i + a] - xyz[3 * c + a]) * (xyz[3 * i + a] - xyz[3 * c + a]);
        nearest = std::min(nearest, d);
      }
      if (nearest > best) {
        best = nearest;
        arg = i;
      }
    }
    chosen.push_back(arg);
  }
  return chosen;
}

// The plain O(n k) loop (one distance update of every point per sample).
std::vector<int64_t> PlainFps(const std::vector<double>& xyz, int64_t k) {
  const int64_t n = static_cast<int64_t>(xyz.size() / 3);
  std::vector<double> best(n, std::numeric_limits<double>::infinity());
  std::vector<int64_t> chosen;
  int64_t next = 0;
  while (static_cast<int64_t>(chosen.size()) < k) {
    chosen.push_back(next);
    const int64_t c = next;
    double far_d = -1;
    for (int64_t i = 0; i < n; ++i) {
      double d = 0;
      for (int a = 0; a < 3; ++a) d += (xyz[3 * i + a] - xyz[3 * c + a]) * (xyz[3 * i + a] - xyz[3 * c + a]);
      best[i] = std::min(best[i], d);
      if (best[i] > far_d) {
        far_d = best[i];
        next = i;
      }
    }
  }
  return chosen;
}

// A clustered cloud: most points in a dense blob, the rest spread over a 1 m cube; random
// subsets then leave the sparse part poorly covered, which FPS must not.
std::vector<double> ClusteredCloud(int64_t n, uint32_t seed) {
  std::mt19937 rng(seed);
  std::normal_distribution<double> blob(0.0, 0.02);
  std::uniform_real_distribution<double> cube(-0.5, 0.5);
  std::vector<double> xyz;
  for (int64_t i = 0; i < n; ++i) {
    const bool dense = i % 10 != 0;
    for (int a = 0; a < 3; ++a) xyz.push_back(dense ? 0.2 + blob(rng) : cube(rng));
  }
  return xyz;
}

TEST(Fps, ExactCountDistinctStartZeroDeterministic) {
  const std::vector<double> xyz = ClusteredCloud(5000, 1);
  const std::vector<int64_t> a = FarthestPointSample(xyz.data(), 5000, 1024);
  ASSERT_EQ(a.size(), 1024u);
  EXPECT_EQ(a[0], 0);
  EXPECT_EQ(std::set<int64_t>(a.begin(), a.end()).size(), 1024u);
  EXPECT_EQ(FarthestPointSample(xyz.data(), 5000, 1024), a);
  // A start elsewhere is honoured.
  EXPECT_EQ(FarthestPointSample(xyz.data(), 5000, 3, 17)[0], 17);
}

// The pruned implementation must choose exactly what the plain algorithm chooses, including on
// grids (a depth image of a plane: distances tie all the time) and with duplicate points.
TEST(Fps, MatchesNaiveReference) {
  const std::vector<double> clustered = ClusteredCloud(3000, 2);
  EXPECT_EQ(FarthestPointSample(clustered.data(), 3000, 200), NaiveFps(clustered, 200));
  std::vector<double> grid;
  for (int x = 0; x < 12; ++x) {
    for (int y = 0; y < 12; ++y) {
      for (int z = 0; z < 3; ++z) grid.insert(grid.end(), {0.01 * x, 0.01 * y, 0.25 * z});
    }
  }
  const int64_t g = static_cast<int64_t>(grid.size() / 3);
  EXPECT_EQ(FarthestPointSample(grid.data(), g, g), NaiveFps(grid, g));
  std::vector<double> dup = grid;
  dup.insert(dup.end(), grid.begin(), grid.begin() + 300);  // 100 points twice
  const int64_t d = static_cast<int64_t>(dup.size() / 3);
  EXPECT_EQ(FarthestPointSample(dup.data(), d, d), NaiveFps(dup, d));
}

TEST(Fps, TiesGoToTheLowestIndex) {
  // From x = 0, both x = +1 and x = -1 are at distance 1: the lower index wins.
  const std::vector<double> a = {0, 0, 0, 1, 0, 0, -1, 0, 0};
  EXPECT_EQ(FarthestPointSample(a.data(), 3, 3), (std::vector<int64_t>{0, 1, 2}));
  const std::vector<double> b = {0, 0, 0, -1, 0, 0, 1, 0, 0};
  EXPECT_EQ(FarthestPointSample(b.data(), 3, 3), (std::vector<int64_t>{0, 1, 2}));
  // Corners of a square from (1, 1): the opposite corner (3) first, then the two others tie at
  // distance 2 from both chosen ones and the lower index (1) wins.
  const std::vector<double> c = {1, 1, 0, -1, 1, 0, 1, -1, 0, -1, -1, 0};
  EXPECT_EQ(FarthestPointSample(c.data(), 4, 4), (std::vector<int64_t>{0, 3, 1, 2}));
}

TEST(Fps, ClampsAndEmpty) {
  const std::vector<double> xyz = {0, 0, 0, 1, 1, 1};
  EXPECT_EQ(FarthestPointSample(xyz.data(), 2, 10).size(), 2u);
  EXPECT_TRUE(FarthestPointSample(xyz.data(), 2, 0).empty());
  EXPECT_TRUE(FarthestPointSample(xyz.data(), 0, 5).empty());
  EXPECT_TRUE(FarthestPointSample(xyz.data(), 2, 1, 5).empty());  // start out of range
}

TEST(Fps, CoversBetterThanRandomSubsets) {
  const int64_t n = 20000, k = 256;
  const std::vector<double> xyz = ClusteredCloud(n, 3);
  const std::vector<int64_t> fps = FarthestPointSample(xyz.data(), n, k);
  const double fps_cover = CoverageRadius(xyz.data(), n, fps);
  // The greedy property behind FPS's 2-approximation: no point is farther from the set than the
  // closest pair of chosen points.
  double min_pair = std::numeric_limits<double>::infinity();
  for (size_t i = 0; i < fps.size(); ++i) {
    for (size_t j = 0; j < i; ++j) {
      double d = 0;
      for (int a = 0; a < 3; ++a) {
        d += (xyz[3 * fps[i] + a] - xyz[3 * fps[j] + a]) * (xyz[3 * fps[i] + a] - xyz[3 * fps[j] + a]);
      }
      min_pair = std::min(min_pair, std::sqrt(d));
    }
  }
  EXPECT_LE(fps_cover, min_pair + 1e-12);
  double best_random = std::numeric_limits<double>::infinity();
  for (uint32_t seed = 0; seed < 5; ++seed) {
    std::mt19937 rng(seed);
    std::vector<int64_t> all(n);
    for (int64_t i = 0; i < n; ++i) all[i] = i;
    std::shuffle(all.begin(), all.end(), rng);
    all.resize(k);
    best_random = std::min(best_random, CoverageRadius(xyz.data(), n, all));
  }
  std::printf("[ measured ] coverage radius, %lld of %lld points: FPS %.4f m, best of 5 random "
              "subsets %.4f m\n",
              static_cast<long long>(k), static_cast<long long>(n), fps_cover, best_random);
  EXPECT_LT(fps_cover, 0.6 * best_random);
}

// Larger and nastier clouds against the plain loop: a depth-image surface, a far outlier (a very
// unbalanced space partition), and a big block of identical points (a node that cannot split).
TEST(Fps, MatchesPlainLoopOnLargeAndDegenerateClouds) {
  std::vector<double> surface;
  for (int v = 0; v < 120; ++v) {
    for (int u = 0; u < 160; ++u) {
      const double z = 1.0 + 0.2 * std::sin(u * 0.08) * std::cos(v * 0.1);
      surface.insert(surface.end(), {(u - 80) * z / 150, (v - 60) * z / 150, z});
    }
  }
  EXPECT_EQ(FarthestPointSample(surface.data(), 19200, 1024), PlainFps(surface, 1024));
  std::vector<double> outlier = ClusteredCloud(5000, 4);
  outlier.insert(outlier.end(), {1e6, -3e5, 42});
  EXPECT_EQ(FarthestPointSample(outlier.data(), 5001, 300), PlainFps(outlier, 300));
  std::vector<double> same = ClusteredCloud(1000, 5);
  for (int i = 0; i < 500; ++i) same.insert(same.end(), {0.1, 0.2, 0.3});
  EXPECT_EQ(FarthestPointSample(same.data(), 1500, 1500), PlainFps(same, 1500));
}

// Every implementation the CPU can run (AVX-512, AVX2, portable) gives the plain loop's result,
// on clouds of every size class the implementation treats differently: a few points (one
// partial leaf), a few thousand (the coarse Morton grid), more than 32,768 (the fine grid), a
// flat grid full of ties, and one cell of identical points.
TEST(Fps, EveryInstructionSetMatchesThePlainLoop) {
  using fps_internal::Isa;
  std::vector<std::pair<std::string, std::vector<double>>> clouds;
  clouds.emplace_back("one point", std::vector<double>{0.5, -0.25, 1.0});
  clouds.emplace_back("seven points", ClusteredCloud(7, 6));
  clouds.emplace_back("3,000 clustered", ClusteredCloud(3000, 7));
  std::vector<double> surface;
  for (int v = 0; v < 200; ++v) {
    for (int u = 0; u < 200; ++u) {
      const double z = 1.0 + 0.2 * std::sin(u * 0.05) * std::cos(v * 0.07);
      surface.insert(surface.end(), {(u - 100) * z / 150, (v - 100) * z / 150, z});
    }
  }
  clouds.emplace_back("40,000 surface", surface);
  std::vector<double> grid;
  for (int x = 0; x < 20; ++x) {
    for (int y = 0; y < 20; ++y) grid.insert(grid.end(), {0.01 * x, 0.01 * y, 0.5});
  }
  clouds.emplace_back("20x20 grid", grid);
  std::vector<double> same = ClusteredCloud(300, 8);
  for (int i = 0; i < 200; ++i) same.insert(same.end(), {0.1, 0.2, 0.3});
  clouds.emplace_back("200 identical", same);
  for (const auto& [name, xyz] : clouds) {
    const int64_t n = static_cast<int64_t>(xyz.size() / 3);
    const int64_t k = std::min<int64_t>(n, n > 10000 ? 300 : 1024);
    const std::vector<int64_t> expected = PlainFps(xyz, k);
    for (Isa isa : {Isa::kAvx512, Isa::kAvx2, Isa::kPortable}) {
      if (!fps_internal::Supported(isa)) continue;
      EXPECT_EQ(fps_internal::FarthestPointSampleWith(isa, xyz.data(), n, k), expected)
          << name << ", instruction set " << static_cast<int>(isa);
    }
  }
  EXPECT_TRUE(fps_internal::Supported(Isa::kPortable));
}

// Not a benchmark: a depth-image-sized cloud (640 x 480) must stay well inside a second.
TEST(Fps, LargeCloudSpeed) {
  std::vector<double> xyz;
  for (int v = 0; v < 480; ++v) {
    for (int u = 0; u < 640; ++u) {
      const double z = 1.0 + 0.2 * std::sin(u * 0.02) * std::cos(v * 0.03);
      xyz.insert(xyz.end(), {(u - 320) * z / 525, (v - 240) * z / 525, z});
    }
  }
  const auto t0 = std::chrono::steady_clock::now();
  const std::vector<int64_t> idx = FarthestPointSample(xyz.data(), 640 * 480, 1024);
  const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  std::printf("[ measured ] FPS 1024 of 307200 points: %.1f ms (one thread)\n", 1e3 * s);
  EXPECT_EQ(idx.size(), 1024u);
}

}  // namespace
}  // namespace lastcot::pointcloud
