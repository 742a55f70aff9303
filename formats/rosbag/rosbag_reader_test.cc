#include "formats/rosbag/rosbag_reader.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <thread>

#include "formats/rosbag/rosbag_test_bags.h"

namespace lastcot {
namespace {

namespace fs = std::filesystem;
using Json = nlohmann::json;

const std::string kRealBag = std::string(LASTCOT_SHARED_DATA) + "/rosbag/realsense_d435.bag";
const std::string kRsDepth = "/device_0/sensor_0/Depth_0/image/data";
const std::string kRsColor = "/device_0/sensor_1/Color_0/image/data";
const std::string kRsDepthInfo = "/device_0/sensor_0/Depth_0/info/camera_info";
const std::string kRsColorInfo = "/device_0/sensor_1/Color_0/info/camera_info";

bool HaveRealBag() { return fs::exists(kRealBag); }
#define SKIP_WITHOUT_REAL_BAG()                                                              \
  do {                                                                                       \
    if (!HaveRealBag()) {                                                                    \
      GTEST_SKIP() << kRealBag << " is absent (the shared data set is not on this machine)"; \
    }                                                                                        \
  } while (0)

Result<std::unique_ptr<EpisodeReader>> MakeReader(const Json& options) {
  return RosbagReaderRegistration().create(options);
}

Result<RosbagOptions> Options(const Json& j) { return RosbagOptions::FromJson(j); }

Result<Episode> Read(const std::string& bag, const Json& options, RosbagStats* stats = nullptr) {
  Result<RosbagOptions> o = Options(options);
  if (!o.ok()) return o.status();
  return ReadRosbagEpisode(bag, "test/" + fs::path(bag).stem().string(), "test", *o, stats);
}

std::vector<RawItem> AllItems(const EpisodeReader& reader, const std::string& input) {
  std::vector<RawItem> items;
  auto cursor = reader.Open(input);
  EXPECT_TRUE(cursor.ok()) << cursor.status().message();
  if (!cursor.ok()) return items;
  while (true) {
    auto item = (*cursor)->Next();
    EXPECT_TRUE(item.ok()) << item.status().message();
    if (!item.ok() || !item->has_value()) break;
    items.push_back(std::move(**item));
  }
  return items;
}

// Row-major rotation of a unit quaternion (x, y, z, w), written out independently of the reader.
std::array<double, 9> Rotation(double x, double y, double z, double w) {
  const double n = std::sqrt(x * x + y * y + z * z + w * w);
  x /= n, y /= n, z /= n, w /= n;
  return {
      w * w + x * x - y * y - z * z, 2 * (x * y - w * z),           2 * (x * z + w * y),
      2 * (x * y + w * z),           w * w - x * x + y * y - z * z, 2 * (y * z - w * x),
      2 * (x * z - w * y),           2 * (y * z + w * x),           w * w - x * x - y * y + z * z};
}

void ExpectRigid(const Mat4& m) {
  for (int a = 0; a < 3; ++a) {
    for (int b = 0; b < 3; ++b) {
      double dot = 0;
      for (int k = 0; k < 3; ++k) dot += m[k * 4 + a] * m[k * 4 + b];
      EXPECT_NEAR(dot, a == b ? 1.0 : 0.0, 1e-9) << a << "," << b;
    }
  }
  EXPECT_EQ(m[12], 0);
  EXPECT_EQ(m[13], 0);
  EXPECT_EQ(m[14], 0);
  EXPECT_EQ(m[15], 1);
}

cv::Mat DecodePng(const std::string& png) {
  return cv::imdecode(
      cv::Mat(1, static_cast<int>(png.size()), CV_8UC1, const_cast<char*>(png.data())),
      cv::IMREAD_UNCHANGED);
}

uint16_t Raw16(const testbags::ImageData& img, int r, int c) {
  const uint8_t* p = img.data.data() + static_cast<size_t>(r) * img.step + 2 * c;
  return img.big_endian ? static_cast<uint16_t>(p[0] << 8 | p[1])
                        : static_cast<uint16_t>(p[0] | p[1] << 8);
}

class TempDir : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("lastcot_rosbag_test_" + std::to_string(::getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }
  std::string Path(const std::string& name) const { return (dir_ / name).string(); }
  fs::path dir_;
};

// ---------------------------------------------------------------------------------------------
// The real D435 recording.

TEST(RosbagRealBag, TopicsAreTheLibrealsenseLayout) {
  SKIP_WITHOUT_REAL_BAG();
  const std::vector<std::string> topics = testbags::ListTopics(kRealBag);
  for (const std::string& t :
       {kRsDepth + " sensor_msgs/Image", kRsColor + " sensor_msgs/Image",
        kRsDepthInfo + " sensor_msgs/CameraInfo", kRsColorInfo + " sensor_msgs/CameraInfo",
        std::string("/device_0/sensor_0/Depth_0/tf/0 geometry_msgs/Transform"),
        std::string("/device_0/sensor_1/Color_0/tf/0 geometry_msgs/Transform"),
        std::string("/device_0/sensor_0/option/Depth_Units/value std_msgs/Float32"),
        std::string("/device_0/sensor_0/Depth_0/info realsense_msgs/StreamInfo")}) {
    EXPECT_NE(std::find(topics.begin(), topics.end(), t), topics.end()) << t;
  }
}

TEST(RosbagRealBag, DefaultToleranceFindsNoPairsAndSaysWhy) {
  SKIP_WITHOUT_REAL_BAG();
  // The sample's colour stream starts 0.16 s after its last depth frame: with half a frame
  // (1/60 s at 30 fps) no pair matches, and the error says so instead of pairing far frames.
  auto reader = MakeReader({{"state", "timestamp"}});
  ASSERT_TRUE(reader.ok()) << reader.status().message();
  std::vector<RawItem> items = AllItems(**reader, kRealBag);
  ASSERT_EQ(items.size(), 1u);
  Result<Episode> ep = (*reader)->Decode(items[0]);
  ASSERT_FALSE(ep.ok());
  const std::string& m = ep.status().message();
  EXPECT_EQ(ep.status().code(), StatusCode::kInvalidData);
  EXPECT_NE(m.find("episode rosbag/realsense_d435"), std::string::npos) << m;
  EXPECT_NE(m.find(fs::path(kRealBag).lexically_normal().string()), std::string::npos) << m;
  EXPECT_NE(m.find("no depth frame has a colour frame within 0.016667 s"), std::string::npos) << m;
  EXPECT_NE(m.find("6 depth frames"), std::string::npos) << m;
  EXPECT_NE(m.find("5 colour frames"), std::string::npos) << m;
  EXPECT_NE(m.find("nearest pair 0.160"), std::string::npos) << m;
}

TEST(RosbagRealBag, DepthOnly) {
  SKIP_WITHOUT_REAL_BAG();
  RosbagStats stats;
  Result<Episode> ep = Read(kRealBag, {{"state", "timestamp"}, {"color_topic", ""}}, &stats);
  ASSERT_TRUE(ep.ok()) << ep.status().message();
  const std::vector<testbags::ImageData> depth = testbags::ReadImages(kRealBag, kRsDepth);
  const std::vector<testbags::CameraInfoData> info =
      testbags::ReadCameraInfos(kRealBag, kRsDepthInfo);
  const std::vector<float> units =
      testbags::ReadFloat32s(kRealBag, "/device_0/sensor_0/option/Depth_Units/value");
  ASSERT_EQ(depth.size(), 6u);
  ASSERT_EQ(info.size(), 1u);
  ASSERT_EQ(units.size(), 1u);

  ASSERT_EQ(ep->num_steps(), 6);
  EXPECT_EQ(stats.depth_frames, 6);
  EXPECT_EQ(stats.steps, 6);
  EXPECT_EQ(stats.depth_scale_source, "Depth_Units topic");
  EXPECT_EQ(stats.depth_scale, static_cast<double>(units[0]));
  EXPECT_NEAR(stats.depth_scale, 0.001, 1e-9);
  EXPECT_NEAR(stats.sync_tolerance_s, 1.0 / 60, 1e-9);
  EXPECT_EQ(ep->control_rate_hz, 30.0);
  EXPECT_FALSE(ep->timestamps_synthetic);
  EXPECT_EQ(ep->timestamps_s[0], 0.0);
  for (int64_t i = 0; i < ep->num_steps(); ++i) {
    if (i > 0) {
      EXPECT_GT(ep->timestamps_s[i], ep->timestamps_s[i - 1]);
    }
    EXPECT_NEAR(ep->timestamps_s[i], (depth[i].stamp_ns - depth[0].stamp_ns) * 1e-9, 1e-12);
  }
  ASSERT_EQ(ep->state.names, std::vector<std::string>{"time_s"});
  for (int64_t i = 0; i < ep->num_steps(); ++i) EXPECT_EQ(ep->state.at(i, 0), ep->timestamps_s[i]);

  ASSERT_EQ(ep->cameras.size(), 1u);
  const CameraStream& cam = ep->cameras[0];
  EXPECT_EQ(cam.name, "realsense");
  EXPECT_EQ(cam.source_key, kRsDepth);
  EXPECT_TRUE(cam.rgb.empty());
  EXPECT_TRUE(cam.color_from_depth.empty());
  EXPECT_EQ(cam.depth_width, 640);
  EXPECT_EQ(cam.depth_height, 480);
  ASSERT_EQ(cam.intrinsics.size(), 6u);
  for (const Mat3& k : cam.intrinsics) {
    for (int i = 0; i < 9; ++i) EXPECT_EQ(k[i], info[0].k[i]);
  }
  EXPECT_NEAR(cam.intrinsics[0][0], 388.1655884, 1e-6);  // fx of this D435 at 640x480
  const Mat4 identity = {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1};
  for (const Mat4& m : cam.world_from_camera) EXPECT_EQ(m, identity);

  const double scale = units[0];
  int nonzero = 0;
  for (int64_t s = 0; s < ep->num_steps(); ++s) {
    ASSERT_EQ(depth[s].encoding, "mono16");
    for (auto [r, c] : std::vector<std::pair<int, int>>{
             {0, 0}, {240, 320}, {100, 500}, {479, 639}, {300, 123}, {50, 600}}) {
      const uint16_t raw = Raw16(depth[s], r, c);
      nonzero += raw != 0;
      EXPECT_EQ(cam.depth_m[s][r * 640 + c], static_cast<float>(raw * scale))
          << "step " << s << " pixel " << r << "," << c;
    }
  }
  EXPECT_GT(nonzero, 10);  // the sample pixels are mostly real measurements
}

TEST(RosbagRealBag, ColourWithAWideTolerance) {
  SKIP_WITHOUT_REAL_BAG();
  RosbagStats stats;
  Result<Episode> ep = Read(kRealBag, {{"state", "timestamp"}, {"sync_tolerance_s", 0.2}}, &stats);
  ASSERT_TRUE(ep.ok()) << ep.status().message();
  // Only the last depth frame (0.1605 s before the first colour frame) pairs; the 5th is 0.1948 s
  // away from the same colour frame, which a colour frame serves once.
  EXPECT_EQ(ep->num_steps(), 1);
  EXPECT_EQ(stats.depth_without_color, 5);
  EXPECT_EQ(stats.color_unused, 4);
  EXPECT_EQ(stats.registration, "bag extrinsics");

  const std::vector<testbags::ImageData> depth = testbags::ReadImages(kRealBag, kRsDepth);
  const std::vector<testbags::ImageData> color = testbags::ReadImages(kRealBag, kRsColor);
  const std::vector<testbags::CameraInfoData> cinfo =
      testbags::ReadCameraInfos(kRealBag, kRsColorInfo);
  const auto ctf = testbags::ReadTransforms(kRealBag, "/device_0/sensor_1/Color_0/tf/0");
  const auto dtf = testbags::ReadTransforms(kRealBag, "/device_0/sensor_0/Depth_0/tf/0");
  ASSERT_EQ(color.size(), 5u);
  ASSERT_EQ(ctf.size(), 1u);
  ASSERT_EQ(dtf.size(), 1u);

  const CameraStream& cam = ep->cameras[0];
  EXPECT_EQ(cam.rgb_encoding, "png");
  EXPECT_EQ(cam.width, 640);
  EXPECT_EQ(cam.height, 480);
  ASSERT_EQ(cam.rgb.size(), 1u);
  // The colour PNG decodes to the recorded rgb8 pixels.
  ASSERT_EQ(color[0].encoding, "rgb8");
  cv::Mat png = DecodePng(cam.rgb[0]);
  ASSERT_EQ(png.type(), CV_8UC3);
  ASSERT_EQ(png.cols, 640);
  ASSERT_EQ(png.rows, 480);
  int64_t mismatches = 0;
  for (int r = 0; r < 480; ++r) {
    const uint8_t* src = color[0].data.data() + static_cast<size_t>(r) * color[0].step;
    const uint8_t* bgr = png.ptr<uint8_t>(r);
    for (int c = 0; c < 640; ++c) {
      mismatches += src[3 * c] != bgr[3 * c + 2] || src[3 * c + 1] != bgr[3 * c + 1] ||
                    src[3 * c + 2] != bgr[3 * c];
    }
  }
  EXPECT_EQ(mismatches, 0);

  // Depth of the matched (last) depth frame.
  EXPECT_EQ(cam.depth_m[0][240 * 640 + 320],
            static_cast<float>(Raw16(depth[5], 240, 320) * static_cast<double>(0.001f)));
  // Colour intrinsics = the colour CameraInfo.
  ASSERT_EQ(cam.color_intrinsics.size(), 1u);
  for (int i = 0; i < 9; ++i) EXPECT_EQ(cam.color_intrinsics[0][i], cinfo[0].k[i]);

  // color_from_depth: rigid, = the colour stream's extrinsics (the depth stream is the
  // reference: its transform is the identity).
  ASSERT_EQ(cam.color_from_depth.size(), 1u);
  const Mat4& x = cam.color_from_depth[0];
  ExpectRigid(x);
  const auto R = Rotation(ctf[0][3], ctf[0][4], ctf[0][5], ctf[0][6]);
  const auto Rd = Rotation(dtf[0][3], dtf[0][4], dtf[0][5], dtf[0][6]);
  for (int i = 0; i < 9; ++i) EXPECT_NEAR(Rd[i], i % 4 == 0 ? 1.0 : 0.0, 1e-12);
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) EXPECT_NEAR(x[r * 4 + c], R[r * 3 + c], 1e-12);
    EXPECT_NEAR(x[r * 4 + 3], ctf[0][r], 1e-12);
  }
  const double baseline = std::sqrt(x[3] * x[3] + x[7] * x[7] + x[11] * x[11]);
  EXPECT_GT(baseline, 0.010);  // the D435 colour camera sits ~15 mm from the depth origin
  EXPECT_LT(baseline, 0.020);
}

TEST_F(TempDir, RealBagTruncated) {
  SKIP_WITHOUT_REAL_BAG();
  const std::string bag = Path("truncated.bag");
  {
    std::ifstream in(kRealBag, std::ios::binary);
    std::string bytes(3000000, '\0');
    in.read(bytes.data(), static_cast<std::streamsize>(bytes.size()));
    std::ofstream(bag, std::ios::binary).write(bytes.data(), in.gcount());
  }
  auto reader = MakeReader({{"state", "timestamp"}});
  ASSERT_TRUE(reader.ok());
  std::vector<RawItem> items = AllItems(**reader, bag);
  ASSERT_EQ(items.size(), 1u);
  Result<Episode> ep = (*reader)->Decode(items[0]);
  ASSERT_FALSE(ep.ok());
  EXPECT_EQ(ep.status().code(), StatusCode::kDataLoss);
  const std::string& m = ep.status().message();
  EXPECT_NE(m.find("episode " + fs::path(dir_).filename().string() + "/truncated"),
            std::string::npos)
      << m;
  EXPECT_NE(m.find(bag), std::string::npos) << m;
  EXPECT_NE(m.find("truncated: the bag's index should start at byte"), std::string::npos) << m;
  EXPECT_NE(m.find("the file has 3000000 bytes"), std::string::npos) << m;
}

TEST_F(TempDir, RealBagCorruptChunk) {
  SKIP_WITHOUT_REAL_BAG();
  const std::string bag = Path("corrupt.bag");
  fs::copy_file(kRealBag, bag);
  fs::permissions(bag, fs::perms::owner_write, fs::perm_options::add);
  {
    std::fstream f(bag, std::ios::in | std::ios::out | std::ios::binary);
    f.seekp(1500000);
    const std::string junk(5000, '\xff');
    f.write(junk.data(), static_cast<std::streamsize>(junk.size()));
  }
  Result<Episode> ep = Read(bag, {{"state", "timestamp"}});
  ASSERT_FALSE(ep.ok());
  EXPECT_EQ(ep.status().code(), StatusCode::kDataLoss);
  const std::string& m = ep.status().message();
  EXPECT_NE(m.find(bag), std::string::npos) << m;
  EXPECT_NE(m.find("episode test/corrupt"), std::string::npos) << m;
  EXPECT_NE(m.find("topic /device_0/"), std::string::npos) << m;
  EXPECT_NE(m.find("cannot read the message (corrupt bag?)"), std::string::npos) << m;
}

TEST_F(TempDir, NotABagAndUnindexedBag) {
  std::ofstream(Path("text.bag")) << "hello, this is not a bag at all";
  Result<Episode> ep = Read(Path("text.bag"), {{"state", "timestamp"}});
  ASSERT_FALSE(ep.ok());
  EXPECT_EQ(ep.status().code(), StatusCode::kDataLoss);
  EXPECT_NE(ep.status().message().find("not a ROS1 bag"), std::string::npos);

  // A bag whose header says index_pos = 0 (a recording that was never closed).
  std::string bytes = "#ROSBAG V2.0\n";
  std::string header;
  auto field = [&](const std::string& name, const std::string& value) {
    const uint32_t n = static_cast<uint32_t>(name.size() + 1 + value.size());
    header.append(reinterpret_cast<const char*>(&n), 4);
    header += name + "=" + value;
  };
  field("op", std::string(1, '\x03'));
  field("index_pos", std::string(8, '\0'));
  const uint32_t hl = static_cast<uint32_t>(header.size());
  bytes.append(reinterpret_cast<const char*>(&hl), 4);
  bytes += header;
  bytes.append(4, '\0');
  std::ofstream(Path("open.bag"), std::ios::binary) << bytes;
  ep = Read(Path("open.bag"), {{"state", "timestamp"}});
  ASSERT_FALSE(ep.ok());
  EXPECT_NE(ep.status().message().find("not indexed"), std::string::npos) << ep.status().message();
}

// ---------------------------------------------------------------------------------------------
// Synthetic bags written with Debian's message types.

constexpr int64_t kT0 = 1700000000LL * 1000000000LL;  // an epoch time in ns
constexpr int64_t kFrame = 33333333;                  // 30 fps

struct Synth {
  uint32_t dw = 8, dh = 6, cw = 8, ch = 6;
  std::vector<int64_t> depth_ns, color_ns;  // header stamps; bag time = stamp - kT0 + 1 s
  std::string depth_enc = "16UC1", color_enc = "rgb8";
  bool depth_info = true, color_info = true, tf = true, units_topic = true, stream_info = true;
  bool file_version = true;
  float units = 0.001f;
  std::optional<float> image_units;  // librealsense's appended depth_units
  uint32_t info_w = 0, info_h = 0;   // 0 = the image size
  std::array<double, 4> color_q = {0, 0, 0.0998334, 0.9950042};  // 0.2 rad about z
  std::array<double, 3> color_t = {0.015, 0.001, -0.002};
  bool big_endian = false;
  uint32_t depth_step = 0, color_step = 0;  // 0 = packed
};

int64_t BagNs(int64_t stamp) { return stamp - kT0 + 1000000000; }

uint16_t DepthRaw(size_t frame, uint32_t r, uint32_t c, uint32_t w) {
  return static_cast<uint16_t>(1000 + 100 * frame + r * w + c);
}
std::array<uint8_t, 3> ColorRgb(size_t frame, uint32_t r, uint32_t c) {
  return {static_cast<uint8_t>(10 * frame + r), static_cast<uint8_t>(5 * c),
          static_cast<uint8_t>(200 - frame)};
}

std::vector<uint8_t> DepthBytes(const Synth& s, size_t frame) {
  const uint32_t bpp = s.depth_enc == "32FC1" ? 4 : 2;
  const uint32_t step = s.depth_step ? s.depth_step : s.dw * bpp;
  std::vector<uint8_t> data(static_cast<size_t>(step) * s.dh, 0xee);
  for (uint32_t r = 0; r < s.dh; ++r) {
    for (uint32_t c = 0; c < s.dw; ++c) {
      uint8_t* p = data.data() + r * step + c * bpp;
      if (bpp == 4) {
        float v = 0.5f + 0.25f * static_cast<float>(frame) + 0.01f * static_cast<float>(c);
        if (r == 0 && c == 0) v = std::numeric_limits<float>::quiet_NaN();
        if (r == 0 && c == 1) v = std::numeric_limits<float>::infinity();
        std::memcpy(p, &v, 4);
      } else {
        const uint16_t v = (r == 1 && c == 1) ? 0 : DepthRaw(frame, r, c, s.dw);
        p[0] = static_cast<uint8_t>(s.big_endian ? v >> 8 : v & 0xff);
        p[1] = static_cast<uint8_t>(s.big_endian ? v & 0xff : v >> 8);
      }
    }
  }
  return data;
}

std::vector<uint8_t> ColorBytes(const Synth& s, size_t frame) {
  const bool bgr = s.color_enc == "bgr8";
  const uint32_t step = s.color_step ? s.color_step : s.cw * 3;
  std::vector<uint8_t> data(static_cast<size_t>(step) * s.ch, 0x77);
  for (uint32_t r = 0; r < s.ch; ++r) {
    for (uint32_t c = 0; c < s.cw; ++c) {
      const auto rgb = ColorRgb(frame, r, c);
      uint8_t* p = data.data() + r * step + c * 3;
      p[0] = bgr ? rgb[2] : rgb[0];
      p[1] = rgb[1];
      p[2] = bgr ? rgb[0] : rgb[2];
    }
  }
  return data;
}

const std::array<double, 9> kDepthK = {5.5, 0, 4, 0, 5.5, 3, 0, 0, 1};
const std::array<double, 9> kColorK = {6.25, 0, 3.9, 0, 6.5, 3.1, 0, 0, 1};

void WriteSynth(const std::string& path, const Synth& s) {
  testbags::Writer w(path);
  if (s.file_version) w.UInt32("/file_version", 1, 3);
  if (s.stream_info) w.StreamInfo("/device_0/sensor_0/Depth_0/info", 1, 30, "mono16");
  if (s.depth_info) {
    w.CameraInfo(kRsDepthInfo, 1, s.info_w ? s.info_w : s.dw, s.info_h ? s.info_h : s.dh, kDepthK);
  }
  if (s.color_info) w.CameraInfo(kRsColorInfo, 1, s.cw, s.ch, kColorK, {0.1, 0, 0, 0, 0});
  if (s.units_topic) w.Float32("/device_0/sensor_0/option/Depth_Units/value", 1, s.units);
  if (s.tf) {
    w.Transform("/device_0/sensor_0/Depth_0/tf/0", 1, {0, 0, 0}, {0, 0, 0, 1});
    w.Transform("/device_0/sensor_1/Color_0/tf/0", 1, s.color_t, s.color_q);
  }
  for (size_t i = 0; i < s.depth_ns.size(); ++i) {
    w.Image(kRsDepth, BagNs(s.depth_ns[i]), s.depth_ns[i], s.dw, s.dh, s.depth_enc,
            DepthBytes(s, i), s.depth_step, s.big_endian, s.image_units);
  }
  for (size_t i = 0; i < s.color_ns.size(); ++i) {
    w.Image(kRsColor, BagNs(s.color_ns[i]), s.color_ns[i], s.cw, s.ch, s.color_enc,
            ColorBytes(s, i), s.color_step);
  }
  w.Close();
}

std::vector<int64_t> Times(int n, int64_t offset = 0, std::vector<int> drop = {}) {
  std::vector<int64_t> t;
  for (int i = 0; i < n; ++i) {
    if (std::find(drop.begin(), drop.end(), i) == drop.end())
      t.push_back(kT0 + offset + i * kFrame);
  }
  return t;
}

TEST(RosbagMatch, NearestUniqueAndTolerance) {
  // b has a gap; a[1] and a[2] both want b[1]; the closer keeps it.
  const std::vector<int64_t> a = {0, 100, 130, 300, 1000};
  const std::vector<int64_t> b = {5, 120, 290};
  EXPECT_EQ(MatchNearest(a, b, 20, false), (std::vector<int64_t>{0, 1, 1, 2, -1}));
  EXPECT_EQ(MatchNearest(a, b, 20, true), (std::vector<int64_t>{0, -1, 1, 2, -1}));
  // Ties: the earlier b for one a; the earlier a for one b.
  EXPECT_EQ(MatchNearest({10}, {0, 20}, 10, false), (std::vector<int64_t>{0}));
  EXPECT_EQ(MatchNearest({0, 20}, {10}, 10, true), (std::vector<int64_t>{0, -1}));
  EXPECT_EQ(MatchNearest({1, 2}, {}, 10, true), (std::vector<int64_t>{-1, -1}));
  EXPECT_EQ(MatchNearest({}, {1}, 10, true), (std::vector<int64_t>{}));
  // Exactly at the tolerance matches.
  EXPECT_EQ(MatchNearest({0}, {17}, 17, true), (std::vector<int64_t>{0}));
  EXPECT_EQ(MatchNearest({0}, {18}, 17, true), (std::vector<int64_t>{-1}));
}

// A chunk header whose uncompressed size says 4 GB: rosbag would allocate it before reading.
TEST_F(TempDir, HugeChunkSizeIsAnErrorNotAnAllocation) {
  Synth s;
  WriteSynth(Path("s.bag"), s);
  std::ifstream in(Path("s.bag"), std::ios::binary);
  std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  const std::string field("\x09\x00\x00\x00size=", 9);
  const size_t at = bytes.find(field);
  ASSERT_NE(at, std::string::npos);
  bytes.replace(at + field.size(), 4, std::string(4, '\xff'));
  std::ofstream(Path("huge.bag"), std::ios::binary) << bytes;
  Result<Episode> ep = Read(Path("huge.bag"), {{"state", "timestamp"}});
  ASSERT_FALSE(ep.ok());
  EXPECT_NE(ep.status().message().find("uncompressed size of 4294967295 bytes"), std::string::npos)
      << ep.status().message();
}

TEST_F(TempDir, SyntheticMatchingDropsAndCounts) {
  Synth s;
  s.depth_ns = Times(10);
  s.color_ns = Times(10, 5000000, {3, 7});  // colour 5 ms later, frames 3 and 7 lost
  s.color_ns.push_back(kT0 + 20 * kFrame);  // one colour frame far after the end
  WriteSynth(Path("s.bag"), s);
  RosbagStats stats;
  Result<Episode> ep = Read(Path("s.bag"), {{"state", "timestamp"}}, &stats);
  ASSERT_TRUE(ep.ok()) << ep.status().message();
  EXPECT_EQ(ep->num_steps(), 8);
  EXPECT_EQ(stats.depth_frames, 10);
  EXPECT_EQ(stats.color_frames, 9);
  EXPECT_EQ(stats.depth_without_color, 2);
  EXPECT_EQ(stats.color_unused, 1);
  EXPECT_NEAR(stats.sync_tolerance_s, 0.016666667, 1e-12);
  const std::vector<size_t> depth_frames = {0, 1, 2, 4, 5, 6, 8, 9};
  const CameraStream& cam = ep->cameras[0];
  for (size_t k = 0; k < depth_frames.size(); ++k) {
    const size_t d = depth_frames[k];
    EXPECT_NEAR(ep->timestamps_s[k], d * kFrame * 1e-9, 1e-12);
    EXPECT_EQ(cam.depth_m[k][2 * 8 + 3],
              static_cast<float>(DepthRaw(d, 2, 3, 8) * static_cast<double>(0.001f)));
    EXPECT_EQ(cam.depth_m[k][1 * 8 + 1], 0.0f);  // raw 0 stays "no measurement"
    // The colour frame written at the same index as the depth frame (its message index on the
    // topic is d minus the frames dropped before it).
    const size_t color_index = d - (d > 3) - (d > 7);
    cv::Mat png = DecodePng(cam.rgb[k]);
    ASSERT_EQ(png.type(), CV_8UC3);
    const auto rgb = ColorRgb(color_index, 4, 6);
    const uint8_t* px = png.ptr<uint8_t>(4) + 3 * 6;
    EXPECT_EQ(px[2], rgb[0]);
    EXPECT_EQ(px[1], rgb[1]);
    EXPECT_EQ(px[0], rgb[2]);
    for (int i = 0; i < 9; ++i) EXPECT_EQ(cam.intrinsics[k][i], kDepthK[i]);
    for (int i = 0; i < 9; ++i) EXPECT_EQ(cam.color_intrinsics[k][i], kColorK[i]);
    ExpectRigid(cam.color_from_depth[k]);
  }
  // color_from_depth = R(q) with t, as written (the depth stream is the reference).
  const auto R = Rotation(s.color_q[0], s.color_q[1], s.color_q[2], s.color_q[3]);
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c)
      EXPECT_NEAR(cam.color_from_depth[0][r * 4 + c], R[r * 3 + c], 1e-12);
    EXPECT_NEAR(cam.color_from_depth[0][r * 4 + 3], s.color_t[r], 1e-12);
  }
  EXPECT_NEAR(cam.color_from_depth[0][1], -std::sin(0.2), 1e-6);
}

TEST_F(TempDir, SyntheticDepthReferenceNotIdentity) {
  // Both streams have extrinsics to a third reference: color_from_depth = C * inverse(D).
  Synth s;
  s.depth_ns = Times(2);
  s.color_ns = Times(2);
  s.tf = false;
  WriteSynth(Path("s.bag"), s);
  {
    // Append the extrinsics to a copy: write a second bag with everything plus the tfs.
    testbags::Writer w(Path("t.bag"));
    w.StreamInfo("/device_0/sensor_0/Depth_0/info", 1, 30, "mono16");
    w.CameraInfo(kRsDepthInfo, 1, s.dw, s.dh, kDepthK);
    w.CameraInfo(kRsColorInfo, 1, s.cw, s.ch, kColorK);
    w.Transform("/device_0/sensor_0/Depth_0/tf/1", 1, {0.1, 0, 0}, {0, 0, 0.0998334, 0.9950042});
    w.Transform("/device_0/sensor_1/Color_0/tf/1", 1, {0.1, 0.05, 0}, {0, 0, 0, 1});
    for (size_t i = 0; i < 2; ++i) {
      w.Image(kRsDepth, BagNs(s.depth_ns[i]), s.depth_ns[i], s.dw, s.dh, "16UC1", DepthBytes(s, i));
      w.Image(kRsColor, BagNs(s.color_ns[i]), s.color_ns[i], s.cw, s.ch, "rgb8", ColorBytes(s, i));
    }
  }
  Result<Episode> ep = Read(Path("t.bag"), {{"state", "timestamp"}});
  ASSERT_TRUE(ep.ok()) << ep.status().message();
  const Mat4& x = ep->cameras[0].color_from_depth[0];
  ExpectRigid(x);
  // A point at the depth origin: in the reference frame it is -R_d^T t_d; in colour, + t_c.
  const auto Rd = Rotation(0, 0, 0.0998334, 0.9950042);
  double p_ref[3];
  for (int r = 0; r < 3; ++r) p_ref[r] = -(Rd[0 * 3 + r] * 0.1);
  const double want[3] = {p_ref[0] + 0.1, p_ref[1] + 0.05, p_ref[2]};
  for (int r = 0; r < 3; ++r) EXPECT_NEAR(x[r * 4 + 3], want[r], 1e-9);

  // Without any extrinsics: a clear error, whatever the sizes.
  Result<Episode> none = Read(Path("s.bag"), {{"state", "timestamp"}});
  ASSERT_FALSE(none.ok());
  EXPECT_NE(none.status().message().find("no depth-to-colour registration (8x6 depth, 8x6 colour)"),
            std::string::npos)
      << none.status().message();
}

TEST_F(TempDir, SyntheticOffsetBeyondTolerance) {
  // Both streams at 15 fps (every other 30 fps slot; StreamInfo says 30 fps), colour 20 ms after
  // depth: beyond half a 30 fps frame from every depth frame.
  Synth s;
  for (int i = 0; i < 5; ++i) {
    s.depth_ns.push_back(kT0 + 2 * i * kFrame);
    s.color_ns.push_back(kT0 + 2 * i * kFrame + 20000000);
  }
  WriteSynth(Path("s.bag"), s);
  Result<Episode> ep = Read(Path("s.bag"), {{"state", "timestamp"}});
  ASSERT_FALSE(ep.ok());
  EXPECT_NE(ep.status().message().find("the nearest pair 0.020000 s apart"), std::string::npos)
      << ep.status().message();
  // An explicit tolerance pairs them.
  RosbagStats stats;
  ep = Read(Path("s.bag"), {{"state", "timestamp"}, {"sync_tolerance_s", 0.021}}, &stats);
  ASSERT_TRUE(ep.ok()) << ep.status().message();
  EXPECT_EQ(ep->num_steps(), 5);
  EXPECT_EQ(stats.color_unused, 0);
}

TEST_F(TempDir, SyntheticBgrBigEndianPaddedRows) {
  Synth s;
  s.depth_ns = Times(2);
  s.color_ns = Times(2);
  s.color_enc = "bgr8";
  s.big_endian = true;
  s.depth_step = 8 * 2 + 6;
  s.color_step = 8 * 3 + 5;
  WriteSynth(Path("s.bag"), s);
  Result<Episode> ep = Read(Path("s.bag"), {{"state", "timestamp"}});
  ASSERT_TRUE(ep.ok()) << ep.status().message();
  const CameraStream& cam = ep->cameras[0];
  for (uint32_t r = 0; r < 6; ++r) {
    for (uint32_t c = 0; c < 8; ++c) {
      const float want =
          (r == 1 && c == 1)
              ? 0.f
              : static_cast<float>(DepthRaw(1, r, c, 8) * static_cast<double>(0.001f));
      EXPECT_EQ(cam.depth_m[1][r * 8 + c], want) << r << "," << c;
    }
  }
  cv::Mat png = DecodePng(cam.rgb[1]);
  ASSERT_EQ(png.cols, 8);
  for (uint32_t r = 0; r < 6; ++r) {
    for (uint32_t c = 0; c < 8; ++c) {
      const auto rgb = ColorRgb(1, r, c);
      const uint8_t* px = png.ptr<uint8_t>(static_cast<int>(r)) + 3 * c;
      EXPECT_EQ(px[0], rgb[2]);
      EXPECT_EQ(px[1], rgb[1]);
      EXPECT_EQ(px[2], rgb[0]);
    }
  }
}

TEST_F(TempDir, Synthetic32FC1) {
  Synth s;
  s.depth_ns = Times(3);
  s.depth_enc = "32FC1";
  WriteSynth(Path("s.bag"), s);
  RosbagStats stats;
  Result<Episode> ep = Read(Path("s.bag"), {{"state", "timestamp"}, {"color_topic", ""}}, &stats);
  ASSERT_TRUE(ep.ok()) << ep.status().message();
  const CameraStream& cam = ep->cameras[0];
  EXPECT_EQ(cam.depth_m[2][0], 0.f);  // NaN
  EXPECT_EQ(cam.depth_m[2][1], 0.f);  // inf
  EXPECT_EQ(cam.depth_m[2][8 + 3], 0.5f + 0.25f * 2 + 0.01f * 3);
  EXPECT_EQ(stats.invalid_depth_values, 6);  // two per frame
  EXPECT_EQ(stats.depth_scale, 0.0);
}

TEST_F(TempDir, SyntheticDepthScaleSources) {
  Synth s;
  s.depth_ns = Times(2);
  s.color_ns = Times(2);
  s.units_topic = false;
  s.image_units = 0.0001f;  // librealsense's appended depth_units
  WriteSynth(Path("img.bag"), s);
  RosbagStats stats;
  Result<Episode> ep = Read(Path("img.bag"), {{"state", "timestamp"}}, &stats);
  ASSERT_TRUE(ep.ok()) << ep.status().message();
  EXPECT_EQ(stats.depth_scale_source, "image depth_units");
  EXPECT_EQ(stats.depth_scale, static_cast<double>(0.0001f));
  EXPECT_EQ(ep->cameras[0].depth_m[0][5],
            static_cast<float>(DepthRaw(0, 0, 5, 8) * static_cast<double>(0.0001f)));

  s.image_units.reset();
  s.units_topic = true;
  s.units = 0.001f;
  WriteSynth(Path("topic.bag"), s);
  ep = Read(Path("topic.bag"), {{"state", "timestamp"}, {"depth_scale", 0.0001}});
  ASSERT_FALSE(ep.ok());
  EXPECT_NE(ep.status().message().find("contradicts the recording's depth units"),
            std::string::npos)
      << ep.status().message();
  ep = Read(Path("topic.bag"), {{"state", "timestamp"}, {"depth_scale", 0.001}}, &stats);
  EXPECT_TRUE(ep.ok()) << ep.status().message();

  s.units_topic = false;
  WriteSynth(Path("none.bag"), s);
  ep = Read(Path("none.bag"), {{"state", "timestamp"}}, &stats);
  ASSERT_TRUE(ep.ok());
  EXPECT_EQ(stats.depth_scale_source, "default");
  EXPECT_EQ(stats.depth_scale, 0.001);
  ep = Read(Path("none.bag"), {{"state", "timestamp"}, {"depth_scale", 0.00025}}, &stats);
  ASSERT_TRUE(ep.ok());
  EXPECT_EQ(stats.depth_scale_source, "recipe");
  EXPECT_EQ(ep->cameras[0].depth_m[0][5], static_cast<float>(DepthRaw(0, 0, 5, 8) * 0.00025));
}

TEST_F(TempDir, RealsenseRosLayoutAligned) {
  // `rosbag record` of realsense2_camera: no librealsense topics; aligned depth.
  testbags::Writer w(Path("ros.bag"));
  Synth s;
  w.CameraInfo("/camera/aligned_depth_to_color/camera_info", 1, 8, 6, kColorK);
  w.CameraInfo("/camera/color/camera_info", 1, 8, 6, kColorK);
  // realsense-ros republishes camera info; a changed one applies from when it was received.
  std::array<double, 9> k2 = kColorK;
  k2[0] = 7.0;
  w.CameraInfo("/camera/aligned_depth_to_color/camera_info", BagNs(kT0 + 2 * kFrame), 8, 6, k2);
  for (int i = 0; i < 4; ++i) {
    const int64_t t = kT0 + i * kFrame;
    w.Image("/camera/aligned_depth_to_color/image_raw", BagNs(t) + 3000000, t, 8, 6, "16UC1",
            DepthBytes(s, i));
    w.Image("/camera/color/image_raw", BagNs(t) + 2000000, t + 1000000, 8, 6, "rgb8",
            ColorBytes(s, i));
  }
  w.Close();
  const Json base = {{"state", "timestamp"},
                     {"depth_topic", "/camera/aligned_depth_to_color/image_raw"},
                     {"color_topic", "/camera/color/image_raw"}};
  Result<Episode> ep = Read(Path("ros.bag"), base);
  ASSERT_FALSE(ep.ok());
  EXPECT_NE(ep.status().message().find("input.aligned: true"), std::string::npos)
      << ep.status().message();

  Json o = base;
  o["aligned"] = true;
  o["depth_scale"] = 0.0005;
  o["camera"] = "wrist";
  RosbagStats stats;
  ep = Read(Path("ros.bag"), o, &stats);
  ASSERT_TRUE(ep.ok()) << ep.status().message();
  EXPECT_EQ(ep->num_steps(), 4);
  EXPECT_EQ(stats.registration, "aligned");
  EXPECT_EQ(stats.depth_scale_source, "recipe");
  EXPECT_NEAR(stats.sync_tolerance_s, kFrame / 2 * 1e-9, 1e-9);  // from the frame intervals
  EXPECT_EQ(ep->control_rate_hz, 0.0);
  const CameraStream& cam = ep->cameras[0];
  EXPECT_EQ(cam.name, "wrist");
  EXPECT_TRUE(cam.color_intrinsics.empty());
  EXPECT_TRUE(cam.color_from_depth.empty());
  EXPECT_EQ(cam.depth_m[3][10], static_cast<float>(DepthRaw(3, 1, 2, 8) * 0.0005));
  EXPECT_EQ(cam.intrinsics[0][0], kColorK[0]);
  EXPECT_EQ(cam.intrinsics[1][0], kColorK[0]);
  EXPECT_EQ(cam.intrinsics[2][0], 7.0);
  EXPECT_EQ(cam.intrinsics[3][0], 7.0);

  // timestamps: bag orders by receive time instead of the header stamps.
  o["timestamps"] = "bag";
  ep = Read(Path("ros.bag"), o);
  ASSERT_TRUE(ep.ok()) << ep.status().message();
  EXPECT_NEAR(ep->timestamps_s[1], kFrame * 1e-9, 1e-12);
}

TEST_F(TempDir, SyntheticErrorsNameFileEpisodeAndTopic) {
  Synth s;
  s.depth_ns = Times(3);
  s.color_ns = Times(3);
  {
    Synth m = s;
    m.depth_info = false;
    WriteSynth(Path("noinfo.bag"), m);
    Result<Episode> ep = Read(Path("noinfo.bag"), {{"state", "timestamp"}});
    ASSERT_FALSE(ep.ok());
    EXPECT_EQ(ep.status().code(), StatusCode::kNotFound);
    const std::string& msg = ep.status().message();
    EXPECT_NE(msg.find("episode test/noinfo: " + Path("noinfo.bag")), std::string::npos) << msg;
    EXPECT_NE(msg.find("missing camera info: the depth camera info topic " + kRsDepthInfo),
              std::string::npos)
        << msg;
  }
  {
    Synth m = s;
    m.depth_enc = "rgb8";
    WriteSynth(Path("enc.bag"), m);
    Result<Episode> ep = Read(Path("enc.bag"), {{"state", "timestamp"}});
    ASSERT_FALSE(ep.ok());
    EXPECT_NE(ep.status().message().find("topic " + kRsDepth +
                                         ": message 0: depth encoding 'rgb8' is not 16UC1, "
                                         "mono16 or 32FC1"),
              std::string::npos)
        << ep.status().message();
  }
  {
    Synth m = s;
    m.cw = 4;
    m.ch = 3;
    m.tf = false;
    WriteSynth(Path("sizes.bag"), m);
    Result<Episode> ep = Read(Path("sizes.bag"), {{"state", "timestamp"}});
    ASSERT_FALSE(ep.ok());
    EXPECT_NE(ep.status().message().find("no depth-to-colour registration (8x6 depth, 4x3 "
                                         "colour)"),
              std::string::npos)
        << ep.status().message();
    ep = Read(Path("sizes.bag"), {{"state", "timestamp"}, {"aligned", true}});
    ASSERT_FALSE(ep.ok());
    EXPECT_NE(ep.status().message().find("the sizes differ (8x6 depth, 4x3 colour)"),
              std::string::npos)
        << ep.status().message();
  }
  {
    Synth m = s;
    m.color_q = {0, 0, 0.5, 1.5};  // norm 1.58: not a rotation
    WriteSynth(Path("rigid.bag"), m);
    Result<Episode> ep = Read(Path("rigid.bag"), {{"state", "timestamp"}});
    ASSERT_FALSE(ep.ok());
    EXPECT_NE(ep.status().message().find("/device_0/sensor_1/Color_0/tf/0: message 0: not a "
                                         "rigid transform"),
              std::string::npos)
        << ep.status().message();
  }
  {
    Synth m = s;
    m.info_w = 640;
    m.info_h = 480;
    WriteSynth(Path("infosize.bag"), m);
    Result<Episode> ep = Read(Path("infosize.bag"), {{"state", "timestamp"}});
    ASSERT_FALSE(ep.ok());
    EXPECT_NE(ep.status().message().find("step 0: topic " + kRsDepth +
                                         ": the image is 8x6 but its camera info says 640x480"),
              std::string::npos)
        << ep.status().message();
  }
  {
    // A depth image whose data is shorter than its declared size.
    testbags::Writer w(Path("short.bag"));
    w.CameraInfo(kRsDepthInfo, 1, 8, 6, kDepthK);
    w.Image(kRsDepth, 1000, kT0, 8, 6, "16UC1", std::vector<uint8_t>(50, 1));
    w.Close();
    Result<Episode> ep =
        Read(Path("short.bag"),
             {{"state", "timestamp"}, {"color_topic", ""}, {"sync_tolerance_s", 0.01}});
    ASSERT_FALSE(ep.ok());
    EXPECT_EQ(ep.status().code(), StatusCode::kDataLoss);
    EXPECT_NE(ep.status().message().find("message 0: the image has 50 data bytes"),
              std::string::npos)
        << ep.status().message();
  }
  {
    // No librealsense topics and no topics named: the error lists the image topics.
    testbags::Writer w(Path("other.bag"));
    w.Image("/cam/depth", 1000, kT0, 8, 6, "16UC1", DepthBytes(s, 0));
    w.Close();
    Result<Episode> ep = Read(Path("other.bag"), {{"state", "timestamp"}});
    ASSERT_FALSE(ep.ok());
    EXPECT_NE(ep.status().message().find("image topics: /cam/depth; set input.depth_topic"),
              std::string::npos)
        << ep.status().message();
  }
}

// The RealSense streams of a Synth (stream info, camera infos, extrinsics, every depth and
// colour frame) into `w`, for tests that add their own state / action topics to a bag.
void WriteCameraStreams(testbags::Writer* w, const Synth& s) {
  w->StreamInfo("/device_0/sensor_0/Depth_0/info", 1, 30, "mono16");
  w->CameraInfo(kRsDepthInfo, 1, s.dw, s.dh, kDepthK);
  w->CameraInfo(kRsColorInfo, 1, s.cw, s.ch, kColorK);
  w->Transform("/device_0/sensor_0/Depth_0/tf/0", 1, {0, 0, 0}, {0, 0, 0, 1});
  w->Transform("/device_0/sensor_1/Color_0/tf/0", 1, s.color_t, s.color_q);
  for (size_t i = 0; i < s.depth_ns.size(); ++i) {
    w->Image(kRsDepth, BagNs(s.depth_ns[i]), s.depth_ns[i], s.dw, s.dh, "16UC1", DepthBytes(s, i));
    w->Image(kRsColor, BagNs(s.color_ns[i]), s.color_ns[i], s.cw, s.ch, "rgb8", ColorBytes(s, i));
  }
}

// A PoseStamped state topic with `pose: pos_quat_xyzw` becomes LaST0's x, y, z, Euler xyz state.
// By hand: q = (x, y, z, w) = (-s, 0, 0, s), s = sqrt(1/2), is -90 degrees about x: euler_x =
// atan2(2 (y z + x w), 1 - 2 (x^2 + y^2)) = atan2(-1, 0) = -pi/2, wrapped to [0, 2 pi): 3 pi / 2;
// euler_y = euler_z = 0.
TEST_F(TempDir, PoseStateTopicBecomesLast0XyzEuler) {
  Synth s;
  s.depth_ns = Times(6);
  s.color_ns = Times(6);
  const double h = std::sqrt(0.5);
  {
    testbags::Writer w(Path("pose.bag"));
    WriteCameraStreams(&w, s);
    for (int k = 0; k < 12; ++k) {
      const int64_t t = kT0 + k * kFrame / 2;
      w.PoseStamped("/ee", BagNs(t), t, {0.1 * k, 0.2, 0.3}, {-h, 0, 0, h});
    }
  }
  Result<Episode> ep = Read(Path("pose.bag"), {{"state", {{"topic", "/ee"}, {"pose", "pos_quat_xyzw"}}}});
  ASSERT_TRUE(ep.ok()) << ep.status().message();
  EXPECT_EQ(ep->state.names,
            (std::vector<std::string>{"x", "y", "z", "euler_x", "euler_y", "euler_z"}));
  ASSERT_EQ(ep->num_steps(), 6);
  for (int64_t i = 0; i < 6; ++i) {
    EXPECT_DOUBLE_EQ(ep->state.at(i, 0), 0.1 * (2 * i)) << i;  // the pose at the frame's time
    EXPECT_DOUBLE_EQ(ep->state.at(i, 2), 0.3);
    EXPECT_NEAR(ep->state.at(i, 3), 1.5 * M_PI, 1e-12) << i;
    EXPECT_NEAR(ep->state.at(i, 4), 0.0, 1e-12);
    EXPECT_NEAR(ep->state.at(i, 5), 0.0, 1e-12);
  }
  // Named columns; a pose needs its 7 values; a pose is the state's only.
  ep = Read(Path("pose.bag"), {{"state", {{"topic", "/ee"}, {"pose", "pos_quat_xyzw"},
                                          {"names", {"a", "b", "c", "d", "e", "f"}}}}});
  ASSERT_TRUE(ep.ok()) << ep.status().message();
  EXPECT_EQ(ep->state.names[3], "d");
  ep = Read(Path("pose.bag"), {{"state", {{"topic", "/ee"}, {"pose", "pos_quat_xyzw"},
                                          {"indices", {0, 1, 2}}}}});
  ASSERT_FALSE(ep.ok());
  EXPECT_NE(ep.status().message().find("pose pos_quat_xyzw needs 7 values, 3 are selected"),
            std::string::npos)
      << ep.status().message();
  ep = Read(Path("pose.bag"), {{"state", "timestamp"}, {"action", {{"topic", "/ee"}, {"pose", "matrix"}}}});
  ASSERT_FALSE(ep.ok());
  EXPECT_NE(ep.status().message().find("action.pose: a pose is for the state only"),
            std::string::npos)
      << ep.status().message();
  ep = Read(Path("pose.bag"), {{"state", {{"topic", "/ee"}, {"pose", "quat"}}}});
  ASSERT_FALSE(ep.ok());
  EXPECT_NE(ep.status().message().find("state.pose"), std::string::npos) << ep.status().message();
}

TEST_F(TempDir, StateAndActionTopics) {
  Synth s;
  s.depth_ns = Times(6);
  s.color_ns = Times(6);
  WriteSynth(Path("cam.bag"), s);
  // The same bag plus a 100 Hz JointState that starts after the second frame, and a pose topic.
  {
    testbags::Writer w(Path("robot.bag"));
    WriteCameraStreams(&w, s);
    for (int k = 0; k < 30; ++k) {
      const int64_t t = kT0 + 2 * kFrame - 3000000 + k * 10000000;  // from frame 2 - 3 ms
      const double x = k;
      // Message order of the joints varies: the mapping goes by name.
      if (k % 2 == 0) {
        w.JointState("/joint_states", BagNs(t), t, {"j1", "j2", "j3"}, {x, x + 0.1, x + 0.2},
                     {-x, -x - 0.1, -x - 0.2});
      } else {
        w.JointState("/joint_states", BagNs(t), t, {"j3", "j1", "j2"}, {x + 0.2, x, x + 0.1},
                     {-x - 0.2, -x, -x - 0.1});
      }
    }
    for (int k = 0; k < 12; ++k) {
      const int64_t t = kT0 + k * kFrame / 2;
      w.PoseStamped("/ee_target", BagNs(t), t, {0.1 * k, 0.2, 0.3}, {0, 0, 0, 1});
      w.Float64MultiArray("/gripper_cmd", BagNs(t), {k * 1.0, 0.5});
    }
  }
  Json o = {
      {"state",
       {{"topic", "/joint_states"},
        {"fields", {"position", "velocity"}},
        {"joints", {"j3", "j1"}},
        {"tolerance_s", 0.006}}},
      {"action", {{"topic", "/ee_target"}, {"indices", {0, 1, 2}}, {"names", {"ax", "ay", "az"}}}}};
  RosbagStats stats;
  Result<Episode> ep = Read(Path("robot.bag"), o, &stats);
  ASSERT_TRUE(ep.ok()) << ep.status().message();
  EXPECT_EQ(stats.dropped_no_state, 2);  // frames 0 and 1 precede the joint states
  EXPECT_EQ(ep->num_steps(), 4);
  EXPECT_EQ(ep->state.names, (std::vector<std::string>{"j3", "j1", "j3_velocity", "j1_velocity"}));
  EXPECT_EQ(ep->action.names, (std::vector<std::string>{"ax", "ay", "az"}));
  for (int64_t i = 0; i < 4; ++i) {
    // Frame f = i + 2 at kT0 + f * kFrame; the nearest joint state is the one 10 ms step nearest
    // to (f - 2) frames + 3 ms after the first.
    const int64_t f = i + 2;
    const int64_t want_k = std::llround(((f - 2) * kFrame + 3000000) / 1e7);
    EXPECT_DOUBLE_EQ(ep->state.at(i, 1), static_cast<double>(want_k)) << i;
    EXPECT_DOUBLE_EQ(ep->state.at(i, 0), want_k + 0.2);
    EXPECT_DOUBLE_EQ(ep->state.at(i, 3), -static_cast<double>(want_k));
    EXPECT_DOUBLE_EQ(ep->action.at(i, 0), 0.1 * (2 * f));  // pose k = 2 f is at the frame time
    EXPECT_NEAR(ep->timestamps_s[i], (f - 2) * kFrame * 1e-9, 1e-12);
  }

  // A state topic missing from the bag, and a Float64MultiArray (no header) in header time.
  ep = Read(Path("cam.bag"), {{"state", {{"topic", "/joint_states"}}}});
  ASSERT_FALSE(ep.ok());
  EXPECT_NE(ep.status().message().find("state: topic /joint_states is not in the bag"),
            std::string::npos)
      << ep.status().message();
  ep = Read(Path("robot.bag"), {{"state", {{"topic", "/gripper_cmd"}}}});
  ASSERT_FALSE(ep.ok());
  EXPECT_NE(ep.status().message().find("set input.timestamps: bag"), std::string::npos)
      << ep.status().message();
  ep = Read(Path("robot.bag"), {{"state", {{"topic", "/gripper_cmd"}}}, {"timestamps", "bag"}});
  ASSERT_TRUE(ep.ok()) << ep.status().message();
  EXPECT_EQ(ep->state.names, (std::vector<std::string>{"gripper_cmd_0", "gripper_cmd_1"}));
  EXPECT_EQ(ep->num_steps(), 6);
  EXPECT_EQ(ep->state.at(3, 0), 6.0);
  // joints must exist in every message.
  ep = Read(Path("robot.bag"),
            {{"state", {{"topic", "/joint_states"}, {"joints", Json::array({"j9"})}}}});
  ASSERT_FALSE(ep.ok());
  EXPECT_NE(ep.status().message().find("topic /joint_states: message 0: JointState has no joint "
                                       "'j9'"),
            std::string::npos)
      << ep.status().message();
  // fields only apply to JointState.
  ep = Read(Path("robot.bag"),
            {{"state", {{"topic", "/ee_target"}, {"fields", Json::array({"velocity"})}}}});
  ASSERT_FALSE(ep.ok());
}

TEST_F(TempDir, RecipeMatrices) {
  Synth s;
  s.depth_ns = Times(2);
  s.color_ns = Times(2);
  s.tf = false;
  WriteSynth(Path("s.bag"), s);
  const Json pose = {{0, -1, 0, 0.5}, {1, 0, 0, 0.1}, {0, 0, 1, 1.2}, {0, 0, 0, 1}};
  const Json cfd = {1, 0, 0, 0.015, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1};
  RosbagStats stats;
  Result<Episode> ep = Read(
      Path("s.bag"),
      {{"state", "timestamp"}, {"world_from_camera", pose}, {"color_from_depth", cfd}}, &stats);
  ASSERT_TRUE(ep.ok()) << ep.status().message();
  EXPECT_EQ(stats.registration, "recipe");
  EXPECT_EQ(ep->cameras[0].world_from_camera[1],
            (Mat4{0, -1, 0, 0.5, 1, 0, 0, 0.1, 0, 0, 1, 1.2, 0, 0, 0, 1}));
  EXPECT_EQ(ep->cameras[0].color_from_depth[0][3], 0.015);

  Result<RosbagOptions> bad =
      Options({{"state", "timestamp"},
               {"world_from_camera", {2, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1}}});
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.status().message().find("world_from_camera: is not a rigid transform"),
            std::string::npos)
      << bad.status().message();
  bad = Options({{"state", "timestamp"}, {"color_from_depth", {1, 2, 3}}});
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.status().message().find("expected a 4x4 matrix"), std::string::npos);
}

TEST(RosbagOptions, ParseValidateRoundTrip) {
  EXPECT_FALSE(Options(Json::object()).ok());  // state is required
  Result<RosbagOptions> o = Options({{"state", "timestamp"}, {"bogus", 1}});
  ASSERT_FALSE(o.ok());
  EXPECT_NE(o.status().message().find("bogus"), std::string::npos) << o.status().message();
  EXPECT_FALSE(Options({{"state", "joints"}}).ok());
  EXPECT_FALSE(Options({{"state", {{"fields", Json::array({"position"})}}}}).ok());  // no topic
  EXPECT_FALSE(Options({{"state", {{"topic", "/j"}, {"fields", Json::array({"torque"})}}}}).ok());
  EXPECT_FALSE(Options({{"state", {{"topic", "/j"}, {"bogus", 1}}}}).ok());
  EXPECT_FALSE(Options({{"state", "timestamp"}, {"sync_tolerance_s", -1}}).ok());
  EXPECT_FALSE(Options({{"state", "timestamp"}, {"depth_scale", 0}}).ok());
  EXPECT_FALSE(Options({{"state", "timestamp"}, {"timestamps", "receive"}}).ok());
  EXPECT_FALSE(Options({{"state", "timestamp"},
                        {"aligned", true},
                        {"color_from_depth", {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1}}})
                   .ok());
  EXPECT_FALSE(Options({{"state", "timestamp"}, {"color_topic", ""}, {"aligned", true}}).ok());
  EXPECT_TRUE(Options({{"state", "timestamp"}, {"format", "rosbag"}, {"path", "/x"}}).ok());

  const Json full = {{"state",
                      {{"topic", "/joint_states"},
                       {"fields", Json::array({"position"})},
                       {"joints", {"a", "b"}},
                       {"indices", Json::array({1})},
                       {"names", Json::array({"b_pos"})},
                       {"tolerance_s", 0.01}}},
                     {"action", {{"topic", "/cmd"}}},
                     {"dataset", "teleop"},
                     {"camera", "front"},
                     {"sync_tolerance_s", 0.01},
                     {"timestamps", "bag"},
                     {"world_from_camera", {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0.5, 0, 0, 0, 1}},
                     {"control_rate_hz", 15}};
  o = Options(full);
  ASSERT_TRUE(o.ok()) << o.status().message();
  const Json eff = o->ToJson();
  EXPECT_EQ(eff["sync_tolerance_s"], 0.01);
  EXPECT_EQ(eff["depth_scale"], nullptr);
  EXPECT_EQ(eff["state"]["names"], Json::array({"b_pos"}));
  Result<RosbagOptions> again = Options(eff);
  ASSERT_TRUE(again.ok()) << again.status().message();
  EXPECT_EQ(again->ToJson(), eff);
  EXPECT_EQ(Options({{"state", "timestamp"}})->ToJson()["state"], "timestamp");
}

TEST_F(TempDir, FolderSniffAndRegistryInterface) {
  Synth s;
  s.depth_ns = Times(3);
  s.color_ns = Times(3);
  fs::create_directories(dir_ / "session");
  WriteSynth((dir_ / "session" / "b_run.bag").string(), s);
  WriteSynth((dir_ / "session" / "a_run.bag").string(), s);
  std::ofstream((dir_ / "session" / "notes.txt").string()) << "not a bag";
  const std::string folder = (dir_ / "session").string();

  const ReaderRegistration reg = RosbagReaderRegistration();
  EXPECT_EQ(reg.name, "rosbag");
  EXPECT_TRUE(reg.sniff(folder));
  EXPECT_TRUE(reg.sniff(folder + "/a_run.bag"));
  EXPECT_FALSE(reg.sniff(folder + "/notes.txt"));
  fs::create_directories(dir_ / "empty");
  EXPECT_FALSE(reg.sniff((dir_ / "empty").string()));
  if (HaveRealBag()) {
    EXPECT_TRUE(reg.sniff(kRealBag));
  }

  auto reader = MakeReader({{"state", "timestamp"}});
  ASSERT_TRUE(reader.ok());
  EXPECT_EQ((*reader)->name(), "rosbag");
  Result<std::vector<std::string>> files = (*reader)->InputFiles(folder);
  ASSERT_TRUE(files.ok());
  EXPECT_EQ(*files, (std::vector<std::string>{folder + "/a_run.bag", folder + "/b_run.bag"}));
  std::vector<RawItem> items = AllItems(**reader, folder);
  ASSERT_EQ(items.size(), 2u);
  EXPECT_EQ(items[0].episode_hint, "session/a_run");
  EXPECT_EQ(items[1].ordinal, 1);

  // Decoding concurrently (ingest's thread pool) gives what decoding one by one gives.
  std::vector<Result<Episode>> results(4, Result<Episode>(Internal("not run")));
  std::vector<std::thread> threads;
  for (size_t t = 0; t < results.size(); ++t) {
    threads.emplace_back([&, t] { results[t] = (*reader)->Decode(items[t % 2]); });
  }
  for (auto& th : threads) th.join();
  for (size_t t = 0; t < results.size(); ++t) {
    ASSERT_TRUE(results[t].ok()) << results[t].status().message();
    EXPECT_EQ(results[t]->id, items[t % 2].episode_hint);
    EXPECT_EQ(results[t]->dataset, "session");
    EXPECT_EQ(results[t]->provenance.reader, "rosbag");
    EXPECT_EQ(results[t]->cameras[0].rgb, results[t % 2]->cameras[0].rgb);
  }
  auto named = MakeReader({{"state", "timestamp"}, {"dataset", "teleop"}});
  ASSERT_TRUE(named.ok());
  Result<Episode> ep = (*named)->Decode(AllItems(**named, folder)[1]);
  ASSERT_TRUE(ep.ok());
  EXPECT_EQ(ep->id, "teleop/b_run");

  EXPECT_FALSE((*reader)->Open((dir_ / "empty").string()).ok());
}

// Inputs fuzz/fuzz_rosbag.cc found: a corrupt connection record made rosbag_storage read past
// its buffer or allocate 4 GB, a message length inside a chunk made it copy 32 MB from a 30 KB
// chunk, an index_pos inside a record made it allocate 2.3 GB, an empty CameraInfo D array
// tripped UBSan. Each now reads or fails
// with a message naming the byte, in bounded memory.
TEST(RosbagFuzzRegressions, CorruptRecordsAreErrorsNotCrashes) {
  const fs::path dir = fs::path(LASTCOT_SOURCE_DIR) / "fuzz/regressions/fuzz_rosbag";
  int seen = 0;
  for (const auto& e : fs::directory_iterator(dir)) {
    ++seen;
    Result<Episode> ep = Read(e.path().string(), {{"state", "timestamp"}, {"color_topic", ""}});
    const std::string name = e.path().filename().string();
    if (name.rfind("rosbag_", 0) == 0) {
      ASSERT_FALSE(ep.ok()) << name;
      EXPECT_NE(ep.status().ToString().find("at byte"), std::string::npos) << ep.status().ToString();
    } else if (name.rfind("chunk_", 0) == 0) {  // a length inside a chunk past its end
      ASSERT_FALSE(ep.ok()) << name;
      EXPECT_EQ(ep.status().code(), StatusCode::kDataLoss) << ep.status().ToString();
      EXPECT_NE(ep.status().ToString().find("runs past the chunk's 30930 bytes"),
                std::string::npos)
          << ep.status().ToString();
      EXPECT_NE(ep.status().ToString().find("message 0"), std::string::npos)
          << ep.status().ToString();
    } else if (name.rfind("index_", 0) == 0) {  // rosbag would seek into a record's middle
      ASSERT_FALSE(ep.ok()) << name;
      EXPECT_NE(ep.status().ToString().find("is not the start of a"), std::string::npos)
          << ep.status().ToString();
    } else if (name.rfind("v12_", 0) == 0) {  // format 1.2: refused before rosbag reads it
      ASSERT_FALSE(ep.ok()) << name;
      EXPECT_NE(ep.status().ToString().find("format 1.2 is not supported"), std::string::npos)
          << ep.status().ToString();
    }
  }
  EXPECT_GE(seen, 7);
}

}  // namespace
}  // namespace lastcot
