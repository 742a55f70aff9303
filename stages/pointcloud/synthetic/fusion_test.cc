// Multi-view fusion through OctoMap (stages/pointcloud/fusion.h) on synthetic scenes.
#include <algorithm>
#include <cmath>
#include <tuple>

#include <gtest/gtest.h>
#include <octomap/OcTree.h>

#include "stages/pointcloud/backproject.h"
#include "stages/pointcloud/fusion.h"
#include "stages/pointcloud/synthetic/scene.h"
#include "stages/pointcloud/synthetic/test_util.h"

namespace lastcot::pointcloud {
namespace {

using synthetic::LookAt;
using synthetic::MakeK;
using synthetic::MeshIndex;
using synthetic::PinholeCamera;
using synthetic::Vec3;

constexpr double kQuantum = 0.001;

ViewCloud ToView(const PinholeCamera& cam, const std::vector<float>& depth) {
  auto xyz = BackProjectToWorld(depth.data(), cam.width, cam.height, cam.K, cam.world_from_camera);
  EXPECT_TRUE(xyz.ok()) << xyz.status().ToString();
  ViewCloud v;
  v.origin_world = {cam.world_from_camera[3], cam.world_from_camera[7], cam.world_from_camera[11]};
  if (!xyz.ok()) return v;
  for (size_t i = 0; i < xyz->size(); i += 3) {
    if (!std::isfinite((*xyz)[i])) continue;
    for (int k = 0; k < 3; ++k) v.xyz_world.push_back(static_cast<float>((*xyz)[i + k]));
    // Colour from the position, so averages are checkable.
    v.rgb.push_back(static_cast<uint8_t>(i % 256));
    v.rgb.push_back(100);
    v.rgb.push_back(static_cast<uint8_t>(v.xyz_world.back() > 0.15 ? 200 : 50));
  }
  return v;
}

std::vector<float> Render(const MeshIndex& index, const PinholeCamera& cam) {
  auto r = synthetic::RenderDepth(index, cam, {.depth_quantum_m = kQuantum});
  EXPECT_TRUE(r.ok()) << r.status().ToString();
  return r.ok() ? r->depth_m : std::vector<float>{};
}

// Mixed pixels at depth edges, as time-of-flight and stereo sensors produce them: the background
// pixel next to a jump of more than 5 cm reads the mean of the two depths (a point in free air).
std::vector<float> InjectFlyingPixels(std::vector<float> depth, int w, int h, int* count) {
  const std::vector<float> orig = depth;
  *count = 0;
  for (int v = 0; v < h; ++v) {
    for (int u = 0; u < w; ++u) {
      const float d = orig[v * w + u];
      if (d <= 0) continue;
      float fg = d;
      const int du[4] = {1, -1, 0, 0}, dv[4] = {0, 0, 1, -1};
      for (int k = 0; k < 4; ++k) {
        const int uu = u + du[k], vv = v + dv[k];
        if (uu < 0 || vv < 0 || uu >= w || vv >= h) continue;
        const float n = orig[vv * w + uu];
        if (n > 0 && d - n > 0.05f) fg = std::min(fg, n);
      }
      if (fg < d) {
        depth[v * w + u] = synthetic::QuantiseDepth(0.5 * (fg + d), kQuantum);
        ++*count;
      }
    }
  }
  return depth;
}

int64_t OffSurface(const MeshIndex& index, const FusedCloud& f, double tol) {
  int64_t n = 0;
  for (size_t i = 0; i < f.xyz_world.size(); i += 3) {
    n += index.Distance({f.xyz_world[i], f.xyz_world[i + 1], f.xyz_world[i + 2]}) > tol;
  }
  return n;
}

struct FlyingScene {
  MeshIndex index{[] {
    synthetic::Mesh m;
    m.vertices = {{-1, -1, 0}, {1, -1, 0}, {1, 1, 0}, {-1, 1, 0}};
    m.triangles = {{0, 1, 2}, {0, 2, 3}};
    // A bar (a step) longer than B's field of view is wide: B's only depth edge is its top far edge.
    synthetic::Append(&m, synthetic::MakeBox({0, 0, 0.1}, {0.1, 0.7, 0.1}));
    return m;
  }()};
  // B looks at the bar from the front: its top's far edge stands against the floor far behind.
  PinholeCamera b{128, 96, MakeK(160, 160, 63.5, 47.5), LookAt({0.7, 0, 0.45}, {0, 0, 0.1})};
  // A (and A2, A3) look down from behind the bar and see the floor behind it, through the space
  // where B's flying pixels float.
  PinholeCamera a{200, 160, MakeK(150, 150, 99.5, 79.5), LookAt({-0.3, 0, 1.0}, {-0.3, 0, 0})};
  PinholeCamera a2{200, 160, MakeK(150, 150, 99.5, 79.5), LookAt({-0.2, 0.1, 1.05}, {-0.3, 0, 0})};
  PinholeCamera a3{200, 160, MakeK(150, 150, 99.5, 79.5), LookAt({-0.4, -0.1, 1.05}, {-0.3, 0, 0})};
};

TEST(FusionOptions, DefaultsAreOctoMapsAndJsonRoundTrips) {
  const FusionOptions o;
  octomap::OcTree tree(0.1);
  EXPECT_NEAR(o.prob_hit, tree.getProbHit(), 1e-6);
  EXPECT_NEAR(o.prob_miss, tree.getProbMiss(), 1e-6);
  EXPECT_NEAR(o.clamping_min, tree.getClampingThresMin(), 1e-4);
  EXPECT_NEAR(o.clamping_max, tree.getClampingThresMax(), 1e-4);
  EXPECT_NEAR(o.occupancy_threshold, tree.getOccupancyThres(), 1e-6);
  EXPECT_TRUE(o.Validate().ok());

  auto back = FusionOptions::FromJson(o.ToJson());
  ASSERT_TRUE(back.ok()) << back.status().ToString();
  EXPECT_EQ(back->ToJson(), o.ToJson());
  auto custom = FusionOptions::FromJson(
      nlohmann::json{{"resolution_m", 0.01}, {"prob_miss", 0.2}, {"discretize", true},
                     {"limit_to_points_box", false}});
  ASSERT_TRUE(custom.ok()) << custom.status().ToString();
  EXPECT_EQ(custom->resolution_m, 0.01);
  EXPECT_EQ(custom->prob_miss, 0.2);
  EXPECT_TRUE(custom->discretize);
  EXPECT_FALSE(custom->limit_to_points_box);
  EXPECT_EQ(custom->prob_hit, 0.7);
  EXPECT_TRUE(FusionOptions::FromJson(nullptr).ok());

  auto unknown = FusionOptions::FromJson(nlohmann::json{{"resolution", 0.01}, {"prob", 1}});
  ASSERT_FALSE(unknown.ok());
  EXPECT_NE(unknown.status().message().find("prob, resolution"), std::string::npos)
      << unknown.status().message();
  for (const auto& bad : {nlohmann::json{{"resolution_m", 0}}, nlohmann::json{{"resolution_m", "x"}},
                          nlohmann::json{{"prob_hit", 0.4}}, nlohmann::json{{"prob_miss", 0.6}},
                          nlohmann::json{{"clamping_min", 0.6}}, nlohmann::json{{"max_range_m", -1}},
                          nlohmann::json{{"discretize", 1}}, nlohmann::json::array()}) {
    auto r = FusionOptions::FromJson(bad);
    EXPECT_FALSE(r.ok()) << bad.dump();
    if (!r.ok()) {
      EXPECT_EQ(r.status().code(), StatusCode::kInvalidArgument);
    }
  }
}

// The headline property: a view's flying pixels in space another view sees through disappear.
TEST(FuseViews, FreeSpaceOfOneViewRemovesFlyingPixelsOfAnother) {
  const FlyingScene s;
  int injected = 0;
  const std::vector<float> b_clean = Render(s.index, s.b);
  const std::vector<float> b_depth = InjectFlyingPixels(b_clean, s.b.width, s.b.height, &injected);
  ASSERT_GT(injected, 50);
  const ViewCloud b = ToView(s.b, b_depth);
  int64_t flying = 0;
  for (size_t i = 0; i < b.xyz_world.size(); i += 3) {
    flying += s.index.Distance({b.xyz_world[i], b.xyz_world[i + 1], b.xyz_world[i + 2]}) > 0.02;
  }
  ASSERT_GT(flying, 50) << "the injected points must float in free space";
  const ViewCloud a = ToView(s.a, Render(s.index, s.a));

  FusionOptions two_view;  // a single carving view must outweigh a single hit
  two_view.resolution_m = 0.01;
  two_view.prob_miss = 0.2;
  const double tol = two_view.resolution_m * std::sqrt(3.0) / 2 + kQuantum + 1e-6;

  auto b_only = FuseViews({b}, two_view);
  ASSERT_TRUE(b_only.ok()) << b_only.status().ToString();
  const int64_t off_b_only = OffSurface(s.index, *b_only, tol);
  EXPECT_GT(off_b_only, 20) << "without a second view the flying pixels stay";

  auto fused = FuseViews({a, b}, two_view);
  ASSERT_TRUE(fused.ok()) << fused.status().ToString();
  EXPECT_EQ(OffSurface(s.index, *fused, tol), 0);
  EXPECT_GE(fused->per_view[1].points_removed, flying);
  // The real surface survives: most points of each view are kept.
  EXPECT_GT(fused->per_view[0].points_kept, 0.9 * fused->per_view[0].points_inserted);
  EXPECT_GT(fused->per_view[1].points_kept, 0.85 * fused->per_view[1].points_inserted);
  std::printf("flying points %lld of %lld in view B; B alone: %lld off-surface voxels of %lld; "
              "A+B: %lld voxels, %lld points removed\n",
              static_cast<long long>(flying), static_cast<long long>(b.xyz_world.size() / 3),
              static_cast<long long>(off_b_only), static_cast<long long>(b_only->counts.voxels_out),
              static_cast<long long>(fused->counts.voxels_out),
              static_cast<long long>(fused->counts.points_removed));

  // OctoMap's defaults (hit +0.85, miss -0.41 log-odds): one carving view is not enough, three are.
  const FusionOptions defaults_10mm{.resolution_m = 0.01};
  auto one = FuseViews({a, b}, defaults_10mm);
  ASSERT_TRUE(one.ok());
  EXPECT_GT(OffSurface(s.index, *one, tol), 0);
  auto three = FuseViews({a, ToView(s.a2, Render(s.index, s.a2)), ToView(s.a3, Render(s.index, s.a3)), b},
                         defaults_10mm);
  ASSERT_TRUE(three.ok());
  EXPECT_EQ(OffSurface(s.index, *three, tol), 0);
}

TEST(FuseViews, DeterministicSortedAndOrderIndependent) {
  const FlyingScene s;
  const ViewCloud a = ToView(s.a, Render(s.index, s.a));
  const ViewCloud b = ToView(s.b, Render(s.index, s.b));
  const FusionOptions o{.resolution_m = 0.01};
  auto r1 = FuseViews({a, b}, o);
  auto r2 = FuseViews({a, b}, o);
  auto r3 = FuseViews({b, a}, o);
  ASSERT_TRUE(r1.ok() && r2.ok() && r3.ok());
  EXPECT_EQ(r1->xyz_world, r2->xyz_world);
  EXPECT_EQ(r1->rgb, r2->rgb);
  EXPECT_EQ(r1->xyz_world, r3->xyz_world);  // few updates per voxel: no clamping, sums commute
  EXPECT_EQ(r1->rgb, r3->rgb);
  EXPECT_EQ(r1->counts.ToJson(), r3->counts.ToJson());
  ASSERT_GT(r1->counts.voxels_out, 1000);
  EXPECT_EQ(r1->xyz_world.size(), 3 * static_cast<size_t>(r1->counts.voxels_out));
  EXPECT_EQ(r1->rgb.size(), r1->xyz_world.size());
  // Sorted by key = by (x, y, z) of the centres, no duplicates.
  for (size_t i = 3; i < r1->xyz_world.size(); i += 3) {
    const auto prev = std::make_tuple(r1->xyz_world[i - 3], r1->xyz_world[i - 2], r1->xyz_world[i - 1]);
    const auto cur = std::make_tuple(r1->xyz_world[i], r1->xyz_world[i + 1], r1->xyz_world[i + 2]);
    ASSERT_LT(prev, cur) << i / 3;
  }
  // Counts add up.
  const FusionCounts& c = r1->counts;
  EXPECT_EQ(c.points_in, static_cast<int64_t>((a.xyz_world.size() + b.xyz_world.size()) / 3));
  EXPECT_EQ(c.points_inserted, c.points_in - c.points_nonfinite - c.points_out_of_range);
  EXPECT_EQ(c.points_kept + c.points_removed, c.points_inserted);
  EXPECT_EQ(c.points_in, r1->per_view[0].points_in + r1->per_view[1].points_in);
  EXPECT_LE(r1->per_view[0].voxels_out + r1->per_view[1].voxels_out, 2 * c.voxels_out);
  EXPECT_GE(r1->per_view[0].voxels_out + r1->per_view[1].voxels_out, c.voxels_out);
}

// limit_to_points_box only skips free space that cannot matter: the output is identical.
TEST(FuseViews, PointsBoxLimitChangesNothing) {
  const FlyingScene s;
  int injected = 0;
  const ViewCloud b = ToView(s.b, InjectFlyingPixels(Render(s.index, s.b), s.b.width, s.b.height, &injected));
  const ViewCloud a = ToView(s.a, Render(s.index, s.a));
  for (auto [miss, discretize] : {std::pair{0.4, false}, std::pair{0.2, false}, std::pair{0.4, true}}) {
    SCOPED_TRACE(miss);
    FusionOptions on{.resolution_m = 0.01, .prob_miss = miss};
    on.discretize = discretize;
    FusionOptions off = on;
    off.limit_to_points_box = false;
    auto r_on = FuseViews({a, b}, on);
    auto r_off = FuseViews({a, b}, off);
    ASSERT_TRUE(r_on.ok() && r_off.ok());
    EXPECT_EQ(r_on->xyz_world, r_off->xyz_world);
    EXPECT_EQ(r_on->rgb, r_off->rgb);
    EXPECT_EQ(r_on->counts.ToJson(), r_off->counts.ToJson());
  }
}

TEST(FuseViews, ResolutionRespected) {
  const FlyingScene s;
  const ViewCloud a = ToView(s.a, Render(s.index, s.a));
  int64_t previous = 0;
  for (double res : {0.04, 0.02, 0.01, 0.005}) {
    SCOPED_TRACE(res);
    FusionOptions o;
    o.resolution_m = res;
    auto f = FuseViews({a}, o);
    ASSERT_TRUE(f.ok());
    // Centres on the voxel grid: (k + 1/2) res (OctoMap's keys are centred on the origin).
    for (float x : f->xyz_world) {
      const double k = x / res - 0.5;
      ASSERT_NEAR(k, std::round(k), 1e-3) << x;
    }
    // Neighbouring centres at least one voxel apart on some axis.
    for (size_t i = 3; i < f->xyz_world.size(); i += 3) {
      double gap = 0;
      for (int k = 0; k < 3; ++k) gap = std::max(gap, std::abs(double(f->xyz_world[i + k]) - f->xyz_world[i - 3 + k]));
      ASSERT_GE(gap, res * (1 - 1e-4));
    }
    // A surface: the voxel count grows like 1 / res^2 (within a wide margin).
    if (previous > 0 && res >= 0.01) {  // at 5 mm the 6 mm pixel spacing limits the count
      EXPECT_GT(f->counts.voxels_out, 2.5 * previous);
      EXPECT_LT(f->counts.voxels_out, 5.5 * previous);
    }
    previous = f->counts.voxels_out;
    EXPECT_EQ(OffSurface(s.index, *f, res * std::sqrt(3.0) / 2 + kQuantum + 1e-6), 0);
  }
}

TEST(FuseViews, ColourIsTheMeanOfTheVoxelsPoints) {
  ViewCloud v;
  v.origin_world = {0, 0, 1};
  v.xyz_world = {0.0011f, 0.0012f, 0.0013f, 0.0031f, 0.0032f, 0.0033f, 0.2f, 0.2f, 0.2f};
  v.rgb = {10, 20, 30, 20, 40, 61, 255, 0, 7};
  auto f = FuseViews({v}, FusionOptions{});
  ASSERT_TRUE(f.ok()) << f.status().ToString();
  ASSERT_EQ(f->counts.voxels_out, 2);
  EXPECT_EQ(f->counts.points_kept, 3);
  EXPECT_NEAR(f->xyz_world[0], 0.0025, 1e-7);  // voxel [0, 0.005): centre 0.0025
  EXPECT_EQ(std::vector<uint8_t>(f->rgb.begin(), f->rgb.begin() + 3), (std::vector<uint8_t>{15, 30, 46}));
  EXPECT_EQ(std::vector<uint8_t>(f->rgb.begin() + 3, f->rgb.end()), (std::vector<uint8_t>{255, 0, 7}));
  // Without colour.
  v.rgb.clear();
  auto g = FuseViews({v}, FusionOptions{});
  ASSERT_TRUE(g.ok());
  EXPECT_TRUE(g->rgb.empty());
  EXPECT_EQ(g->xyz_world, f->xyz_world);
}

TEST(FuseViews, BadInput) {
  const FusionOptions o;
  ViewCloud good;
  good.origin_world = {0, 0, 1};
  good.xyz_world = {0.1f, 0.1f, 0.1f};
  EXPECT_FALSE(FuseViews({}, o).ok());
  FusionOptions bad_opt;
  bad_opt.resolution_m = -1;
  EXPECT_FALSE(FuseViews({good}, bad_opt).ok());
  ViewCloud v = good;
  v.xyz_world.push_back(1.0f);
  EXPECT_FALSE(FuseViews({v}, o).ok());
  v = good;
  v.rgb = {1, 2};
  EXPECT_FALSE(FuseViews({v}, o).ok());
  v = good;
  v.rgb = {1, 2, 3};
  auto mixed = FuseViews({v, good}, o);
  ASSERT_FALSE(mixed.ok());
  EXPECT_NE(mixed.status().message().find("view 1"), std::string::npos) << mixed.status().message();
  v = good;
  v.origin_world[1] = std::nan("");
  EXPECT_FALSE(FuseViews({v}, o).ok());
  v = good;
  v.origin_world[0] = 1e6;  // OctoMap's range at 5 mm is +-163 m
  EXPECT_FALSE(FuseViews({v}, o).ok());

  // Non-finite and out-of-range points are skipped and counted, not errors.
  v = good;
  const float nan = std::nanf("");
  v.xyz_world.insert(v.xyz_world.end(), {nan, 0, 0, 0, INFINITY, 0, 1e6f, 0, 0});
  auto r = FuseViews({v}, o);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_EQ(r->counts.points_in, 4);
  EXPECT_EQ(r->counts.points_nonfinite, 2);
  EXPECT_EQ(r->counts.points_out_of_range, 1);
  EXPECT_EQ(r->counts.points_inserted, 1);
  EXPECT_EQ(r->counts.voxels_out, 1);

  // An all-invalid view gives an empty cloud with counts (the caller marks the frame invalid).
  v = good;
  v.xyz_world = {nan, nan, nan};
  auto empty = FuseViews({v}, o);
  ASSERT_TRUE(empty.ok());
  EXPECT_EQ(empty->counts.voxels_out, 0);
  EXPECT_EQ(empty->counts.points_nonfinite, 1);
  EXPECT_TRUE(empty->xyz_world.empty());
}

TEST(FuseViews, MaxRangeCutsRays) {
  ViewCloud v;
  v.origin_world = {0, 0, 0};
  v.xyz_world = {0, 0, 0.5f, 0, 0, 2.0f};
  FusionOptions o;
  o.max_range_m = 1.0;
  auto r = FuseViews({v}, o);
  ASSERT_TRUE(r.ok());
  EXPECT_EQ(r->counts.voxels_out, 1);
  EXPECT_EQ(r->counts.points_removed, 1);
  EXPECT_NEAR(r->xyz_world[2], 0.5, 0.005);
}

}  // namespace
}  // namespace lastcot::pointcloud
