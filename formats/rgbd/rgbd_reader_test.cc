// Tests of the RGB-D folder readers: tum (on a synthetic folder this test writes, since no real TUM
// sample is shipped), open3d_rgbd and pcl_grabber (on the real samples in ../shared/data/rgbd,
// skipped with a message when absent), and their bad-input errors.
#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <string>

#include "formats/rgbd/open3d_reader.h"
#include "formats/rgbd/pcl_grabber_reader.h"
#include "formats/rgbd/rgbd_common.h"
#include "formats/rgbd/tum_reader.h"

namespace lastcot {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

const fs::path kOpen3d = fs::path(LASTCOT_SHARED_DATA) / "rgbd/open3d";
const fs::path kPcl = fs::path(LASTCOT_SHARED_DATA) / "rgbd/pcl_grabber";

std::string ReadFile(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
}
void WriteFile(const fs::path& path, const std::string& bytes) {
  fs::create_directories(path.parent_path());
  std::ofstream(path, std::ios::binary) << bytes;
}

class TempDir {
 public:
  TempDir() {
    path_ = fs::temp_directory_path() /
            ("lastcot_rgbd_" + std::to_string(getpid()) + "_" + std::to_string(counter_++));
    fs::create_directories(path_);
  }
  ~TempDir() { fs::remove_all(path_); }
  const fs::path& path() const { return path_; }

 private:
  fs::path path_;
  static inline int counter_ = 0;
};

// A writable copy of a shared sample (the shared files are read-only).
fs::path CopyTree(const fs::path& from, const fs::path& to) {
  fs::create_directories(to);
  fs::copy(from, to, fs::copy_options::recursive);
  for (auto& e : fs::recursive_directory_iterator(to)) {
    fs::permissions(e.path(), fs::perms::owner_all, fs::perm_options::add);
  }
  return to;
}

std::unique_ptr<EpisodeReader> MakeReader(const ReaderRegistration& reg, const json& options) {
  Result<std::unique_ptr<EpisodeReader>> r = reg.create(options);
  EXPECT_TRUE(r.ok()) << r.status().ToString();
  return r.ok() ? std::move(r).value() : nullptr;
}

Result<Episode> DecodeOnly(const EpisodeReader& reader, const fs::path& input) {
  Result<std::unique_ptr<ItemCursor>> cursor = reader.Open(input.string());
  if (!cursor.ok()) return cursor.status();
  std::vector<RawItem> items;
  while (true) {
    Result<std::optional<RawItem>> item = (*cursor)->Next();
    if (!item.ok()) return item.status();
    if (!*item) break;
    items.push_back(**item);
  }
  if (items.size() != 1) return Internal("expected one episode, got " + std::to_string(items.size()));
  return reader.Decode(items[0]);
}

Result<Episode> Decode(const ReaderRegistration& reg, const json& options, const fs::path& input) {
  Result<std::unique_ptr<EpisodeReader>> r = reg.create(options);
  if (!r.ok()) return r.status();
  return DecodeOnly(**r, input);
}

// The error of a decode that must fail, or a failure.
std::string ErrorOf(const Result<Episode>& ep) {
  EXPECT_FALSE(ep.ok()) << "decode unexpectedly succeeded";
  return ep.ok() ? std::string() : ep.status().message();
}

#define EXPECT_CONTAINS(haystack, needle) \
  EXPECT_NE(std::string(haystack).find(needle), std::string::npos) << (haystack)

// Rotation of a unit quaternion (x, y, z, w), row-major.
std::array<double, 9> Rot(const std::array<double, 4>& q) {
  const double x = q[0], y = q[1], z = q[2], w = q[3];
  return {1 - 2 * (y * y + z * z), 2 * (x * y - z * w),     2 * (x * z + y * w),
          2 * (x * y + z * w),     1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
          2 * (x * z - y * w),     2 * (y * z + x * w),     1 - 2 * (x * x + y * y)};
}

// The state row (cam_x..cam_qw) describes pose t.
void ExpectStateIsPose(const Episode& ep, int64_t i, const Mat4& t, double tol) {
  ASSERT_EQ(ep.state.names, (std::vector<std::string>{"cam_x", "cam_y", "cam_z", "cam_qx",
                                                      "cam_qy", "cam_qz", "cam_qw"}));
  const double* r = ep.state.row(i);
  EXPECT_NEAR(r[0], t[3], tol);
  EXPECT_NEAR(r[1], t[7], tol);
  EXPECT_NEAR(r[2], t[11], tol);
  EXPECT_GE(r[6], 0.0);
  EXPECT_NEAR(r[3] * r[3] + r[4] * r[4] + r[5] * r[5] + r[6] * r[6], 1.0, 1e-12);
  const std::array<double, 9> rot = Rot({r[3], r[4], r[5], r[6]});
  for (int a = 0; a < 3; ++a) {
    for (int b = 0; b < 3; ++b) EXPECT_NEAR(rot[a * 3 + b], t[a * 4 + b], tol) << a << "," << b;
  }
}

// ============================== TUM (synthetic folder) ==============================

// A small TUM-layout folder written by this test with OpenCV (no real TUM sample is shipped):
// 5 colour frames at ~30 Hz, depth 4 ms after each of the first 4 (the 5th colour frame has no
// depth partner within 0.02 s, and one lone depth frame has no colour partner), and 100 Hz
// groundtruth of a known motion: position linear in t, rotation about a fixed axis with the angle
// linear in t, so linear interpolation + slerp reproduce it exactly.
struct SyntheticTum {
  static constexpr int kW = 64, kH = 48;
  fs::path dir;
  std::vector<std::string> rgb_t = {"100.000000", "100.033000", "100.067000", "100.100000",
                                    "100.133000"};
  std::vector<std::string> depth_t = {"100.004000", "100.037000", "100.071000", "100.104000",
                                      "100.300000"};

  static std::array<double, 3> Position(double t) {
    return {0.1 + 0.5 * (t - 100), -0.2, 1.0 + 0.25 * (t - 100)};
  }
  static std::array<double, 4> Quaternion(double t) {
    const double angle = 0.3 + 2.0 * (t - 100);
    const double s = std::sin(angle / 2);
    return {s / 3, 2 * s / 3, 2 * s / 3, std::cos(angle / 2)};  // axis (1, 2, 2) / 3
  }
  static Mat4 Pose(double t) {
    const std::array<double, 3> p = Position(t);
    const std::array<double, 9> r = Rot(Quaternion(t));
    return Mat4{r[0], r[1], r[2], p[0], r[3], r[4], r[5], p[1], r[6], r[7], r[8], p[2], 0, 0, 0, 1};
  }
  static uint16_t Raw(int step, int r, int c) {
    if ((r + c + step) % 11 == 0) return 0;  // "no measurement" pixels
    return static_cast<uint16_t>(4000 + 37 * r + 11 * c + 500 * step);
  }

  explicit SyntheticTum(const fs::path& d, bool groundtruth = true) : dir(d) {
    std::string rgb_txt = "# color images\n# file: 'synthetic, written by rgbd_reader_test'\n"
                          "# timestamp filename\n";
    for (size_t i = 0; i < rgb_t.size(); ++i) {
      cv::Mat img(kH, kW, CV_8UC3);
      for (int r = 0; r < kH; ++r) {
        for (int c = 0; c < kW; ++c) {
          img.at<cv::Vec3b>(r, c) = cv::Vec3b(static_cast<uint8_t>(r * 5), static_cast<uint8_t>(c * 4),
                                              static_cast<uint8_t>(i * 40));
        }
      }
      fs::create_directories(dir / "rgb");
      EXPECT_TRUE(cv::imwrite((dir / "rgb" / (rgb_t[i] + ".png")).string(), img));
      rgb_txt += rgb_t[i] + " rgb/" + rgb_t[i] + ".png\n";
    }
    std::string depth_txt = "# depth maps\n# timestamp filename\n";
    for (size_t i = 0; i < depth_t.size(); ++i) {
      cv::Mat img(kH, kW, CV_16UC1);
      for (int r = 0; r < kH; ++r) {
        for (int c = 0; c < kW; ++c) img.at<uint16_t>(r, c) = Raw(static_cast<int>(i), r, c);
      }
      fs::create_directories(dir / "depth");
      EXPECT_TRUE(cv::imwrite((dir / "depth" / (depth_t[i] + ".png")).string(), img));
      depth_txt += depth_t[i] + "\tdepth/" + depth_t[i] + ".png\n";  // tabs are separators too
    }
    WriteFile(dir / "rgb.txt", rgb_txt);
    WriteFile(dir / "depth.txt", depth_txt);
    if (groundtruth) {
      std::string gt = "# ground truth trajectory\n# timestamp tx ty tz qx qy qz qw\n";
      for (int k = 0; k <= 20; ++k) {
        char ts[32];
        std::snprintf(ts, sizeof(ts), "%.4f", 99.95 + 0.01 * k);
        const double t = std::strtod(ts, nullptr);
        const std::array<double, 3> p = Position(t);
        std::array<double, 4> q = Quaternion(t);
        if (k % 2 == 1) {
          for (double& x : q) x = -x;  // the same rotation; slerp must take the short way
        }
        char line[512];
        std::snprintf(line, sizeof(line), "%s %.17g %.17g %.17g %.17g %.17g %.17g %.17g\n", ts, p[0],
                      p[1], p[2], q[0], q[1], q[2], q[3]);
        gt += line;
      }
      WriteFile(dir / "groundtruth.txt", gt);
    }
  }
  double T(size_t i) const { return std::strtod(rgb_t[i].c_str(), nullptr); }
};

TEST(TumSyntheticFolderWrittenByTest, RoundTrip) {
  TempDir tmp;
  SyntheticTum tum(tmp.path() / "fr_synthetic");
  Result<Episode> ep = Decode(TumReaderRegistration(), json::object(), tum.dir);
  ASSERT_TRUE(ep.ok()) << ep.status().ToString();
  EXPECT_EQ(ep->id, "tum/fr_synthetic");
  EXPECT_EQ(ep->dataset, "fr_synthetic");
  EXPECT_EQ(ep->instruction, "");
  EXPECT_EQ(ep->provenance.reader, "tum");
  EXPECT_FALSE(ep->timestamps_synthetic);
  ASSERT_EQ(ep->num_steps(), 4);  // the 5th colour frame and the lone depth frame are unmatched
  ASSERT_EQ(ep->cameras.size(), 1u);
  const CameraStream& cam = ep->cameras[0];
  EXPECT_EQ(cam.name, "rgbd");
  EXPECT_EQ(cam.rgb_encoding, "png");
  EXPECT_EQ(cam.width, SyntheticTum::kW);
  EXPECT_EQ(cam.height, SyntheticTum::kH);
  EXPECT_EQ(cam.depth_width, SyntheticTum::kW);
  EXPECT_EQ(cam.depth_height, SyntheticTum::kH);
  EXPECT_TRUE(cam.color_from_depth.empty());
  for (int i = 0; i < 4; ++i) {
    SCOPED_TRACE("step " + std::to_string(i));
    EXPECT_EQ(ep->timestamps_s[i], tum.T(i));  // the colour timestamp
    EXPECT_EQ(cam.rgb[i], ReadFile(tum.dir / "rgb" / (tum.rgb_t[i] + ".png")));
    EXPECT_EQ(cam.intrinsics[i], (Mat3{525, 0, 319.5, 0, 525, 239.5, 0, 0, 1}));
    for (int r = 0; r < SyntheticTum::kH; ++r) {
      for (int c = 0; c < SyntheticTum::kW; ++c) {
        const float want = static_cast<float>(SyntheticTum::Raw(i, r, c) / 5000.0);
        ASSERT_EQ(cam.depth_m[i][r * SyntheticTum::kW + c], want) << r << "," << c;
      }
    }
    const Mat4 want = SyntheticTum::Pose(tum.T(i));
    for (int k = 0; k < 16; ++k) EXPECT_NEAR(cam.world_from_camera[i][k], want[k], 1e-9) << k;
    ExpectStateIsPose(*ep, i, want, 1e-9);
  }
  EXPECT_EQ(cam.depth_m[0][0], 0.0f);  // raw 0 stays "no measurement"
}

TEST(TumSyntheticFolderWrittenByTest, NearestPoseAndDepthScale) {
  TempDir tmp;
  SyntheticTum tum(tmp.path() / "seq");
  Result<Episode> ep = Decode(TumReaderRegistration(),
                              {{"pose_interpolation", "nearest"}, {"depth_scale", 1000}}, tum.dir);
  ASSERT_TRUE(ep.ok()) << ep.status().ToString();
  // 100.033 -> the 100.03 sample; 100.067 -> 100.07.
  const Mat4 a = SyntheticTum::Pose(100.03), b = SyntheticTum::Pose(100.07);
  for (int k = 0; k < 16; ++k) {
    EXPECT_NEAR(ep->cameras[0].world_from_camera[1][k], a[k], 1e-12);
    EXPECT_NEAR(ep->cameras[0].world_from_camera[2][k], b[k], 1e-12);
  }
  EXPECT_EQ(ep->cameras[0].depth_m[1][1], static_cast<float>(SyntheticTum::Raw(1, 0, 1) / 1000.0));
}

TEST(TumSyntheticFolderWrittenByTest, AssociationsFile) {
  TempDir tmp;
  SyntheticTum tum(tmp.path() / "seq");
  // associate.py output, here pairing differently on purpose (colour 2 with depth 3).
  WriteFile(tum.dir / "associations.txt",
            "100.000000 rgb/100.000000.png 100.004000 depth/100.004000.png\n"
            "100.067000 rgb/100.067000.png 100.104000 depth/100.104000.png\n");
  Result<Episode> ep = Decode(TumReaderRegistration(), json::object(), tum.dir);
  ASSERT_TRUE(ep.ok()) << ep.status().ToString();
  ASSERT_EQ(ep->num_steps(), 2);
  EXPECT_EQ(ep->timestamps_s[1], tum.T(2));
  EXPECT_EQ(ep->cameras[0].depth_m[1][1], static_cast<float>(SyntheticTum::Raw(3, 0, 1) / 5000.0));
  // Forced timestamp matching ignores the file.
  ep = Decode(TumReaderRegistration(), {{"associations", "timestamps"}}, tum.dir);
  ASSERT_TRUE(ep.ok()) << ep.status().ToString();
  EXPECT_EQ(ep->num_steps(), 4);
  // Depth-first files.
  WriteFile(tum.dir / "assoc_depth_first.txt",
            "100.004000 depth/100.004000.png 100.000000 rgb/100.000000.png\n");
  ep = Decode(TumReaderRegistration(),
              {{"associations", "assoc_depth_first.txt"}, {"associations_order", "depth_rgb"}},
              tum.dir);
  ASSERT_TRUE(ep.ok()) << ep.status().ToString();
  EXPECT_EQ(ep->num_steps(), 1);
  EXPECT_EQ(ep->cameras[0].rgb[0], ReadFile(tum.dir / "rgb/100.000000.png"));
  // Files outside the folder are refused.
  EXPECT_CONTAINS(ErrorOf(Decode(TumReaderRegistration(), {{"associations", "../a.txt"}}, tum.dir)),
                  "input.associations: '../a.txt' is not a path inside the folder");
  EXPECT_CONTAINS(ErrorOf(Decode(TumReaderRegistration(), {{"associations", "nope.txt"}}, tum.dir)),
                  "nope.txt: missing (input.associations)");
}

TEST(TumSyntheticFolderWrittenByTest, NoGroundtruthNeedsTimestampState) {
  TempDir tmp;
  SyntheticTum tum(tmp.path() / "seq", /*groundtruth=*/false);
  const std::string err = ErrorOf(Decode(TumReaderRegistration(), json::object(), tum.dir));
  EXPECT_CONTAINS(err, "episode tum/seq");
  EXPECT_CONTAINS(err, "state: timestamp");
  Result<Episode> ep = Decode(TumReaderRegistration(), {{"state", "timestamp"}}, tum.dir);
  ASSERT_TRUE(ep.ok()) << ep.status().ToString();
  EXPECT_EQ(ep->state.names, std::vector<std::string>{"time_s"});
  EXPECT_EQ(ep->state.at(0, 0), 0.0);
  EXPECT_DOUBLE_EQ(ep->state.at(3, 0), tum.T(3) - tum.T(0));
  EXPECT_TRUE(ep->cameras[0].world_from_camera.empty());
  // A static camera from the recipe gives poses.
  const json pose = {{1, 0, 0, 0.5}, {0, 1, 0, 0}, {0, 0, 1, 2}, {0, 0, 0, 1}};
  ep = Decode(TumReaderRegistration(), {{"world_from_camera", pose}}, tum.dir);
  ASSERT_TRUE(ep.ok()) << ep.status().ToString();
  EXPECT_EQ(ep->state.at(2, 0), 0.5);
  EXPECT_EQ(ep->state.at(2, 6), 1.0);
}

TEST(TumSyntheticFolderWrittenByTest, StaticPoseAndGroundtruthConflict) {
  TempDir tmp;
  SyntheticTum tum(tmp.path() / "seq");
  const json pose = {{1, 0, 0, 0}, {0, 1, 0, 0}, {0, 0, 1, 0}, {0, 0, 0, 1}};
  EXPECT_CONTAINS(ErrorOf(Decode(TumReaderRegistration(), {{"world_from_camera", pose}}, tum.dir)),
                  "groundtruth.txt");
  Result<Episode> ep =
      Decode(TumReaderRegistration(), {{"world_from_camera", pose}, {"groundtruth", false}}, tum.dir);
  EXPECT_TRUE(ep.ok()) << ep.status().ToString();
}

TEST(TumSyntheticFolderWrittenByTest, FolderOfSequences) {
  TempDir tmp;
  SyntheticTum a(tmp.path() / "b_seq"), b(tmp.path() / "a_seq");
  auto reader = MakeReader(TumReaderRegistration(), json::object());
  Result<std::unique_ptr<ItemCursor>> cursor = reader->Open(tmp.path().string());
  ASSERT_TRUE(cursor.ok()) << cursor.status().ToString();
  EXPECT_EQ((*cursor)->expected_items(), 2);
  Result<std::optional<RawItem>> first = (*cursor)->Next();
  ASSERT_TRUE(first.ok() && *first);
  EXPECT_EQ((*first)->episode_hint, "tum/a_seq");
  EXPECT_TRUE(TumReaderRegistration().sniff(tmp.path().string()));
  EXPECT_TRUE(TumReaderRegistration().sniff(a.dir.string()));
  EXPECT_FALSE(Open3dReaderRegistration().sniff(a.dir.string()));
  EXPECT_FALSE(PclGrabberReaderRegistration().sniff(a.dir.string()));
  Result<std::vector<std::string>> files = reader->InputFiles(a.dir.string());
  ASSERT_TRUE(files.ok()) << files.status().ToString();
  EXPECT_TRUE(std::is_sorted(files->begin(), files->end()));
  // 3 text files + 4 pairs of images (unmatched frames are not inputs).
  EXPECT_EQ(files->size(), 3u + 8u);
}

TEST(TumSyntheticFolderWrittenByTest, MissingDepthFile) {
  TempDir tmp;
  SyntheticTum tum(tmp.path() / "seq");
  fs::remove(tum.dir / "depth/100.071000.png");
  const std::string err = ErrorOf(Decode(TumReaderRegistration(), json::object(), tum.dir));
  // depth.txt: 2 comment lines, then 100.004, 100.037, 100.071 on line 5.
  EXPECT_CONTAINS(err,
                  "episode tum/seq: step 2: depth.txt: line 5: depth/100.071000.png is not in "
                  "the folder (" +
                      (tum.dir / "depth/100.071000.png").string() + ")");
  EXPECT_CONTAINS(err, "1 of the 4 listed steps lack a file");
  EXPECT_CONTAINS(err, "input.missing_frames: drop");
  EXPECT_EQ(err.find("vanished"), std::string::npos) << err;
}

// A sequence copied in part, as in a real partial TUM download: rgb.txt and depth.txt list every
// frame, the folder holds some. Association is on the lists as written (4 pairs); the pairs with
// a file missing are the episode's error, or are dropped whole and counted.
TEST(TumSyntheticFolderWrittenByTest, PartialCopyErrorOrDrop) {
  TempDir tmp;
  SyntheticTum tum(tmp.path() / "partial");
  fs::remove(tum.dir / "rgb/100.000000.png");    // pair 0 (rgb.txt line 4)
  fs::remove(tum.dir / "depth/100.071000.png");  // pair 2
  fs::remove(tum.dir / "rgb/100.133000.png");    // unmatched colour frame: not a step anyway
  auto reader = MakeReader(TumReaderRegistration(), json::object());
  // The listing succeeds and names only files that are there, so ingest's "vanished" check never
  // sees the absent frames.
  Result<std::vector<std::string>> files = reader->InputFiles(tum.dir.string());
  ASSERT_TRUE(files.ok()) << files.status().ToString();
  for (const std::string& f : *files) EXPECT_TRUE(fs::is_regular_file(f)) << f;
  const std::string err = ErrorOf(DecodeOnly(*reader, tum.dir));
  EXPECT_CONTAINS(err,
                  "episode tum/partial: step 0: rgb.txt: line 4: rgb/100.000000.png is not in "
                  "the folder (" +
                      (tum.dir / "rgb/100.000000.png").string() +
                      "); 2 of the "
                      "4 listed steps lack a file");
  EXPECT_TRUE(reader->Counts().empty());  // error mode reports no drop counts

  auto drop = MakeReader(TumReaderRegistration(), {{"missing_frames", "drop"}});
  EXPECT_EQ(drop->EffectiveOptions()["missing_frames"], "drop");
  Result<Episode> ep = DecodeOnly(*drop, tum.dir);
  ASSERT_TRUE(ep.ok()) << ep.status().ToString();
  ASSERT_EQ(ep->num_steps(), 2);  // pairs 1 and 3, with their own poses and depth
  EXPECT_EQ(ep->timestamps_s[0], tum.T(1));
  EXPECT_EQ(ep->timestamps_s[1], tum.T(3));
  EXPECT_EQ(ep->cameras[0].rgb[1], ReadFile(tum.dir / "rgb" / (tum.rgb_t[3] + ".png")));
  EXPECT_EQ(ep->cameras[0].depth_m[1][1], static_cast<float>(SyntheticTum::Raw(3, 0, 1) / 5000.0));
  const Mat4 want = SyntheticTum::Pose(tum.T(3));
  for (int k = 0; k < 16; ++k) EXPECT_NEAR(ep->cameras[0].world_from_camera[1][k], want[k], 1e-9);
  EXPECT_EQ(drop->Counts(),
            (json{{"missing_frames_dropped", 2}, {"episodes_with_missing_frames", 1}}));
  // A missing file of an associations.txt pair names that file and line.
  WriteFile(tum.dir / "associations.txt",
            "100.033000 rgb/100.033000.png 100.037000 depth/100.037000.png\n"
            "100.067000 rgb/100.067000.png 100.071000 depth/100.071000.png\n");
  EXPECT_CONTAINS(ErrorOf(DecodeOnly(*reader, tum.dir)),
                  "step 1: associations.txt: line 2: depth/100.071000.png is not in the folder");
  ep = DecodeOnly(*drop, tum.dir);
  ASSERT_TRUE(ep.ok()) << ep.status().ToString();
  EXPECT_EQ(ep->num_steps(), 1);
  // Nothing left: an error even when dropping.
  fs::remove(tum.dir / "rgb/100.033000.png");
  const std::string none = ErrorOf(DecodeOnly(*drop, tum.dir));
  EXPECT_CONTAINS(none, "no step left (missing_frames: drop)");
  EXPECT_CONTAINS(none, "2 of the 2 listed steps lack a file");
  // The option is checked.
  Result<std::unique_ptr<EpisodeReader>> bad =
      TumReaderRegistration().create({{"missing_frames", "skip"}});
  ASSERT_FALSE(bad.ok());
  EXPECT_CONTAINS(bad.status().message(),
                  "tum options.missing_frames: 'skip' is not one of error, drop");
}

// One bad sequence among several: the listing of the input still succeeds (ingest then fails
// that episode only), and lists what the bad folder holds so that mending it re-runs ingest.
TEST(TumSyntheticFolderWrittenByTest, BadSequenceDoesNotStopTheListing) {
  TempDir tmp;
  SyntheticTum good(tmp.path() / "a_good"), partial(tmp.path() / "b_partial"),
      malformed(tmp.path() / "c_malformed");
  fs::remove(partial.dir / "depth/100.037000.png");
  WriteFile(malformed.dir / "rgb.txt", "100.0 rgb/100.000000.png extra\n");
  auto reader = MakeReader(TumReaderRegistration(), json::object());
  Result<std::vector<std::string>> files = reader->InputFiles(tmp.path().string());
  ASSERT_TRUE(files.ok()) << files.status().ToString();
  auto listed = [&](const fs::path& p) {
    return std::find(files->begin(), files->end(), p.string()) != files->end();
  };
  EXPECT_TRUE(listed(good.dir / "depth/100.037000.png"));
  EXPECT_TRUE(listed(partial.dir / "depth/100.004000.png"));
  EXPECT_FALSE(listed(partial.dir / "depth/100.037000.png"));
  EXPECT_TRUE(listed(malformed.dir / "rgb.txt"));
  EXPECT_TRUE(listed(malformed.dir / "depth/100.300000.png"));  // the whole folder, as it is
  for (const std::string& f : *files) EXPECT_TRUE(fs::is_regular_file(f)) << f;
}

TEST(TumSyntheticFolderWrittenByTest, MalformedLine) {
  TempDir tmp;
  SyntheticTum tum(tmp.path() / "seq");
  WriteFile(tum.dir / "rgb.txt", "# c\n100.000000 rgb/100.000000.png\n100.0333 rgb/a.png extra\n");
  std::string err = ErrorOf(Decode(TumReaderRegistration(), json::object(), tum.dir));
  EXPECT_CONTAINS(err, "episode tum/seq: rgb.txt: line 3: expected 'timestamp filename', got 3");
  WriteFile(tum.dir / "rgb.txt", "100.0x00 rgb/100.000000.png\n");
  err = ErrorOf(Decode(TumReaderRegistration(), json::object(), tum.dir));
  EXPECT_CONTAINS(err, "rgb.txt: line 1: timestamp: '100.0x00' is not a finite number");
  SyntheticTum gt(tmp.path() / "gt");
  WriteFile(gt.dir / "groundtruth.txt", "100.0 1 2 3 0 0 0\n");
  err = ErrorOf(Decode(TumReaderRegistration(), json::object(), gt.dir));
  EXPECT_CONTAINS(err, "groundtruth.txt: line 1: expected 'timestamp tx ty tz qx qy qz qw', got 7");
  WriteFile(gt.dir / "groundtruth.txt", "100.0 1 2 3 0 0 0 0\n");
  err = ErrorOf(Decode(TumReaderRegistration(), json::object(), gt.dir));
  EXPECT_CONTAINS(err, "groundtruth.txt: line 1: the quaternion is zero");
}

TEST(TumSyntheticFolderWrittenByTest, SizeMismatchWithoutRegistration) {
  TempDir tmp;
  SyntheticTum tum(tmp.path() / "seq");
  cv::Mat small(24, 32, CV_16UC1, cv::Scalar(1000));
  ASSERT_TRUE(cv::imwrite((tum.dir / "depth/100.037000.png").string(), small));
  const std::string err = ErrorOf(Decode(TumReaderRegistration(), json::object(), tum.dir));
  EXPECT_CONTAINS(err, "episode tum/seq: step 1: depth/100.037000.png: 32x24, earlier steps are 64x48");
  // All depth frames smaller than colour: not registrable pixel by pixel.
  for (const std::string& t : tum.depth_t) {
    ASSERT_TRUE(cv::imwrite((tum.dir / "depth" / (t + ".png")).string(), small));
  }
  const std::string err2 = ErrorOf(Decode(TumReaderRegistration(), json::object(), tum.dir));
  EXPECT_CONTAINS(err2, "step 0: rgb/100.000000.png is 64x48 but depth/100.004000.png is 32x24");
  EXPECT_CONTAINS(err2, "no registration data");
  // With registration data it is accepted and carried.
  const json extr = {{1, 0, 0, 0.025}, {0, 1, 0, 0}, {0, 0, 1, 0}, {0, 0, 0, 1}};
  Result<Episode> ep = Decode(
      TumReaderRegistration(),
      {{"color_from_depth", extr}, {"color_intrinsics", {{"fx", 520}, {"fy", 521}, {"cx", 31.5}, {"cy", 23.5}}}},
      tum.dir);
  ASSERT_TRUE(ep.ok()) << ep.status().ToString();
  ASSERT_EQ(ep->cameras[0].color_from_depth.size(), 4u);
  EXPECT_EQ(ep->cameras[0].color_from_depth[0][3], 0.025);
  EXPECT_EQ(ep->cameras[0].color_intrinsics[0][0], 520);
}

TEST(TumSyntheticFolderWrittenByTest, BadImages) {
  TempDir tmp;
  SyntheticTum tum(tmp.path() / "seq");
  const fs::path rgb = tum.dir / "rgb/100.033000.png";
  const std::string png = ReadFile(rgb);
  WriteFile(rgb, png.substr(0, png.size() / 2));
  EXPECT_CONTAINS(ErrorOf(Decode(TumReaderRegistration(), json::object(), tum.dir)),
                  "step 1: rgb/100.033000.png: PNG is truncated");
  WriteFile(rgb, "not an image");
  EXPECT_CONTAINS(ErrorOf(Decode(TumReaderRegistration(), json::object(), tum.dir)),
                  "step 1: rgb/100.033000.png: not a PNG or JPEG file");
  WriteFile(rgb, png);
  cv::Mat eight(SyntheticTum::kH, SyntheticTum::kW, CV_8UC1, cv::Scalar(7));
  ASSERT_TRUE(cv::imwrite((tum.dir / "depth/100.004000.png").string(), eight));
  EXPECT_CONTAINS(ErrorOf(Decode(TumReaderRegistration(), json::object(), tum.dir)),
                  "step 0: depth/100.004000.png: expected a 16-bit single-channel depth image");
  WriteFile(tum.dir / "depth/100.004000.png", "\x89PNG\r\n\x1a\ngarbage");
  EXPECT_CONTAINS(ErrorOf(Decode(TumReaderRegistration(), json::object(), tum.dir)),
                  "step 0: depth/100.004000.png: image decode failed");
}

TEST(TumSyntheticFolderWrittenByTest, MissingPose) {
  TempDir tmp;
  SyntheticTum tum(tmp.path() / "seq");
  // Groundtruth only up to 100.05: frames at 100.067 and 100.1 have no pose.
  std::string gt;
  for (int k = 0; k <= 10; ++k) {
    char line[128];
    std::snprintf(line, sizeof(line), "%.4f 0 0 0 0 0 0 1\n", 99.95 + 0.01 * k);
    gt += line;
  }
  WriteFile(tum.dir / "groundtruth.txt", gt);
  // 100.067 is within 0.02 s of the last sample (100.05): it takes that end sample; 100.1 is not.
  const std::string err = ErrorOf(Decode(TumReaderRegistration(), json::object(), tum.dir));
  EXPECT_CONTAINS(err, "step 3: rgb/100.100000.png at 100.100000 s: groundtruth.txt has no pose");
  EXPECT_CONTAINS(err, "missing_pose: drop");
  Result<Episode> ep = Decode(TumReaderRegistration(), {{"missing_pose", "drop"}}, tum.dir);
  ASSERT_TRUE(ep.ok()) << ep.status().ToString();
  EXPECT_EQ(ep->num_steps(), 3);
  // A tighter tolerance leaves 100.067 out too.
  ep = Decode(TumReaderRegistration(), {{"missing_pose", "drop"}, {"pose_tolerance_s", 0.01}},
              tum.dir);
  ASSERT_TRUE(ep.ok()) << ep.status().ToString();
  EXPECT_EQ(ep->num_steps(), 2);
}

TEST(TumAssociate, MatchesAssociatePyGreedy) {
  // associate.py: candidates below 0.02 sorted by (diff, a, b), greedy, then sorted by a.
  const std::vector<double> rgb = {1.000, 1.010, 1.050, 2.000};
  const std::vector<double> depth = {1.005, 1.049, 1.069, 2.5};
  std::vector<std::pair<size_t, size_t>> m = AssociateTimestamps(rgb, depth, 0.0, 0.02);
  // (1.000,1.005) and (1.010,1.005) tie at 0.005: a = 1.000 wins; 1.010 then has no partner
  // left within 0.02 (1.049 is 0.039 away); 1.050 takes 1.049 (0.001) before 1.069 (0.019).
  ASSERT_EQ(m.size(), 2u);
  EXPECT_EQ(m[0], (std::pair<size_t, size_t>(0, 0)));
  EXPECT_EQ(m[1], (std::pair<size_t, size_t>(2, 1)));
  // The offset is added to the second list.
  m = AssociateTimestamps({1.0}, {0.5}, 0.5, 0.02);
  ASSERT_EQ(m.size(), 1u);
  // Strictly below max_difference.
  EXPECT_TRUE(AssociateTimestamps({1.0}, {1.5}, 0.0, 0.5).empty());
}

TEST(TumOptions, UnknownKeysDefaultsAndRoundTrip) {
  Result<std::unique_ptr<EpisodeReader>> r =
      TumReaderRegistration().create({{"depth_scal", 5000}, {"camra", "x"}});
  ASSERT_FALSE(r.ok());
  EXPECT_CONTAINS(r.status().message(), "unknown option(s) camra, depth_scal");
  r = TumReaderRegistration().create({{"state", "pose"}});
  ASSERT_FALSE(r.ok());
  EXPECT_CONTAINS(r.status().message(), "tum options.state: 'pose' is not one of camera_pose, timestamp");
  r = TumReaderRegistration().create({{"depth_scale", 0}});
  ASSERT_FALSE(r.ok());
  r = TumReaderRegistration().create({{"world_from_camera", {{1, 0, 0, 0}, {0, 2, 0, 0}, {0, 0, 1, 0}, {0, 0, 0, 1}}}});
  ASSERT_FALSE(r.ok());
  EXPECT_CONTAINS(r.status().message(), "world_from_camera: is not a rigid transform");

  auto reader = MakeReader(TumReaderRegistration(), {{"format", "tum"}, {"path", "/x"}});
  const json eff = reader->EffectiveOptions();
  EXPECT_EQ(eff["depth_scale"], 5000.0);
  EXPECT_EQ(eff["max_difference_s"], 0.02);
  EXPECT_EQ(eff["camera"], "rgbd");
  EXPECT_EQ(eff["state"], "camera_pose");
  EXPECT_EQ(eff["intrinsics"], (json{{"fx", 525.0}, {"fy", 525.0}, {"cx", 319.5}, {"cy", 239.5}}));
  auto again = MakeReader(TumReaderRegistration(), eff);
  EXPECT_EQ(again->EffectiveOptions(), eff);
  auto gt_off = MakeReader(TumReaderRegistration(), {{"groundtruth", false}});
  EXPECT_EQ(gt_off->EffectiveOptions()["groundtruth"], false);
  EXPECT_EQ(MakeReader(TumReaderRegistration(), gt_off->EffectiveOptions())->EffectiveOptions(),
            gt_off->EffectiveOptions());
}

// ============================== Open3D (shared sample) ==============================

class Open3dSample : public ::testing::Test {
 protected:
  void SetUp() override {
    if (!fs::exists(kOpen3d / "camera_primesense.json")) {
      GTEST_SKIP() << "shared Open3D RGB-D sample not present: " << kOpen3d;
    }
  }
  // trajectory.log parsed here independently: 5 lines per frame, the last 4 the matrix rows.
  static std::vector<Mat4> LogPoses() {
    std::ifstream in(kOpen3d / "trajectory.log");
    std::vector<Mat4> out;
    int a, b, c;
    while (in >> a >> b >> c) {
      Mat4 m;
      for (double& v : m) in >> v;
      out.push_back(m);
    }
    return out;
  }
};

TEST_F(Open3dSample, FiveFramesIntrinsicsPosesDepth) {
  Result<Episode> ep = Decode(Open3dReaderRegistration(), json::object(), kOpen3d);
  ASSERT_TRUE(ep.ok()) << ep.status().ToString();
  EXPECT_EQ(ep->id, "open3d_rgbd/open3d");
  ASSERT_EQ(ep->num_steps(), 5);
  EXPECT_TRUE(ep->timestamps_synthetic);
  EXPECT_EQ(ep->timestamps_s[4], 4.0);
  const CameraStream& cam = ep->cameras[0];
  EXPECT_EQ(cam.rgb_encoding, "jpeg");
  EXPECT_EQ(cam.width, 640);
  EXPECT_EQ(cam.height, 480);
  EXPECT_EQ(cam.depth_width, 640);
  EXPECT_EQ(cam.depth_height, 480);

  // K equals camera_primesense.json read column-major (Open3D's storage order).
  const json j = json::parse(ReadFile(kOpen3d / "camera_primesense.json"));
  Mat3 k_json;
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) k_json[r * 3 + c] = j["intrinsic_matrix"][c * 3 + r].get<double>();
  }
  EXPECT_EQ(k_json, (Mat3{525, 0, 319.5, 0, 525, 239.5, 0, 0, 1}));
  const std::vector<Mat4> poses = LogPoses();
  ASSERT_EQ(poses.size(), 5u);
  for (int i = 0; i < 5; ++i) {
    SCOPED_TRACE("step " + std::to_string(i));
    EXPECT_EQ(cam.intrinsics[i], k_json);
    EXPECT_EQ(cam.world_from_camera[i], poses[i]);  // exactly as written
    ExpectStateIsPose(*ep, i, poses[i], 1e-12);
    const std::string name = "0000" + std::to_string(i);
    EXPECT_EQ(cam.rgb[i], ReadFile(kOpen3d / "color" / (name + ".jpg")));
    cv::Mat raw = cv::imread((kOpen3d / "depth" / (name + ".png")).string(), cv::IMREAD_UNCHANGED);
    ASSERT_EQ(raw.type(), CV_16UC1);
    int64_t zeros = 0;
    for (int r = 0; r < raw.rows; ++r) {
      for (int c = 0; c < raw.cols; ++c) {
        const uint16_t v = raw.at<uint16_t>(r, c);
        zeros += v == 0;
        ASSERT_FLOAT_EQ(cam.depth_m[i][r * 640 + c], v * 0.001f) << r << "," << c;
      }
    }
    EXPECT_GT(zeros, 0);
  }
  // A few pixels by value (read off the PNG once with OpenCV).
  EXPECT_EQ(cam.depth_m[0][240 * 640 + 320], 2.195f);
  EXPECT_EQ(cam.depth_m[0][100 * 640 + 200], 1.682f);
  EXPECT_EQ(cam.depth_m[0][0], 0.0f);
}

TEST_F(Open3dSample, AgreesWithOpen3dItself) {
  const fs::path out =
      fs::temp_directory_path() / ("lastcot_open3d_ref_" + std::to_string(getpid()) + ".json");
  const std::string cmd = "/usr/bin/python3 " LASTCOT_SOURCE_DIR
                          "/formats/rgbd/testdata/open3d_reference.py " +
                          kOpen3d.string() + " " + out.string() + " 2>/dev/null";
  const int rc = std::system(cmd.c_str());
  if (WIFEXITED(rc) && WEXITSTATUS(rc) == 3) {
    GTEST_SKIP() << "python3-open3d is not installed (/usr/bin/python3 cannot import open3d)";
  }
  ASSERT_EQ(rc, 0) << "open3d_reference.py failed";
  const json ref = json::parse(ReadFile(out));
  fs::remove(out);
  Result<Episode> ep = Decode(Open3dReaderRegistration(), json::object(), kOpen3d);
  ASSERT_TRUE(ep.ok()) << ep.status().ToString();
  const CameraStream& cam = ep->cameras[0];
  EXPECT_EQ(ref["width"], cam.depth_width);
  EXPECT_EQ(ref["height"], cam.depth_height);
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) EXPECT_EQ(cam.intrinsics[0][r * 3 + c], ref["K"][r][c].get<double>());
  }
  ASSERT_EQ(ref["world_from_camera"].size(), 5u);
  int checked = 0;
  for (int i = 0; i < 5; ++i) {
    for (int r = 0; r < 4; ++r) {
      for (int c = 0; c < 4; ++c) {
        // Open3D inverts on read (extrinsic = pose^-1); inverting back costs a few ulps.
        EXPECT_NEAR(cam.world_from_camera[i][r * 4 + c],
                    ref["world_from_camera"][i][r][c].get<double>(), 1e-12);
      }
    }
    for (const json& s : ref["depth"][i]) {
      const float want = s[2].get<float>();
      EXPECT_EQ(cam.depth_m[i][s[0].get<int>() * 640 + s[1].get<int>()], want)
          << "step " << i << " pixel " << s[0] << "," << s[1];
      ++checked;
    }
  }
  EXPECT_GT(checked, 1000);
}

TEST_F(Open3dSample, BadInputs) {
  TempDir tmp;
  const fs::path dir = CopyTree(kOpen3d, tmp.path() / "rgbd");
  // Missing depth file (named by rgbd.match).
  fs::rename(dir / "depth/00002.png", dir / "gone.png");
  EXPECT_CONTAINS(ErrorOf(Decode(Open3dReaderRegistration(), json::object(), dir)),
                  "episode open3d_rgbd/rgbd: step 2: rgbd.match: line 3: depth/00002.png is not in "
                  "the folder (" +
                      (dir / "depth/00002.png").string() + "); 1 of the 5 listed");
  fs::rename(dir / "gone.png", dir / "depth/00002.png");
  // Malformed trajectory line.
  const std::string log = ReadFile(dir / "trajectory.log");
  std::string bad = log;
  bad.replace(bad.find("0.0 0.0 0.0 1.0\n1 1 2"), 15, "0.0 0.0 1.0");
  WriteFile(dir / "trajectory.log", bad);
  EXPECT_CONTAINS(ErrorOf(Decode(Open3dReaderRegistration(), json::object(), dir)),
                  "episode open3d_rgbd/rgbd: trajectory.log: line 5: expected 4 numbers, got 3");
  WriteFile(dir / "trajectory.log", log.substr(0, log.size() / 2));
  EXPECT_CONTAINS(ErrorOf(Decode(Open3dReaderRegistration(), json::object(), dir)),
                  "trajectory.log");
  // A pose that is not rigid.
  bad = log;
  bad.replace(0, bad.find('\n', bad.find('\n') + 1), "0 0 1\n2.0 0 0 0");
  WriteFile(dir / "trajectory.log", bad);
  EXPECT_CONTAINS(ErrorOf(Decode(Open3dReaderRegistration(), json::object(), dir)),
                  "trajectory.log: line 1: frame 0: is not a rigid transform");
  WriteFile(dir / "trajectory.log", log);
  // Malformed match line.
  const std::string match = ReadFile(dir / "rgbd.match");
  WriteFile(dir / "rgbd.match", match + "depth/00005.png\n");
  EXPECT_CONTAINS(ErrorOf(Decode(Open3dReaderRegistration(), json::object(), dir)),
                  "rgbd.match: line 6: expected 'depth_file colour_file', got 1 fields");
  WriteFile(dir / "rgbd.match", match);
  // Colour of another size than depth, no registration data.
  cv::Mat small(240, 320, CV_8UC3, cv::Scalar(10, 20, 30));
  std::vector<uint8_t> jpg;
  ASSERT_TRUE(cv::imencode(".jpg", small, jpg));
  std::vector<std::string> saved = {ReadFile(dir / "color/00001.jpg")};
  WriteFile(dir / "color/00001.jpg", std::string(jpg.begin(), jpg.end()));
  EXPECT_CONTAINS(ErrorOf(Decode(Open3dReaderRegistration(), json::object(), dir)),
                  "step 1: color/00001.jpg: 320x240, earlier steps are 640x480");
  WriteFile(dir / "color/00001.jpg", saved[0]);
  // Truncated JPEG.
  WriteFile(dir / "color/00003.jpg", saved[0].substr(0, 20000));
  EXPECT_CONTAINS(ErrorOf(Decode(Open3dReaderRegistration(), json::object(), dir)),
                  "step 3: color/00003.jpg: JPEG is truncated");
  WriteFile(dir / "color/00003.jpg", ReadFile(kOpen3d / "color/00003.jpg"));
  // Intrinsics written row-major by mistake.
  const std::string cam_json = ReadFile(dir / "camera_primesense.json");
  WriteFile(dir / "camera_primesense.json",
            R"({"width": 640, "height": 480, "intrinsic_matrix": [525, 0, 319.5, 0, 525, 239.5, 0, 0, 1]})");
  EXPECT_CONTAINS(ErrorOf(Decode(Open3dReaderRegistration(), json::object(), dir)),
                  "camera_primesense.json: intrinsic_matrix: last row is not 0 0 1");
  WriteFile(dir / "camera_primesense.json",
            R"({"width": 320, "height": 240, "intrinsic_matrix": [525, 0, 0, 0, 525, 0, 319.5, 239.5, 1]})");
  EXPECT_CONTAINS(ErrorOf(Decode(Open3dReaderRegistration(), json::object(), dir)),
                  "step 0: depth/00000.png: is 640x480 but camera_primesense.json declares 320x240");
  WriteFile(dir / "camera_primesense.json", cam_json);
  ASSERT_TRUE(Decode(Open3dReaderRegistration(), json::object(), dir).ok());
}

// A partial copy: frames rgbd.match lists but the folder lacks are dropped with their poses
// (missing_frames: drop); without a match file, listings of different lengths pair by name.
TEST_F(Open3dSample, PartialCopyDropsFramesWithTheirPoses) {
  TempDir tmp;
  const fs::path dir = CopyTree(kOpen3d, tmp.path() / "rgbd");
  fs::remove(dir / "depth/00001.png");
  fs::remove(dir / "color/00003.jpg");
  auto reader = MakeReader(Open3dReaderRegistration(), json::object());
  Result<std::vector<std::string>> files = reader->InputFiles(dir.string());
  ASSERT_TRUE(files.ok()) << files.status().ToString();
  for (const std::string& f : *files) EXPECT_TRUE(fs::is_regular_file(f)) << f;
  EXPECT_CONTAINS(ErrorOf(DecodeOnly(*reader, dir)),
                  "step 1: rgbd.match: line 2: depth/00001.png is not in the folder");
  const std::vector<Mat4> poses = LogPoses();
  for (const json& match : {json(nullptr), json(false)}) {
    SCOPED_TRACE("match " + match.dump());
    auto drop = MakeReader(Open3dReaderRegistration(),
                           {{"missing_frames", "drop"}, {"match", match}, {"control_rate_hz", 10}});
    Result<Episode> ep = DecodeOnly(*drop, dir);
    ASSERT_TRUE(ep.ok()) << ep.status().ToString();
    ASSERT_EQ(ep->num_steps(), 3);
    const int kept[3] = {0, 2, 4};
    for (int i = 0; i < 3; ++i) {
      EXPECT_EQ(ep->cameras[0].world_from_camera[i], poses[kept[i]]);
      EXPECT_DOUBLE_EQ(ep->timestamps_s[i], kept[i] / 10.0);  // the gap stays in time
      EXPECT_EQ(ep->cameras[0].rgb[i],
                ReadFile(kOpen3d / "color" / ("0000" + std::to_string(kept[i]) + ".jpg")));
    }
    EXPECT_EQ(drop->Counts(),
              (json{{"missing_frames_dropped", 2}, {"episodes_with_missing_frames", 1}}));
  }
  // Without the match file the listings (4 and 4 files, different frames missing) pair by name,
  // never by position.
  EXPECT_CONTAINS(
      ErrorOf(Decode(Open3dReaderRegistration(), {{"match", false}}, dir)),
      "step 1: color/ and depth/ (paired by name): depth/00001.png is not in the folder");
}

TEST_F(Open3dSample, ListingsTimestampStateAndOptions) {
  TempDir tmp;
  const fs::path dir = CopyTree(kOpen3d, tmp.path() / "scene");
  fs::remove(dir / "rgbd.match");
  fs::remove(dir / "trajectory.log");
  const std::string err = ErrorOf(Decode(Open3dReaderRegistration(), json::object(), dir));
  EXPECT_CONTAINS(err, "no trajectory.log");
  EXPECT_CONTAINS(err, "state: timestamp");
  Result<Episode> ep =
      Decode(Open3dReaderRegistration(), {{"state", "timestamp"}, {"control_rate_hz", 30}}, dir);
  ASSERT_TRUE(ep.ok()) << ep.status().ToString();
  ASSERT_EQ(ep->num_steps(), 5);  // paired by sorted listing
  EXPECT_DOUBLE_EQ(ep->state.at(3, 0), 0.1);
  EXPECT_EQ(ep->control_rate_hz, 30);
  EXPECT_EQ(ep->cameras[0].rgb[4], ReadFile(kOpen3d / "color/00004.jpg"));
  fs::remove(dir / "depth/00004.png");
  EXPECT_CONTAINS(
      ErrorOf(Decode(Open3dReaderRegistration(), {{"state", "timestamp"}}, dir)),
      "step 4: color/ and depth/ (paired by name): depth/00004.png is not in the folder");
  ep =
      Decode(Open3dReaderRegistration(), {{"state", "timestamp"}, {"missing_frames", "drop"}}, dir);
  ASSERT_TRUE(ep.ok()) << ep.status().ToString();
  EXPECT_EQ(ep->num_steps(), 4);  // 00004.jpg left out
  // Listings with no name in common pair by position, and then must agree in length.
  fs::rename(dir / "color/00003.jpg", dir / "color/frame-3.jpg");
  fs::rename(dir / "color/00002.jpg", dir / "color/frame-2.jpg");
  fs::rename(dir / "color/00001.jpg", dir / "color/frame-1.jpg");
  fs::rename(dir / "color/00000.jpg", dir / "color/frame-0.jpg");
  ep = Decode(Open3dReaderRegistration(), {{"state", "timestamp"}}, dir);
  EXPECT_CONTAINS(ErrorOf(ep), "color/ has 5 images and depth/ has 4 and no file name in common");
  fs::remove(dir / "color/00004.jpg");
  ep = Decode(Open3dReaderRegistration(), {{"state", "timestamp"}}, dir);
  ASSERT_TRUE(ep.ok()) << ep.status().ToString();
  EXPECT_EQ(ep->cameras[0].rgb[3], ReadFile(kOpen3d / "color/00003.jpg"));
  // Intrinsics override and no JSON.
  fs::remove(dir / "camera_primesense.json");
  EXPECT_CONTAINS(ErrorOf(Decode(Open3dReaderRegistration(), {{"state", "timestamp"}}, dir)),
                  "no camera intrinsics");
  ep = Decode(Open3dReaderRegistration(),
              {{"state", "timestamp"}, {"intrinsics", {{"fx", 500}, {"fy", 501}, {"cx", 320}, {"cy", 240}}}},
              dir);
  ASSERT_TRUE(ep.ok()) << ep.status().ToString();
  EXPECT_EQ(ep->cameras[0].intrinsics[0], (Mat3{500, 0, 320, 0, 501, 240, 0, 0, 1}));
  auto reader = MakeReader(Open3dReaderRegistration(), {{"trajectory", false}});
  EXPECT_EQ(MakeReader(Open3dReaderRegistration(), reader->EffectiveOptions())->EffectiveOptions(),
            reader->EffectiveOptions());
  Result<std::unique_ptr<EpisodeReader>> bad = Open3dReaderRegistration().create({{"depthscale", 1}});
  ASSERT_FALSE(bad.ok());
  EXPECT_CONTAINS(bad.status().message(), "open3d_rgbd options: unknown option(s) depthscale");
  EXPECT_TRUE(Open3dReaderRegistration().sniff(kOpen3d.string()));
  EXPECT_FALSE(TumReaderRegistration().sniff(kOpen3d.string()));
}

// ============================== PCL grabber (shared sample) ==============================

// LZF decompression (liblzf's format), for PCL's binary_compressed PCD files.
bool LzfDecompress(const uint8_t* in, size_t in_len, uint8_t* out, size_t out_len) {
  const uint8_t* ip = in;
  const uint8_t* const in_end = in + in_len;
  uint8_t* op = out;
  uint8_t* const out_end = out + out_len;
  while (ip < in_end) {
    unsigned ctrl = *ip++;
    if (ctrl < 32) {
      ++ctrl;
      if (op + ctrl > out_end || ip + ctrl > in_end) return false;
      std::memcpy(op, ip, ctrl);
      op += ctrl;
      ip += ctrl;
    } else {
      unsigned len = ctrl >> 5;
      const uint8_t* ref = op - ((ctrl & 0x1f) << 8) - 1;
      if (len == 7) len += *ip++;
      ref -= *ip++;
      len += 2;
      if (op + len > out_end || ref < out) return false;
      for (unsigned i = 0; i < len; ++i) *op++ = *ref++;
    }
  }
  return op == out_end;
}

// z of PCL's organised cloud (fields x y z rgba, binary_compressed): row-major H x W.
std::vector<float> PcdZ(const fs::path& path, int* w, int* h) {
  const std::string s = ReadFile(path);
  size_t at = 0;
  std::string fields;
  while (true) {
    const size_t nl = s.find('\n', at);
    const std::string line = s.substr(at, nl - at);
    at = nl + 1;
    if (line.rfind("FIELDS", 0) == 0) fields = line;
    if (line.rfind("WIDTH", 0) == 0) *w = std::stoi(line.substr(6));
    if (line.rfind("HEIGHT", 0) == 0) *h = std::stoi(line.substr(7));
    if (line.rfind("DATA", 0) == 0) {
      EXPECT_EQ(line, "DATA binary_compressed");
      break;
    }
  }
  EXPECT_EQ(fields, "FIELDS x y z rgba");
  uint32_t csize, usize;
  std::memcpy(&csize, s.data() + at, 4);
  std::memcpy(&usize, s.data() + at + 4, 4);
  std::vector<uint8_t> raw(usize);
  EXPECT_TRUE(LzfDecompress(reinterpret_cast<const uint8_t*>(s.data() + at + 8), csize, raw.data(),
                            usize));
  const size_t n = static_cast<size_t>(*w) * *h;
  EXPECT_EQ(usize, n * 16);
  std::vector<float> z(n);
  std::memcpy(z.data(), raw.data() + 2 * n * 4, n * 4);  // field-major: all x, all y, all z
  return z;
}

class PclSample : public ::testing::Test {
 protected:
  void SetUp() override {
    if (!fs::exists(kPcl / "xml")) GTEST_SKIP() << "shared PCL grabber sample not present: " << kPcl;
  }
  static inline const std::vector<std::string> kFrames = {"frame_20121214T142255.814212",
                                                          "frame_20121214T142256.068683",
                                                          "frame_20121214T142256.332395"};
};

TEST_F(PclSample, ThreeFramesIntrinsicsDepthColour) {
  Result<Episode> ep = Decode(PclGrabberReaderRegistration(), {{"state", "timestamp"}}, kPcl);
  ASSERT_TRUE(ep.ok()) << ep.status().ToString();
  EXPECT_EQ(ep->id, "pcl_grabber/pcl_grabber");
  ASSERT_EQ(ep->num_steps(), 3);
  EXPECT_FALSE(ep->timestamps_synthetic);
  // 2012-12-14T14:22:55.814212 UTC.
  EXPECT_NEAR(ep->timestamps_s[0], 1355494975.814212, 1e-6);
  EXPECT_NEAR(ep->timestamps_s[2] - ep->timestamps_s[0], 0.518183, 1e-6);
  EXPECT_EQ(ep->state.names, std::vector<std::string>{"time_s"});
  const CameraStream& cam = ep->cameras[0];
  EXPECT_EQ(cam.rgb_encoding, "png");  // re-encoded from TIFF, losslessly
  EXPECT_EQ(cam.width, 640);
  EXPECT_EQ(cam.depth_width, 640);
  EXPECT_EQ(cam.depth_height, 480);
  EXPECT_TRUE(cam.world_from_camera.empty());
  for (int i = 0; i < 3; ++i) {
    SCOPED_TRACE(kFrames[i]);
    // K from the XML's <depth> block (525, 525, 320, 240 in this sample).
    EXPECT_EQ(cam.intrinsics[i], (Mat3{525, 0, 320, 0, 525, 240, 0, 0, 1}));
    cv::Mat raw = cv::imread((kPcl / "tiff" / (kFrames[i] + "_depth.tiff")).string(),
                             cv::IMREAD_UNCHANGED);
    ASSERT_EQ(raw.type(), CV_16UC1);
    for (int r = 0; r < 480; ++r) {
      for (int c = 0; c < 640; ++c) {
        ASSERT_EQ(cam.depth_m[i][r * 640 + c], static_cast<float>(raw.at<uint16_t>(r, c) * 0.001))
            << r << "," << c;
      }
    }
    // Colour: the PNG holds exactly the TIFF's pixels.
    cv::Mat tiff = cv::imread((kPcl / "tiff" / (kFrames[i] + "_rgb.tiff")).string(),
                              cv::IMREAD_UNCHANGED);
    cv::Mat png = cv::imdecode(cv::Mat(1, static_cast<int>(cam.rgb[i].size()), CV_8UC1,
                                       const_cast<char*>(cam.rgb[i].data())),
                               cv::IMREAD_UNCHANGED);
    ASSERT_EQ(png.type(), tiff.type());
    EXPECT_EQ(cv::norm(png, tiff, cv::NORM_INF), 0.0);
  }
  EXPECT_EQ(cam.depth_m[0][240 * 640 + 320], static_cast<float>(854 * 0.001));
  EXPECT_EQ(cam.depth_m[0][0], 0.0f);
}

TEST_F(PclSample, DepthEqualsPclsOwnCloud) {
  Result<Episode> ep = Decode(PclGrabberReaderRegistration(), {{"state", "timestamp"}}, kPcl);
  ASSERT_TRUE(ep.ok()) << ep.status().ToString();
  for (int i = 0; i < 3; ++i) {
    int w = 0, h = 0;
    const std::vector<float> z = PcdZ(kPcl / "pcd" / (kFrames[i] + ".pcd"), &w, &h);
    ASSERT_EQ(w, 640);
    ASSERT_EQ(h, 480);
    // PCL's grabber computed z = float(v) * 0.001f in float arithmetic; the reader rounds
    // v * 0.001 (the XML factor, in double) once, as PCL's LZFDepth16ImageReader does: the two
    // agree to 1 ulp.
    int64_t valid = 0, exact = 0;
    for (size_t p = 0; p < z.size(); ++p) {
      const float d = ep->cameras[0].depth_m[i][p];
      if (std::isnan(z[p])) {
        ASSERT_EQ(d, 0.0f) << "pixel " << p;  // PCL's NaN = our "no measurement"
      } else {
        ASSERT_LE(std::abs(d - z[p]), std::nextafter(z[p], 1e9f) - z[p]) << "pixel " << p;
        ++valid;
        exact += d == z[p];
      }
    }
    EXPECT_GT(valid, 250000);
    EXPECT_GT(exact, valid / 4);
  }
}

TEST_F(PclSample, BadInputs) {
  // No pose: the default state needs an explicit choice.
  std::string err = ErrorOf(Decode(PclGrabberReaderRegistration(), json::object(), kPcl));
  EXPECT_CONTAINS(err, "episode pcl_grabber/pcl_grabber");
  EXPECT_CONTAINS(err, "state: timestamp");

  TempDir tmp;
  const fs::path dir = CopyTree(kPcl, tmp.path() / "desk");
  fs::remove_all(dir / "pcd");
  const json ts = {{"state", "timestamp"}};
  // Missing XML.
  const fs::path xml = dir / "xml" / (kFrames[2] + ".xml");
  const std::string xml_text = ReadFile(xml);
  fs::remove(xml);
  EXPECT_CONTAINS(ErrorOf(Decode(PclGrabberReaderRegistration(), ts, dir)),
                  "episode pcl_grabber/desk: step 2: frame " + kFrames[2].substr(6) + ": xml/" +
                      kFrames[2] + ".xml is not in the folder");
  // Both overrides: no XML needed.
  Result<Episode> ep = Decode(
      PclGrabberReaderRegistration(),
      {{"state", "timestamp"}, {"z_multiplication_factor", 0.001},
       {"intrinsics", {{"fx", 570.3}, {"fy", 570.3}, {"cx", 319.5}, {"cy", 239.5}}}},
      dir);
  ASSERT_TRUE(ep.ok()) << ep.status().ToString();
  EXPECT_EQ(ep->cameras[0].intrinsics[2][0], 570.3);
  // Malformed XML value.
  std::string bad = xml_text;
  bad.replace(bad.find("<focal_length_y>525"), 19, "<focal_length_y>5x5");
  WriteFile(xml, bad);
  EXPECT_CONTAINS(ErrorOf(Decode(PclGrabberReaderRegistration(), ts, dir)),
                  "step 2: xml/" + kFrames[2] + ".xml: rgb.focal_length_y: '5x5' is not a finite number");
  // <rgb> intrinsics differing from <depth>: colour not registered, no transform.
  bad = xml_text;
  bad.replace(bad.find("<principal_point_x>320"), 22, "<principal_point_x>330");
  WriteFile(xml, bad);
  EXPECT_CONTAINS(ErrorOf(Decode(PclGrabberReaderRegistration(), ts, dir)),
                  "<rgb> and <depth> intrinsics differ");
  const json extr = {{1, 0, 0, -0.025}, {0, 1, 0, 0}, {0, 0, 1, 0}, {0, 0, 0, 1}};
  ep = Decode(PclGrabberReaderRegistration(), {{"state", "timestamp"}, {"color_from_depth", extr}},
              dir);
  ASSERT_TRUE(ep.ok()) << ep.status().ToString();
  EXPECT_EQ(ep->cameras[0].color_intrinsics[2][2], 330);
  EXPECT_EQ(ep->cameras[0].color_intrinsics[0][2], 320);
  EXPECT_EQ(ep->cameras[0].color_from_depth[1][3], -0.025);
  WriteFile(xml, xml_text);
  // Colour of another size than depth (all frames), no registration data.
  std::vector<std::string> rgb_bytes;
  cv::Mat small(240, 320, CV_8UC3, cv::Scalar(1, 2, 3));
  for (const std::string& f : kFrames) {
    rgb_bytes.push_back(ReadFile(dir / "tiff" / (f + "_rgb.tiff")));
    ASSERT_TRUE(cv::imwrite((dir / "tiff" / (f + "_rgb.tiff")).string(), small));
  }
  err = ErrorOf(Decode(PclGrabberReaderRegistration(), ts, dir));
  EXPECT_CONTAINS(err, "step 0: tiff/" + kFrames[0] + "_rgb.tiff is 320x240 but tiff/" + kFrames[0] +
                           "_depth.tiff is 640x480");
  EXPECT_CONTAINS(err, "no registration data");
  for (size_t i = 0; i < kFrames.size(); ++i) {
    WriteFile(dir / "tiff" / (kFrames[i] + "_rgb.tiff"), rgb_bytes[i]);
  }
  // Missing depth image of a colour frame.
  fs::rename(dir / "tiff" / (kFrames[0] + "_depth.tiff"), dir / "elsewhere.tiff");
  EXPECT_CONTAINS(ErrorOf(Decode(PclGrabberReaderRegistration(), ts, dir)),
                  "step 0: frame " + kFrames[0].substr(6) + ": tiff/" + kFrames[0] +
                      "_depth.tiff is not in the folder");
  fs::rename(dir / "elsewhere.tiff", dir / "tiff" / (kFrames[0] + "_depth.tiff"));
  // Undecodable depth TIFF.
  const fs::path depth = dir / "tiff" / (kFrames[0] + "_depth.tiff");
  const std::string depth_bytes = ReadFile(depth);
  WriteFile(depth, depth_bytes.substr(0, 64));
  EXPECT_CONTAINS(ErrorOf(Decode(PclGrabberReaderRegistration(), ts, dir)),
                  "step 0: tiff/" + kFrames[0] + "_depth.tiff: image decode failed");
  WriteFile(depth, depth_bytes);
  ASSERT_TRUE(Decode(PclGrabberReaderRegistration(), ts, dir).ok());
  EXPECT_TRUE(PclGrabberReaderRegistration().sniff(dir.string()));
  EXPECT_TRUE(PclGrabberReaderRegistration().sniff(tmp.path().string()));
}

// A partial copy of grabber frames: each frame lacking its colour, depth or XML is the episode's
// error naming the frame, or is dropped (missing_frames: drop) and counted.
TEST_F(PclSample, PartialCopyErrorOrDrop) {
  TempDir tmp;
  const fs::path dir = CopyTree(kPcl, tmp.path() / "desk");
  fs::remove_all(dir / "pcd");
  fs::remove(dir / "tiff" / (kFrames[1] + "_rgb.tiff"));
  fs::remove(dir / "xml" / (kFrames[2] + ".xml"));
  auto reader = MakeReader(PclGrabberReaderRegistration(), {{"state", "timestamp"}});
  Result<std::vector<std::string>> files = reader->InputFiles(dir.string());
  ASSERT_TRUE(files.ok()) << files.status().ToString();
  const std::string err = ErrorOf(DecodeOnly(*reader, dir));
  EXPECT_CONTAINS(err, "step 1: frame " + kFrames[1].substr(6) + ": tiff/" + kFrames[1] +
                           "_rgb.tiff is not in the folder");
  EXPECT_CONTAINS(err, "2 of the 3 listed steps lack a file");
  auto drop = MakeReader(PclGrabberReaderRegistration(),
                         {{"state", "timestamp"}, {"missing_frames", "drop"}});
  Result<Episode> ep = DecodeOnly(*drop, dir);
  ASSERT_TRUE(ep.ok()) << ep.status().ToString();
  ASSERT_EQ(ep->num_steps(), 1);
  EXPECT_NEAR(ep->timestamps_s[0], 1355494975.814212, 1e-6);
  EXPECT_EQ(drop->Counts(),
            (json{{"missing_frames_dropped", 2}, {"episodes_with_missing_frames", 1}}));
  // With both XML values overridden the XML is not needed: only the colour-less frame drops.
  ep = Decode(PclGrabberReaderRegistration(),
              {{"state", "timestamp"},
               {"missing_frames", "drop"},
               {"z_multiplication_factor", 0.001},
               {"intrinsics", {{"fx", 525}, {"fy", 525}, {"cx", 320}, {"cy", 240}}}},
              dir);
  ASSERT_TRUE(ep.ok()) << ep.status().ToString();
  EXPECT_EQ(ep->num_steps(), 2);
}

TEST(PclIsoTime, ParsesLikeBoostFromIsoString) {
  EXPECT_NEAR(*ParsePclIsoTime("20121214T142255.814212"), 1355494975.814212, 1e-6);
  EXPECT_EQ(*ParsePclIsoTime("19700101T000000"), 0.0);
  EXPECT_EQ(*ParsePclIsoTime("20000301T000001"), 951868801.0);
  EXPECT_FALSE(ParsePclIsoTime("20121214 142255"));
  EXPECT_FALSE(ParsePclIsoTime("20121314T142255"));
  EXPECT_FALSE(ParsePclIsoTime("20121214T142255."));
}

TEST(PclXml, TwoTopLevelElementsAsPclWritesThem) {
  Result<PclCameraXml> x = ParsePclCameraXml(
      "<?xml version=\"1.0\" encoding=\"utf-8\"?>\n<rgb>\n\t<focal_length_x>520.5</focal_length_x>"
      "<focal_length_y>521</focal_length_y><principal_point_x>310</principal_point_x>"
      "<principal_point_y>250</principal_point_y></rgb>\n<depth><focal_length_x>575</focal_length_x>"
      "<focal_length_y>576</focal_length_y><principal_point_x>319.5</principal_point_x>"
      "<principal_point_y>239.5</principal_point_y><z_multiplication_factor>0.0002"
      "</z_multiplication_factor></depth>\n");
  ASSERT_TRUE(x.ok()) << x.status().ToString();
  EXPECT_TRUE(x->has_rgb);
  EXPECT_EQ(x->rgb_fx, 520.5);
  EXPECT_EQ(x->depth_fy, 576);
  EXPECT_EQ(x->depth_cx, 319.5);
  EXPECT_EQ(*x->z_multiplication_factor, 0.0002);
  EXPECT_FALSE(ParsePclCameraXml("<depth><focal_length_x>1</focal_length_x></depth>").ok());
  EXPECT_FALSE(ParsePclCameraXml("<depth><focal_length_x>").ok());
}

}  // namespace
}  // namespace lastcot
