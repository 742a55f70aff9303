#include "stages/encode/group.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <random>
#include <set>

namespace lastcot::encode {
namespace {

std::vector<float> RandomCloud(int n, uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(-1.0f, 1.0f);
  std::vector<float> xyz(3 * n);
  for (float& v : xyz) v = u(rng);
  return xyz;
}

// The textbook definitions, written independently of group.cc's loops.
std::vector<int> NaiveFps(const std::vector<float>& p, int g) {
  const int n = static_cast<int>(p.size() / 3);
  std::vector<int> chosen = {0};
  while (static_cast<int>(chosen.size()) < g) {
    int best = -1;
    float best_d = -1;
    for (int j = 0; j < n; ++j) {
      float d = INFINITY;
      for (int c : chosen) {
        const float dx = p[3 * j] - p[3 * c], dy = p[3 * j + 1] - p[3 * c + 1],
                    dz = p[3 * j + 2] - p[3 * c + 2];
        d = std::min(d, (dx * dx + dy * dy) + dz * dz);
      }
      if (d > best_d) best_d = d, best = j;
    }
    chosen.push_back(best);
  }
  return chosen;
}

TEST(Group, FpsAndKnnMatchTheDefinitions) {
  const std::vector<float> xyz = RandomCloud(300, 7);
  GroupOptions o;
  o.num_group = 24;
  o.group_size = 10;
  Result<Groups> g = GroupCloud(xyz.data(), nullptr, nullptr, 300, o);
  ASSERT_TRUE(g.ok()) << g.status().message();
  const std::vector<int> expect = NaiveFps(xyz, 24);
  ASSERT_EQ(g->center_index.size(), 24u);
  for (int s = 0; s < 24; ++s) EXPECT_EQ(g->center_index[s], expect[s]) << "centre " << s;
  // Each group: the 10 nearest points of its centre, as offsets, nearest first.
  for (int s = 0; s < 24; ++s) {
    const float* c = &xyz[3 * expect[s]];
    std::vector<std::pair<float, int>> d;
    for (int j = 0; j < 300; ++j) {
      const float dx = xyz[3 * j] - c[0], dy = xyz[3 * j + 1] - c[1], dz = xyz[3 * j + 2] - c[2];
      d.push_back({(dx * dx + dy * dy) + dz * dz, j});
    }
    std::sort(d.begin(), d.end());
    for (int k = 0; k < 10; ++k) {
      for (int a = 0; a < 3; ++a) {
        EXPECT_EQ(g->features[(s * 10 + k) * 3 + a], xyz[3 * d[k].second + a] - c[a]);
      }
    }
    EXPECT_EQ(g->features[(s * 10) * 3], 0.0f);  // the centre is its own nearest point
    for (int a = 0; a < 3; ++a) EXPECT_EQ(g->centers[3 * s + a], c[a]);
  }
}

TEST(Group, MaskedPointsAreIgnoredAndRgbAppended) {
  std::vector<float> xyz = RandomCloud(100, 3);
  std::vector<uint8_t> rgb(300), mask(100, 1);
  for (int i = 0; i < 300; ++i) rgb[i] = static_cast<uint8_t>(i % 256);
  // Padding: the last 30 points are masked out and moved far away; they must never be chosen.
  for (int i = 70; i < 100; ++i) {
    mask[i] = 0;
    xyz[3 * i] = 100.0f;
  }
  GroupOptions o;
  o.num_group = 16;
  o.group_size = 8;
  o.rgb = true;
  Result<Groups> g = GroupCloud(xyz.data(), rgb.data(), mask.data(), 100, o);
  ASSERT_TRUE(g.ok()) << g.status().message();
  EXPECT_EQ(g->channels, 6);
  for (int32_t i : g->center_index) EXPECT_LT(i, 70);
  for (size_t i = 0; i < g->features.size(); i += 6) {
    EXPECT_LT(std::abs(g->features[i]), 3.0f);  // no offset to a far padding point
    EXPECT_GE(g->features[i + 3], 0.0f);
    EXPECT_LE(g->features[i + 5], 1.0f);
  }
}

TEST(Group, DuplicatePointsGiveIdenticalGroups) {
  // Repeat padding duplicates points: the result must be well defined (lowest index wins).
  std::vector<float> xyz = RandomCloud(64, 11);
  std::vector<float> doubled = xyz;
  doubled.insert(doubled.end(), xyz.begin(), xyz.end());
  GroupOptions o;
  o.num_group = 32;
  o.group_size = 4;
  Result<Groups> a = GroupCloud(doubled.data(), nullptr, nullptr, 128, o);
  Result<Groups> b = GroupCloud(doubled.data(), nullptr, nullptr, 128, o);
  ASSERT_TRUE(a.ok() && b.ok());
  EXPECT_EQ(a->features, b->features);
  for (int32_t i : a->center_index) EXPECT_LT(i, 64);  // first copies win the ties
}

TEST(Group, TooFewValidPointsIsAnError) {
  std::vector<float> xyz = RandomCloud(600, 1);
  std::vector<uint8_t> mask(600, 1);
  for (int i = 400; i < 600; ++i) mask[i] = 0;
  Result<Groups> g = GroupCloud(xyz.data(), nullptr, mask.data(), 600, GroupOptions{});
  ASSERT_FALSE(g.ok());
  EXPECT_NE(g.status().message().find("400 valid points, fewer than 512"), std::string::npos)
      << g.status().message();
  xyz[5] = NAN;
  GroupOptions small;
  small.num_group = 4;
  small.group_size = 2;
  EXPECT_FALSE(GroupCloud(xyz.data(), nullptr, nullptr, 600, small).ok());
}

TEST(Group, NormalizeCentresAndScales) {
  std::vector<float> xyz = RandomCloud(200, 5);
  for (size_t i = 0; i < xyz.size(); ++i) xyz[i] = xyz[i] * 3.0f + 10.0f;
  GroupOptions o;
  o.num_group = 8;
  o.group_size = 4;
  o.normalize = true;
  Result<Groups> g = GroupCloud(xyz.data(), nullptr, nullptr, 200, o);
  ASSERT_TRUE(g.ok());
  for (float v : g->centers) EXPECT_LE(std::abs(v), 1.0f + 1e-6f);
}

}  // namespace
}  // namespace lastcot::encode
