// The stage's algorithms on small synthetic episodes: options, cleaning counts, colour (registered
// and projected), resize, sampling and padding, normalisation, bad input, fusion.
#include <gtest/gtest.h>

#include <cmath>
#include <functional>
#include <limits>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include "stages/pointcloud/inspect.h"
#include "stages/pointcloud/options.h"
#include "stages/pointcloud/pointcloud.h"

namespace lastcot::pointcloud {
namespace {

constexpr double kF = 50;  // focal length of the test cameras, pixels

Mat4 Translation(double x, double y, double z) {
  return {1, 0, 0, x, 0, 1, 0, y, 0, 0, 1, z, 0, 0, 0, 1};
}

// A distinctive colour per pixel, so a colour identifies the pixel it came from.
cv::Vec3b RgbAt(int u, int v) {
  return cv::Vec3b(static_cast<uint8_t>(u * 7 % 256), static_cast<uint8_t>(v * 11 % 256),
                   static_cast<uint8_t>((u + 3 * v) % 256));
}

std::string PngOf(int w, int h, const std::function<cv::Vec3b(int, int)>& rgb) {
  cv::Mat bgr(h, w, CV_8UC3);
  for (int v = 0; v < h; ++v) {
    for (int u = 0; u < w; ++u) {
      const cv::Vec3b c = rgb(u, v);
      bgr.at<cv::Vec3b>(v, u) = cv::Vec3b(c[2], c[1], c[0]);
    }
  }
  std::vector<uchar> out;
  cv::imencode(".png", bgr, out);
  return std::string(out.begin(), out.end());
}

// One camera "front", w x h, identity rotation at `pose`, depth from `depth(u, v, step)`.
CameraStream MakeCamera(const std::string& name, int w, int h, int steps,
                        const std::function<float(int, int, int)>& depth,
                        const Mat4& pose = Translation(0, 0, 0)) {
  CameraStream c;
  c.name = name;
  c.rgb_encoding = "png";
  c.width = w;
  c.height = h;
  c.depth_width = w;
  c.depth_height = h;
  for (int t = 0; t < steps; ++t) {
    std::vector<float> d(static_cast<size_t>(w) * h);
    for (int v = 0; v < h; ++v) {
      for (int u = 0; u < w; ++u) d[v * w + u] = depth(u, v, t);
    }
    c.depth_m.push_back(std::move(d));
    c.rgb.push_back(PngOf(w, h, RgbAt));
    c.intrinsics.push_back({kF, 0, w / 2.0, 0, kF, h / 2.0, 0, 0, 1});
    c.world_from_camera.push_back(pose);
  }
  return c;
}

Episode MakeEpisode(std::vector<CameraStream> cams, int steps) {
  Episode ep;
  ep.id = "test/episode0";
  for (int t = 0; t < steps; ++t) ep.timestamps_s.push_back(t);
  ep.cameras = std::move(cams);
  return ep;
}

Options NoCrop() {
  Options o;
  o.crop.reset();
  return o;
}

Result<FrameCloud> Build(const Episode& ep, int64_t step, const Options& o) {
  auto cams = ResolveCameras(ep, o);
  if (!cams.ok()) return cams.status();
  return BuildFrame(ep, *cams, step, o);
}

int64_t Removed(const FrameCounts& c) {
  return c.nonfinite + c.no_depth + c.near_far + c.crop + c.fusion + c.outliers + c.voxel +
         c.cleaned;
}

// ---- options ----

TEST(Options, DefaultsAreValidAndRoundTrip) {
  Options o;
  EXPECT_TRUE(o.Validate().ok());
  EXPECT_EQ(o.cameras, std::vector<std::string>{"front"});
  EXPECT_EQ(o.num_points, 1024);
  EXPECT_EQ(o.padding, Padding::kRepeat);
  ASSERT_TRUE(o.crop.has_value());
  EXPECT_EQ(o.crop->min, (std::array<double, 3>{-0.3, -0.5, 0.6}));
  EXPECT_EQ(o.crop->max, (std::array<double, 3>{0.7, 0.5, 1.6}));
  EXPECT_EQ(o.outliers.method, OutlierMethod::kNone);
  EXPECT_EQ(o.voxel_size, 0.0);
  auto back = Options::FromJson(o.ToJson());
  ASSERT_TRUE(back.ok()) << back.status().ToString();
  EXPECT_EQ(back->ToJson(), o.ToJson());
  auto empty = Options::FromJson(Json::object());
  ASSERT_TRUE(empty.ok());
  EXPECT_EQ(empty->ToJson(), o.ToJson());
}

TEST(Options, Last0RecipeIsExpressible) {
  auto o = Options::FromJson(Json::parse(R"({
      "cameras": ["front"],
      "crop": {"min": [-1.5, -1.5, 0.76], "max": [1.5, 1.5, 3.0], "bounds": "open"},
      "num_points": 1024, "padding": "zeros"})"));
  ASSERT_TRUE(o.ok()) << o.status().ToString();
  EXPECT_EQ(o->crop->bounds, CropBounds::kOpen);
  EXPECT_EQ(o->padding, Padding::kZeros);
  // Strict inequalities, as LIFT3D's `p > min_bound` / `p < max_bound`.
  EXPECT_FALSE(o->crop->Contains(0, 0, 0.76));
  EXPECT_TRUE(o->crop->Contains(0, 0, 0.7600001));
  EXPECT_FALSE(o->crop->Contains(1.5, 0, 1));
  CropBox closed = *o->crop;
  closed.bounds = CropBounds::kClosed;
  EXPECT_TRUE(closed.Contains(0, 0, 0.76));
}

TEST(Options, UnknownKeysAndBadValuesAreNamed) {
  auto expect_error = [](const char* json, const std::string& needle) {
    auto o = Options::FromJson(Json::parse(json));
    ASSERT_FALSE(o.ok()) << json;
    EXPECT_NE(o.status().message().find(needle), std::string::npos)
        << o.status().message() << " lacks " << needle;
  };
  expect_error(R"({"num_point": 5})", "num_point");
  expect_error(R"({"crop": {"min": [0, 0, 0], "max": [1, 1, 1], "open": true}})", "open");
  expect_error(R"({"outliers": {"method": "median"}})", "median");
  expect_error(R"({"outliers": {"k": 3}})", "k");
  expect_error(R"({"inspect": {"format": "ply"}})", "format");
  expect_error(R"({"octomap": {"resolution": 0.01}})", "resolution");
  expect_error(R"({"crop": {"min": [0, 0], "max": [1, 1, 1]}})", "pointcloud.crop.min");
  expect_error(R"({"crop": {"min": [0, 0, 2], "max": [1, 1, 1]}})", "axis z");
  expect_error(R"({"num_points": 0})", "num_points");
  expect_error(R"({"cameras": []})", "cameras");
  expect_error(R"({"cameras": ["front", "front"]})", "twice");
  expect_error(R"({"depth_min": 2, "depth_max": 1})", "depth_max");
  expect_error(R"({"resize": {"width": 64}})", "height");
  expect_error(R"({"voxel_size": -1})", "voxel_size");
  expect_error(R"({"padding": "edge"})", "edge");
  expect_error(R"({"frames": "some"})", "frames");
}

TEST(Options, CropNullDisablesTheCrop) {
  auto o = Options::FromJson(Json::parse(R"({"crop": null, "cameras": "wrist"})"));
  ASSERT_TRUE(o.ok());
  EXPECT_FALSE(o->crop.has_value());
  EXPECT_EQ(o->cameras, std::vector<std::string>{"wrist"});
  EXPECT_TRUE(o->ToJson()["crop"].is_null());
}

// ---- frames ----

TEST(BuildFrame, PlaneGivesExactCountsColoursAndSample) {
  const int w = 40, h = 30;
  Episode ep = MakeEpisode({MakeCamera("front", w, h, 2, [](int, int, int) { return 1.0f; })}, 2);
  Options o = NoCrop();
  o.num_points = 64;
  auto f = Build(ep, 1, o);
  ASSERT_TRUE(f.ok()) << f.status().ToString();
  EXPECT_TRUE(f->valid);
  EXPECT_EQ(f->step, 1);
  EXPECT_EQ(f->counts.pixels, w * h);
  EXPECT_EQ(f->counts.cleaned, w * h);
  EXPECT_EQ(Removed(f->counts), f->counts.pixels);
  const SampledCloud& s = f->sample;
  ASSERT_EQ(s.xyz.size(), 64u * 3);
  EXPECT_EQ(s.num_valid, 64);
  EXPECT_EQ(s.fps_start, 0);
  EXPECT_EQ(std::count(s.mask.begin(), s.mask.end(), 1), 64);
  // First point: pixel (0, 0) at depth 1.
  EXPECT_FLOAT_EQ(s.xyz[0], static_cast<float>((0 - w / 2.0) / kF));
  EXPECT_FLOAT_EQ(s.xyz[1], static_cast<float>((0 - h / 2.0) / kF));
  for (int i = 0; i < 64; ++i) {
    const double z = s.xyz[3 * i + 2];
    EXPECT_FLOAT_EQ(z, 1.0f);
    const int u = static_cast<int>(std::lround(s.xyz[3 * i] * kF / z + w / 2.0));
    const int v = static_cast<int>(std::lround(s.xyz[3 * i + 1] * kF / z + h / 2.0));
    const cv::Vec3b c = RgbAt(u, v);
    EXPECT_EQ(s.rgb[3 * i], c[0]);
    EXPECT_EQ(s.rgb[3 * i + 1], c[1]);
    EXPECT_EQ(s.rgb[3 * i + 2], c[2]);
  }
}

TEST(BuildFrame, NonFiniteDepthIsCountedAndWarned) {
  const float nan = std::numeric_limits<float>::quiet_NaN();
  const float inf = std::numeric_limits<float>::infinity();
  Episode ep = MakeEpisode({MakeCamera("front", 10, 10, 1,
                                       [&](int u, int v, int) {
                                         return u == 0 ? nan : (u == 1 && v < 3 ? inf : 1.0f);
                                       })},
                           1);
  auto f = Build(ep, 0, NoCrop());
  ASSERT_TRUE(f.ok()) << f.status().ToString();
  EXPECT_TRUE(f->valid);
  EXPECT_EQ(f->counts.nonfinite, 13);
  EXPECT_EQ(f->counts.cleaned, 87);
  ASSERT_EQ(f->warnings.size(), 1u);
  EXPECT_NE(f->warnings[0].find("13 of 100 depth values are NaN or inf"), std::string::npos)
      << f->warnings[0];
}

TEST(BuildFrame, AllZeroDepthIsAnInvalidFrameNotZeros) {
  Episode ep = MakeEpisode({MakeCamera("front", 8, 8, 1, [](int, int, int) { return 0.0f; })}, 1);
  auto f = Build(ep, 0, NoCrop());
  ASSERT_TRUE(f.ok()) << f.status().ToString();
  EXPECT_FALSE(f->valid);
  EXPECT_EQ(f->reason, "no valid depth (every pixel is zero, NaN or inf)");
  EXPECT_EQ(f->counts.no_depth, 64);
  EXPECT_TRUE(f->sample.xyz.empty());
}

TEST(BuildFrame, CropLeavingNothingIsAnInvalidFrame) {
  Episode ep = MakeEpisode({MakeCamera("front", 8, 8, 1, [](int, int, int) { return 5.0f; })}, 1);
  Options o;  // PerAct's bounds: z in [0.6, 1.6]; the plane is at z = 5
  auto f = Build(ep, 0, o);
  ASSERT_TRUE(f.ok()) << f.status().ToString();
  EXPECT_FALSE(f->valid);
  EXPECT_EQ(f->reason, "crop removed every point");
  EXPECT_EQ(f->counts.crop, 64);
}

TEST(BuildFrame, NearFarClipAndCropCounts) {
  // Depth = 0.5 + 0.1 u over 10 columns: 0.5 .. 1.4.
  Episode ep = MakeEpisode(
      {MakeCamera("front", 10, 4, 1, [](int u, int, int) { return 0.5f + 0.1f * u; })}, 1);
  Options o = NoCrop();
  o.depth_min = 0.7;   // removes u = 0, 1 (0.5, 0.6; 0.7 may round either way in float)
  o.depth_max = 1.25;  // removes u = 8, 9
  auto f = Build(ep, 0, o);
  ASSERT_TRUE(f.ok());
  EXPECT_GE(f->counts.near_far, 16);
  EXPECT_LE(f->counts.near_far, 20);
  o.depth_min = 0;
  o.depth_max.reset();
  o.crop = CropBox{{-10, -10, 0}, {10, 10, 1.0}, CropBounds::kClosed};
  f = Build(ep, 0, o);
  ASSERT_TRUE(f.ok());
  EXPECT_EQ(f->counts.crop, 4 * 4);  // z = 1.1 .. 1.4
  EXPECT_EQ(Removed(f->counts), 40);
}

TEST(BuildFrame, MissingParametersFailNamingStepAndCamera) {
  Episode ep = MakeEpisode({MakeCamera("front", 8, 8, 4, [](int, int, int) { return 1.0f; })}, 4);
  ep.cameras[0].intrinsics.clear();
  auto f = Build(ep, 3, NoCrop());
  ASSERT_FALSE(f.ok());
  const std::string m = f.status().message();
  EXPECT_NE(m.find("step 3"), std::string::npos) << m;
  EXPECT_NE(m.find("camera front"), std::string::npos) << m;
  EXPECT_NE(m.find("intrinsics"), std::string::npos) << m;

  Episode no_depth = MakeEpisode({MakeCamera("front", 8, 8, 1, [](int, int, int) { return 1.f; })}, 1);
  no_depth.cameras[0].depth_m.clear();
  f = Build(no_depth, 0, NoCrop());
  ASSERT_FALSE(f.ok());
  EXPECT_NE(f.status().message().find("no depth"), std::string::npos) << f.status().message();

  Options wrist = NoCrop();
  wrist.cameras = {"wrist"};
  f = Build(ep, 0, wrist);
  ASSERT_FALSE(f.ok());
  EXPECT_NE(f.status().message().find("camera 'wrist' is not in the episode (it has: front)"),
            std::string::npos)
      << f.status().message();
}

TEST(BuildFrame, NonRigidExtrinsicFailsNamingStepAndCamera) {
  Episode ep = MakeEpisode({MakeCamera("front", 8, 8, 3, [](int, int, int) { return 1.0f; })}, 3);
  ep.cameras[0].world_from_camera[2][0] = 1.5;  // a scale in x
  EXPECT_TRUE(Build(ep, 1, NoCrop()).ok());
  auto f = Build(ep, 2, NoCrop());
  ASSERT_FALSE(f.ok());
  const std::string m = f.status().message();
  EXPECT_NE(m.find("step 2: camera front: world_from_camera"), std::string::npos) << m;
  EXPECT_NE(m.find("not a rigid transform"), std::string::npos) << m;
}

TEST(BuildFrame, ColourOfAnotherSizeWithoutRegistrationIsAnError) {
  Episode ep = MakeEpisode({MakeCamera("front", 8, 8, 1, [](int, int, int) { return 1.0f; })}, 1);
  ep.cameras[0].rgb[0] = PngOf(16, 8, RgbAt);
  auto f = Build(ep, 0, NoCrop());
  ASSERT_FALSE(f.ok());
  EXPECT_NE(f.status().message().find("no registration data"), std::string::npos)
      << f.status().message();
  // Declared sizes are enough: an error even when the crop leaves no point to colour.
  ep.cameras[0].width = 16;
  Options far_crop;
  far_crop.crop = CropBox{{5, 5, 5}, {6, 6, 6}, CropBounds::kClosed};
  f = Build(ep, 0, far_crop);
  ASSERT_FALSE(f.ok());
  EXPECT_NE(f.status().message().find("depth is 8x8 but colour is 16x8"), std::string::npos)
      << f.status().message();
}

TEST(BuildFrame, UnregisteredColourIsProjectedIntoTheColourCamera) {
  // Depth camera 20 x 20 looking at a plane at z = 1; the colour camera is 0.1 m to the +x side
  // with a longer focal length and its own resolution, so some points fall outside it.
  const int w = 20, h = 20, cw = 24, ch = 18;
  Episode ep = MakeEpisode({MakeCamera("front", w, h, 1, [](int, int, int) { return 1.0f; })}, 1);
  CameraStream& c = ep.cameras[0];
  const Mat3 Kc = {60, 0, 12, 0, 60, 9, 0, 0, 1};
  c.rgb[0] = PngOf(cw, ch, RgbAt);
  c.width = cw;
  c.height = ch;
  c.color_intrinsics = {Kc};
  c.color_from_depth = {Translation(-0.1, 0, 0)};  // colour camera centre at x = +0.1
  auto f = Build(ep, 0, NoCrop());
  ASSERT_TRUE(f.ok()) << f.status().ToString();
  int64_t outside = 0;
  for (int64_t i = 0; i < f->cleaned.size(); ++i) {
    const double* p = &f->cleaned.xyz[3 * i];
    const double x = p[0] - 0.1, y = p[1], z = p[2];
    const int u = static_cast<int>(std::floor(60 * x / z + 12 + 0.5));
    const int v = static_cast<int>(std::floor(60 * y / z + 9 + 0.5));
    const uint8_t* rgb = &f->cleaned.rgb[3 * i];
    if (u < 0 || v < 0 || u >= cw || v >= ch) {
      ++outside;
      EXPECT_EQ(rgb[0] + rgb[1] + rgb[2], 0);
      continue;
    }
    const cv::Vec3b e = RgbAt(u, v);
    EXPECT_TRUE(rgb[0] == e[0] && rgb[1] == e[1] && rgb[2] == e[2]) << "point " << i;
  }
  EXPECT_GT(outside, 0);
  EXPECT_EQ(f->counts.color_outside, outside);
  EXPECT_FALSE(f->warnings.empty());
  // A non-rigid color_from_depth is an error.
  c.color_from_depth[0][5] = 2;
  EXPECT_FALSE(Build(ep, 0, NoCrop()).ok());
}

TEST(BuildFrame, NoColourStreamGivesColourZeroCounted) {
  Episode ep = MakeEpisode({MakeCamera("front", 6, 6, 1, [](int, int, int) { return 1.0f; })}, 1);
  ep.cameras[0].rgb.clear();
  auto f = Build(ep, 0, NoCrop());
  ASSERT_TRUE(f.ok()) << f.status().ToString();
  EXPECT_EQ(f->counts.color_missing, 36);
  EXPECT_FALSE(f->warnings.empty());
}

TEST(BuildFrame, ResizeIsNearestNeighbourWithScaledIntrinsics) {
  // A bumpy surface: every pixel a different depth. Halving the resolution must give exactly the
  // points of the even pixels of the full-resolution cloud (INTER_NEAREST takes pixel 2 u').
  const int w = 32, h = 24;
  auto depth = [](int u, int v, int) { return 1.0f + 0.01f * u + 0.003f * v * v; };
  Episode ep = MakeEpisode({MakeCamera("front", w, h, 1, depth)}, 1);
  Options full = NoCrop();
  full.num_points = w * h;
  Options half = full;
  half.resize = Options::Size{w / 2, h / 2};
  auto a = Build(ep, 0, full);
  auto b = Build(ep, 0, half);
  ASSERT_TRUE(a.ok() && b.ok());
  ASSERT_EQ(b->cleaned.size(), (w / 2) * (h / 2));
  EXPECT_EQ(b->counts.pixels, (w / 2) * (h / 2));
  double worst = 0;
  bool colours_equal = true;
  for (int v = 0; v < h / 2; ++v) {
    for (int u = 0; u < w / 2; ++u) {
      const int64_t i = v * (w / 2) + u, j = (2 * v) * w + 2 * u;
      for (int c = 0; c < 3; ++c) {
        worst = std::max(worst, std::abs(b->cleaned.xyz[3 * i + c] - a->cleaned.xyz[3 * j + c]));
        colours_equal &= b->cleaned.rgb[3 * i + c] == a->cleaned.rgb[3 * j + c];
      }
    }
  }
  EXPECT_LE(worst, 1e-12);
  EXPECT_TRUE(colours_equal);
}

TEST(SampleCloud, PaddingByRepetitionOrZerosWithMask) {
  Episode ep = MakeEpisode({MakeCamera("front", 3, 2, 1, [](int u, int, int) { return 1.0f + u; })}, 1);
  Options o = NoCrop();
  o.num_points = 16;
  auto f = Build(ep, 0, o);
  ASSERT_TRUE(f.ok());
  const SampledCloud& r = f->sample;
  EXPECT_EQ(r.num_valid, 6);
  for (int i = 0; i < 16; ++i) {
    EXPECT_EQ(r.mask[i], i < 6 ? 1 : 0);
    for (int c = 0; c < 3; ++c) {
      EXPECT_EQ(r.xyz[3 * i + c], static_cast<float>(f->cleaned.xyz[3 * (i % 6) + c]));
      EXPECT_EQ(r.rgb[3 * i + c], f->cleaned.rgb[3 * (i % 6) + c]);
    }
  }
  o.padding = Padding::kZeros;
  const SampledCloud z = SampleCloud(f->cleaned, o);
  EXPECT_EQ(z.num_valid, 6);
  for (int i = 6; i < 16; ++i) {
    EXPECT_EQ(z.mask[i], 0);
    for (int c = 0; c < 3; ++c) {
      EXPECT_EQ(z.xyz[3 * i + c], 0.0f);
      EXPECT_EQ(z.rgb[3 * i + c], 0);
    }
  }
  for (int i = 0; i < 6 * 3; ++i) EXPECT_EQ(z.xyz[i], r.xyz[i]);
}

TEST(SampleCloud, NormalisedCopyIsCentredOnTheUnitSphere) {
  Episode ep = MakeEpisode(
      {MakeCamera("front", 30, 30, 1, [](int u, int v, int) { return 1.0f + 0.02f * (u % 7); })},
      1);
  Options o = NoCrop();
  o.num_points = 128;
  o.normalize = true;
  auto f = Build(ep, 0, o);
  ASSERT_TRUE(f.ok());
  const SampledCloud& s = f->sample;
  ASSERT_EQ(s.xyz_normalized.size(), 128u * 3);
  double mean[3] = {0, 0, 0}, far = 0;
  for (int i = 0; i < 128; ++i) {
    double r2 = 0;
    for (int c = 0; c < 3; ++c) {
      mean[c] += s.xyz_normalized[3 * i + c] / 128.0;
      r2 += s.xyz_normalized[3 * i + c] * s.xyz_normalized[3 * i + c];
      EXPECT_NEAR(s.xyz_normalized[3 * i + c] * s.scale + s.center[c], s.xyz[3 * i + c], 1e-6);
    }
    far = std::max(far, std::sqrt(r2));
  }
  for (double m : mean) EXPECT_NEAR(m, 0, 1e-6);
  EXPECT_NEAR(far, 1.0, 1e-6);
  EXPECT_GT(s.scale, 0);
}

TEST(Cleaning, OutlierRemovalDropsAnIsolatedPoint) {
  // A plane with one pixel far behind it.
  Episode ep = MakeEpisode({MakeCamera("front", 20, 20, 1,
                                       [](int u, int v, int) {
                                         return u == 10 && v == 10 ? 3.0f : 1.0f;
                                       })},
                           1);
  Options o = NoCrop();
  o.outliers.method = OutlierMethod::kStatistical;
  auto f = Build(ep, 0, o);
  ASSERT_TRUE(f.ok()) << f.status().ToString();
  EXPECT_GE(f->counts.outliers, 1);
  for (int64_t i = 0; i < f->cleaned.size(); ++i) EXPECT_LT(f->cleaned.xyz[3 * i + 2], 2.0);
  o.outliers.method = OutlierMethod::kRadius;
  o.outliers.radius = 0.05;  // neighbours on the plane are 1 / 50 = 0.02 m apart
  f = Build(ep, 0, o);
  ASSERT_TRUE(f.ok()) << f.status().ToString();
  EXPECT_EQ(f->counts.outliers, 1);
  EXPECT_EQ(Removed(f->counts), 400);
  // A cloud smaller than mean_k is handled (PCL would read past its neighbour list).
  Episode tiny = MakeEpisode({MakeCamera("front", 2, 2, 1, [](int, int, int) { return 1.0f; })}, 1);
  o.outliers.method = OutlierMethod::kStatistical;
  EXPECT_TRUE(Build(tiny, 0, o).ok());
}

TEST(Cleaning, VoxelDownsamplingMergesAndRefusesTinyLeaves) {
  Episode ep = MakeEpisode({MakeCamera("front", 40, 40, 1, [](int, int, int) { return 1.0f; })}, 1);
  Options o = NoCrop();
  o.voxel_size = 0.1;  // the plane spans 0.8 m x 0.8 m: about 64-81 voxels
  auto f = Build(ep, 0, o);
  ASSERT_TRUE(f.ok()) << f.status().ToString();
  EXPECT_GE(f->counts.cleaned, 64);
  EXPECT_LE(f->counts.cleaned, 100);
  EXPECT_EQ(f->counts.voxel, 1600 - f->counts.cleaned);
  Cloud wide;
  wide.xyz = {0, 0, 0, 1000, 1000, 1000};
  wide.rgb = {0, 0, 0, 0, 0, 0};
  auto r = VoxelDownsample(1e-4, &wide);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("too small"), std::string::npos);
}

TEST(BuildFrame, TwoCamerasAreConcatenatedInTheWorldFrame) {
  auto flat = [](int, int, int) { return 1.0f; };
  Episode ep = MakeEpisode({MakeCamera("front", 10, 10, 1, flat),
                            MakeCamera("side", 6, 6, 1, flat, Translation(5, 0, 0))},
                           1);
  Options o = NoCrop();
  o.cameras = {"side", "front"};
  o.num_points = 200;
  auto f = Build(ep, 0, o);
  ASSERT_TRUE(f.ok()) << f.status().ToString();
  EXPECT_EQ(f->counts.pixels, 136);
  ASSERT_EQ(f->cleaned.size(), 136);
  // Option order: the "side" camera's 36 points first, shifted by +5 m in x.
  EXPECT_NEAR(f->cleaned.xyz[0], 5 - 3 / kF, 1e-12);
  EXPECT_NEAR(f->cleaned.xyz[3 * 36], -5 / kF, 1e-12);
  EXPECT_EQ(f->sample.num_valid, 136);
}

TEST(BuildFrame, OctomapFusionMergesViews) {
  auto flat = [](int, int, int) { return 1.0f; };
  // Two cameras seeing the same plane from 2 cm apart.
  Episode ep = MakeEpisode({MakeCamera("a", 20, 20, 1, flat),
                            MakeCamera("b", 20, 20, 1, flat, Translation(0.02, 0, 0))},
                           1);
  Options o = NoCrop();
  o.cameras = {"a", "b"};
  o.fusion = Fusion::kOctomap;
  o.octomap.resolution_m = 0.02;
  o.num_points = 16;
  auto f = Build(ep, 0, o);
  ASSERT_TRUE(f.ok()) << f.status().ToString();
  EXPECT_TRUE(f->valid);
  EXPECT_GT(f->counts.fusion, 0);
  EXPECT_LT(f->counts.cleaned, 800);
  EXPECT_EQ(Removed(f->counts), 800);
}

TEST(Inspect, SafeFileNamesCannotEscape) {
  for (const std::string id : {"../../etc/passwd", "/abs/path", "a/b", "..", ".", "", "ok-name_1.x"}) {
    const std::string s = SafeFileName(7, id);
    EXPECT_EQ(s.find('/'), std::string::npos) << id;
    EXPECT_EQ(s.find(".."), std::string::npos) << id;
    EXPECT_EQ(s.rfind("00007_", 0), 0u) << id;
  }
  EXPECT_EQ(SafeFileName(3, "reach_target/variation0/episode0"),
            "00003_reach_target_variation0_episode0");
  EXPECT_NE(SafeFileName(1, "a/b"), SafeFileName(2, "a_b"));
}

TEST(Inspect, PreviewIsAPngOfThreePanels) {
  Episode ep = MakeEpisode({MakeCamera("front", 16, 16, 1, [](int, int, int) { return 1.0f; })}, 1);
  Options o = NoCrop();
  o.num_points = 64;
  auto f = Build(ep, 0, o);
  ASSERT_TRUE(f.ok());
  auto png = RenderPreviewPng(f->sample, std::nullopt);
  ASSERT_TRUE(png.ok());
  cv::Mat img = cv::imdecode(cv::Mat(1, static_cast<int>(png->size()), CV_8UC1,
                                     const_cast<char*>(png->data())),
                             cv::IMREAD_COLOR);
  ASSERT_FALSE(img.empty());
  EXPECT_EQ(img.cols, 3 * 200 + 16);
  EXPECT_EQ(img.rows, 218);
}

}  // namespace
}  // namespace lastcot::pointcloud
