// Back-projection against ground truth from the real tools:
// - RLBench/PyRep: variation_descriptions.pkl of the reach_target sample is a pickled Observation
//   with each camera's normalised depth, its parameters, and PyRep's own point cloud
//   (VisionSensor.pointcloud_from_depth_and_camera_params). Required: <= 1e-5 m everywhere.
// - PCL's OpenNI grabber: organised clouds (pcd/) written by PCL with the raw depth (tiff/) and
//   the intrinsics the grabber recorded (xml/): PCL uses the same pixel convention (measured).
// Both skip with a message when ../shared/data is absent.
#include <gtest/gtest.h>
#include <pcl/io/pcd_io.h>
#include <pcl/point_types.h>

#include <cmath>
#include <filesystem>
#include <limits>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include "formats/pickle/unpickler.h"
#include "pipeline/files.h"
#include "stages/pointcloud/backproject.h"

namespace lastcot::pointcloud {
namespace {

namespace fs = std::filesystem;
const std::string kShared = LASTCOT_SHARED_DATA;

Mat4 Identity4() { return {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1}; }

TEST(CheckRigid, AcceptsRotationsRejectsScaleShearReflectionAndBadLastRow) {
  const double c = std::cos(0.3), s = std::sin(0.3);
  EXPECT_TRUE(CheckRigid({c, -s, 0, 1, s, c, 0, 2, 0, 0, 1, 3, 0, 0, 0, 1}).ok());
  EXPECT_FALSE(CheckRigid({2, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1}).ok());    // scale
  EXPECT_FALSE(CheckRigid({1, 0.1, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1}).ok());  // shear
  EXPECT_FALSE(CheckRigid({-1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1}).ok());   // mirror
  EXPECT_FALSE(CheckRigid({1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 1, 1}).ok());    // last row
  Mat4 nan = Identity4();
  nan[3] = std::numeric_limits<double>::quiet_NaN();
  EXPECT_FALSE(CheckRigid(nan).ok());
}

TEST(BackProject, PinholeMathAndInvalidPixels) {
  // 3 x 2 image, f = 2, c = (1, 0.5), camera translated by (10, 20, 30).
  const float nan = std::numeric_limits<float>::quiet_NaN();
  const float inf = std::numeric_limits<float>::infinity();
  const std::vector<float> depth = {1.0f, 2.0f, 0.0f, nan, inf, -1.0f};
  Mat4 T = Identity4();
  T[3] = 10;
  T[7] = 20;
  T[11] = 30;
  auto r = BackProjectToWorld(depth.data(), 3, 2, {2, 0, 1, 0, 2, 0.5, 0, 0, 1}, T);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  const std::vector<double>& p = *r;
  ASSERT_EQ(p.size(), 18u);
  // (u, v) = (0, 0), d = 1: x = (0 - 1) / 2, y = (0 - 0.5) / 2.
  EXPECT_DOUBLE_EQ(p[0], 10 - 0.5);
  EXPECT_DOUBLE_EQ(p[1], 20 - 0.25);
  EXPECT_DOUBLE_EQ(p[2], 31);
  // (1, 0), d = 2: x = 0, y = (0 - 0.5) * 2 / 2.
  EXPECT_DOUBLE_EQ(p[3], 10);
  EXPECT_DOUBLE_EQ(p[4], 20 - 0.5);
  EXPECT_DOUBLE_EQ(p[5], 32);
  for (int i = 2; i < 6; ++i) {  // 0, NaN, inf, negative
    EXPECT_TRUE(std::isnan(p[3 * i]) && std::isnan(p[3 * i + 1]) && std::isnan(p[3 * i + 2])) << i;
  }
}

TEST(BackProject, VectorisedRowsEqualThePinholeFormulaForEveryWidth) {
  // BackProjector::Row handles a row in SIMD blocks plus a remainder: every width from 1 to 37,
  // with invalid depths (0, negative, NaN, inf) at every position, against the per-pixel
  // formula world = R K^-1 [u d, v d, d] + C written out here.
  const double f = -110.85, cx = 64, cy = 64;  // RLBench-like negative focal length
  const Mat3 K = {f, 0, cx, 0, f, cy, 0, 0, 1};
  const double c = std::cos(0.3), s = std::sin(0.3);
  const Mat4 T = {c, -s, 0, 0.4, s, c, 0, -0.2, 0, 0, 1, 1.3, 0, 0, 0, 1};
  auto bp = BackProjector::Make(K, T);
  ASSERT_TRUE(bp.ok());
  const float bad[] = {0.0f, -1.0f, std::numeric_limits<float>::quiet_NaN(),
                       std::numeric_limits<float>::infinity()};
  for (int w = 1; w <= 37; ++w) {
    std::vector<float> row(w);
    for (int u = 0; u < w; ++u) row[u] = 0.5f + 0.037f * static_cast<float>((u * 7) % 11);
    row[(w * 3) % w] = bad[w % 4];
    const int v = w % 5;
    std::vector<double> x(w), y(w), z(w);
    bp->Row(row.data(), w, v, x.data(), y.data(), z.data());
    for (int u = 0; u < w; ++u) {
      const double d = row[u];
      if (!(d > 0) || !std::isfinite(d)) {
        EXPECT_TRUE(std::isnan(x[u]) && std::isnan(y[u]) && std::isnan(z[u])) << w << " " << u;
        continue;
      }
      const double xc = (u * d - cx * d) / f, yc = (v * d - cy * d) / f, zc = d;
      const double ex = c * xc - s * yc + 0.4, ey = s * xc + c * yc - 0.2, ez = zc + 1.3;
      EXPECT_NEAR(x[u], ex, 1e-12) << "width " << w << " pixel " << u;
      EXPECT_NEAR(y[u], ey, 1e-12) << "width " << w << " pixel " << u;
      EXPECT_NEAR(z[u], ez, 1e-12) << "width " << w << " pixel " << u;
    }
  }
}

TEST(BackProject, Errors) {
  const std::vector<float> depth(4, 1.0f);
  const Mat3 K = {100, 0, 1, 0, 100, 1, 0, 0, 1};
  EXPECT_FALSE(BackProjectToWorld(depth.data(), 0, 2, K, Identity4()).ok());
  EXPECT_FALSE(BackProjectToWorld(depth.data(), 2, 2, {0, 0, 0, 0, 0, 0, 0, 0, 0}, Identity4()).ok());
  Mat4 scaled = Identity4();
  scaled[0] = 1.01;
  auto r = BackProjectToWorld(depth.data(), 2, 2, K, scaled);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("not a rigid transform"), std::string::npos);
}

// ---- RLBench / PyRep ground truth ----

const pickle::Value* Field(const pickle::Value& obj, const std::string& key) {
  const pickle::Value* v = obj.Find(key);
  EXPECT_NE(v, nullptr) << key;
  return v;
}

std::vector<double> Doubles(const pickle::Value* v, size_t n) {
  if (v == nullptr) return {};
  std::vector<double> out;
  if (v->kind == pickle::Kind::kNdArray) {
    auto d = v->array->ToDoubles();
    EXPECT_TRUE(d.ok());
    if (d.ok()) out = *d;
  } else if (v->is_number()) {
    out = {v->AsDouble()};
  }
  EXPECT_EQ(out.size(), n);
  return out;
}

TEST(BackProject, MatchesPyRepPointCloudsOfAllFiveRlbenchCameras) {
  const std::string path =
      kShared + "/rlbench/reach_target/variation0/variation_descriptions.pkl";
  if (!fs::exists(path)) GTEST_SKIP() << "no RLBench sample at " << path << " (../shared/data)";
  auto bytes = ReadFileToString(path);
  ASSERT_TRUE(bytes.ok());
  auto doc = pickle::Unpickle(*bytes);
  ASSERT_TRUE(doc.ok()) << doc.status().ToString();
  const pickle::Value& obs = doc->root();
  ASSERT_EQ(obs.kind, pickle::Kind::kObject);
  const pickle::Value* misc = Field(obs, "misc");
  ASSERT_NE(misc, nullptr);
  for (const std::string cam : {"left_shoulder", "right_shoulder", "overhead", "wrist", "front"}) {
    SCOPED_TRACE(cam);
    const pickle::Value* depth_v = Field(obs, cam + "_depth");
    const pickle::Value* cloud_v = Field(obs, cam + "_point_cloud");
    ASSERT_TRUE(depth_v && cloud_v);
    ASSERT_EQ(depth_v->array->shape.size(), 2u);
    const int h = static_cast<int>(depth_v->array->shape[0]);
    const int w = static_cast<int>(depth_v->array->shape[1]);
    const size_t n = static_cast<size_t>(w) * h;
    const std::vector<double> d = Doubles(depth_v, n);
    const std::vector<double> truth = Doubles(cloud_v, n * 3);
    const double near = Doubles(misc->Find(cam + "_camera_near"), 1).at(0);
    const double far = Doubles(misc->Find(cam + "_camera_far"), 1).at(0);
    const std::vector<double> k = Doubles(misc->Find(cam + "_camera_intrinsics"), 9);
    const std::vector<double> x = Doubles(misc->Find(cam + "_camera_extrinsics"), 16);
    ASSERT_EQ(k.size(), 9u);
    ASSERT_EQ(x.size(), 16u);
    Mat3 K;
    Mat4 T;
    std::copy(k.begin(), k.end(), K.begin());
    std::copy(x.begin(), x.end(), T.begin());
    EXPECT_LT(K[0], 0) << "RLBench stores a negative focal length; it must be used as stored";
    // Metres as the ingest computes them (rlbench_reader.cc): near + d (far - near), float32.
    std::vector<float> metres(n);
    for (size_t i = 0; i < n; ++i) metres[i] = static_cast<float>(near + d[i] * (far - near));
    auto r = BackProjectToWorld(metres.data(), w, h, K, T);
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    double worst = 0;
    int64_t compared = 0;
    for (size_t i = 0; i < n * 3; ++i) {
      ASSERT_TRUE(std::isfinite((*r)[i])) << "pixel " << i / 3;
      worst = std::max(worst, std::abs((*r)[i] - truth[i]));
      ++compared;
    }
    EXPECT_EQ(compared, static_cast<int64_t>(n * 3));
    EXPECT_LE(worst, 1e-5) << cam << ": max |ours - PyRep| = " << worst << " m";
    std::printf("[ measured ] rlbench %-14s %dx%d: max |ours - PyRep| = %.3g m\n", cam.c_str(), w,
                h, worst);
  }
}

// ---- PCL grabber ----

struct PclGrabberStats {
  int64_t points = 0, nan_mismatch = 0;
  double max_err = 0;       // metres, over x, y, z
  double max_rel_err = 0;   // max |err| / z
};

// Compares PCL's organised cloud with our back-projection of the same raw depth at (cx, cy).
PclGrabberStats ComparePcl(const cv::Mat& depth_mm, const pcl::PointCloud<pcl::PointXYZRGBA>& pc,
                           double f, double cx, double cy) {
  const int w = depth_mm.cols, h = depth_mm.rows;
  std::vector<float> metres(static_cast<size_t>(w) * h);
  for (int v = 0; v < h; ++v) {
    for (int u = 0; u < w; ++u) metres[v * w + u] = depth_mm.at<uint16_t>(v, u) * 0.001f;
  }
  auto r = BackProjectToWorld(metres.data(), w, h, {f, 0, cx, 0, f, cy, 0, 0, 1}, Identity4());
  PclGrabberStats s;
  if (!r.ok()) return s;
  for (int v = 0; v < h; ++v) {
    for (int u = 0; u < w; ++u) {
      const size_t i = static_cast<size_t>(v) * w + u;
      const pcl::PointXYZRGBA& p = pc.at(u, v);  // organised: at(column, row)
      const bool ours = std::isfinite((*r)[3 * i]);
      const bool theirs = std::isfinite(p.z);
      if (ours != theirs) ++s.nan_mismatch;
      if (!ours || !theirs) continue;
      ++s.points;
      const double e = std::max({std::abs((*r)[3 * i] - p.x), std::abs((*r)[3 * i + 1] - p.y),
                                 std::abs((*r)[3 * i + 2] - p.z)});
      s.max_err = std::max(s.max_err, e);
      s.max_rel_err = std::max(s.max_rel_err, e / p.z);
    }
  }
  return s;
}

// Measured finding: PCL's clouds are (u - 320) z / 525, (v - 240) z / 525, z with integer u, v,
// i.e. exactly this project's (RLBench's) convention with the XML's K, principal point W / 2,
// H / 2 (PCL's OpenNI grabber: centerX = width >> 1). The pixel-centre convention
// ((W - 1) / 2 = 319.5) would be half a pixel off: 0.5 / 525 = 9.5e-4 of the depth (1.6 mm at
// 1.7 m), which these files rule out. The colour of each PCD point is the RGB TIFF's pixel at the
// same (u, v): the grabber's clouds are registered pixel to pixel.
TEST(BackProject, PclGrabberCloudsUseTheSamePixelConvention) {
  const fs::path dir = kShared + "/rgbd/pcl_grabber";
  if (!fs::exists(dir / "pcd")) GTEST_SKIP() << "no PCL grabber sample at " << dir;
  int frames = 0;
  for (const auto& e : fs::directory_iterator(dir / "pcd")) {
    const std::string stem = e.path().stem().string();  // frame_<time>
    SCOPED_TRACE(stem);
    pcl::PointCloud<pcl::PointXYZRGBA> pc;
    ASSERT_EQ(pcl::io::loadPCDFile(e.path().string(), pc), 0);
    cv::Mat depth = cv::imread((dir / "tiff" / (stem + "_depth.tiff")).string(),
                               cv::IMREAD_UNCHANGED);
    cv::Mat bgr = cv::imread((dir / "tiff" / (stem + "_rgb.tiff")).string(), cv::IMREAD_COLOR);
    ASSERT_FALSE(depth.empty());
    ASSERT_FALSE(bgr.empty());
    ASSERT_EQ(depth.type(), CV_16UC1);
    ASSERT_EQ(static_cast<int>(pc.width), depth.cols);
    ASSERT_EQ(static_cast<int>(pc.height), depth.rows);
    // fx = fy = 525, principal point (320, 240), as the grabber's XML records.
    const PclGrabberStats xml = ComparePcl(depth, pc, 525, 320, 240);
    const PclGrabberStats centre = ComparePcl(depth, pc, 525, 319.5, 239.5);
    int64_t same_colour = 0, coloured = 0;
    for (int v = 0; v < bgr.rows; ++v) {
      for (int u = 0; u < bgr.cols; ++u) {
        const pcl::PointXYZRGBA& p = pc.at(u, v);
        if (!std::isfinite(p.z)) continue;
        ++coloured;
        const cv::Vec3b c = bgr.at<cv::Vec3b>(v, u);
        same_colour += p.r == c[2] && p.g == c[1] && p.b == c[0];
      }
    }
    std::printf("[ measured ] pcl_grabber %s: %lld points; principal point (320, 240): max err "
                "%.3g m (%.3g z); (319.5, 239.5): max err %.3g m (%.3g z); colour = RGB TIFF "
                "pixel for %lld / %lld\n",
                stem.c_str(), static_cast<long long>(xml.points), xml.max_err, xml.max_rel_err,
                centre.max_err, centre.max_rel_err, static_cast<long long>(same_colour),
                static_cast<long long>(coloured));
    EXPECT_GT(xml.points, 100000);
    EXPECT_EQ(xml.nan_mismatch, 0) << "zero depth <-> NaN point";
    // float32 rounding of PCL's x = (u - 320) * z * (1 / 525) is ~1e-7 z.
    EXPECT_LE(xml.max_rel_err, 1e-6);
    // The other convention is off by half a pixel everywhere.
    EXPECT_NEAR(centre.max_rel_err, 0.5 / 525, 1e-5);
    EXPECT_EQ(same_colour, coloured);
    ++frames;
  }
  EXPECT_EQ(frames, 3);
}

}  // namespace
}  // namespace lastcot::pointcloud
