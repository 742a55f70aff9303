// Exactness of back-projection on synthetic scenes: meshes (assimp-loaded OBJ/PLY), depth ray cast
// with known cameras and quantised to 1 mm, back-projected with pointcloud::BackProjectToWorld;
// every point must lie on the mesh within one depth quantum along its ray.
#include <algorithm>
#include <cmath>
#include <filesystem>
#include <limits>
#include <random>

#include <gtest/gtest.h>

#include "pipeline/episode.h"
#include "stages/pointcloud/backproject.h"
#include "stages/pointcloud/fps.h"
#include "stages/pointcloud/fusion.h"
#include "stages/pointcloud/synthetic/scene.h"
#include "stages/pointcloud/synthetic/test_util.h"

namespace lastcot::pointcloud::synthetic {
namespace {

using testing::CheckOnSurface;
using testing::Packed;
using testing::RenderAndBackProject;
using testing::View;

constexpr double kQuantum = 0.001;

Mesh Load(const std::string& name) {
  auto m = LoadMesh(MeshPath(name));
  EXPECT_TRUE(m.ok()) << m.status().ToString();
  return m.ok() ? std::move(m).value() : Mesh{};
}

PinholeCamera Camera(int w, int h, double f, const Vec3& eye, const Vec3& target) {
  return {w, h, MakeK(f, f, (w - 1) / 2.0, (h - 1) / 2.0), LookAt(eye, target)};
}

#define EXPECT_ON_SURFACE(check)                                                           \
  do {                                                                                     \
    const auto& _c = (check);                                                              \
    EXPECT_GT(_c.points, 0);                                                               \
    EXPECT_EQ(_c.violations, 0) << "first: " << _c.first_violation;                        \
    EXPECT_EQ(_c.nan_mismatch, 0);                                                         \
  } while (0)

TEST(SyntheticMesh, ShippedFilesMatchGenerators) {
  struct Case {
    std::string file;
    Mesh generated;
  } cases[] = {{"box.ply", MakeBox({0, 0, 0.1}, {0.1, 0.075, 0.1})},
               {"sphere.obj", MakeIcosphere({0, 0, 0}, 0.1, 3)},
               {"table_scene.obj", MakeTableScene()}};
  for (const auto& c : cases) {
    SCOPED_TRACE(c.file);
    const Mesh loaded = Load(c.file);
    ASSERT_EQ(loaded.triangles.size(), c.generated.triangles.size());
    EXPECT_NEAR(loaded.SurfaceArea(), c.generated.SurfaceArea(), 1e-5 * c.generated.SurfaceArea());
    const MeshIndex gen(c.generated);
    for (const auto& v : loaded.vertices) ASSERT_LT(gen.Distance(v), 1e-6);
  }
}

TEST(SyntheticMesh, RoundTripAndErrors) {
  const auto dir = std::filesystem::temp_directory_path() / "lastcot_synthetic_test";
  std::filesystem::create_directories(dir);
  const Mesh box = MakeBox({0.1, 0.2, 0.3}, {0.05, 0.06, 0.07});
  ASSERT_TRUE(WriteObj(box, (dir / "b.obj").string()).ok());
  ASSERT_TRUE(WritePly(box, (dir / "b.ply").string()).ok());
  for (const char* f : {"b.obj", "b.ply"}) {
    auto m = LoadMesh((dir / f).string());
    ASSERT_TRUE(m.ok()) << m.status().ToString();
    EXPECT_EQ(m->triangles.size(), 12u);
    EXPECT_NEAR(m->SurfaceArea(), box.SurfaceArea(), 1e-6);
  }
  auto missing = LoadMesh((dir / "missing.obj").string());
  EXPECT_FALSE(missing.ok());
  EXPECT_NE(missing.status().message().find("missing.obj"), std::string::npos);
  // Box: 8 (0.1 x 0.12 + 0.1 x 0.14 + 0.12 x 0.14) / 4 ... = 2 (wd + wh + dh).
  EXPECT_NEAR(box.SurfaceArea(), 2 * (0.1 * 0.12 + 0.1 * 0.14 + 0.12 * 0.14), 1e-12);
  std::filesystem::remove_all(dir);
}

TEST(SyntheticMesh, DistanceAndIntersect) {
  const MeshIndex box(MakeBox({0, 0, 0}, {1, 1, 1}));
  EXPECT_NEAR(box.Distance({0, 0, 3}), 2.0, 1e-12);
  EXPECT_NEAR(box.Distance({0, 0, 0.5}), 0.5, 1e-12);  // inside: to the nearest face
  EXPECT_NEAR(box.Distance({2, 2, 0}), std::sqrt(2.0), 1e-12);
  auto hit = box.Intersect({0.3, -0.2, 5}, {0, 0, -1});
  ASSERT_TRUE(hit.has_value());
  EXPECT_NEAR(hit->t, 4.0, 1e-12);
  EXPECT_FALSE(box.Intersect({3, 0, 5}, {0, 0, -1}).has_value());
  // Sphere vertices lie on the sphere; samples lie on the mesh.
  const Mesh sphere = MakeIcosphere({1, 2, 3}, 0.5, 2);
  for (const auto& v : sphere.vertices) {
    EXPECT_NEAR(std::hypot(v[0] - 1, v[1] - 2, v[2] - 3), 0.5, 1e-12);
  }
  const MeshIndex si(sphere);
  for (const auto& p : SampleSurface(sphere, 200, 7)) EXPECT_LT(si.Distance(p), 1e-12);
}

// Analytic depth: a camera 0.8 m above the top face of a box looks straight down.
TEST(SyntheticRender, AnalyticDepthAndPixelConvention) {
  const MeshIndex box(MakeBox({0, 0, 0.1}, {0.1, 0.1, 0.1}));
  // Principal point on an integer pixel: the ray of pixel (cx, cy) is the optical axis.
  PinholeCamera cam{64, 48, MakeK(100, 100, 32, 24), LookAt({0, 0, 1.0}, {0, 0, 0}, {0, 1, 0})};
  auto r = RenderDepth(box, cam, {.depth_quantum_m = 0});
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_NEAR(r->exact_depth_m[24 * 64 + 32], 0.8, 1e-12);
  // Plane z = 0.2 seen straight down: depth is 0.8 wherever the box top is hit.
  for (size_t i = 0; i < r->exact_depth_m.size(); ++i) {
    if (r->exact_depth_m[i] > 0) {
      EXPECT_NEAR(r->exact_depth_m[i], 0.8, 1e-12);
    }
  }
  // Top face spans |x| <= 0.1 at 0.8 m: u - 32 in [-12.5, 12.5] -> 25 columns (u = 20..44).
  int cols = 0;
  for (int u = 0; u < 64; ++u) cols += r->exact_depth_m[24 * 64 + u] > 0;
  EXPECT_EQ(cols, 25);
  // With the +0.5 offset the hit columns shift by one: u + 0.5 - 32 in [-12.5, 12.5] -> u = 19..44.
  auto shifted = RenderDepth(box, cam, {.depth_quantum_m = 0, .pixel_offset = 0.5});
  ASSERT_TRUE(shifted.ok());
  EXPECT_GT(shifted->exact_depth_m[24 * 64 + 19], 0);
  EXPECT_EQ(r->exact_depth_m[24 * 64 + 19], 0);
  // Quantisation to 1 mm.
  EXPECT_FLOAT_EQ(QuantiseDepth(0.80049, 0.001), 0.800f);
  EXPECT_FLOAT_EQ(QuantiseDepth(0.80051, 0.001), 0.801f);
  EXPECT_EQ(QuantiseDepth(0.0, 0.001), 0.0f);
  // Errors.
  PinholeCamera bad = cam;
  bad.K = {0, 0, 0, 0, 0, 0, 0, 0, 1};
  EXPECT_FALSE(RenderDepth(box, bad, {}).ok());
  bad = cam;
  bad.width = 0;
  EXPECT_FALSE(RenderDepth(box, bad, {}).ok());
}

// Every back-projected point of every scene lies on the surface within one quantum along its ray.
TEST(SyntheticExactness, SingleViewsOnSurface) {
  struct Case {
    std::string mesh;
    Vec3 eye, target;
    int w, h;
    double f;
  } cases[] = {
      {"box.ply", {0.5, -0.4, 0.45}, {0, 0, 0.1}, 64, 48, 60},
      {"box.ply", {0.0, 0.0, 0.6}, {0.02, 0.01, 0.0}, 160, 120, 140},
      {"sphere.obj", {0.35, 0.25, 0.2}, {0, 0, 0}, 160, 120, 150},
      {"table_scene.obj", {1.2, -0.9, 1.4}, {0, 0, 0.75}, 160, 120, 120},
      {"table_scene.obj", {-0.3, 0.9, 1.1}, {0.1, -0.1, 0.8}, 128, 128, 110},
  };
  for (const auto& c : cases) {
    SCOPED_TRACE(c.mesh);
    const MeshIndex index(Load(c.mesh));
    const View v = RenderAndBackProject(index, Camera(c.w, c.h, c.f, c.eye, c.target));
    const auto check = CheckOnSurface(index, v, kQuantum);
    EXPECT_ON_SURFACE(check);
    EXPECT_GT(check.points, c.w * c.h / 10);
    EXPECT_LE(check.max_ratio, 0.5 + 1e-3);  // rounding to the nearest quantum: half of one
  }
}

// The check would catch the common pixel-centre mismatch (+0.5 px) and a wrong pose.
TEST(SyntheticExactness, ConventionMismatchIsCaught) {
  const MeshIndex index(Load("table_scene.obj"));
  const PinholeCamera cam = Camera(160, 120, 120, {1.2, -0.9, 1.4}, {0, 0, 0.75});
  const View centred = RenderAndBackProject(index, cam, {.pixel_offset = 0.5});
  const auto check = CheckOnSurface(index, centred, kQuantum);
  EXPECT_GT(check.violations, check.points / 50) << "a +0.5 px shift must put points off the mesh";
}

// RLBench-style K with negative focal lengths: the camera still looks along +z, the image turns
// 180 degrees. With cx = (W - 1) / 2, pixel (u, v) of the -f image is pixel (W-1-u, H-1-v) of +f.
TEST(SyntheticExactness, NegativeFocalLength) {
  const MeshIndex index(Load("table_scene.obj"));
  const int w = 128, h = 96;
  const double f = 110;
  const Mat4 pose = LookAt({1.0, 0.8, 1.5}, {0, 0, 0.75});
  const PinholeCamera neg{w, h, MakeK(-f, -f, (w - 1) / 2.0, (h - 1) / 2.0), pose};
  const PinholeCamera pos{w, h, MakeK(f, f, (w - 1) / 2.0, (h - 1) / 2.0), pose};
  const View vn = RenderAndBackProject(index, neg);
  const View vp = RenderAndBackProject(index, pos);
  EXPECT_ON_SURFACE(CheckOnSurface(index, vn, kQuantum));
  EXPECT_ON_SURFACE(CheckOnSurface(index, vp, kQuantum));
  int64_t compared = 0;
  for (int v = 0; v < h; ++v) {
    for (int u = 0; u < w; ++u) {
      const size_t i = static_cast<size_t>(v) * w + u;
      const size_t j = static_cast<size_t>(h - 1 - v) * w + (w - 1 - u);
      ASSERT_NEAR(vn.rendered.exact_depth_m[i], vp.rendered.exact_depth_m[j], 1e-9) << u << "," << v;
      if (vn.rendered.depth_m[i] > 0 && vn.rendered.depth_m[i] == vp.rendered.depth_m[j]) {
        for (int k = 0; k < 3; ++k) ASSERT_NEAR(vn.xyz[3 * i + k], vp.xyz[3 * j + k], 1e-9);
        ++compared;
      }
    }
  }
  EXPECT_GT(compared, w * h / 2);
  // Back-projecting the -f depth with +f (sign dropped) is wrong and must be caught.
  auto wrong = BackProjectToWorld(vn.rendered.depth_m.data(), w, h, pos.K, pose);
  ASSERT_TRUE(wrong.ok());
  const auto check = CheckOnSurface(index, vn, kQuantum, &wrong.value());
  EXPECT_GT(check.violations, check.points / 10);
}

// Two cameras on opposite sides of a sphere and a box: each view's points lie on the surface,
// and only their union covers both sides.
TEST(SyntheticExactness, TwoFusedCameras) {
  Mesh scene = MakeIcosphere({0, 0, 0.1}, 0.1, 3);
  Append(&scene, MakeBox({0, 0.25, 0.05}, {0.05, 0.05, 0.05}));
  const MeshIndex index(scene);
  const View a = RenderAndBackProject(index, Camera(160, 120, 150, {0.6, 0.1, 0.35}, {0, 0.1, 0.08}));
  const View b = RenderAndBackProject(index, Camera(160, 120, 150, {-0.6, 0.1, 0.35}, {0, 0.1, 0.08}));
  EXPECT_ON_SURFACE(CheckOnSurface(index, a, kQuantum));
  EXPECT_ON_SURFACE(CheckOnSurface(index, b, kQuantum));

  const std::vector<double> pa = Packed(a.xyz), pb = Packed(b.xyz);
  std::vector<double> uni = pa;
  uni.insert(uni.end(), pb.begin(), pb.end());
  auto nearest = [](const std::vector<double>& pts, const Vec3& q) {
    double best = std::numeric_limits<double>::infinity();
    for (size_t i = 0; i < pts.size(); i += 3) {
      best = std::min(best, std::hypot(pts[i] - q[0], pts[i + 1] - q[1], pts[i + 2] - q[2]));
    }
    return best;
  };
  // Sphere samples whose outward normal points clearly towards +x (seen by a) or -x (seen by b).
  const auto samples = SampleSurface(MakeIcosphere({0, 0, 0.1}, 0.1, 3), 1500, 11);
  int plus = 0, minus = 0, plus_by_union = 0, minus_by_union = 0, plus_by_b = 0, minus_by_a = 0;
  const double reach = 0.01;  // > pixel footprint (4 mm at 0.6 m) / cos 60 deg
  for (const auto& s : samples) {
    const double nx = s[0] / 0.1, nz = (s[2] - 0.1) / 0.1;
    if (nz < -0.3) continue;  // underside: below both cameras' view
    if (nx > 0.5) {
      ++plus;
      plus_by_union += nearest(uni, s) < reach;
      plus_by_b += nearest(pb, s) < reach;
    } else if (nx < -0.5) {
      ++minus;
      minus_by_union += nearest(uni, s) < reach;
      minus_by_a += nearest(pa, s) < reach;
    }
  }
  ASSERT_GT(plus, 100);
  ASSERT_GT(minus, 100);
  EXPECT_GE(plus_by_union, 0.99 * plus);
  EXPECT_GE(minus_by_union, 0.99 * minus);
  EXPECT_EQ(plus_by_b, 0);   // the far side of each view is the other view's
  EXPECT_EQ(minus_by_a, 0);

  // The same two views fused through OctoMap: every occupied voxel centre is on the surface within
  // half a voxel diagonal (+ one quantum), and both sides survive.
  FusionOptions fo;
  fo.resolution_m = 0.005;
  auto to_view = [](const View& v) {
    ViewCloud c;
    const Vec3 o = testing::Origin(v.camera.world_from_camera);
    c.origin_world = {o[0], o[1], o[2]};
    for (double x : Packed(v.xyz)) c.xyz_world.push_back(static_cast<float>(x));
    return c;
  };
  auto fused = FuseViews({to_view(a), to_view(b)}, fo);
  ASSERT_TRUE(fused.ok()) << fused.status().ToString();
  const double tol = fo.resolution_m * std::sqrt(3.0) / 2 + kQuantum + 1e-6;
  int front = 0, back = 0;
  for (size_t i = 0; i < fused->xyz_world.size(); i += 3) {
    const Vec3 p{fused->xyz_world[i], fused->xyz_world[i + 1], fused->xyz_world[i + 2]};
    ASSERT_LE(index.Distance(p), tol) << p[0] << " " << p[1] << " " << p[2];
    front += p[0] > 0.05;
    back += p[0] < -0.05;
  }
  EXPECT_GT(front, 100);
  EXPECT_GT(back, 100);
  EXPECT_GT(fused->counts.points_kept, 0.95 * fused->counts.points_inserted);
}

// A camera moving through 4 poses with per-step intrinsics and extrinsics in a CameraStream: each
// step back-projects onto the surface with its own parameters, and not with another step's.
TEST(SyntheticExactness, MovingCamera) {
  const MeshIndex index(Load("table_scene.obj"));
  CameraStream cam;
  cam.name = "wrist";
  cam.depth_width = 96;
  cam.depth_height = 72;
  const int steps = 4;
  for (int s = 0; s < steps; ++s) {
    const double a = 0.4 + 0.5 * s;
    const Vec3 eye{1.1 * std::cos(a), 1.1 * std::sin(a), 1.2 + 0.1 * s};
    const double f = 80 + 5 * s;  // zoom changes too
    cam.intrinsics.push_back(MakeK(f, f * 1.01, 47.5 + s, 35.5 - s));
    cam.world_from_camera.push_back(LookAt(eye, {0.05 * s, 0, 0.75}));
    auto r = RenderDepth(index, {cam.depth_width, cam.depth_height, cam.intrinsics[s], cam.world_from_camera[s]},
                         {.depth_quantum_m = kQuantum});
    ASSERT_TRUE(r.ok());
    cam.depth_m.push_back(r->depth_m);
  }
  for (int s = 0; s < steps; ++s) {
    SCOPED_TRACE("step " + std::to_string(s));
    View v;
    v.camera = {cam.depth_width, cam.depth_height, cam.intrinsics[s], cam.world_from_camera[s]};
    v.rendered.depth_m = cam.depth_m[s];
    auto xyz = BackProjectToWorld(cam.depth_m[s].data(), cam.depth_width, cam.depth_height,
                                  cam.intrinsics[s], cam.world_from_camera[s]);
    ASSERT_TRUE(xyz.ok()) << xyz.status().ToString();
    v.xyz = std::move(xyz).value();
    EXPECT_ON_SURFACE(CheckOnSurface(index, v, kQuantum));
    // The previous step's pose with this step's depth: off the surface.
    const int o = (s + steps - 1) % steps;
    auto stale = BackProjectToWorld(cam.depth_m[s].data(), cam.depth_width, cam.depth_height,
                                    cam.intrinsics[s], cam.world_from_camera[o]);
    ASSERT_TRUE(stale.ok());
    const auto check = CheckOnSurface(index, v, kQuantum, &stale.value());
    EXPECT_GT(check.violations, check.points / 10);
  }
}

// FPS coverage: the largest distance from a surface sample to its nearest chosen point is smaller
// for FarthestPointSample(1024) than for random subsets of the same size.
TEST(SyntheticExactness, FpsCoverageBeatsRandom) {
  const MeshIndex index(Load("table_scene.obj"));
  const Vec3 eye{1.0, -0.7, 1.5}, target{0, 0, 0.78};
  const View v = RenderAndBackProject(index, Camera(160, 120, 200, eye, target));
  // Crop to the table top and what stands on it (the stage's crop step).
  std::vector<double> pts;
  for (double x : Packed(v.xyz)) pts.push_back(x);
  std::vector<double> cropped;
  for (size_t i = 0; i < pts.size(); i += 3) {
    if (pts[i + 2] > 0.7 && std::abs(pts[i]) < 0.55 && std::abs(pts[i + 1]) < 0.45) {
      cropped.insert(cropped.end(), {pts[i], pts[i + 1], pts[i + 2]});
    }
  }
  const int64_t n = static_cast<int64_t>(cropped.size() / 3);
  ASSERT_GT(n, 5000);
  const int64_t k = 1024;
  const std::vector<int64_t> fps = FarthestPointSample(cropped.data(), n, k);
  ASSERT_EQ(static_cast<int64_t>(fps.size()), k);
  EXPECT_EQ(fps[0], 0);
  std::vector<int64_t> sorted = fps;
  std::sort(sorted.begin(), sorted.end());
  EXPECT_EQ(std::unique(sorted.begin(), sorted.end()), sorted.end());

  // Surface samples: a 4x denser render of the same view, cropped the same way.
  const View dense = RenderAndBackProject(index, Camera(320, 240, 400, eye, target));
  std::vector<Vec3> samples;
  for (size_t i = 0; i < dense.xyz.size(); i += 3 * 7) {  // every 7th pixel: ~11k samples
    const double* p = &dense.xyz[i];
    if (std::isfinite(p[0]) && p[2] > 0.7 && std::abs(p[0]) < 0.55 && std::abs(p[1]) < 0.45) {
      samples.push_back({p[0], p[1], p[2]});
    }
  }
  auto coverage = [&](const std::vector<int64_t>& chosen) {
    double worst = 0;
    for (const auto& s : samples) {
      double best = std::numeric_limits<double>::infinity();
      for (int64_t c : chosen) {
        const double* q = &cropped[3 * c];
        const double dx = q[0] - s[0], dy = q[1] - s[1], dz = q[2] - s[2];
        best = std::min(best, dx * dx + dy * dy + dz * dz);
      }
      worst = std::max(worst, best);
    }
    return std::sqrt(worst);
  };
  const double fps_cov = coverage(fps);
  const double fps_cov_input = CoverageRadius(cropped.data(), n, fps);
  double best_random = std::numeric_limits<double>::infinity(), best_random_input = best_random;
  for (uint64_t seed = 1; seed <= 5; ++seed) {
    std::vector<int64_t> idx(n);
    for (int64_t i = 0; i < n; ++i) idx[i] = i;
    std::mt19937_64 rng(seed);
    std::shuffle(idx.begin(), idx.end(), rng);
    idx.resize(k);
    best_random = std::min(best_random, coverage(idx));
    best_random_input = std::min(best_random_input, CoverageRadius(cropped.data(), n, idx));
  }
  RecordProperty("fps_coverage_m", std::to_string(fps_cov));
  RecordProperty("random_coverage_m", std::to_string(best_random));
  std::printf("coverage over %zu surface samples: FPS %.4f m, best of 5 random %.4f m; over the %lld "
              "input points: FPS %.4f m, random %.4f m\n",
              samples.size(), fps_cov, best_random, static_cast<long long>(n), fps_cov_input,
              best_random_input);
  EXPECT_LT(fps_cov, best_random);
  EXPECT_LT(fps_cov_input, best_random_input);
  EXPECT_LT(fps_cov, 0.75 * best_random);  // not marginally: FPS is a 2-approximation
}

}  // namespace
}  // namespace lastcot::pointcloud::synthetic
